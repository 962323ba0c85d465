"""Monte-Carlo sample designs of a robustness sweep: config -> :class:`SweepSpec` -> values -> a batched Scenario.

:mod:`~afsmc_jax.studies.sampling.targets`: what a ``[sample."<target>"]`` table can name and its physical range;
:mod:`~afsmc_jax.studies.sampling.spec`: the ``[sweep]`` and ``[sample]`` tables parsed and checked
(:func:`parse_sweep`, :func:`load_sweep`, :func:`config_hash`); :mod:`~afsmc_jax.studies.sampling.design`: the
seeded values of any subset of samples (:func:`draw`; the unit-cube coordinates of the Sobol' and Morris designs of
a sensitivity analysis: :func:`design_units`); :mod:`~afsmc_jax.studies.sampling.scenario`: those values as
a batched Scenario (:func:`nominal`, :func:`scenario_batch`). See ``docs/sweep.md``.
"""

from afsmc_jax.studies.sampling.design import (
    INDEX,
    design_units,
    draw,
    grid_cells,
    lhs_strata,
    morris_levels,
    saltelli_units,
    uniforms,
)
from afsmc_jax.studies.sampling.scenario import nominal, scenario_batch
from afsmc_jax.studies.sampling.spec import (
    CLASSIFY,
    DESIGNS,
    DISTS,
    FEEDS,
    SA_DESIGNS,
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
    "SA_DESIGNS",
    "ParamSpec",
    "SweepSpec",
    "config_hash",
    "design_units",
    "draw",
    "grid_cells",
    "lhs_strata",
    "load_sweep",
    "morris_levels",
    "nominal",
    "parse_sweep",
    "saltelli_units",
    "scenario_batch",
    "uniforms",
]
