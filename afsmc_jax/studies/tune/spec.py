"""The tune config of ``afsmc tune``: the [tune] options (defaults, parsing, checks), the --set overrides,
and the three sample streams (:class:`TuneSpec`).

``afsmc tune --config FILE.toml --out DIR [--set key=value ...] [--quiet]``

A tune config is a sweep config (``[plant] [controller] [sim] [initial]``: the nominal scenario and the
starting gains; one ``[sample."<target>"]`` table per uncertain scalar, see ``docs/sweep.md``; optionally
``[sweep]`` for design / classify / refine) plus a ``[tune]`` table (``docs/tune.md``,
``configs/tune/*.toml``). Samples are drawn by :mod:`afsmc_jax.studies.sampling` from three independent streams:
held-out = sweep seed ``tune.seed``, validation = ``tune.seed + 1``, training = ``tune.seed + 2``; so
``afsmc sweep --config DIR/heldout.toml`` reruns exactly the held-out samples.

A bad config exits with status 2 and ``afsmc: error: <dotted key> ...`` on stderr before any compute; nothing
is written.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import jax.numpy as jnp

from afsmc_jax import config as cfgmod
from afsmc_jax.config.checks import ConfigError, check_keys, enum, integer, number
from afsmc_jax.core import gradients
from afsmc_jax.core.controllers import BUILTIN, GAIN_BOUNDS, resolve
from afsmc_jax.core.simulate import SimSetup, checkpoint_for
from afsmc_jax.studies import objective as objmod
from afsmc_jax.studies.objective import Objective, Scales
from afsmc_jax.studies.sampling import nominal, parse_sweep
from afsmc_jax.studies.tune.space import ParamSpace, Tunable, init_raw
from afsmc_jax.studies.worstcase.box import box_of
from afsmc_jax.studies.worstcase.spec import ascent_optimizer

# The gains a tuner may move: those the built-in kinds declare (core/controllers.py, Controller.bounds) and the
# fuzzy sets' centres (their spacing is tuned, studies/tune/space.py).
TUNABLE = (*dict.fromkeys(n for law in BUILTIN.values() for n in law.tunable), "centers")
SHARES = ("shared", "group", "axis", "full")
_ALLOWED_SHARES = {
    **{n: ("shared", "group", "axis") for n in TUNABLE},
    "widths": ("shared", "group", "axis", "full"),
}
# Default bounds [low, high]; for centers they bound the spacing between neighbouring centres [unit of s].
DEFAULT_BOUNDS = {**GAIN_BOUNDS, "centers": (1.0e-3, 10.0)}

_TUNE_KEYS: dict[str, Any] = {
    "train": 32,
    "validation": 32,
    "heldout": 64,
    "iterations": 40,
    "seed": 0,
    "resample": False,
    "mode": "auto",
    "checkpoint": "auto",
    "patience": 10,
    "aggregate": "mean",
    "alpha": 0.9,
    "temperature": 1.0,
    "penalty": 10.0,
    "dt_check": 4,
    "weights": {},
    "scales": "auto",
    "optimizer": {},
    "params": None,
    "minmax": None,
}
# [tune.minmax]: the worst case of the training loss joins the training set (studies/tune/minmax.py)
_MINMAX_KEYS: dict[str, Any] = {
    "every": 25,  # iterations between worst-case searches (the first at iteration 0); 0: report only
    "points": 4,  # distinct worst points kept in the training set, replaced at each search
    "starts": 8,  # Latin-hypercube starts of each search, ascended in one batch
    "iterations": 10,  # ascent steps per search
    "seed": 0,  # of the Latin hypercube (the same starts at every search)
    "coverage": 0.99,  # normal / log-normal targets: the central quantile range searched
    "distinct": 0.05,  # least distance between the points kept (max-norm in the unit cube)
    "report": True,  # a fresh search at the starting and the tuned gains -> worstcase.json
    "optimizer": {},  # as worstcase.optimizer (adam, learning_rate 0.1, cosine)
}
_WEIGHT_KEYS = {
    "platform": 1.0,
    "angles": 0.5,
    "effort": 0.1,
    "chattering": 0.1,
    "vibration": 0.1,
    "platform_steady": 0.0,  # over t >= sim.steady_start (needs it > 0); platform / angles then the reaching phase
    "angles_steady": 0.0,
}
_OPT_KEYS: dict[str, Any] = {
    "name": "adam",
    "learning_rate": 0.05,
    "schedule": "constant",
    "final_fraction": 0.1,
    "warmup": 0,
    "clip_norm": 1.0,
    "max_consecutive_errors": 5,
    "memory": 10,  # lbfgs: pairs kept
    "linesearch_steps": 20,  # lbfgs: backtracking steps at most (factor 0.8 each)
    "polish": 0,  # adam / sgd: up to this many L-BFGS iterations after the first-order phase
}
_OPTIMIZERS = ("adam", "sgd", "lbfgs")
_SCHEDULES = ("constant", "cosine", "warmup_cosine", "exponential")
_PARAM_KEYS = ("share", "low", "high")
# Which gains each controller kind uses (a gradient w.r.t. the others is zero); smc's sgn s is refused.
USES = {k: set(law.tunable) | ({"centers"} & set(law.reads)) for k, law in BUILTIN.items() if k != "smc"}
DEFAULT_PARAMS = {"lam": {"share": "shared"}, "A": {"share": "shared"}, "widths": {"share": "shared"}}


def uses(law) -> set:
    """The gains a tuner may move for a controller: a built-in's (USES), or the names in the bounds of a
    controller with its own gains pytree (Controller.bounds)."""
    return set(law.tunable) if law.gains is not None else USES.get(law.name, set())


def bounds_of(law) -> dict:
    """Default [low, high] of each tunable gain: DEFAULT_BOUNDS, or a controller's own Controller.bounds."""
    return {n: (lo, hi) for n, lo, hi in law.bounds} if law.gains is not None else DEFAULT_BOUNDS


