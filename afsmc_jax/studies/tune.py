"""``afsmc tune``: gradient-based tuning of the AFSMC gains with optax, differentiating through the simulation.

``afsmc tune --config FILE.toml --out DIR [--set key=value ...] [--quiet]``

A tune config is a sweep config (``[plant] [controller] [sim] [initial]``: the nominal scenario and the
starting gains; one ``[sample."<target>"]`` table per uncertain scalar, see ``docs/sweep.md``; optionally
``[sweep]`` for design / classify / refine) plus a ``[tune]`` table (``docs/tune.md``,
``configs/tune/*.toml``). Samples are drawn by :mod:`afsmc_jax.studies.sampling` from three independent streams:
held-out = sweep seed ``tune.seed``, validation = ``tune.seed + 1``, training = ``tune.seed + 2``; so
``afsmc sweep --config DIR/heldout.toml`` reruns exactly the held-out samples.

Parameters (:class:`ParamSpace`): lam, A, widths, and optionally gamma, centers, K, each shared by the six
axes, per group (angles theta1, theta2 | modes q11..q22), per axis, or (widths) per set. Each is optimised in
an unconstrained coordinate u: a positive parameter is x = exp(log lo + (log hi - log lo) sigmoid(u)), so it
stays inside its bounds [lo, hi] with a relative (log-space) step; the centres are the first centre plus
cumulative sums of such positive spacings, so NB < NS < ZE < PS < PB always holds.

Gradient: reverse mode through ``lax.scan`` with nested checkpointing (``SimSetup.checkpoint``, default
round(sqrt(n_steps))), or forward mode (``jax.jacfwd``, cost proportional to the number of raw parameters).
The optimiser is optax: clip_by_global_norm -> adam (or sgd) with a schedule, wrapped in apply_if_finite.
Common random numbers: every iteration evaluates the loss and its gradient on one batch shared by all
parameters; by default that batch is a fixed training set (sample-average approximation: a deterministic
objective, so Adam sees no sampling noise and the loss landscape of the report is the objective that was
minimised); ``tune.resample = true`` draws a fresh batch each iteration from the seeded training stream
instead (indices k B .. (k+1) B - 1 at iteration k). The validation set is never differentiated; the tuned
gains are those of the iteration with the lowest validation loss, and training stops after ``patience``
iterations without improvement.

Outputs (written into a temporary directory next to DIR and moved into place at the end):

* ``tuned.toml``: a ``[controller]`` table (all its keys, the tuned gains substituted) that
  ``afsmc simulate --config`` accepts as is;
* ``heldout.toml``: the complete held-out sweep config with the tuned gains (``afsmc sweep --config``);
* ``log.csv``: one row per iteration: loss, validation loss, gradient norm, learning rate, skipped, gains;
* ``loss.png``: training and validation loss, gradient norm;
* ``comparison.json`` + ``comparison.png``: the held-out samples run through :func:`sweep.run_sweep` with the
  starting and the tuned gains, at dt and at dt / ``tune.dt_check``: metric distributions, failure rates,
  and the held-out objective; the sweeps themselves in ``heldout/{before,after,before_dt4,after_dt4}/``;
* ``tune.json``: resolved config, options, scales, best iteration, timings, versions.

A bad config exits with status 2 and ``afsmc: error: <dotted key> ...`` on stderr before any compute; nothing
is written.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import functools
import json
import math
import os
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from afsmc_jax import config as cfgmod
from afsmc_jax.config.checks import ConfigError, check_keys, enum, integer, number
from afsmc_jax.core import simulate as loop
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.params import N_DOF, N_RULES, Gains
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.runtime import fileio
from afsmc_jax.studies import objective as objmod
from afsmc_jax.studies.objective import Objective, Scales

TUNABLE = ("lam", "A", "widths", "gamma", "centers", "K")
SHARES = ("shared", "group", "axis", "full")
_ALLOWED_SHARES = {
    "lam": ("shared", "group", "axis"),
    "A": ("shared", "group", "axis"),
    "K": ("shared", "group", "axis"),
    "gamma": ("shared", "group", "axis"),
    "widths": ("shared", "group", "axis", "full"),
    "centers": ("shared", "group", "axis"),
}
# Default bounds [low, high]; for centers they bound the spacing between neighbouring centres [unit of s].
DEFAULT_BOUNDS = {
    "lam": (1.0, 1.0e4),
    "A": (1.0e2, 1.0e7),
    "K": (1.0, 1.0e7),
    "gamma": (1.0e-3, 1.0e3),
    "widths": (1.0e-3, 10.0),
    "centers": (1.0e-3, 10.0),
}
GROUP = np.array([0, 0, 1, 1, 1, 1])  # angles | modes
GROUP_NAMES = ("angles", "modes")
COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")
SETS = ("NB", "NS", "ZE", "PS", "PB")
HELDOUT_RUNS = ("before", "after", "before_dt4", "after_dt4")
COMPARE_METRICS = (
    "rms_platform_x",
    "rms_platform_y",
    "max_platform_norm",
    "rms_e_theta1",
    "rms_e_theta2",
    "rms_u_theta1",
    "rms_u_theta2",
    "tv_u_per_s_theta1",
    "tv_u_per_s_theta2",
    "rms_q_q11",
    "rms_q_q21",
    "max_q_q11",
    "max_q_q21",
)

_TUNE_KEYS: dict[str, Any] = {
    "train": 32,
    "validation": 32,
    "heldout": 64,
    "iterations": 40,
    "seed": 0,
    "resample": False,
    "mode": "reverse",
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
}
_WEIGHT_KEYS = {"platform": 1.0, "angles": 0.5, "effort": 0.1, "chattering": 0.1, "vibration": 0.1}
_OPT_KEYS: dict[str, Any] = {
    "name": "adam",
    "learning_rate": 0.05,
    "schedule": "constant",
    "final_fraction": 0.1,
    "warmup": 0,
    "clip_norm": 1.0,
    "max_consecutive_errors": 5,
}
_OPTIMIZERS = ("adam", "sgd")
_SCHEDULES = ("constant", "cosine", "warmup_cosine", "exponential")
_PARAM_KEYS = ("share", "low", "high")
# Which gains each differentiable controller kind actually uses (a gradient w.r.t. the others is zero).
USES = {
    "afsmc": {"lam", "A", "widths", "gamma", "centers"},
    "fsmc": {"lam", "A", "widths", "centers", "K"},
    "smc_sat": {"lam", "A", "K"},
}
DEFAULT_PARAMS = {"lam": {"share": "shared"}, "A": {"share": "shared"}, "widths": {"share": "shared"}}


# --------------------------------------------------------------------------------------------------
# parameter space: unconstrained u <-> gains


@dataclasses.dataclass(frozen=True)
class Tunable:
    """One tuned gain: name (a Gains field), how it is shared over axes, bounds [low, high]."""

    name: str
    share: str
    low: float
    high: float

    @property
    def raw_shape(self) -> tuple[int, ...]:
        rows = {"shared": 1, "group": 2, "axis": N_DOF, "full": N_DOF}[self.share]
        if self.name == "centers":
            return (N_RULES,) if self.share == "shared" else (rows, N_RULES)
        return (rows, N_RULES) if self.share == "full" else (rows,)


@dataclasses.dataclass(frozen=True)
class ParamSpace:
    """The tuned gains in declaration order (hashable: a static argument of the compiled functions)."""

    params: tuple[Tunable, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)


def to_bounded(u, lo: float, hi: float):
    a, b = math.log(lo), math.log(hi)
    return jnp.exp(a + (b - a) * jax.nn.sigmoid(u))


def from_bounded(x, lo: float, hi: float) -> np.ndarray:
    a, b = math.log(lo), math.log(hi)
    f = (np.log(np.asarray(x, np.float64)) - a) / (b - a)
    return np.log(f) - np.log1p(-f)


def physical(space: ParamSpace, raw: dict) -> dict:
    """{name: value in the raw (compact) shape, physical units}; centres are positions, ordered."""
    out = {}
    for p in space.params:
        u = raw[p.name]
        if p.name == "centers":
            first = u[..., :1]
            spacing = to_bounded(u[..., 1:], p.low, p.high)
            out[p.name] = jnp.concatenate([first, first + jnp.cumsum(spacing, axis=-1)], axis=-1)
        else:
            out[p.name] = to_bounded(u, p.low, p.high)
    return out


def _expand(p: Tunable, v):
    """Compact value -> per-axis gain: (6,) for vectors, (6, 5) for widths and centres."""
    if p.name == "centers":
        v = v[None, :] if p.share == "shared" else v
        return jnp.broadcast_to(v, (N_DOF, N_RULES)) if p.share == "shared" else (v[GROUP] if p.share == "group" else v)
    if p.share == "full":
        return v
    full = jnp.broadcast_to(v, (N_DOF,)) if p.share == "shared" else (v[GROUP] if p.share == "group" else v)
    return jnp.broadcast_to(full[:, None], (N_DOF, N_RULES)) if p.name == "widths" else full


def expanded(space: ParamSpace, raw: dict) -> dict:
    """{name: per-axis gain array} of the raw parameters."""
    phys = physical(space, raw)
    return {p.name: _expand(p, phys[p.name]) for p in space.params}


def apply_params(space: ParamSpace, raw: dict, gains: Gains) -> Gains:
    """``gains`` (batch on the last axis) with the tuned fields replaced, broadcast over the batch."""
    new = {}
    for name, v in expanded(space, raw).items():
        old = getattr(gains, name)
        new[name] = jnp.broadcast_to(v.reshape(v.shape + (1,) * (old.ndim - v.ndim)).astype(old.dtype), old.shape)
    return dataclasses.replace(gains, **new)


def _reduce_init(p: Tunable, full: np.ndarray) -> np.ndarray:
    """Starting compact value from the config's per-axis gain (geometric mean over what is shared)."""
    if p.name == "centers":
        if p.share == "shared":
            return full.mean(axis=0)
        if p.share == "group":
            return np.stack([full[GROUP == g].mean(axis=0) for g in range(2)])
        return full
    if p.name == "widths" and p.share != "full":
        full = np.exp(np.log(full).mean(axis=1))
    if p.share == "shared":
        return np.exp(np.log(full).mean()).reshape(1) if full.ndim == 1 else full
    if p.share == "group":
        return np.stack([np.exp(np.log(full[GROUP == g]).mean()) for g in range(2)])
    return full


