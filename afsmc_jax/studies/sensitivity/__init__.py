"""Global sensitivity analysis of a sweep: which uncertain inputs drive each metric and the failure indicator.

The designs live in the sweep (``[sweep] design = "sobol"`` / ``"morris"``, :mod:`afsmc_jax.studies.sampling`);
this package analyses their results with SALib, in the order data flows:

* :mod:`~afsmc_jax.studies.sensitivity.estimators`: Sobol' S1, ST, S2 and Morris mu*, mu, sigma of one output,
  with bootstrap intervals (plain arrays);
* :mod:`~afsmc_jax.studies.sensitivity.analysis`: :class:`SensitivityData` (the design's results as arrays), the
  failure policy, every metric and indicator, the convergence in N (:func:`analyze`);
* :mod:`~afsmc_jax.studies.sensitivity.load`: a finished sweep directory -> :class:`SensitivityData`;
* :mod:`~afsmc_jax.studies.sensitivity.plots`, :mod:`~afsmc_jax.studies.sensitivity.outputs`: the bar chart, the
  convergence plot, ``sensitivity.json`` / ``.csv`` (:func:`analyze_sweep`: load, analyse, write).
* :mod:`~afsmc_jax.studies.sensitivity.report`: the summary and REPORT.md of ``experiments/sensitivity.py``.

See ``docs/sensitivity.md``.
"""

from afsmc_jax.studies.sensitivity.analysis import FAILED, POLICIES, POLICY_TEXT, SensitivityData, analyze
from afsmc_jax.studies.sensitivity.estimators import morris_indices, sobol_indices
from afsmc_jax.studies.sensitivity.load import SweepDataError, load_sweep_data
from afsmc_jax.studies.sensitivity.outputs import DEFAULT_METRICS, FILES, analyze_sweep, choose_metrics, write_outputs

__all__ = [
    "DEFAULT_METRICS",
    "FAILED",
    "FILES",
    "POLICIES",
    "POLICY_TEXT",
    "SensitivityData",
    "SweepDataError",
    "analyze",
    "analyze_sweep",
    "choose_metrics",
    "load_sweep_data",
    "morris_indices",
    "sobol_indices",
    "write_outputs",
]
