"""Monte-Carlo sample designs of a robustness sweep: config -> :class:`SweepSpec` -> values -> a batched Scenario.

A sweep config is an ``afsmc simulate`` config (sections ``[plant] [controller] [sim] [initial]``: the nominal
scenario) plus ``[sweep]`` (name, n, seed, design, ...) and one ``[sample."<target>"]`` table per sampled
scalar (see ``docs/sweep.md`` and ``configs/sweeps/example.toml``). Targets::

    plant.<m1|m2|m|l1|l2|g|EI1|EI2|zeta>   feed = "plant" (default: the controller keeps the nominal model),
                                           "model" (only the controller's model) or "both"
    estimate.<a_D|a_C|a_B>                  model-error factors D_hat = a_D D, C_hat = a_C C, B_hat = a_B B
    gains.<lam|A|K|phi|gamma|widths>        shared by the six axes; gains.lam[i] for axis i (i = 0..5), which
                                           wins over the shared one; gains.widths[i] sets all five sets of axis i
    initial.<z0|zdot0>[i]                   one coordinate of the initial state
    plant.zeta[j]                           the damping ratio of mode j = 0..3 only (plant.zeta: all four)

Options beyond the paper (docs/realism.md), scalar or per axis ([i]; without an index: every axis)::

    actuator.<u_max|tau|rate_max>           u_max > 0 switches saturation on; tau, rate_max need actuator.kind = "lag"
    sensor.<noise_z|noise_zdot>             noise std >= 0; switches the sensor noise on
    disturbance.<force|wind_std>[j], disturbance.<t_on|wind_cutoff>     need the matching disturbance.kind
    controller.<sigma|theta_max|deadzone>   need the modification in controller.adaptation
    controller.qdot_feedback                needs controller.actuated = "joints"
    plant.<payload_step|payload_time>       a payload_step switches the payload step on

With any option present, sample i's noise / wind stream (``Realism.sensor.stream``) is i itself, so its noise
does not depend on the chunking either (``draw`` returns the indices as ``values["index"]``).

Distributions (``dist``): fixed (value), uniform (low, high), normal (mean, sigma[, low, high]), log-uniform
(low, high), log-normal (median, sigma of ln x[, low, high]), choice (values[, weights]) and grid (values, or
low, high, num[, log]): the grid axes form a full factorial of G cells, and sample i sits in cell i mod G.
``sweep.design = "lhs"`` turns the random axes into a Latin hypercube over the declared n.

Reproducibility: sample i's value of target ``name`` is a function of (seed, name, i) only -- a uniform from
``fold_in(fold_in(PRNGKey(seed), crc32(name)), i)`` (threefry, identical on every backend), pushed through the
inverse CDF. So a sample does not depend on the chunk size, the device count, or how many samples follow it;
the Latin hypercube's permutation (and the grid) depend on the declared n, which is part of the config.
Every check on the config is made in :func:`parse_sweep`, before any compute: a distribution whose support
leaves the physical range of its target (a normal on a mass, a uniform reaching 0 on a stiffness) is an error.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import math
import re
import statistics
import zlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax import config as cfgmod
from afsmc_jax.config import schema
from afsmc_jax.config.checks import ConfigError, check_keys, did_you_mean, integer, number
from afsmc_jax.core.params import N_DOF, BoomParams, Estimate, Gains
from afsmc_jax.core.realism import Realism, as_arrays

DISTS = ("fixed", "uniform", "normal", "log-uniform", "log-normal", "choice", "grid")
DESIGNS = ("random", "lhs")
FEEDS = ("plant", "model", "both")
CLASSIFY = ("rerun", "none")

# Physical range of each target: (lower bound, lower bound allowed?) -- upper bounds are +inf except z0/zdot0.
_PLANT = tuple(f.name for f in dataclasses.fields(BoomParams))
_ESTIMATE = ("a_D", "a_C", "a_B")
_GAIN_VECTORS = ("lam", "A", "K", "phi", "gamma")
_LOWER = {
    **{f"plant.{k}": schema.BY_NAME[f"plant.{k}"].lower for k in _PLANT},
    "estimate.a_D": (0.0, False),
    "estimate.a_C": (0.0, True),
    "estimate.a_B": (0.0, True),
    **{f"gains.{k}": schema.BY_NAME[f"controller.{k}"].lower for k in (*_GAIN_VECTORS, "widths")},
}
# Options beyond the paper: target -> (path of the leaf in realism.Realism, entries (0: scalar), lower bound or None),
# from the documented keys (config/schema.py). plant.payload_step is checked against the tip mass: m + step > 0.
_REALISM = {k.name: (k.leaf, k.size, k.lower) for k in schema.KEYS if k.leaf is not None}
_LOWER.update({k: v[2] for k, v in _REALISM.items() if v[2] is not None})
_N_MODES = 4  # plant.zeta[j], j = 0..3 (q11, q12, q21, q22)
_TARGET_RE = re.compile(
    r"^(plant|estimate|gains|initial|actuator|sensor|disturbance|controller)\.([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$"
)
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")

_DIST_KEYS = {
    "fixed": ({"value"}, set()),
    "uniform": ({"low", "high"}, set()),
    "normal": ({"mean", "sigma"}, {"low", "high"}),
    "log-uniform": ({"low", "high"}, set()),
    "log-normal": ({"median", "sigma"}, {"low", "high"}),
    "choice": ({"values"}, {"weights"}),
    "grid": (set(), {"values", "low", "high", "num", "log"}),
}
_SWEEP_KEYS = {
    "name": "sweep",
    "n": None,  # required unless a grid gives it
    "seed": 0,
    "design": "random",
    "chunk_size": 1024,
    "save_trajectories": {},
    "worst_by": "max_e_theta2",
    "classify": "rerun",
    "refine": 4,
    "plot_metrics": [],
}
_TRAJ_KEYS = {"worst": 0, "by": None, "indices": []}


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One sampled scalar. ``target``: the dotted name (``gains.lam[1]``); ``args``: the distribution's numbers;
    ``values``: the support of choice / grid (else empty); ``feed``: for plant.* only."""

    target: str
    section: str
    field: str
    index: int | None
    dist: str
    args: dict
    values: tuple = ()
    weights: tuple = ()
    feed: str | None = None

    @property
    def random(self) -> bool:
        return self.dist not in ("fixed", "grid")


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep. ``base``: the resolved nominal config (config.validate output);
    ``params``: sampled targets in declaration order (grid axes in that order, the first one slowest);
    ``options``: the normalised [sweep] table; ``raw``: JSON form of everything that defines the samples."""

    name: str
    n: int
    seed: int
    design: str
    chunk_size: int
    base: dict
    params: tuple[ParamSpec, ...]
    options: dict
    raw: dict

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.target for p in self.params)

    @property
    def grid_axes(self) -> tuple[ParamSpec, ...]:
        return tuple(p for p in self.params if p.dist == "grid")

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(p.values) for p in self.grid_axes)


# --------------------------------------------------------------------------------------------------
# parsing and validation


def _target(key: str, name: str) -> tuple[str, str, int | None]:
    """Check a target name; returns (section, field, index)."""
    m = _TARGET_RE.match(name)
    known = (
        [f"plant.{k}" for k in _PLANT]
        + [f"estimate.{k}" for k in _ESTIMATE]
        + [f"gains.{k}" for k in (*_GAIN_VECTORS, "widths")]
        + ["initial.z0[i]", "initial.zdot0[i]"]
        + list(_REALISM)
    )

    def unknown():
        tip = did_you_mean(name if not m else f"{m.group(1)}.{m.group(2)}", known)
        return ConfigError(key, f"{key}: unknown sample target {name!r}; allowed: {', '.join(known)}{tip}")

    if not m:
        raise unknown()
    section, field, idx = m.group(1), m.group(2), m.group(3)
    index = None if idx is None else int(idx)
    fields = {"plant": _PLANT, "estimate": _ESTIMATE, "gains": (*_GAIN_VECTORS, "widths"), "initial": ("z0", "zdot0")}
    base_name = f"{section}.{field}"
    if base_name in _REALISM:
        size = _REALISM[base_name][1]
        if index is not None and size == 0:
            raise ConfigError(key, f"{key}: {base_name} is a scalar and takes no [index]")
        if index is not None and index >= size:
            raise ConfigError(key, f"{key}: {base_name} index must be 0..{size - 1}, got {index}")
        return section, field, index
    if field not in fields.get(section, ()):
        raise unknown()
    if section == "plant" and field == "zeta" and index is not None:
        if index >= _N_MODES:
            raise ConfigError(
                key, f"{key}: plant.zeta[j] is one of the {_N_MODES} modes, j = 0..{_N_MODES - 1}, got {index}"
            )
        return section, field, index
    if section in ("plant", "estimate") and index is not None:
        raise ConfigError(key, f"{key}: {section}.{field} is a scalar and takes no [index]")
    if section == "gains" and index is not None and index >= N_DOF:
        raise ConfigError(key, f"{key}: axis index must be 0..{N_DOF - 1}, got {index}")
    if section == "initial":
        if index is None or index >= N_DOF:
            raise ConfigError(key, f"{key}: initial.{field} needs a coordinate index [0..{N_DOF - 1}]")
    return section, field, index


def _is_realism(p) -> bool:
    return f"{p.section}.{p.field}" in _REALISM


def _support(p: ParamSpec) -> tuple[float, float, bool]:
    """(inf, sup, attained): the closure of the values the distribution can produce; attained says whether the
    lower end itself can occur (it cannot for a log-normal without truncation)."""
    a = p.args
    if p.dist == "fixed":
        return a["value"], a["value"], True
    if p.dist in ("uniform", "log-uniform"):
        return a["low"], a["high"], True
    if p.dist in ("normal", "log-normal"):
        lo = a.get("low", 0.0 if p.dist == "log-normal" else -math.inf)
        hi = a.get("high", math.inf)
        return lo, hi, "low" in a
    return min(p.values), max(p.values), True


def _check_physical(key: str, p: ParamSpec, base: dict) -> None:
    lo, hi, attained = _support(p)
    name = p.target.split("[", 1)[0]
    if name in _LOWER:
        bound, allow_equal = _LOWER[name]
        bad = lo < bound or (lo == bound and attained and not allow_equal)
        if bad:
            rel = ">=" if allow_equal else ">"
            what = f"a {p.dist} distribution" + (" (unbounded below)" if lo == -math.inf else f" reaching {lo:g}")
            raise ConfigError(
                key, f"{key}: {p.target} must be {rel} {bound:g}, but {what} can give non-physical values"
            )
    if _is_realism(p):
        _check_realism(key, p, base, lo, hi)
    elif p.section == "initial":
        limit = base["sim"]["max_deflection"] if (p.field == "z0" and p.index >= 2) else None
        if p.field == "zdot0":
            limit = base["sim"]["max_rate"]
        if limit is not None and (lo < -limit or hi > limit):
            bound = "sim.max_deflection" if p.field == "z0" else "sim.max_rate"
            raise ConfigError(
                key,
                f"{key}: {p.target} must stay within +-{bound} = {limit:g}, but the distribution spans [{lo:g}, {hi:g}]",
            )


def _check_realism(key: str, p: ParamSpec, base: dict, lo: float, hi: float) -> None:
    """The static switch a sampled option needs (the value alone cannot turn a code path on or off)."""
    name = f"{p.section}.{p.field}"
    needs = schema.BY_NAME[name].needs
    need = needs[0] if needs is not None and not needs[1](base) else None
    if need is not None:
        raise ConfigError(key, f"{key}: sampling {name} needs {need} in the nominal config")
    if name == "actuator.tau" and lo < base["sim"]["dt"]:
        raise ConfigError(
            key,
            f"{key}: actuator.tau must be >= sim.dt = {base['sim']['dt']:g} (explicit step of the lag), "
            f"but the distribution reaches {lo:g}",
        )
    if name == "plant.payload_step" and not lo > -base["plant"]["m"]:
        raise ConfigError(
            key,
            f"{key}: plant.payload_step must leave a positive tip mass m + payload_step (m = {base['plant']['m']:g}), "
            f"but the distribution reaches {lo:g}",
        )


def _param(name: str, table: Any, base: dict) -> ParamSpec:
    key = f'sample."{name}"'
    section, field, index = _target(key, name)
    if not isinstance(table, dict):
        raise ConfigError(key, f"{key} must be a table with a 'dist' key, got {table!r}")
    dist = table.get("dist")
    if dist not in DISTS:
        tip = did_you_mean(dist, DISTS)
        raise ConfigError(f"{key}.dist", f"{key}.dist must be one of {', '.join(DISTS)}, got {dist!r}{tip}")
    required, optional = _DIST_KEYS[dist]
    allowed = required | optional | {"dist", "feed"}
    for k in table:
        if k not in allowed:
            raise ConfigError(
                f"{key}.{k}", f"{key}.{k}: unknown key for dist = {dist!r}; allowed: {', '.join(sorted(allowed))}"
            )
    for k in sorted(required):
        if k not in table:
            raise ConfigError(
                f"{key}.{k}", f"{key}.{k} is missing (dist = {dist!r} needs {', '.join(sorted(required))})"
            )
    feed = table.get("feed")
    if section == "plant" and field in _PLANT:
        feed = "plant" if feed is None else feed
        if feed not in FEEDS:
            raise ConfigError(f"{key}.feed", f"{key}.feed must be one of {', '.join(FEEDS)}, got {feed!r}")
    elif feed is not None:
        raise ConfigError(f"{key}.feed", f"{key}.feed applies to the plant.* parameters of the arm only (not {name})")

    args: dict[str, Any] = {}
    values: tuple = ()
    weights: tuple = ()
    for k in ("value", "low", "high", "mean", "sigma", "median"):
        if k in table:
            args[k] = number(f"{key}.{k}", table[k])
    if "low" in args and "high" in args and not args["low"] < args["high"]:
        raise ConfigError(
            f"{key}.low",
            f"{key}.low must be < {key}.high, got low = {args['low']:g} > high = {args['high']:g}"
            if args["low"] > args["high"]
            else f'{key}.low must be < {key}.high (use dist = "fixed" for a constant)',
        )
    if "sigma" in args and not args["sigma"] > 0:
        raise ConfigError(f"{key}.sigma", f"{key}.sigma must be > 0, got {args['sigma']:g}")
    if dist == "log-uniform" and args["low"] <= 0:
        raise ConfigError(f"{key}.low", f"{key}.low must be > 0 for a log-uniform distribution, got {args['low']:g}")
    if dist == "log-normal":
        if args["median"] <= 0:
            raise ConfigError(f"{key}.median", f"{key}.median must be > 0, got {args['median']:g}")
        if args.get("low", 1.0) <= 0:
            raise ConfigError(f"{key}.low", f"{key}.low must be > 0 for a log-normal distribution, got {args['low']:g}")
    if dist == "normal" and ("low" in args or "high" in args):
        lo, hi = args.get("low", -math.inf), args.get("high", math.inf)
        if not lo < hi:
            raise ConfigError(f"{key}.low", f"{key}.low must be < {key}.high")
    if dist in ("choice", "grid") and "values" in table:
        vals = table["values"]
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{key}.values", f"{key}.values must be a non-empty list of numbers, got {vals!r}")
        values = tuple(number(f"{key}.values[{i}]", v) for i, v in enumerate(vals))
    if dist == "choice" and "weights" in table:
        w = table["weights"]
        if not isinstance(w, list) or len(w) != len(values):
            raise ConfigError(f"{key}.weights", f"{key}.weights must be a list of {len(values)} numbers, got {w!r}")
        weights = tuple(number(f"{key}.weights[{i}]", v) for i, v in enumerate(w))
        if any(x < 0 for x in weights) or sum(weights) <= 0:
            raise ConfigError(f"{key}.weights", f"{key}.weights must be >= 0 with a positive sum, got {w!r}")
    if dist == "grid":
        if "values" in table:
            if {"low", "high", "num", "log"} & set(table):
                raise ConfigError(f"{key}.values", f"{key}: give either values or low, high, num -- not both")
            if len(set(values)) != len(values):
                raise ConfigError(f"{key}.values", f"{key}.values must be distinct, got {list(values)}")
        else:
            for k in ("low", "high", "num"):
                if k not in table:
                    raise ConfigError(f"{key}.{k}", f"{key}.{k} is missing (a grid needs values, or low, high, num)")
            num = integer(f"{key}.num", table["num"], 2)
            log = table.get("log", False)
            if not isinstance(log, bool):
                raise ConfigError(f"{key}.log", f"{key}.log must be true or false, got {log!r}")
            if log and args["low"] <= 0:
                raise ConfigError(f"{key}.low", f"{key}.low must be > 0 for a log grid, got {args['low']:g}")
            args["num"], args["log"] = num, log
            grid = np.geomspace(args["low"], args["high"], num) if log else np.linspace(args["low"], args["high"], num)
            values = tuple(float(v) for v in grid)
    p = ParamSpec(name, section, field, index, dist, args, values, weights, feed)
    _check_physical(key, p, base)
    return p


def _options(table: Any) -> dict:
    check_keys("sweep", table, _SWEEP_KEYS)
    o = {**copy.deepcopy(_SWEEP_KEYS), **copy.deepcopy(table)}
    if not isinstance(o["name"], str) or not _NAME_RE.match(o["name"]):
        raise ConfigError(
            "sweep.name", f"sweep.name must be a non-empty name of letters, digits, '_', '.', '-', got {o['name']!r}"
        )
    if o["n"] is not None:
        o["n"] = integer("sweep.n", o["n"], 1)
    o["seed"] = integer("sweep.seed", o["seed"], 0)
    if o["seed"] >= 2**63:
        raise ConfigError("sweep.seed", f"sweep.seed must be < 2**63, got {o['seed']}")
    if o["design"] not in DESIGNS:
        raise ConfigError("sweep.design", f"sweep.design must be one of {', '.join(DESIGNS)}, got {o['design']!r}")
    o["chunk_size"] = integer("sweep.chunk_size", o["chunk_size"], 1)
    if o["classify"] not in CLASSIFY:
        raise ConfigError(
            "sweep.classify", f"sweep.classify must be one of {', '.join(CLASSIFY)}, got {o['classify']!r}"
        )
    o["refine"] = integer("sweep.refine", o["refine"], 2)
    if not isinstance(o["worst_by"], str):
        raise ConfigError("sweep.worst_by", f"sweep.worst_by must be a metric column name, got {o['worst_by']!r}")
    pm = o["plot_metrics"]
    if not isinstance(pm, list) or not all(isinstance(x, str) for x in pm):
        raise ConfigError("sweep.plot_metrics", f"sweep.plot_metrics must be a list of metric column names, got {pm!r}")
    st = o["save_trajectories"]
    if not isinstance(st, dict):
        raise ConfigError(
            "sweep.save_trajectories", f"sweep.save_trajectories must be a table {{worst, by, indices}}, got {st!r}"
        )
    for k in st:
        if k not in _TRAJ_KEYS:
            raise ConfigError(
                f"sweep.save_trajectories.{k}", f"sweep.save_trajectories.{k}: unknown key; allowed: worst, by, indices"
            )
    st = {**_TRAJ_KEYS, **st}
    st["worst"] = integer("sweep.save_trajectories.worst", st["worst"], 0)
    st["by"] = o["worst_by"] if st["by"] is None else st["by"]
    if not isinstance(st["by"], str):
        raise ConfigError(
            "sweep.save_trajectories.by", f"sweep.save_trajectories.by must be a metric column name, got {st['by']!r}"
        )
    if not isinstance(st["indices"], list):
        raise ConfigError(
            "sweep.save_trajectories.indices", "sweep.save_trajectories.indices must be a list of sample indices"
        )
    st["indices"] = [integer(f"sweep.save_trajectories.indices[{i}]", v, 0) for i, v in enumerate(st["indices"])]
    o["save_trajectories"] = st
    return o


def parse_sweep(data: dict, sets: list[str] | None = None) -> SweepSpec:
    """A sweep from a TOML-like dict (the file's content) and ``--set`` overrides (``section.key=value`` for the
    nominal config, ``sweep.key=value``, ``sample.<target>.<key>=value``). Raises ConfigError naming the key."""
    if not isinstance(data, dict):
        raise ConfigError("config", "a sweep config must be a table of sections")
    data = cfgmod.apply_sets(data, sets, tables=("sweep", "sample"))
    sweep_t = data.pop("sweep", {})
    sample_t = data.pop("sample", {})
    if not isinstance(sample_t, dict):
        raise ConfigError("sample", 'sample must be tables [sample."<target>"], e.g. [sample."estimate.a_B"]')

    merged = cfgmod.defaults()
    for section, table in data.items():
        if isinstance(table, dict) and section in merged:
            merged[section].update(table)
        else:
            merged[section] = table  # validate() names the unknown section or the bad type
    base = cfgmod.validate(merged)

    opts = _options(sweep_t)
    params = tuple(_param(name, table, base) for name, table in sample_t.items())
    if not params:
        raise ConfigError("sample", 'a sweep needs at least one [sample."<target>"] table')
    grid = [p for p in params if p.dist == "grid"]
    G = int(np.prod([len(p.values) for p in grid])) if grid else 1
    if opts["n"] is None:
        if not grid:
            raise ConfigError("sweep.n", "sweep.n is missing (number of samples)")
        opts["n"] = G
    if opts["n"] % G:
        raise ConfigError(
            "sweep.n",
            f"sweep.n must be a multiple of the grid size {G} (= {' x '.join(str(len(p.values)) for p in grid)}), got {opts['n']}",
        )
    n = opts["n"]
    for i in opts["save_trajectories"]["indices"]:
        if i >= n:
            raise ConfigError(
                "sweep.save_trajectories.indices",
                f"sweep.save_trajectories.indices: {i} is not a sample index (n = {n})",
            )
    raw = {
        "base": base,
        "sweep": {k: opts[k] for k in ("name", "n", "seed", "design", "classify", "refine")},
        "sample": {p.target: _param_json(p) for p in params},
    }
    return SweepSpec(opts["name"], n, opts["seed"], opts["design"], opts["chunk_size"], base, params, opts, raw)


def _param_json(p: ParamSpec) -> dict:
    d = {"dist": p.dist, **p.args}
    if p.values:
        d["values"] = list(p.values)
    if p.weights:
        d["weights"] = list(p.weights)
    if p.feed is not None:
        d["feed"] = p.feed
    return d


def load_sweep(path: str | list[str], sets: list[str] | None = None) -> SweepSpec:
    """:func:`parse_sweep` of a TOML file, or of several merged table by table (``config.merge_tomls``)."""
    from afsmc_jax.config import merge_tomls

    return parse_sweep(merge_tomls(path), sets)


def config_hash(spec: SweepSpec) -> str:
    """sha256 of what defines the samples and their results (not chunk size, plots or trajectories)."""
    text = json.dumps(spec.raw, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------------------------------
# drawing


def _name_key(seed: int, name: str):
    # crc32 of the name (stable across runs and Python versions, unlike hash()) keys the parameter's stream.
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(name.encode()) & 0x7FFFFFFF)


_BLOCK = 1024  # uniforms are drawn in blocks of this many indices, so one compiled function serves every call


@jax.jit
def _uniforms_jit(key, indices):
    """Open-interval uniforms in (0, 1), float64: 53 random bits + 1/2, so the inverse CDFs stay finite."""

    def one(i):
        bits = jax.random.bits(jax.random.fold_in(key, i), (), jnp.uint64)
        return ((bits >> 11).astype(jnp.float64) + 0.5) * (2.0**-53)

    return jax.vmap(one)(indices)


def uniforms(seed: int, name: str, indices) -> np.ndarray:
    """(len(indices),) uniforms in (0, 1) of target ``name``; entry k depends only on (seed, name, indices[k])."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    key = jax.random.fold_in(_name_key(seed, name), 0)
    pad = (-idx.size) % _BLOCK
    padded = np.concatenate([idx, np.zeros(pad, np.int64)]).astype(np.uint32)
    with jax.default_device(jax.devices("cpu")[0]):
        parts = [
            np.asarray(_uniforms_jit(key, jnp.asarray(padded[i : i + _BLOCK]))) for i in range(0, padded.size, _BLOCK)
        ]
    out = np.concatenate(parts) if parts else np.zeros(0)
    return out[: idx.size].astype(np.float64)


