"""A sweep config -> a validated :class:`SweepSpec`.

A sweep config is an ``afsmc simulate`` config (sections ``[plant] [controller] [sim] [initial]``: the nominal
scenario) plus ``[sweep]`` (name, n, seed, design, ...) and one ``[sample."<target>"]`` table per sampled
scalar (see ``docs/sweep.md`` and ``configs/sweeps/example.toml``; the targets:
:mod:`afsmc_jax.studies.sampling.targets`).

Distributions (``dist``): fixed (value), uniform (low, high), normal (mean, sigma[, low, high]), log-uniform
(low, high), log-normal (median, sigma of ln x[, low, high]), choice (values[, weights]) and grid (values, or
low, high, num[, log]): the grid axes form a full factorial of G cells, and sample i sits in cell i mod G.
``sweep.design = "lhs"`` turns the random axes into a Latin hypercube over the declared n. The designs of a global
sensitivity analysis (:mod:`afsmc_jax.studies.sensitivity`) take the d random axes as its factors and read
``sweep.n`` as their base size: ``"sobol"`` is Saltelli's scheme on a scrambled Sobol' sequence, N (d + 2)
samples, or N (2 d + 2) with ``sweep.second_order = true`` (N a power of 2); ``"morris"`` is N trajectories of
d + 1 points on a grid of ``sweep.levels`` levels, N (d + 1) samples, its factors' distributions bounded (the grid
includes the ends of their probability range). Grid axes do not combine with either design.

Every check on the config is made in :func:`parse_sweep`, before any compute: a distribution whose support
leaves the physical range of its target (a normal on a mass, a uniform reaching 0 on a stiffness) is an error.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import re
from typing import Any

import numpy as np

from afsmc_jax import config as cfgmod
from afsmc_jax.config import merge_tomls, schema
from afsmc_jax.config.checks import ConfigError, check_keys, did_you_mean, integer, number
from afsmc_jax.studies.sampling.targets import LOWER_BOUNDS, PLANT_FIELDS, is_realism, parse_target

DISTS = ("fixed", "uniform", "normal", "log-uniform", "log-normal", "choice", "grid")
DESIGNS = ("random", "lhs", "sobol", "morris")
SA_DESIGNS = ("sobol", "morris")  # designs of a sensitivity analysis: sweep.n is their base size
FEEDS = ("plant", "model", "both")
CLASSIFY = ("rerun", "none")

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
    "second_order": False,  # design = "sobol": also the cross samples of the second-order indices S2
    "levels": 4,  # design = "morris": grid levels p of each factor (even)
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
    ``options``: the normalised [sweep] table; ``raw``: JSON form of everything that defines the samples.
    ``n`` is the number of samples; with design "sobol" / "morris" it is ``options["n_samples"]``, computed from
    the base size ``options["n"]`` (= ``sweep.n``) and the number of :attr:`factors`."""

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
    def factors(self) -> tuple[ParamSpec, ...]:
        """The random axes in declaration order: the factors of a sensitivity design (fixed and grid ones are not)."""
        return tuple(p for p in self.params if p.random)

    @property
    def grid_axes(self) -> tuple[ParamSpec, ...]:
        return tuple(p for p in self.params if p.dist == "grid")

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(p.values) for p in self.grid_axes)


