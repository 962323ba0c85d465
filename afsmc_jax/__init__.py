"""afsmc_jax: a JAX batch simulator for robustness studies of sliding-mode control of a flexible folding boom.

The public API, in the order data flows (see docs/architecture.md)::

    import afsmc_jax as af
    setup, scenario = af.build_run(af.load_config(None, ["controller.lam=80"]))
    sol = af.simulate(setup, scenario)                 # one sample (jit); vmap it, or
    sols = af.simulate_batch(setup, batched_scenario)  # a batch: chunked, batch-last, over devices

* parameters: :class:`BoomParams` (plant), :class:`Gains` (designer / tuner), :class:`Estimate` (model error);
* a run: :class:`SimSetup` (static) and :class:`Scenario` (arrays); :func:`run` is the loop itself, un-jitted,
  for composing under your own ``jit`` / ``grad`` / ``vmap``; :func:`simulate` is it jitted;
  :func:`simulate_batch_last` runs a batch laid out batch-last (:func:`to_batch_last`), the compiled unit of
  :func:`simulate_batch`;
* what comes back: :class:`Solution`, :class:`Metrics`, the status codes ``STATUS_*`` and :data:`STATUS_NAMES`;
* configuration: :func:`load_config`, :func:`build_run`, :class:`ConfigError`.

Importing the package enables float64 in JAX (``jax_enable_x64``): the paper's gains (A = 5e4) multiply a
sliding variable of order 50 while the tracking errors of interest are ~1e-5 rad, so the default runs are
float64. Pass float32 inputs to run in float32; nothing is silently promoted. This is the one setting the
import changes, on purpose: every result of the project depends on it.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from afsmc_jax.config import ConfigError, build_run, load_config  # noqa: E402
from afsmc_jax.core.batch import simulate_batch, simulate_batch_last, to_batch_first, to_batch_last  # noqa: E402
from afsmc_jax.core.params import BoomParams, Estimate, Gains  # noqa: E402
from afsmc_jax.core.simulate import Scenario, SimSetup, run, simulate  # noqa: E402
from afsmc_jax.core.solution import (  # noqa: E402
    FAILURE_KINDS,
    STATUS_BOUND,
    STATUS_NAMES,
    STATUS_NONFINITE,
    STATUS_OK,
    Metrics,
    Solution,
    is_successful,
)
from afsmc_jax.studies.sweep.table import load_samples  # noqa: E402

__all__ = [
    "FAILURE_KINDS",
    "STATUS_BOUND",
    "STATUS_NAMES",
    "STATUS_NONFINITE",
    "STATUS_OK",
    "BoomParams",
    "ConfigError",
    "Estimate",
    "Gains",
    "Metrics",
    "Scenario",
    "SimSetup",
    "Solution",
    "build_run",
    "is_successful",
    "load_config",
    "load_samples",
    "run",
    "simulate",
    "simulate_batch",
    "simulate_batch_last",
    "to_batch_first",
    "to_batch_last",
]