@functools.lru_cache(maxsize=64)
def _lhs_strata_cached(seed: int, name: str, n: int) -> np.ndarray:
    key = jax.random.fold_in(_name_key(seed, name), 1)
    with jax.default_device(jax.devices("cpu")[0]):
        out = np.asarray(jax.random.permutation(key, n)).astype(np.int64)
    out.setflags(write=False)
    return out


def lhs_strata(seed: int, name: str, n: int) -> np.ndarray:
    """(n,) the Latin-hypercube stratum of each sample: a permutation of 0..n-1 keyed by (seed, name, n)."""
    return _lhs_strata_cached(int(seed), str(name), int(n))


_NORMAL = statistics.NormalDist()
_inv_cdf = np.frompyfunc(_NORMAL.inv_cdf, 1, 1)


def _ndtri(u) -> np.ndarray:
    # statistics.NormalDist.inv_cdf is Wichura's AS241 (full double precision) and pure Python: no compile.
    return np.asarray(_inv_cdf(np.asarray(u, np.float64)), dtype=np.float64)


def _ndtr(x: float) -> float:
    return _NORMAL.cdf(float(x))


def _transform(p: ParamSpec, u: np.ndarray) -> np.ndarray:
    """Inverse CDF of p's distribution at u in (0, 1)."""
    a = p.args
    if p.dist == "uniform":
        return a["low"] + (a["high"] - a["low"]) * u
    if p.dist == "log-uniform":
        lo, hi = math.log(a["low"]), math.log(a["high"])
        return np.exp(lo + (hi - lo) * u)
    if p.dist in ("normal", "log-normal"):
        log = p.dist == "log-normal"
        mu = math.log(a["median"]) if log else a["mean"]
        f = math.log if log else (lambda x: x)
        # Truncation by inverse CDF on [Phi(a), Phi(b)]: exact, no rejection loop, one u per sample.
        ca = _ndtr((f(a["low"]) - mu) / a["sigma"]) if "low" in a else 0.0
        cb = _ndtr((f(a["high"]) - mu) / a["sigma"]) if "high" in a else 1.0
        x = mu + a["sigma"] * _ndtri(ca + (cb - ca) * u)
        if "low" in a or "high" in a:
            x = np.clip(x, f(a["low"]) if "low" in a else -np.inf, f(a["high"]) if "high" in a else np.inf)
        return np.exp(x) if log else x
    if p.dist == "choice":
        w = np.asarray(p.weights if p.weights else [1.0] * len(p.values), dtype=np.float64)
        cw = np.cumsum(w) / w.sum()
        k = np.minimum(np.searchsorted(cw, u, side="right"), len(p.values) - 1)
        return np.asarray(p.values, dtype=np.float64)[k]
    raise AssertionError(p.dist)


