"""``afsmc worstcase``: the worst case of a metric over the uncertainty box, by projected gradient ascent through
the simulation from many Latin-hypercube starts (the command line is :mod:`afsmc_jax.app.worstcase`; see
``docs/worstcase.md``). Read in the order data flows:

* :mod:`~afsmc_jax.studies.worstcase.box` -- the box of the sweep's ``[sample.*]`` tables, unit-cube coordinates;
* :mod:`~afsmc_jax.studies.worstcase.embed` -- points of the box -> a batched Scenario, differentiably;
* :mod:`~afsmc_jax.studies.worstcase.objective` -- J: weighted in-scan metrics, the failure penalty;
* :mod:`~afsmc_jax.studies.worstcase.spec` -- the config ([worstcase] + a sweep config) -> :class:`WorstCaseSpec`;
* :mod:`~afsmc_jax.studies.worstcase.ascent` -- projected gradient ascent from LHS starts (any objective);
* :mod:`~afsmc_jax.studies.worstcase.search` -- the boom: gradients through the loop, :func:`find_worst`, checks;
* :mod:`~afsmc_jax.studies.worstcase.report` -- the outputs; :func:`run` writes them.
"""

from afsmc_jax.studies.worstcase.ascent import Ascent, ascend, distinct_best, lhs_starts, make_optimizer
from afsmc_jax.studies.worstcase.box import Box, Dim, box_of
from afsmc_jax.studies.worstcase.embed import ScenarioMap, scenario_at, scenario_map
from afsmc_jax.studies.worstcase.objective import WorstObjective, columns, evaluate, metric, parse_column
from afsmc_jax.studies.worstcase.report import config_hash, run
from afsmc_jax.studies.worstcase.search import (
    Problem,
    WorstCase,
    evaluate_points,
    evaluate_scenario,
    find_worst,
    forward_cost,
    gradient_fn,
    nominal_scenario,
    problem,
    scenario,
    value_and_grad_forward,
    value_and_grad_reverse,
)
from afsmc_jax.studies.worstcase.spec import WorstCaseSpec, load_worstcase, parse_worstcase

__all__ = [
    "config_hash",
    "Ascent",
    "Box",
    "Dim",
    "Problem",
    "ScenarioMap",
    "WorstCase",
    "WorstCaseSpec",
    "WorstObjective",
    "ascend",
    "box_of",
    "columns",
    "distinct_best",
    "evaluate",
    "evaluate_points",
    "evaluate_scenario",
    "find_worst",
    "forward_cost",
    "gradient_fn",
    "lhs_starts",
    "load_worstcase",
    "make_optimizer",
    "metric",
    "nominal_scenario",
    "parse_column",
    "parse_worstcase",
    "problem",
    "run",
    "scenario",
    "scenario_at",
    "scenario_map",
    "value_and_grad_forward",
    "value_and_grad_reverse",
]
