"""Monte-Carlo sample designs of a robustness sweep: config -> :class:`SweepSpec` -> values -> a batched Scenario.

:mod:`~afsmc_jax.studies.sampling.targets`: what a ``[sample."<target>"]`` table can name and its physical range;
:mod:`~afsmc_jax.studies.sampling.spec`: the ``[sweep]`` and ``[sample]`` tables parsed and checked
(:func:`parse_sweep`, :func:`load_sweep`, :func:`config_hash`); :mod:`~afsmc_jax.studies.sampling.design`: the
seeded values of any subset of samples (:func:`draw`); :mod:`~afsmc_jax.studies.sampling.scenario`: those values as
a batched Scenario (:func:`nominal`, :func:`scenario_batch`). See ``docs/sweep.md``.
"""

from afsmc_jax.studies.sampling.design import INDEX, draw, grid_cells, lhs_strata, uniforms
from afsmc_jax.studies.sampling.scenario import nominal, scenario_batch
from afsmc_jax.studies.sampling.spec import (
    CLASSIFY,
    DESIGNS,
    DISTS,
    FEEDS,
    ParamSpec,
    SweepSpec,
    config_hash,
    load_sweep,
    parse_sweep,
)

__all__ = [
    "CLASSIFY",
    "DESIGNS",
    "DISTS",
    "FEEDS",
    "INDEX",
    "ParamSpec",
    "SweepSpec",
    "config_hash",
    "draw",
    "grid_cells",
    "lhs_strata",
    "load_sweep",
    "nominal",
    "parse_sweep",
    "scenario_batch",
    "uniforms",
]