def grid_cells(spec: SweepSpec, indices: np.ndarray) -> np.ndarray:
    """(len(indices), n_grid_axes) cell coordinates: sample i sits in cell i mod G (first grid axis slowest)."""
    shape = spec.grid_shape
    idx = np.asarray(indices, dtype=np.int64)
    if not shape:
        return np.zeros((idx.size, 0), dtype=np.int64)
    return np.stack(np.unravel_index(idx % int(np.prod(shape)), shape), axis=-1)


def draw(spec: SweepSpec, indices) -> dict[str, np.ndarray]:
    """{target: (len(indices),) float64 values} of samples ``indices`` (any subset, any order), and
    ``"index"``: the sample indices themselves (int64; :func:`scenario_batch` makes them the noise streams)."""
    idx = np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= spec.n):
        raise IndexError(f"sample indices must be in 0..{spec.n - 1}")
    cells = grid_cells(spec, idx)
    out: dict[str, np.ndarray] = {}
    g = 0
    for p in spec.params:
        if p.dist == "fixed":
            out[p.target] = np.full(idx.size, p.args["value"], dtype=np.float64)
        elif p.dist == "grid":
            out[p.target] = np.asarray(p.values, dtype=np.float64)[cells[:, g]]
            g += 1
        else:
            u = uniforms(spec.seed, p.target, idx)
            if spec.design == "lhs":
                # Stratum perm[i] of n equal strata, position inside it from u: each stratum holds one sample.
                u = (lhs_strata(spec.seed, p.target, spec.n)[idx] + u) / spec.n
            out[p.target] = _transform(p, u)
    out[INDEX] = idx.copy()
    return out