def default_params(kind) -> dict:
    """tune.params when the config names none: lam, A and the widths where the kind uses them all (the paper's
    family), else every gain the kind declares tunable, each one value shared by every axis (``kind``: a name or a
    Controller)."""
    law = resolve(kind)
    if law.gains is None and set(DEFAULT_PARAMS) <= uses(law):
        return DEFAULT_PARAMS
    order = law.tunable if law.gains is not None else sorted(uses(law))
    return {n: {"share": "shared"} for n in order}


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """A parsed, validated tune config. ``data``: the file's tables with every --set applied (no [tune]);
    ``options``: the normalised [tune] table; the three SweepSpecs draw the samples."""

    data: dict
    options: dict
    space: ParamSpace
    objective: Objective
    scales: Scales | None  # None: calibrate on the first training batch
    train: Any  # sampling.SweepSpec
    validation: Any
    heldout: Any
    setup: SimSetup  # training setup (save_every 0, checkpoint set)


def _options(t: dict, law=None) -> dict:
    """The normalised [tune] table; ``law``: the controller (its tunable gains and their default bounds; default the
    built-ins')."""
    law = BUILTIN["afsmc"] if law is None else law
    check_keys("tune", t, _TUNE_KEYS)
    o = {**copy.deepcopy(_TUNE_KEYS), **copy.deepcopy(t)}
    for k in ("train", "validation", "heldout"):
        o[k] = integer(f"tune.{k}", o[k], 1)
    o["iterations"] = integer("tune.iterations", o["iterations"], 0)
    o["seed"] = integer("tune.seed", o["seed"], 0)
    if o["seed"] + 2 >= 2**63:
        raise ConfigError("tune.seed", f"tune.seed must be < 2**63 - 2, got {o['seed']}")
    o["patience"] = integer("tune.patience", o["patience"], 1)
    if o["checkpoint"] not in ("auto", "off"):
        if isinstance(o["checkpoint"], str):
            raise ConfigError(
                "tune.checkpoint", f'tune.checkpoint must be "auto", "off" or an integer >= 1, got {o["checkpoint"]!r}'
            )
        o["checkpoint"] = integer("tune.checkpoint", o["checkpoint"], 1)
    o["dt_check"] = integer("tune.dt_check", o["dt_check"], 2)
    if not isinstance(o["resample"], bool):
        raise ConfigError("tune.resample", f"tune.resample must be true or false, got {o['resample']!r}")
    o["mode"] = enum("tune.mode", o["mode"], ("auto", "reverse", "forward"))
    o["aggregate"] = enum("tune.aggregate", o["aggregate"], objmod.AGGREGATES)
    o["alpha"] = number("tune.alpha", o["alpha"], 0.0, 1.0, hi_open=True)
    o["temperature"] = number("tune.temperature", o["temperature"], 0.0, lo_open=True)
    o["penalty"] = number("tune.penalty", o["penalty"], 0.0, lo_open=True)
    check_keys("tune.weights", o["weights"], _WEIGHT_KEYS)
    w = {**_WEIGHT_KEYS, **o["weights"]}
    o["weights"] = {k: number(f"tune.weights.{k}", v, 0.0) for k, v in w.items()}
    if not any(o["weights"].values()):
        raise ConfigError("tune.weights", "tune.weights: at least one weight must be > 0")
    check_keys("tune.optimizer", o["optimizer"], _OPT_KEYS)
    op = {**_OPT_KEYS, **o["optimizer"]}
    op["name"] = enum("tune.optimizer.name", op["name"], _OPTIMIZERS)
    op["schedule"] = enum("tune.optimizer.schedule", op["schedule"], _SCHEDULES)
    op["learning_rate"] = number("tune.optimizer.learning_rate", op["learning_rate"], 0.0, lo_open=True)
    op["final_fraction"] = number("tune.optimizer.final_fraction", op["final_fraction"], 0.0, lo_open=True)
    op["warmup"] = integer("tune.optimizer.warmup", op["warmup"], 0)
    op["clip_norm"] = number("tune.optimizer.clip_norm", op["clip_norm"], 0.0, lo_open=True)
    op["max_consecutive_errors"] = integer("tune.optimizer.max_consecutive_errors", op["max_consecutive_errors"], 1)
    op["memory"] = integer("tune.optimizer.memory", op["memory"], 1)
    op["linesearch_steps"] = integer("tune.optimizer.linesearch_steps", op["linesearch_steps"], 1)
    op["polish"] = integer("tune.optimizer.polish", op["polish"], 0)
    if op["polish"] and o["resample"]:
        raise ConfigError(
            "tune.optimizer.polish", "tune.optimizer.polish needs a fixed training set; set tune.resample = false"
        )
    o["optimizer"] = op
    if op["name"] == "lbfgs" and o["resample"]:
        raise ConfigError(
            "tune.optimizer.name",
            'tune.optimizer.name = "lbfgs" needs a fixed training set (its line search and curvature pairs assume one '
            'objective); set tune.resample = false, or use "adam"',
        )
    sc = o["scales"]
    if sc != "auto":
        check_keys("tune.scales", sc, objmod.TERMS)
        sc = {**{k: 1.0 for k in objmod.STEADY_TERMS if k not in sc and not o["weights"][k]}, **sc}
        missing = [k for k in objmod.TERMS if k not in sc]
        if missing:
            raise ConfigError(
                f"tune.scales.{missing[0]}",
                f'tune.scales.{missing[0]} is missing (give all of {", ".join(objmod.TERMS)}, or scales = "auto")',
            )
        norm = {}
        for k in objmod.TERMS:
            v = sc[k]
            if k in ("effort", "chattering"):
                # a number, or one per axis of the plant (the length is checked against plant.modes in parse_tune)
                if isinstance(v, list):
                    norm[k] = [number(f"tune.scales.{k}[{i}]", x, 0.0, lo_open=True) for i, x in enumerate(v)]
                else:
                    norm[k] = number(f"tune.scales.{k}", v, 0.0, lo_open=True)
            else:
                norm[k] = number(f"tune.scales.{k}", v, 0.0, lo_open=True)
        o["scales"] = norm
    own = law.gains is not None  # a controller with its own gains pytree: its tunable names and bounds
    params = (default_params(law) if own else DEFAULT_PARAMS) if o["params"] is None else o["params"]
    check_keys("tune.params", params, law.tunable if own else TUNABLE)
    if not params:
        raise ConfigError("tune.params", "tune.params: at least one parameter to tune is needed")
    norm_p, bounds = {}, bounds_of(law)
    for name, table in params.items():
        key = f"tune.params.{name}"
        check_keys(key, table, _PARAM_KEYS)
        share = enum(
            f"{key}.share", table.get("share", "shared"), _ALLOWED_SHARES.get(name, ("shared", "group", "axis"))
        )
        lo = number(f"{key}.low", table.get("low", bounds[name][0]), 0.0, lo_open=True)
        hi = number(f"{key}.high", table.get("high", bounds[name][1]), 0.0, lo_open=True)
        if not lo < hi:
            raise ConfigError(f"{key}.low", f"{key}.low must be < {key}.high, got {lo:g} >= {hi:g}")
        norm_p[name] = {"share": share, "low": lo, "high": hi}
    o["params"] = norm_p
    if o["minmax"] is not None:
        o["minmax"] = _minmax(o["minmax"])
    return o