# --------------------------------------------------------------------------------------------------
# parsing and validation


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
    if name in LOWER_BOUNDS:
        bound, allow_equal = LOWER_BOUNDS[name]
        bad = lo < bound or (lo == bound and attained and not allow_equal)
        if bad:
            rel = ">=" if allow_equal else ">"
            what = f"a {p.dist} distribution" + (" (unbounded below)" if lo == -math.inf else f" reaching {lo:g}")
            raise ConfigError(
                key, f"{key}: {p.target} must be {rel} {bound:g}, but {what} can give non-physical values"
            )
    if is_realism(p):
        _check_realism(key, p, base, lo, hi)
    elif p.section == "initial":
        limit = base["sim"]["max_deflection"] if (p.field == "z0" and p.index >= 2) else None
        if p.field == "zdot0":
            limit = base["sim"]["max_rate"]
        if limit is not None and (lo < -limit or hi > limit):
            bound = "sim.max_deflection" if p.field == "z0" else "sim.max_rate"
            raise ConfigError(
                key,
                f"{key}: {p.target} must stay within +-{bound} = {limit:g}, "
                f"but the distribution spans [{lo:g}, {hi:g}]",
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
    section, field, index = parse_target(key, name, base)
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
    if section == "plant" and field in PLANT_FIELDS:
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
    if not isinstance(o["second_order"], bool):
        raise ConfigError("sweep.second_order", f"sweep.second_order must be true or false, got {o['second_order']!r}")
    if o["second_order"] and o["design"] != "sobol":
        raise ConfigError(
            "sweep.second_order",
            f'sweep.second_order applies to design = "sobol" only (the design is {o["design"]!r})',
        )
    o["levels"] = integer("sweep.levels", o["levels"], 2)
    if o["levels"] % 2:
        raise ConfigError(
            "sweep.levels",
            f"sweep.levels must be even (the Morris step p / (2 (p - 1)) pairs the levels), got {o['levels']}",
        )
    if "levels" in table and o["design"] != "morris":
        raise ConfigError(
            "sweep.levels", f'sweep.levels applies to design = "morris" only (the design is {o["design"]!r})'
        )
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
    if opts["design"] in SA_DESIGNS:
        _sa_size(opts, params, grid)
    elif opts["n"] is None:
        if not grid:
            raise ConfigError("sweep.n", "sweep.n is missing (number of samples)")
        opts["n"] = G
    if opts["n"] % G:
        raise ConfigError(
            "sweep.n",
            f"sweep.n must be a multiple of the grid size {G} "
            f"(= {' x '.join(str(len(p.values)) for p in grid)}), got {opts['n']}",
        )
    n = opts["n_samples"] if opts["design"] in SA_DESIGNS else opts["n"]
    for i in opts["save_trajectories"]["indices"]:
        if i >= n:
            raise ConfigError(
                "sweep.save_trajectories.indices",
                f"sweep.save_trajectories.indices: {i} is not a sample index (n = {n})",
            )
    # sweep.n is the base size of a sensitivity design; its own keys join the hash only there, so the hashes of
    # random and lhs sweeps (and their resumable directories) stay what they were
    extra = {"sobol": ("second_order",), "morris": ("levels",)}.get(opts["design"], ())
    raw = {
        "base": base,
        "sweep": {k: opts[k] for k in ("name", "n", "seed", "design", "classify", "refine", *extra)},
        "sample": {p.target: _param_json(p) for p in params},
    }
    return SweepSpec(opts["name"], n, opts["seed"], opts["design"], opts["chunk_size"], base, params, opts, raw)


def _sa_size(opts: dict, params: tuple[ParamSpec, ...], grid: list[ParamSpec]) -> None:
    """Check a Sobol' / Morris design and set ``opts["n_samples"]``, its number of samples, from the base size."""
    design = opts["design"]
    if grid:
        raise ConfigError(
            f'sample."{grid[0].target}".dist',
            f'sample."{grid[0].target}".dist: grid axes do not combine with sweep.design = "{design}" (its samples '
            "follow the design's own structure); give the axis a distribution, or run one sweep per grid value",
        )
    d = sum(p.random for p in params)
    if d == 0:
        raise ConfigError(
            "sweep.design",
            f'sweep.design = "{design}" needs at least one random [sample."<target>"] axis (its factors; fixed '
            "ones are not)",
        )
    if design == "morris":
        for p in params:
            lo, hi, _ = _support(p)
            if p.random and not (math.isfinite(lo) and math.isfinite(hi)):
                raise ConfigError(
                    f'sample."{p.target}".dist',
                    f'sample."{p.target}".dist: design = "morris" needs a bounded distribution (its grid includes the '
                    f"ends of the probability range, the inverse CDF at 0 and 1), but this {p.dist} spans "
                    f"[{lo:g}, {hi:g}]; give it low and high",
                )
    if design == "sobol" and opts["second_order"] and d < 2:
        raise ConfigError("sweep.second_order", "sweep.second_order needs at least two random axes (factors)")
    if design == "sobol":
        try:
            import scipy.stats.qmc  # noqa: F401
        except ImportError:
            raise ConfigError(
                "sweep.design",
                'sweep.design = "sobol" needs scipy (pip install "afsmc_jax[sensitivity]")',
            ) from None
    what = "base sample size N" if design == "sobol" else "number of trajectories r"
    if opts["n"] is None:
        raise ConfigError("sweep.n", f'sweep.n is missing (the {what} of design = "{design}")')
    N = opts["n"]
    if design == "sobol":
        if N & (N - 1):
            lo = 1 << (N.bit_length() - 1)
            raise ConfigError(
                "sweep.n",
                f'sweep.n must be a power of 2 for design = "sobol" (the base size N; the Sobol\' sequence is '
                f"balanced on powers of 2), got {N}; try {lo} or {2 * lo}",
            )
        if N > 2**30:
            raise ConfigError("sweep.n", f'sweep.n must be <= 2**30 for design = "sobol", got {N}')
        opts["n_samples"] = N * (2 * d + 2 if opts["second_order"] else d + 2)
    else:
        opts["n_samples"] = N * (d + 1)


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
    return parse_sweep(merge_tomls(path), sets)


def config_hash(spec: SweepSpec) -> str:
    """sha256 of what defines the samples and their results (not chunk size, plots or trajectories)."""
    text = json.dumps(spec.raw, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