def init_raw(space: ParamSpace, gains: Gains) -> dict:
    """Unconstrained coordinates of the starting gains (one sample's Gains, (6,) / (6, 5) leaves)."""
    raw = {}
    for p in space.params:
        v = _reduce_init(p, np.asarray(getattr(gains, p.name), np.float64))
        key = f"tune.params.{p.name}"
        if p.name == "centers":
            spacing = np.diff(v, axis=-1)
            if np.any(spacing <= p.low) or np.any(spacing >= p.high):
                raise ConfigError(
                    f"{key}.low",
                    f"{key}: the spacing of the starting centres "
                    f"({spacing.min():g} .. {spacing.max():g}) must lie strictly inside [low, high] = "
                    f"[{p.low:g}, {p.high:g}]",
                )
            raw[p.name] = np.concatenate([v[..., :1], from_bounded(spacing, p.low, p.high)], axis=-1)
        else:
            if np.any(v <= p.low) or np.any(v >= p.high):
                raise ConfigError(
                    f"{key}.low",
                    f"{key}: the starting value ({v.min():g} .. {v.max():g}, from "
                    f"[controller]) must lie strictly inside [low, high] = [{p.low:g}, {p.high:g}]",
                )
            raw[p.name] = from_bounded(v, p.low, p.high)
    return {k: jnp.asarray(v, jnp.float64) for k, v in raw.items()}