# --------------------------------------------------------------------------------------------------
# values -> simulation inputs

INDEX = "index"  # key of the sample indices in draw()'s values (not a target: targets have a dot)


def _realism_targets(spec: SweepSpec) -> tuple[ParamSpec, ...]:
    return tuple(p for p in spec.params if _is_realism(p))


def nominal(spec: SweepSpec):
    """(SimSetup, Scenario) of the nominal config, metrics only (save_every = 0).

    A sampled option whose static switch follows from its value (actuator.u_max: saturation, sensor.noise_*:
    noise, plant.payload_step: payload) switches it on here, and a Scenario without options gets a neutral
    :class:`~afsmc_jax.core.realism.Realism` to carry the sampled values."""
    setup, sc = cfgmod.build_run(spec.base)
    setup = dataclasses.replace(setup, save_every=0)
    rt = {f"{p.section}.{p.field}" for p in _realism_targets(spec)}
    if rt:
        r = setup.realism
        r = dataclasses.replace(
            r,
            saturate=r.saturate or "actuator.u_max" in rt,
            noise=r.noise or bool(rt & {"sensor.noise_z", "sensor.noise_zdot"}),
            payload=r.payload or "plant.payload_step" in rt,
        )
        setup = dataclasses.replace(setup, realism=r)
        if sc.realism is None:
            sc = sc._replace(realism=as_arrays(Realism(), sc.z0.dtype))
    return setup, sc


