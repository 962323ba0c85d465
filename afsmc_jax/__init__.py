"""afsmc_jax: a JAX batch simulator for robustness studies of sliding-mode control of a flexible folding boom.

The public API, in the order data flows (see docs/architecture.md)::

    import afsmc_jax as af
    setup, scenario = af.build_run(af.load_config(None, ["controller.lam=80"]))
    sol = af.simulate(setup, scenario)                 # one sample (jit); vmap it, or
    sols = af.simulate_batch(setup, batched_scenario)  # a batch: chunked, batch-last, over devices

* parameters: :class:`BoomParams` (plant), :class:`Gains` (designer / tuner), :class:`Estimate` (model error);
* a controller: :class:`Controller` (init and control, pure functions; docs/controllers.md), its
  :class:`ControlOutput`, the :class:`Model` of its estimates, and :class:`ControllerSpec` (kind, model, options);
* a run: :class:`SimSetup` (static; in parts: :class:`System`, :class:`Solver`, :class:`SaveAt`, :class:`Bounds`,
  :class:`Adjoint`) and :class:`Scenario` (arrays); :func:`run` is the loop itself, un-jitted,
  for composing under your own ``jit`` / ``grad`` / ``vmap``; :func:`simulate` is it jitted;
  :func:`simulate_batch_last` runs a batch laid out batch-last (:func:`to_batch_last`), the compiled unit of
  :func:`simulate_batch`;
* the loop's step: :func:`init` gives the :class:`LoopState` at t = 0, :func:`step` the next one, and
  :func:`solution` the Solution of a loop that ended in a state (``run`` is ``lax.scan`` of ``step``);
* what comes back: :class:`Solution`, :class:`Metrics`, the status codes ``STATUS_*`` and :data:`STATUS_NAMES`;
* configuration: :func:`load_config`, :func:`build_run`, :class:`ConfigError`;
* a sweep's per-sample results: :func:`load_samples`.

Importing the package enables float64 in JAX (``jax_enable_x64``): the paper's gains (A = 5e4) multiply a
sliding variable of order 50 while the tracking errors of interest are ~1e-5 rad, so the default runs are
float64. Pass float32 inputs to run in float32; nothing is silently promoted. This is the one setting the
import changes, on purpose: every result of the project depends on it.

The names above are loaded on first use (PEP 562), so ``import afsmc_jax`` itself imports neither JAX nor any
study, and the command line answers ``--help`` at once. Float64 holds all the same: if JAX is already imported the
setting is made now; if not, through ``JAX_ENABLE_X64``, which JAX reads when it is imported.
"""

import importlib as _importlib
import os as _os
import sys as _sys
from importlib.metadata import version as _dist_version

if "jax" in _sys.modules and hasattr(_sys.modules["jax"], "config"):
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "true"  # read by JAX at its import (its flags default to their env vars)

__version__ = _dist_version("afsmc_jax")  # one version, pyproject.toml's

# public name -> the module that defines it
_EXPORTS = {
    **dict.fromkeys(["ConfigError", "build_run", "load_config"], "afsmc_jax.config"),
    **dict.fromkeys(
        ["simulate_batch", "simulate_batch_last", "to_batch_first", "to_batch_last"], "afsmc_jax.core.batch"
    ),
    **dict.fromkeys(["BoomParams", "Estimate", "Gains"], "afsmc_jax.core.params"),
    **dict.fromkeys(["ControlOutput", "Controller", "ControllerSpec", "Model"], "afsmc_jax.core.controllers"),
    **dict.fromkeys(
        ["LoopState", "Scenario", "SimSetup", "init", "run", "simulate", "solution", "step"], "afsmc_jax.core.simulate"
    ),
    **dict.fromkeys(["Adjoint", "Bounds", "SaveAt", "Solver", "System"], "afsmc_jax.core.setup"),
    **dict.fromkeys(
        [
            "FAILURE_KINDS",
            "STATUS_BOUND",
            "STATUS_NAMES",
            "STATUS_NONFINITE",
            "STATUS_OK",
            "Metrics",
            "Solution",
            "is_successful",
        ],
        "afsmc_jax.core.solution",
    ),
    "load_samples": "afsmc_jax.studies.sweep.table",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'afsmc_jax' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value  # loaded once
    return value


def __dir__():
    return sorted({*globals(), *_EXPORTS})
