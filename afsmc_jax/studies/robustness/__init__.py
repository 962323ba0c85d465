"""The robustness study of ``experiments/robustness.py`` (Monte-Carlo sweeps of the paper's AFSMC, SMC-sign and
SMC-sat on common random numbers, their reaching phase, and 2-D stability maps): what its runs and its report share.

* this module -- the controllers and their names, the scenarios and the maps, the metrics the report reads;
* :mod:`~afsmc_jax.studies.robustness.report` -- REPORT.md, report_data.json, config.json, versions.json and the
  figures, from the sweeps' results.
"""

from __future__ import annotations

KINDS = ("afsmc", "smc", "smc_sat")
LABELS = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (sat)"}
SCENARIOS = (
    ("paper_uncertainty", "(a) model error a_D, a_C, a_B around the paper's (0.9, 0.8, 0.7)"),
    ("payload", "(b) payload m = 1-300 kg (controller model: 150 kg)"),
    ("stiffness", "(c) bending stiffness EI1, EI2 within +-20 % (controller model nominal)"),
)
MAPS = (("map_aB_aD", KINDS), ("map_aB_EI2", ("afsmc",)), ("map_aB_A", ("afsmc",)), ("map_m_A", ("afsmc",)))
METRIC = "max_e_theta2"
REACH_METRIC = "t_reach_theta2"