def _assign(arr: np.ndarray, v: np.ndarray, index: int | None) -> None:
    """Write the (B,) sampled values into a (B, ...) leaf: every entry of a sample, or entry ``index``."""
    if index is None:
        arr[...] = v.reshape(v.shape + (1,) * (arr.ndim - 1))
    else:
        arr[:, index] = v


def _batched(x, B: int) -> np.ndarray:
    """(B, *shape) float64 copy of a nominal leaf."""
    x = np.asarray(x, np.float64)
    return np.broadcast_to(x, (B, *x.shape)).copy()


def scenario_batch(spec: SweepSpec, values: dict[str, np.ndarray]):
    """(SimSetup, Scenario) for the samples in ``values`` (from :func:`draw`): every Scenario leaf gets a leading
    batch axis; the nominal config fills what is not sampled. Leaves have the config's dtype (sim.x64)."""
    setup, sc = nominal(spec)
    dtype = sc.z0.dtype
    B = len(next(iter(values.values()))) if values else 1
    leaves = {
        # per-mode zeta (4,) stays (B, 4); a sampled plant.zeta[j] makes a scalar one per mode
        "plant": {k: _batched(getattr(sc.plant, k), B) for k in _PLANT},
        "model": {k: _batched(getattr(sc.model, k), B) for k in _PLANT},
        "estimate": {k: np.full(B, float(getattr(sc.estimate, k))) for k in _ESTIMATE},
        "gains": {
            k: np.broadcast_to(
                np.asarray(getattr(sc.gains, k), np.float64), (B, *np.shape(getattr(sc.gains, k)))
            ).copy()
            for k in (*_GAIN_VECTORS, "centers", "widths")
        },
        "z0": np.broadcast_to(np.asarray(sc.z0, np.float64), (B, N_DOF)).copy(),
        "zdot0": np.broadcast_to(np.asarray(sc.zdot0, np.float64), (B, N_DOF)).copy(),
    }
    # shared gains first, so that gains.lam[i] overrides gains.lam on axis i whatever the declaration order
    realism = None
    if sc.realism is not None:
        realism = jax.tree_util.tree_map(lambda x: _batched(x, B), sc.realism)
        # the noise / wind stream of a sample is its index: its noise does not depend on the chunking
        idx = np.asarray(values[INDEX], np.int64) if INDEX in values else np.arange(B)
        realism = dataclasses.replace(realism, sensor=dataclasses.replace(realism.sensor, stream=idx.astype(np.int32)))
    for p in sorted(spec.params, key=lambda q: q.index is not None):
        v = np.asarray(values[p.target], np.float64)
        if _is_realism(p):
            path = _REALISM[f"{p.section}.{p.field}"][0]
            holder = realism
            for part in path[:-1]:
                holder = getattr(holder, part)
            _assign(getattr(holder, path[-1]), v, p.index)
        elif p.section == "plant":
            for which in ("plant", "model"):
                if p.feed not in (which, "both"):
                    continue
                arr = leaves[which][p.field]
                if p.index is not None and arr.ndim == 1:  # one mode of a scalar zeta: one value per mode
                    arr = leaves[which][p.field] = np.repeat(arr[:, None], _N_MODES, axis=1)
                _assign(arr, v, p.index)
        elif p.section == "estimate":
            leaves["estimate"][p.field] = v.copy()
        elif p.section == "gains":
            arr = leaves["gains"][p.field]
            if p.index is None:
                arr[...] = v.reshape((B,) + (1,) * (arr.ndim - 1))
            else:
                arr[:, p.index] = v[:, None] if arr.ndim == 3 else v
        else:
            leaves[p.field][:, p.index] = v
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    scenario = sc._replace(
        plant=BoomParams(**{k: cast(v) for k, v in leaves["plant"].items()}),
        model=BoomParams(**{k: cast(v) for k, v in leaves["model"].items()}),
        estimate=Estimate(**{k: cast(v) for k, v in leaves["estimate"].items()}),
        gains=Gains(**{k: cast(v) for k, v in leaves["gains"].items()}),
        z0=cast(leaves["z0"]),
        zdot0=cast(leaves["zdot0"]),
        realism=None if realism is None else as_arrays(realism, dtype),
    )
    return setup, scenario