def _minmax(t: Any) -> dict:
    check_keys("tune.minmax", t, _MINMAX_KEYS)
    m = {**copy.deepcopy(_MINMAX_KEYS), **copy.deepcopy(t)}
    m["every"] = integer("tune.minmax.every", m["every"], 0)
    for k in ("points", "starts"):
        m[k] = integer(f"tune.minmax.{k}", m[k], 1)
    m["iterations"] = integer("tune.minmax.iterations", m["iterations"], 0)
    m["seed"] = integer("tune.minmax.seed", m["seed"], 0)
    m["coverage"] = number("tune.minmax.coverage", m["coverage"], 0.0, 1.0, lo_open=True, hi_open=True)
    m["distinct"] = number("tune.minmax.distinct", m["distinct"], 0.0, 1.0)
    if not isinstance(m["report"], bool):
        raise ConfigError("tune.minmax.report", f"tune.minmax.report must be true or false, got {m['report']!r}")
    if m["points"] > m["starts"]:
        raise ConfigError(
            "tune.minmax.points",
            f"tune.minmax.points = {m['points']} exceeds tune.minmax.starts = {m['starts']}: each point kept is the "
            "best of one start",
        )
    if m["every"] == 0 and not m["report"]:
        raise ConfigError(
            "tune.minmax.every",
            "tune.minmax.every = 0 (no worst case in training) with report = false does nothing; remove [tune.minmax]",
        )
    m["optimizer"] = ascent_optimizer("tune.minmax.optimizer", m["optimizer"])
    return m


