"""``afsmc margin``: how far the uncertainty box may grow before a specification breaks, bracketed from both sides
(the command line is :mod:`afsmc_jax.app.margin`; see ``docs/margin.md``). In the order data flows:

* :mod:`~afsmc_jax.studies.margin.spec` -- the config and the specifications -> :class:`MarginSpec`;
* :mod:`~afsmc_jax.studies.margin.search` -- the k-box, the search at one k, the bracket :func:`find_margin`;
* :mod:`~afsmc_jax.studies.margin.report` -- the outputs; :func:`run` writes them.
"""

from afsmc_jax.studies.margin.report import run
from afsmc_jax.studies.margin.search import KBox, Margin, find_margin, kbox_of, physical, radius
from afsmc_jax.studies.margin.spec import Condition, MarginSpec, load_margin, parse_condition, parse_margin

__all__ = [
    "Condition",
    "KBox",
    "Margin",
    "MarginSpec",
    "find_margin",
    "kbox_of",
    "load_margin",
    "parse_condition",
    "parse_margin",
    "physical",
    "radius",
    "run",
]
