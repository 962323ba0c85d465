"""The config of ``afsmc worstcase``: a sweep config plus an optional ``[worstcase]`` table -> :class:`WorstCaseSpec`.

A worst-case config is a sweep config (``docs/sweep.md``: the nominal ``[plant] [controller] [sim] [initial]``, one
``[sample."<target>"]`` table per uncertain scalar; ``[sweep]`` is read and checked as a sweep's, though only its
name is used here), so ``afsmc worstcase --config configs/sweeps/paper_uncertainty.toml`` searches the box that
``afsmc sweep`` samples. ``[worstcase]`` (every key optional, defaults below; ``docs/worstcase.md``)::

    starts = 16           # Latin-hypercube starts, ascended together in one batch
    iterations = 20       # ascent steps per start (iterations + 1 evaluations each)
    seed = 0              # of the Latin hypercube
    coverage = 0.99       # normal / log-normal targets: the central quantile range searched
    mode = "auto"         # gradient: "forward" (one tangent per box dimension), "reverse" (checkpointed); auto:
                          #   forward up to 4 dimensions (measured: afsmc bench)
    checkpoint = "auto"   # reverse mode: block length, "auto" = every step if the stored steps fit 1 GiB, else
                          #   round(sqrt(n_steps)) (simulate.checkpoint_for); an integer; or "off"
    penalty = 10.0        # a failed point costs penalty * (1 + (t_final - t_fail) / t_final), in units of J
    scales = "nominal"    # S_k: the term at the nominal config ("nominal"), 1 ("none"), or a table {column = S}
    surrogate = "none"    # "rms": ascend the rms in place of a max over time (the true J is reported)
    report = 5            # distinct worst points confirmed and reported
    distinct = 0.05       # their least distance (max-norm in the unit cube)
    dt_check = 4          # the worst points are rerun at dt / dt_check

    [worstcase.objective] # metric column = weight (> 0); default: max_e_theta2 = 1
    max_e_theta2 = 1.0

    [worstcase.optimizer]
    name = "adam"         # "adam" | "sgd" (momentum 0.9)
    learning_rate = 0.1   # in the unit cube: 0.1 is a tenth of the box per step, at most (Adam)
    schedule = "cosine"   # "constant" | "cosine" (to final_fraction x learning_rate)
    final_fraction = 0.1
    max_consecutive_errors = 5   # optax.apply_if_finite, per start

``--set`` takes ``worstcase.key=value`` (``worstcase.objective.max_q_q21=0.5``), ``sweep.key=value``,
``sample.<target>.<key>=value`` and ``section.key=value``. Every check runs here, before any compute; a
ConfigError names the key.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

from afsmc_jax import config as cfgmod
from afsmc_jax.config.checks import ConfigError, check_keys, enum, integer, number
from afsmc_jax.core import gradients
from afsmc_jax.studies.sampling import nominal, parse_sweep
from afsmc_jax.studies.worstcase.ascent import OPTIMIZERS, SCHEDULES
from afsmc_jax.studies.worstcase.box import Box, box_of
from afsmc_jax.studies.worstcase.objective import SURROGATES, WorstObjective, parse_column

MODES = ("auto", "forward", "reverse")

_KEYS: dict[str, Any] = {
    "starts": 16,
    "iterations": 20,
    "seed": 0,
    "coverage": 0.99,
    "mode": "auto",
    "checkpoint": "auto",
    "penalty": 10.0,
    "scales": "nominal",
    "surrogate": "none",
    "report": 5,
    "distinct": 0.05,
    "dt_check": 4,
    "objective": {"max_e_theta2": 1.0},
    "optimizer": {},
}
_OPT_KEYS: dict[str, Any] = {
    "name": "adam",
    "learning_rate": 0.1,
    "schedule": "cosine",
    "final_fraction": 0.1,
    "max_consecutive_errors": 5,
}


@dataclasses.dataclass(frozen=True)
class WorstCaseSpec:
    """A parsed, validated worst-case config. ``data``: the file's tables with every --set applied (no
    [worstcase]); ``options``: the normalised [worstcase] table; ``sweep``: the SweepSpec of the same tables (its
    nominal config and sample tables); ``box``; ``objective`` (scales not yet filled when ``scales = "nominal"``);
    ``mode``: "forward" | "reverse" (auto resolved)."""

    data: dict
    options: dict
    sweep: Any
    box: Box
    objective: WorstObjective
    mode: str

    @property
    def name(self) -> str:
        return self.sweep.name


def _options(t: Any) -> dict:
    check_keys("worstcase", t, _KEYS)
    o = {**copy.deepcopy(_KEYS), **copy.deepcopy(t)}
    o["starts"] = integer("worstcase.starts", o["starts"], 1)
    o["iterations"] = integer("worstcase.iterations", o["iterations"], 0)
    o["seed"] = integer("worstcase.seed", o["seed"], 0)
    if o["seed"] >= 2**63:
        raise ConfigError("worstcase.seed", f"worstcase.seed must be < 2**63, got {o['seed']}")
    o["coverage"] = number("worstcase.coverage", o["coverage"], 0.0, 1.0, lo_open=True, hi_open=True)
    o["mode"] = enum("worstcase.mode", o["mode"], MODES)
    if o["checkpoint"] not in ("auto", "off"):
        if isinstance(o["checkpoint"], str):
            raise ConfigError(
                "worstcase.checkpoint",
                f'worstcase.checkpoint must be "auto", "off" or an integer >= 1, got {o["checkpoint"]!r}',
            )
        o["checkpoint"] = integer("worstcase.checkpoint", o["checkpoint"], 1)
    o["penalty"] = number("worstcase.penalty", o["penalty"], 0.0, lo_open=True)
    o["surrogate"] = enum("worstcase.surrogate", o["surrogate"], SURROGATES)
    o["report"] = integer("worstcase.report", o["report"], 1)
    o["distinct"] = number("worstcase.distinct", o["distinct"], 0.0, 1.0)
    o["dt_check"] = integer("worstcase.dt_check", o["dt_check"], 2)
    obj = o["objective"]
    if not isinstance(obj, dict) or not obj:
        raise ConfigError(
            "worstcase.objective", f"worstcase.objective must be a table {{column = weight}}, got {obj!r}"
        )
    for name, w in obj.items():
        key = f"worstcase.objective.{name}"
        parse_column(key, name)
        obj[name] = number(key, w, 0.0, lo_open=True)
    sc = o["scales"]
    if isinstance(sc, dict):
        for name in sc:
            if name not in obj:
                raise ConfigError(
                    f"worstcase.scales.{name}",
                    f"worstcase.scales.{name}: not a term of worstcase.objective ({', '.join(obj)})",
                )
        for name in obj:
            if name not in sc:
                raise ConfigError(
                    f"worstcase.scales.{name}", f"worstcase.scales.{name} is missing (a table needs every term)"
                )
            sc[name] = number(f"worstcase.scales.{name}", sc[name], 0.0, lo_open=True)
    elif sc not in ("nominal", "none"):
        raise ConfigError(
            "worstcase.scales", f'worstcase.scales must be "nominal", "none" or a table {{column = S}}, got {sc!r}'
        )
    o["optimizer"] = ascent_optimizer("worstcase.optimizer", o["optimizer"])
    return o


def ascent_optimizer(key: str, table: Any) -> dict:
    """The normalised optimiser table of an ascent (``worstcase.optimizer``, ``tune.minmax.optimizer``): defaults
    filled, every value checked, a ConfigError naming ``key.<name>``."""
    check_keys(key, table, _OPT_KEYS)
    op = {**_OPT_KEYS, **table}
    op["name"] = enum(f"{key}.name", op["name"], OPTIMIZERS)
    op["schedule"] = enum(f"{key}.schedule", op["schedule"], SCHEDULES)
    op["learning_rate"] = number(f"{key}.learning_rate", op["learning_rate"], 0.0, lo_open=True)
    op["final_fraction"] = number(f"{key}.final_fraction", op["final_fraction"], 0.0, lo_open=True)
    op["max_consecutive_errors"] = integer(f"{key}.max_consecutive_errors", op["max_consecutive_errors"], 1)
    return op


def parse_worstcase(data: dict, sets: list[str] | None = None) -> WorstCaseSpec:
    """A WorstCaseSpec from the TOML tables and --set overrides; every check happens here, before any compute."""
    if not isinstance(data, dict):
        raise ConfigError("config", "a worst-case config must be a table of sections")
    data = cfgmod.apply_sets(data, sets, tables=("worstcase", "sweep", "sample"))
    opts = _options(data.pop("worstcase", {}))
    d = copy.deepcopy(data)
    sw = d.setdefault("sweep", {})
    if not isinstance(sw, dict):
        raise ConfigError("sweep", "sweep must be a table ([sweep])")
    has_grid = any(isinstance(t, dict) and t.get("dist") == "grid" for t in (d.get("sample") or {}).values())
    if "n" not in sw and not has_grid:
        sw["n"] = opts["starts"]  # a sweep needs n; the search does not use it
    sw.setdefault("name", "worstcase")
    spec = parse_sweep(d)
    box = box_of(spec, opts["coverage"])
    mode = opts["mode"]
    if mode == "auto":  # forward mode costs a tangent per dimension, reverse mode about a constant
        setup0, sc0 = nominal(spec)
        mode = gradients.resolve(mode, setup0, box.size, sc0)
    names = tuple(opts["objective"])
    sc = opts["scales"]
    objective = WorstObjective(
        terms=names,
        weights=tuple(opts["objective"][k] for k in names),
        # "nominal": filled by search.problem() from a run of the nominal config
        scales=tuple(sc[k] for k in names)
        if isinstance(sc, dict)
        else (None if sc == "nominal" else (1.0,) * len(names)),
        penalty=opts["penalty"],
        surrogate=opts["surrogate"],
    )
    return WorstCaseSpec(data, opts, spec, box, objective, mode)


def load_worstcase(path: str | list[str], sets: list[str] | None = None) -> WorstCaseSpec:
    """:func:`parse_worstcase` of a TOML file, or of several merged table by table (``config.merge_tomls``)."""
    return parse_worstcase(cfgmod.merge_tomls(path), sets)