def apply_sets(data: dict, sets: list[str] | None) -> dict:
    """The config's tables with every ``--set`` applied: ``tune.<key>[.<sub>]=v``, ``sweep.<key>=v``,
    ``sample.<target>.<key>=v`` and ``section.key=v`` of the nominal config (the shared parser)."""
    return cfgmod.apply_sets(data, sets, tables=("tune", "sweep", "sample"))


def sample_spec(data: dict, n: int, seed: int, name: str):
    """A SweepSpec of ``data`` (no [tune]) with n, seed and name set by tune."""
    d = copy.deepcopy(data)
    sw = d.get("sweep", {})
    if not isinstance(sw, dict):
        raise ConfigError("sweep", "sweep must be a table ([sweep])")
    for k in ("n", "seed"):
        if k in sw:
            raise ConfigError(
                f"sweep.{k}",
                f"sweep.{k} is set by afsmc tune (tune.train / validation / heldout, "
                f"tune.seed); remove it from the tune config",
            )
    d["sweep"] = {**sw, "n": n, "seed": seed, "name": name}
    spec = parse_sweep(d)
    for p in spec.params:
        if p.section == "gains":
            raise ConfigError(
                f'sample."{p.target}"',
                f'sample."{p.target}": the gains are what afsmc tune '
                "optimises; sample plant parameters, estimate factors or the initial state instead",
            )
    return spec


def _law(data: dict):
    """The Controller that controller.kind names (the tunable gains depend on it), before the sweep checks the rest."""
    c = data.get("controller", {})
    kind = c.get("kind", "afsmc") if isinstance(c, dict) else "afsmc"
    try:
        return resolve(kind)
    except (ValueError, TypeError) as exc:
        raise ConfigError("controller.kind", str(exc)) from None