def columns(space: ParamSpace, raw: dict) -> dict[str, float]:
    """Flat {column name: value} of the tuned gains in their compact shape (lam, lam_angles, widths_q11_NB...)."""
    out = {}
    phys = physical(space, raw)
    for p in space.params:
        v = np.asarray(phys[p.name], np.float64)
        rows = {"shared": ("",), "group": GROUP_NAMES, "axis": COORDS, "full": COORDS}[p.share]
        v = v.reshape(len(rows), -1)
        sets = SETS if v.shape[1] == N_RULES else ("",)
        for i, r in enumerate(rows):
            for j, s in enumerate(sets):
                out["_".join(x for x in (p.name, r, s) if x)] = float(v[i, j])
    return out


# --------------------------------------------------------------------------------------------------
# loss and its gradient (compiled once per (setup, space, objective) and batch shape)


class Aux(NamedTuple):
    per_sample: jax.Array  # (B,) loss of each sample
    terms: objmod.SampleTerms  # unnormalised terms, (B,) / (6, B)
    ok: jax.Array  # (B,) bool, the sample did not diverge
    t_fail: jax.Array  # (B,) [s], inf where ok


def loss_fn(setup: SimSetup, space: ParamSpace, obj: Objective, raw: dict, sc, scales: Scales):
    """(aggregate loss (), Aux) of the raw parameters on the batch ``sc`` (batch on the last axis)."""
    sol = loop.run(setup, sc._replace(gains=apply_params(space, raw, sc.gains)))
    L, terms, ok = objmod.per_sample_loss(obj, sol, sc.plant, setup.dt, setup.n_steps * setup.dt, scales)
    return objmod.aggregate(obj, L), Aux(L, terms, ok, sol.t_fail)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def evaluate(setup, space, obj, raw, sc, scales):
    """Compiled :func:`loss_fn` (forward only)."""
    return loss_fn(setup, space, obj, raw, sc, scales)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def value_and_grad_reverse(setup, space, obj, raw, sc, scales):
    """(loss, Aux, d loss / d raw) by reverse mode through the (checkpointed) scan."""
    (v, aux), g = jax.value_and_grad(loss_fn, argnums=3, has_aux=True)(setup, space, obj, raw, sc, scales)
    return v, aux, g


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def value_and_grad_forward(setup, space, obj, raw, sc, scales):
    """(loss, Aux, d loss / d raw) by forward mode (jacfwd: one tangent per raw scalar)."""

    def f(r):
        v, aux = loss_fn(setup, space, obj, r, sc, scales)
        return v, (v, aux)

    g, (v, aux) = jax.jacfwd(f, has_aux=True)(raw)
    return v, aux, g


