"""The config of ``afsmc margin``: a worst-case config (a sweep config, optional ``[worstcase]``) plus an optional
``[margin]`` table and one or more specifications -> :class:`MarginSpec`.

``[margin]`` (every key optional; ``docs/margin.md``)::

    specs = ["max_e_theta2 <= 0.01"]  # or given by --spec (repeatable); "stable": no failure, no growth, settled
    tolerance = 0.01      # bisection stops when k_hi - k_lo <= tolerance * k_hi (relative, > 0)
    k_max = 8.0           # the largest scale searched: no violation up to it gives k_lo = k_max, no k_hi
    samples = 64          # uniform Monte-Carlo points of the k-box per k (one compiled batch: corners pad to it)
    certificate = 1000    # independent uniform points of the final k_lo-box, the lower bound's statement
    beta = 0.05           # its confidence 1 - beta: no violation in N points bounds P(violation) by ln(1/beta) / N
    gradient = true       # also a gradient worst case at every k, for the specs whose metric has a gradient
    starts = 4            # ... its Latin-hypercube starts
    iterations = 8        # ... and ascent steps per start (the optimiser of [worstcase.optimizer])
    dt_check = 4          # a violation counts only if it holds again at dt / dt_check
    seed = 0

A specification is ``"<metric column> <= <number>"`` (or ``<``), a bound on one per-sample column of
``afsmc sweep`` (docs/sweep.md: max_e_theta2, iae_theta1, rms_u_theta2, growth_rate_q, ...) over the run's metric
window (t >= sim.transient); or ``"stable"``: the run does not fail, is not growing and is not unsettled (the
sweep's verdicts). A failed run violates every specification. Every check runs here, before any compute.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from typing import Any

import numpy as np

from afsmc_jax import config as cfgmod
from afsmc_jax.config.checks import ConfigError, check_keys, did_you_mean, integer, number
from afsmc_jax.core import metrics
from afsmc_jax.core.batch import to_batch_first
from afsmc_jax.studies.worstcase.box import Box
from afsmc_jax.studies.worstcase.objective import columns as gradient_columns
from afsmc_jax.studies.worstcase.spec import WorstCaseSpec, parse_worstcase

STABLE = "stable"
_KEYS: dict[str, Any] = {
    "specs": [],
    "tolerance": 0.01,
    "k_max": 8.0,
    "samples": 64,
    "certificate": 1000,
    "beta": 0.05,
    "gradient": True,
    "starts": 4,
    "iterations": 8,
    "dt_check": 4,
    "seed": 0,
}
_SPEC_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|<)\s*(\S+)\s*$")


@dataclasses.dataclass(frozen=True)
class Condition:
    """One specification: ``metric`` (a sweep column; "stable" for the verdicts), ``op`` ("<=" | "<"), ``bound``;
    ``gradient``: whether the worst-case ascent can climb its metric."""

    text: str
    metric: str
    op: str
    bound: float
    gradient: bool

    def holds(self, value):
        """(B,) bool of the column's values (NaN: a run with no such value violates)."""
        v = np.asarray(value, np.float64)
        return (v <= self.bound) if self.op == "<=" else (v < self.bound)


def metric_names(modes: int = 2, ctrl_modes: int | None = None) -> list[str]:
    """Every per-sample metric column of a run (core/metrics.metric_columns), for a plant with ``modes`` modes."""
    m = metrics.init(np.float64, batch=(1,), modes=modes, ctrl_modes=ctrl_modes)
    return sorted(metrics.metric_columns(to_batch_first(m), 1e-3))