def parse_tune(data: dict, sets: list[str] | None = None) -> TuneSpec:
    """A TuneSpec from the TOML tables and --set overrides; every check happens here, before any compute."""
    if not isinstance(data, dict):
        raise ConfigError("config", "a tune config must be a table of sections")
    data = apply_sets(data, sets)
    tune_table = data.pop("tune", {})
    law = _law(data)
    opts = _options(tune_table, law)
    name = data.get("sweep", {}).get("name", "tune") if isinstance(data.get("sweep"), dict) else "tune"
    seed = opts["seed"]
    n_train = opts["train"] * (opts["iterations"] + 1 if opts["resample"] else 1)
    heldout = sample_spec(data, opts["heldout"], seed, f"{name}-heldout")
    validation = sample_spec(data, opts["validation"], seed + 1, f"{name}-validation")
    train = sample_spec(data, n_train, seed + 2, f"{name}-train")
    base = train.base
    steady_start = base["sim"]["steady_start"]
    for k in objmod.STEADY_TERMS:
        if opts["weights"][k] and not steady_start > 0:
            raise ConfigError(
                f"tune.weights.{k}",
                f"tune.weights.{k} = {opts['weights'][k]!r} needs the steady window: set sim.steady_start > 0 "
                "(the start of the steady phase, after the reaching phase)",
            )
    try:
        obj = Objective(
            w_platform=opts["weights"]["platform"],
            w_angles=opts["weights"]["angles"],
            w_effort=opts["weights"]["effort"],
            w_chattering=opts["weights"]["chattering"],
            w_vibration=opts["weights"]["vibration"],
            w_platform_steady=opts["weights"]["platform_steady"],
            w_angles_steady=opts["weights"]["angles_steady"],
            split=steady_start > 0,
            aggregate=opts["aggregate"],
            alpha=opts["alpha"],
            temperature=opts["temperature"],
            penalty=opts["penalty"],
        )
    except ValueError as exc:  # pragma: no cover - _options checked it
        raise ConfigError("tune.aggregate", str(exc)) from None

    kind = base["controller"]["kind"]
    if not (isinstance(tune_table, dict) and "params" in tune_table):  # the defaults of the kind
        opts["params"] = _options({"params": default_params(law)}, law)["params"]
    if kind == "smc":
        raise ConfigError(
            "controller.kind",
            "controller.kind = 'smc' (k = K sgn s) is not differentiable in s; tune 'smc_sat' or 'fsmc' instead",
        )
    for name in opts["params"]:
        if name not in uses(law):
            raise ConfigError(
                f"tune.params.{name}",
                f"tune.params.{name}: controller.kind = {kind!r} does not use "
                f"{name} (it uses {', '.join(sorted(uses(law))) or 'none of the built-in gains'})",
            )
    n_dof = 2 + 2 * base["controller"]["modes"]
    space = ParamSpace(tuple(Tunable(k, v["share"], v["low"], v["high"], n_dof) for k, v in opts["params"].items()))

    setup, sc0 = nominal(train)
    raw0 = init_raw(space, sc0.gains)  # checks the starting gains against the bounds
    # "auto": forward mode costs a tangent per raw scalar, reverse mode about a constant (core/gradients.resolve)
    opts["mode"] = gradients.resolve(opts["mode"], setup, sum(int(jnp.size(v)) for v in raw0.values()), sc0)
    if opts["mode"] == "reverse" and opts["checkpoint"] != "off":
        # auto: every step rematerialised if the training batch's stored steps fit, else sqrt(n) nested blocks
        ck = checkpoint_for(setup, sc0, samples=opts["train"]) if opts["checkpoint"] == "auto" else opts["checkpoint"]
        setup = dataclasses.replace(setup, checkpoint=ck)
    if opts["minmax"] is not None:
        box_of(train, opts["minmax"]["coverage"])  # a box to search (no "choice" table, some spread)
    scales = None
    if opts["scales"] != "auto":
        s = dict(opts["scales"])
        n_plant = 2 + 2 * base["plant"]["modes"]  # effort and chattering: one scale per axis of the plant
        for k in ("effort", "chattering"):
            if not isinstance(s[k], list):
                s[k] = [s[k]] * n_plant
            elif len(s[k]) != n_plant:
                raise ConfigError(
                    f"tune.scales.{k}",
                    f"tune.scales.{k} must be a number or a list of {n_plant} (one per axis of the plant, "
                    f"plant.modes = {base['plant']['modes']}), got {len(s[k])}",
                )
        opts["scales"] = s
        scales = Scales(*(jnp.asarray(s[k], jnp.float64) for k in objmod.TERMS))
    return TuneSpec(data, opts, space, obj, scales, train, validation, heldout, setup)


def load_tune(path: str | list[str], sets: list[str] | None = None) -> TuneSpec:
    """:func:`parse_tune` of a TOML file, or of several merged table by table (``config.merge_tomls``)."""
    return parse_tune(cfgmod.merge_tomls(path), sets)