def calibrate(aux: Aux) -> Scales:
    """Scales = mean of each unnormalised term over the surviving samples (evaluated with unit scales)."""
    ok = np.asarray(aux.ok)
    if not ok.any():
        raise ConfigError(
            "tune.scales",
            "tune.scales: every calibration sample diverged at the starting gains, so "
            "the terms cannot be normalised automatically; give [tune.scales] explicitly or change "
            "the starting gains / sample ranges",
        )
    t = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), aux.terms)
    mean = lambda x: np.maximum(x[..., ok].mean(axis=-1), 1e-300)  # noqa: E731  (floor: a zero term stays finite)
    return Scales(*(jnp.asarray(mean(getattr(t, k))) for k in objmod.TERMS))


# --------------------------------------------------------------------------------------------------
# config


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


def _options(t: dict) -> dict:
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
    o["mode"] = enum("tune.mode", o["mode"], ("reverse", "forward"))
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
    o["optimizer"] = op
    sc = o["scales"]
    if sc != "auto":
        check_keys("tune.scales", sc, objmod.TERMS)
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
                v = v if isinstance(v, list) else [v] * N_DOF
                if len(v) != N_DOF:
                    raise ConfigError(f"tune.scales.{k}", f"tune.scales.{k} must be a number or a list of {N_DOF}")
                norm[k] = [number(f"tune.scales.{k}[{i}]", x, 0.0, lo_open=True) for i, x in enumerate(v)]
            else:
                norm[k] = number(f"tune.scales.{k}", v, 0.0, lo_open=True)
        o["scales"] = norm
    params = DEFAULT_PARAMS if o["params"] is None else o["params"]
    check_keys("tune.params", params, TUNABLE)
    if not params:
        raise ConfigError("tune.params", "tune.params: at least one parameter to tune is needed")
    norm_p = {}
    for name, table in params.items():
        key = f"tune.params.{name}"
        check_keys(key, table, _PARAM_KEYS)
        share = enum(f"{key}.share", table.get("share", "shared"), _ALLOWED_SHARES[name])
        lo = number(f"{key}.low", table.get("low", DEFAULT_BOUNDS[name][0]), 0.0, lo_open=True)
        hi = number(f"{key}.high", table.get("high", DEFAULT_BOUNDS[name][1]), 0.0, lo_open=True)
        if not lo < hi:
            raise ConfigError(f"{key}.low", f"{key}.low must be < {key}.high, got {lo:g} >= {hi:g}")
        norm_p[name] = {"share": share, "low": lo, "high": hi}
    o["params"] = norm_p
    return o


def apply_sets(data: dict, sets: list[str] | None) -> dict:
    """The config's tables with every ``--set`` applied: ``tune.<key>[.<sub>]=v``, ``sweep.<key>=v``,
    ``sample.<target>.<key>=v`` and ``section.key=v`` of the nominal config (the shared parser)."""
    return cfgmod.apply_sets(data, sets, tables=("tune", "sweep", "sample"))


def sample_spec(data: dict, n: int, seed: int, name: str):
    """A SweepSpec of ``data`` (no [tune]) with n, seed and name set by tune."""
    from afsmc_jax.studies.sampling import parse_sweep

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