def parse_condition(key: str, text: Any, names: list[str]) -> Condition:
    """A :class:`Condition` of a spec string; a ConfigError naming ``key`` (unknown metric: with a close match)."""
    if not isinstance(text, str):
        raise ConfigError(key, f'{key}: a spec is a string such as "max_e_theta2 <= 0.01" or "stable", got {text!r}')
    if text.strip() == STABLE:
        return Condition(STABLE, STABLE, "<=", 0.0, True)
    m = _SPEC_RE.match(text)
    if not m:
        raise ConfigError(
            key,
            f'{key}: cannot read {text!r}; a spec is "<metric column> <= <number>" (or <), e.g. '
            '"max_e_theta2 <= 0.01", or "stable"',
        )
    metric, op, raw = m.groups()
    if metric not in names:
        raise ConfigError(
            key,
            f"{key}: unknown metric {metric!r} (the per-sample columns of docs/sweep.md){did_you_mean(metric, names)}",
        )
    try:
        bound = float(raw)
    except ValueError:
        raise ConfigError(key, f"{key}: the bound of {text!r} is not a number: {raw!r}") from None
    if not math.isfinite(bound):
        raise ConfigError(key, f"{key}: the bound of {text!r} must be finite, got {raw}")
    return Condition(text.strip(), metric, op, bound, metric in gradient_columns())


@dataclasses.dataclass(frozen=True)
class MarginSpec:
    """A parsed, validated margin config: ``worst`` (the worst-case spec of the same tables: the box at k = 1, the
    sweep, the ascent's optimiser), ``conditions``, ``options`` (the normalised [margin] table)."""

    worst: WorstCaseSpec
    conditions: tuple[Condition, ...]
    options: dict

    @property
    def box(self) -> Box:
        return self.worst.box


def _options(t: Any) -> dict:
    check_keys("margin", t, _KEYS)
    o = {**copy.deepcopy(_KEYS), **copy.deepcopy(t)}
    o["tolerance"] = number("margin.tolerance", o["tolerance"], 0.0, 1.0, lo_open=True, hi_open=True)
    o["k_max"] = number("margin.k_max", o["k_max"], 0.0, lo_open=True)
    o["samples"] = integer("margin.samples", o["samples"], 1)
    o["certificate"] = integer("margin.certificate", o["certificate"], 1)
    o["beta"] = number("margin.beta", o["beta"], 0.0, 1.0, lo_open=True, hi_open=True)
    if not isinstance(o["gradient"], bool):
        raise ConfigError("margin.gradient", f"margin.gradient must be true or false, got {o['gradient']!r}")
    o["starts"] = integer("margin.starts", o["starts"], 1)
    o["iterations"] = integer("margin.iterations", o["iterations"], 0)
    o["dt_check"] = integer("margin.dt_check", o["dt_check"], 1)
    o["seed"] = integer("margin.seed", o["seed"], 0)
    if not isinstance(o["specs"], list):
        raise ConfigError("margin.specs", f"margin.specs must be a list of strings, got {o['specs']!r}")
    return o


def parse_margin(data: dict, sets: list[str] | None = None, specs: list[str] | None = None) -> MarginSpec:
    """A MarginSpec from the TOML tables, --set overrides and --spec strings (added to margin.specs)."""
    if not isinstance(data, dict):
        raise ConfigError("config", "a margin config must be a table of sections")
    data = cfgmod.apply_sets(data, sets, tables=("margin", "worstcase", "sweep", "sample"))
    opts = _options(data.pop("margin", {}))
    ws = parse_worstcase(data)
    base = ws.sweep.base
    names = metric_names(int(base["plant"]["modes"]), int(base["controller"]["modes"]))
    texts = [*opts["specs"], *(specs or [])]
    if not texts:
        raise ConfigError(
            "--spec", 'no specification: give --spec "max_e_theta2 <= 0.01" (or "stable"), or margin.specs'
        )
    conds = []
    for i, t in enumerate(texts):
        key = f"margin.specs[{i}]" if i < len(opts["specs"]) else "--spec"
        conds.append(parse_condition(key, t, names))
    return MarginSpec(ws, tuple(dict.fromkeys(conds)), opts)


def load_margin(path: str | list[str], sets: list[str] | None = None, specs: list[str] | None = None) -> MarginSpec:
    return parse_margin(cfgmod.merge_tomls(path), sets, specs)