def parse_tune(data: dict, sets: list[str] | None = None) -> TuneSpec:
    """A TuneSpec from the TOML tables and --set overrides; every check happens here, before any compute."""
    if not isinstance(data, dict):
        raise ConfigError("config", "a tune config must be a table of sections")
    data = apply_sets(data, sets)
    opts = _options(data.pop("tune", {}))
    name = data.get("sweep", {}).get("name", "tune") if isinstance(data.get("sweep"), dict) else "tune"
    seed = opts["seed"]
    n_train = opts["train"] * (opts["iterations"] + 1 if opts["resample"] else 1)
    heldout = sample_spec(data, opts["heldout"], seed, f"{name}-heldout")
    validation = sample_spec(data, opts["validation"], seed + 1, f"{name}-validation")
    train = sample_spec(data, n_train, seed + 2, f"{name}-train")
    base = train.base
    try:
        obj = Objective(
            w_platform=opts["weights"]["platform"],
            w_angles=opts["weights"]["angles"],
            w_effort=opts["weights"]["effort"],
            w_chattering=opts["weights"]["chattering"],
            w_vibration=opts["weights"]["vibration"],
            aggregate=opts["aggregate"],
            alpha=opts["alpha"],
            temperature=opts["temperature"],
            penalty=opts["penalty"],
        )
    except ValueError as exc:  # pragma: no cover - _options checked it
        raise ConfigError("tune.aggregate", str(exc)) from None
    kind = base["controller"]["kind"]
    if kind == "smc":
        raise ConfigError(
            "controller.kind",
            "controller.kind = 'smc' (k = K sgn s) is not differentiable in s; tune 'smc_sat' or 'fsmc' instead",
        )
    for name in opts["params"]:
        if name not in USES[kind]:
            raise ConfigError(
                f"tune.params.{name}",
                f"tune.params.{name}: controller.kind = {kind!r} does not use "
                f"{name} (it uses {', '.join(sorted(USES[kind]))})",
            )
    space = ParamSpace(tuple(Tunable(k, v["share"], v["low"], v["high"]) for k, v in opts["params"].items()))
    from afsmc_jax.studies.sampling import nominal

    setup, sc0 = nominal(train)
    if opts["mode"] == "reverse" and opts["checkpoint"] != "off":
        # sqrt(n) blocks of sqrt(n) steps: memory O(sqrt(n)) carries for about one extra forward pass
        ck = max(1, round(math.sqrt(setup.n_steps))) if opts["checkpoint"] == "auto" else opts["checkpoint"]
        setup = dataclasses.replace(setup, checkpoint=ck)
    init_raw(space, sc0.gains)  # checks the starting gains against the bounds
    scales = None
    if opts["scales"] != "auto":
        s = opts["scales"]
        scales = Scales(*(jnp.asarray(s[k], jnp.float64) for k in objmod.TERMS))
    return TuneSpec(data, opts, space, obj, scales, train, validation, heldout, setup)


def load_tune(path: str | list[str], sets: list[str] | None = None) -> TuneSpec:
    """:func:`parse_tune` of a TOML file, or of several merged table by table (``config.merge_tomls``)."""
    return parse_tune(cfgmod.merge_tomls(path), sets)


# --------------------------------------------------------------------------------------------------
# batches and the optimiser


def batch(spec, indices):
    """Scenario of samples ``indices`` of a SweepSpec, batch on the LAST axis (the layout of ``_run``)."""
    from afsmc_jax.studies.sampling import draw, scenario_batch

    _, sc = scenario_batch(spec, draw(spec, np.asarray(indices)))
    return to_batch_last(sc)


def make_optimizer(op: dict, iterations: int) -> tuple[optax.GradientTransformation, Any]:
    """(optimizer, schedule): clip_by_global_norm -> adam | sgd(momentum 0.9), inside apply_if_finite."""
    lr, steps = op["learning_rate"], max(iterations, 1)
    if op["schedule"] == "constant":
        sched = optax.constant_schedule(lr)
    elif op["schedule"] == "cosine":
        sched = optax.cosine_decay_schedule(lr, steps, alpha=op["final_fraction"])
    elif op["schedule"] == "warmup_cosine":
        sched = optax.warmup_cosine_decay_schedule(
            0.0, lr, op["warmup"], max(steps, op["warmup"] + 1), end_value=lr * op["final_fraction"]
        )
    else:
        sched = optax.exponential_decay(lr, steps, op["final_fraction"])
    base = optax.adam(sched) if op["name"] == "adam" else optax.sgd(sched, momentum=0.9)
    opt = optax.apply_if_finite(
        optax.chain(optax.clip_by_global_norm(op["clip_norm"]), base), op["max_consecutive_errors"]
    )
    return opt, sched


class TuneResult(NamedTuple):
    spec: TuneSpec
    raw_init: dict
    raw_best: dict
    raw_last: dict
    best_iteration: int
    scales: Scales
    rows: list  # one dict per iteration (the log)
    train_batch: Any  # the fixed training batch (or the first one when resampling), batch last
    timings: dict


def _grad_fn(mode: str):
    return value_and_grad_reverse if mode == "reverse" else value_and_grad_forward


def optimise(ts: TuneSpec, progress=sys.stderr) -> TuneResult:
    """The optimisation loop (no files): returns the log and the best-validation parameters."""
    o = ts.options
    B = o["train"]
    setup, space, obj = ts.setup, ts.space, ts.objective
    train0 = batch(ts.train, np.arange(B))
    val = batch(ts.validation, np.arange(o["validation"]))
    from afsmc_jax.studies.sampling import nominal

    raw = init_raw(space, nominal(ts.train)[1].gains)
    raw_init = raw
    t0 = time.perf_counter()
    if ts.scales is None:
        _, aux0 = evaluate(setup, space, obj, raw, train0, objmod.unit_scales())
        scales = calibrate(aux0)
    else:
        scales = ts.scales
    t_cal = time.perf_counter() - t0
    opt, sched = make_optimizer(o["optimizer"], o["iterations"])
    state = opt.init(raw)
    grad = _grad_fn(o["mode"])
    rows, best, best_it, best_raw = [], math.inf, 0, raw
    grad_times, val_times = [], []
    tty = bool(progress) and hasattr(progress, "isatty") and progress.isatty()
    start = time.perf_counter()
    for it in range(o["iterations"] + 1):
        sc = train0 if (not o["resample"] or it == 0) else batch(ts.train, np.arange(it * B, (it + 1) * B))
        t1 = time.perf_counter()
        v, aux, g = jax.block_until_ready(grad(setup, space, obj, raw, sc, scales))
        grad_times.append(time.perf_counter() - t1)
        t1 = time.perf_counter()
        vv, vaux = jax.block_until_ready(evaluate(setup, space, obj, raw, val, scales))
        val_times.append(time.perf_counter() - t1)
        gnorm = float(optax.tree.norm(g))
        skipped = False
        if it < o["iterations"]:
            updates, state = opt.update(g, state, raw)
            skipped = not bool(state.last_finite)
            new_raw = optax.apply_updates(raw, updates)
        row = {
            "iteration": it,
            "loss": float(v),
            "val_loss": float(vv),
            "grad_norm": gnorm,
            "lr": float(sched(min(it, o["iterations"]))),
            "skipped": int(skipped),
            "failed_train": int(np.sum(~np.asarray(aux.ok))),
            "failed_val": int(np.sum(~np.asarray(vaux.ok))),
            "wall_s": time.perf_counter() - start,
            **columns(space, raw),
        }
        rows.append(row)
        if float(vv) < best:
            best, best_it, best_raw = float(vv), it, raw
        if progress:
            gains = "  ".join(f"{k}={x:.4g}" for k, x in list(columns(space, raw).items())[:4])
            line = (
                f"afsmc tune: it {it}/{o['iterations']} loss {row['loss']:.4g} val {row['val_loss']:.4g} "
                f"|g| {gnorm:.3g} failed {row['failed_train']}/{B}  {gains}  {row['wall_s']:.1f} s"
            )
            print(("\r" + line + "\x1b[K") if tty else line, end="" if tty else "\n", file=progress, flush=True)
        if it >= o["iterations"] or it - best_it >= o["patience"]:
            break
        raw = new_raw
    if progress and tty:
        print(file=progress)
    timings = {
        "calibration_s": t_cal,
        "grad_first_s": grad_times[0],
        "grad_median_s": float(np.median(grad_times[1:])) if len(grad_times) > 1 else None,
        "val_first_s": val_times[0],
        "val_median_s": float(np.median(val_times[1:])) if len(val_times) > 1 else None,
        "loop_s": time.perf_counter() - start,
        "iterations_run": len(rows),
    }
    return TuneResult(ts, raw_init, best_raw, raw, best_it, scales, rows, train0, timings)


# --------------------------------------------------------------------------------------------------
# outputs


def controller_table(ts: TuneSpec, raw: dict) -> dict:
    """The [controller] table of the base config with the tuned gains substituted (TOML-ready values):
    a shared gain as a number, otherwise one value per axis (widths per set: 6 lists of 5)."""
    ctrl = copy.deepcopy(ts.train.base["controller"])
    phys = physical(ts.space, raw)
    for p in ts.space.params:
        v = np.asarray(phys[p.name], np.float64)
        full = np.asarray(_expand(p, jnp.asarray(v)), np.float64)
        if p.name == "centers":
            ctrl[p.name] = v.tolist() if p.share == "shared" else full.tolist()
        elif p.share == "shared":
            ctrl[p.name] = float(v[0])
        elif p.share == "full":
            ctrl[p.name] = full.tolist()
        else:
            ctrl[p.name] = (full[:, 0] if p.name == "widths" else full).tolist()
    return ctrl


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if not math.isfinite(x):
            raise ValueError(f"non-finite value {x} cannot be written to TOML")
        return repr(x)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_table(header: str, table: dict) -> str:
    lines = [f"[{header}]"]
    for k, v in table.items():
        if isinstance(v, dict):
            continue
        lines.append(f"{k} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    for k, v in table.items():
        if isinstance(v, dict) and v:
            text += "\n" + _toml_table(f"{header}.{k}", v)
    return text


def tuned_toml(ts: TuneSpec, res: TuneResult, ctrl: dict) -> str:
    head = (
        "# Gains tuned by `afsmc tune` (afsmc_jax.studies.tune): the best-validation iteration "
        f"{res.best_iteration} of {len(res.rows) - 1}.\n"
        f"# Tuned: {', '.join(f'{p.name} ({p.share})' for p in ts.space.params)}; "
        "the other keys are the base config's.\n"
        "# Use it as is:  afsmc simulate --config tuned.toml --out DIR  (plant, sim, initial: the defaults),\n"
        "# or paste the table into a simulate / sweep config.\n\n"
    )
    return head + _toml_table("controller", ctrl)


def sweep_toml(spec) -> str:
    """A complete sweep config (nominal sections, [sweep], [sample."..."]) of a SweepSpec."""
    base = spec.base
    text = "# Held-out sweep of `afsmc tune` with the tuned gains: afsmc sweep --config heldout.toml --out DIR\n\n"
    for section in ("plant", "controller", "sim", "initial"):
        text += _toml_table(section, base[section]) + "\n"
    sw = {k: v for k, v in spec.raw["sweep"].items()}
    text += _toml_table("sweep", sw) + "\n"
    for target, table in spec.raw["sample"].items():
        text += _toml_table(f'sample."{target}"', table) + "\n"
    return text


def write_log(path: str, rows: list) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def plot_loss(path: str, rows: list, best_it: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r["iteration"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(it, [r["loss"] for r in rows], "o-", ms=3, label="training")
    a.plot(it, [r["val_loss"] for r in rows], "s-", ms=3, label="validation")
    a.axvline(best_it, color="k", ls=":", label=f"best validation (it {best_it})")
    a.set(xlabel="iteration", ylabel="loss", title="loss")
    if all(r["loss"] > 0 for r in rows) and all(r["val_loss"] > 0 for r in rows):
        a.set_yscale("log")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    b.semilogy(it, [max(r["grad_norm"], 1e-300) for r in rows], "o-", ms=3)
    b.set(xlabel="iteration", ylabel="|grad| (raw coordinates)", title="gradient norm")
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _heldout_spec(ts: TuneSpec, ctrl: dict | None, dt_factor: int, label: str):
    data = copy.deepcopy(ts.data)
    if ctrl is not None:
        data["controller"] = copy.deepcopy(ctrl)
    if dt_factor > 1:
        data.setdefault("sim", {})
        data["sim"] = {**data["sim"], "dt": ts.train.base["sim"]["dt"] / dt_factor}
    sw = dict(data.get("sweep", {}))
    sw.pop("name", None)
    data["sweep"] = sw
    spec = sample_spec(data, ts.options["heldout"], ts.options["seed"], f"heldout-{label}")
    return spec


def heldout_comparison(ts: TuneSpec, res: TuneResult, ctrl_after: dict, out: str) -> tuple[dict, dict]:
    """Run the held-out samples through the sweep machinery before / after, at dt and dt / dt_check."""
    from afsmc_jax.studies import sweep

    runs, tables = {}, {}
    k = ts.options["dt_check"]
    for label in HELDOUT_RUNS:
        ctrl = ctrl_after if label.startswith("after") else None
        spec = _heldout_spec(ts, ctrl, k if label.endswith("dt4") else 1, label)
        r = sweep.run_sweep(spec, os.path.join(out, "heldout", label), fresh=True, progress=None)
        s = r.summary
        runs[label] = {
            "dt": spec.base["sim"]["dt"],
            "n": s["n"],
            "n_failed": s["n_failed"],
            "failure_rate": s["failure_rate"],
            "failure_rate_wilson95": s["failure_rate_wilson95"],
            "metrics_over_ok_samples": {m: q for m, q in s["metrics_over_ok_samples"].items() if m in COMPARE_METRICS},
        }
        tables[label] = r.table
    # the objective itself on the held-out samples (same scales as training)
    held = batch(ts.heldout, np.arange(ts.options["heldout"]))
    obj = {}
    for label, raw in (("before", res.raw_init), ("after", res.raw_best)):
        v, aux = evaluate(ts.setup, ts.space, ts.objective, raw, held, res.scales)
        obj[label] = {
            "loss": float(v),
            "per_sample_median": float(np.median(np.asarray(aux.per_sample))),
            "n_failed": int(np.sum(~np.asarray(aux.ok))),
        }

    def med(label, m):
        return runs[label]["metrics_over_ok_samples"].get(m, {}).get("p50")

    change, dt_check = {}, {"before": {}, "after": {}}
    for m in COMPARE_METRICS:
        b, a = med("before", m), med("after", m)
        if b is None or a is None:
            continue
        change[m] = {"before_median": b, "after_median": a, "ratio": a / b if b else None}
        for lab in ("before", "after"):
            x, y = med(lab, m), med(f"{lab}_dt4", m)
            if x is not None and y is not None:
                dt_check[lab][m] = {"median_dt": x, "median_fine": y, "rel_diff": abs(x - y) / abs(y) if y else None}
    for lab in ("before", "after"):
        dt_check[lab]["failure_rate"] = {"dt": runs[lab]["failure_rate"], "fine": runs[f"{lab}_dt4"]["failure_rate"]}
    comp = {
        "heldout": {
            "n": ts.options["heldout"],
            "sweep_seed": ts.options["seed"],
            "note": "samples 0..n-1 of the held-out stream; never used for gradients or early stopping",
        },
        "dt_check_factor": k,
        "runs": runs,
        "objective": obj,
        "change": change,
        "failure_rate": {"before": runs["before"]["failure_rate"], "after": runs["after"]["failure_rate"]},
        "dt_check": dt_check,
        "max_rel_diff_dt_check_after": max(
            (
                v["rel_diff"]
                for m, v in dt_check["after"].items()
                if isinstance(v, dict) and v.get("rel_diff") is not None
            ),
            default=None,
        ),
    }
    return comp, tables


def plot_comparison(path: str, tables: dict, comp: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [m for m in COMPARE_METRICS if m in tables["before"]][:9]
    ncol = 3
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, names, strict=False):
        data, labels = [], []
        for lab in HELDOUT_RUNS:
            t = tables[lab]
            x = np.asarray(t[m], np.float64)[(np.asarray(t["status"]) == 0)]
            data.append(x[np.isfinite(x)])
            labels.append(lab.replace("_dt4", f"\ndt/{comp['dt_check_factor']}"))
        ax.boxplot([d if d.size else np.array([np.nan]) for d in data], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
        if all(d.size and np.all(d > 0) for d in data):
            ax.set_yscale("log")
        ax.set_title(m, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    fr = comp["failure_rate"]
    fig.suptitle(
        f"held-out samples (n = {comp['heldout']['n']}): failure rate {100 * fr['before']:.3g} % -> "
        f"{100 * fr['after']:.3g} %; objective {comp['objective']['before']['loss']:.4g} -> "
        f"{comp['objective']['after']['loss']:.4g}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(ts: TuneSpec, out: str, progress=sys.stderr) -> tuple[TuneResult, dict]:
    """Optimise, compare on held-out samples and write every output into ``out`` atomically."""
    from afsmc_jax.runtime import provenance

    out = os.path.abspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError("--out", f"--out: {out} exists and is not a directory")
    res = optimise(ts, progress)
    with fileio.staging_dir(out) as tmp:
        ctrl = controller_table(ts, res.raw_best)
        cfgmod.validate({**ts.train.base, "controller": ctrl})  # the fragment must be a valid [controller]
        with open(os.path.join(tmp, "tuned.toml"), "w") as fh:
            fh.write(tuned_toml(ts, res, ctrl))
        write_log(os.path.join(tmp, "log.csv"), res.rows)
        plot_loss(os.path.join(tmp, "loss.png"), res.rows, res.best_iteration)
        t0 = time.perf_counter()
        comp, tables = heldout_comparison(ts, res, ctrl, tmp)
        comp_s = time.perf_counter() - t0
        with open(os.path.join(tmp, "heldout.toml"), "w") as fh:
            fh.write(sweep_toml(_heldout_spec(ts, ctrl, 1, "after")))
        fileio.write_json(os.path.join(tmp, "comparison.json"), comp)
        plot_comparison(os.path.join(tmp, "comparison.png"), tables, comp)
        summary = {
            "best_iteration": res.best_iteration,
            "iterations_run": len(res.rows),
            "best_val_loss": res.rows[res.best_iteration]["val_loss"],
            "initial": columns(ts.space, res.raw_init),
            "tuned": columns(ts.space, res.raw_best),
            "scales": {k: np.asarray(getattr(res.scales, k)).tolist() for k in objmod.TERMS},
            "objective": dataclasses.asdict(ts.objective),
            "options": ts.options,
            "setup": {
                "dt": ts.setup.dt,
                "n_steps": ts.setup.n_steps,
                "checkpoint": ts.setup.checkpoint,
                "transient": ts.setup.transient,
            },
            "timings": {**res.timings, "heldout_comparison_s": comp_s},
            "config": ts.data,
            "base": ts.train.base,
            "versions": provenance.versions(),
        }
        fileio.write_json(os.path.join(tmp, "tune.json"), summary)
        fileio.publish_dir(tmp, out, last="tune.json")  # tune.json marks a complete output
    return res, comp
