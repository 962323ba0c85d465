"""The margin k* = sup {k : every specification holds over the k-box}, bracketed k_lo <= k* <= k_hi.

**The k-box.** Each dimension of the worst-case box (:func:`afsmc_jax.studies.worstcase.box_of`: uniform and grid
ranges, the ``worstcase.coverage`` quantile range of a normal law) has a centre c and a half-range h in its scale
(ln x for a log-scaled factor). The k-box spans c +- k h on every dimension at once, so k = 1 is the configured box
and k = 0 its centre, the nominal point. A value below the target's physical lower bound (a_B >= 0, a_D > 0, a
mass > 0: studies/sampling/targets.py) is clipped to it.

**Upper bound.** Any violating point x found lies in the k-box of its own radius r(x) = max_j |y_j - c_j| / h_j
(y in the dimension's scale), so k* <= r(x): k_hi is the least radius of a violation found, by the corners of the
k-box, ``margin.samples`` uniform points of it, and (for the specifications whose metric has a gradient) projected
gradient ascent of the metric from Latin-hypercube starts (studies/worstcase/ascent.py). A violation counts only if
it holds again at dt / ``margin.dt_check`` (the others are reported as numerical, and do not bound k*).

**Lower bound.** k_lo is the largest k searched below k_hi whose search found no violation. It then gets its
statement: ``margin.certificate`` independent uniform points of the k_lo-box; none violating bounds the probability
that a uniform point of that box violates by ln(1 / beta) / N at confidence 1 - beta (a violation among them
lowers k_hi and the bisection goes on). That is a statement about the volume of the violating set, not a proof that
the box holds everywhere.

**Search.** Expansion k = 1, 2, 4, ... up to ``margin.k_max``, then bisection until k_hi - k_lo <= tolerance k_hi.
Every forward run is a batch of ``margin.samples`` points (a smaller one is padded), so the whole search compiles
one forward function per dt and one gradient per specification, whatever k (k is an argument, not a constant).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import gradients
from afsmc_jax.core.batch import simulate_batch_last, to_batch_first, to_batch_last
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.core.simulate import run
from afsmc_jax.core.solution import STATUS_NAMES, column_verdicts
from afsmc_jax.studies.margin.spec import STABLE, MarginSpec, metric_names
from afsmc_jax.studies.sampling.targets import LOWER_BOUNDS
from afsmc_jax.studies.worstcase.ascent import ascend, lhs_starts
from afsmc_jax.studies.worstcase.embed import scenario_at
from afsmc_jax.studies.worstcase.objective import WorstObjective, columns, evaluate
from afsmc_jax.studies.worstcase.search import corners, problem


class KBox(NamedTuple):
    """The k-box's arrays (a pytree: an argument of the compiled functions). c, h (d,): centre and half-range in
    each dimension's scale; log (d,) bool; lower (d,): the physical lower bound (-inf: none)."""

    c: Any
    h: Any
    log: Any
    lower: Any


def kbox_of(ms: MarginSpec) -> KBox:
    c, h, log, lower = [], [], [], []
    for d in ms.box.dims:
        lo, hi = (math.log(d.lo), math.log(d.hi)) if d.log else (d.lo, d.hi)
        c.append(0.5 * (lo + hi))
        h.append(0.5 * (hi - lo))
        log.append(d.log)
        base = d.target.split("[")[0]
        bound = LOWER_BOUNDS.get(base)
        if d.log or bound is None:
            lower.append(-math.inf)
        else:
            b, inclusive = bound
            lower.append(b if inclusive else b + 1e-6 * (hi - lo))
    return KBox(*(np.asarray(v, np.float64) for v in (c, h)), np.asarray(log), np.asarray(lower, np.float64))


def physical(kb: KBox, k, u):
    """x (..., d) of unit-cube points u (..., d) of the k-box (jnp; differentiable in u and k)."""
    c, h = jnp.asarray(kb.c), jnp.asarray(kb.h)
    y = c + k * h * (2.0 * jnp.asarray(u) - 1.0)
    return jnp.where(jnp.asarray(kb.log), jnp.exp(jnp.where(jnp.asarray(kb.log), y, 0.0)), jnp.maximum(y, kb.lower))


def radius(kb: KBox, x) -> np.ndarray:
    """(n,) the least k whose k-box holds each physical point x (n, d)."""
    x = np.asarray(x, np.float64)
    y = np.where(kb.log, np.log(np.where(kb.log, x, 1.0)), x)
    return np.max(np.abs(y - kb.c) / kb.h, axis=-1)


# --------------------------------------------------------------------------------------------------
# what a point's run says of each specification


def violations(ms: MarginSpec, cols: dict, status, t_end: float, window: float) -> np.ndarray:
    """(n_conditions, n) bool: which specification each run violates (a failed run violates every one)."""
    status = np.asarray(status)
    failed = status != 0
    out = []
    for cond in ms.conditions:
        if cond.metric == STABLE:
            growing, unsettled = column_verdicts(status, cols, t_end, window)
            out.append(failed | growing | unsettled)
        else:
            out.append(failed | ~cond.holds(cols[cond.metric]))
    return np.asarray(out)


def stability_measure(cols: dict) -> np.ndarray:
    """The value the degradation curve of "stable" plots: the deflections' growth rate over the fit window."""
    return np.asarray(cols["growth_rate_q"], np.float64)


def _merge(a: dict, b: dict) -> dict:
    """Two results of :class:`Evaluator` as one (their points in order)."""
    return {
        "violated": np.concatenate([a["violated"], b["violated"]], axis=1),
        "status": [*a["status"], *b["status"]],
        "status_code": np.concatenate([a["status_code"], b["status_code"]]),
        "t_fail": np.concatenate([a["t_fail"], b["t_fail"]]),
        "columns": {k: np.concatenate([a["columns"][k], b["columns"][k]]) for k in a["columns"]},
    }


class Evaluator:
    """Plain forward runs of batches of exactly ``batch`` points (smaller ones padded with their first point), at
    dt and at dt / dt_check: one compiled function each. Counts the points it ran."""

    def __init__(self, ms: MarginSpec, pb, batch: int):
        self.ms, self.smap, self.batch = ms, pb.smap, batch
        base = dataclasses.replace(pb.setup, checkpoint=0, save_every=0, reverse=False)
        f = ms.options["dt_check"]
        self.setups = {1: base, f: dataclasses.replace(base, dt=base.dt / f, n_steps=base.n_steps * f)}
        self.t_end = base.n_steps * base.dt
        self.window = float(ms.worst.sweep.base["sim"]["residual_window"])
        self.simulated = {1: 0, f: 0}

    def __call__(self, x, fine: bool = False) -> dict:
        """{"violated" (n_cond, n), "status" (n,) names, "t_fail", "columns" {name: (n,)}} of points x (n, d)."""
        x = np.asarray(x, np.float64)
        n = len(x)
        parts = []
        for i in range(0, max(n, 1), self.batch):
            xb = x[i : i + self.batch]
            m = len(xb)
            if m < self.batch:
                xb = np.concatenate([xb, np.repeat(xb[:1], self.batch - m, axis=0)])
            parts.append((self._run(xb, fine), m))
        cols = {k: np.concatenate([p[k][:m] for p, m in parts]) for k in parts[0][0]}
        status = cols.pop("__status").astype(int)
        t_fail = cols.pop("__t_fail")
        return {
            "violated": violations(self.ms, cols, status, self.t_end, self.window),
            "status": [STATUS_NAMES[int(s)] for s in status],
            "status_code": status,
            "t_fail": t_fail,
            "columns": cols,
        }

    def _run(self, xb, fine: bool) -> dict:
        f = self.ms.options["dt_check"] if fine else 1
        setup = self.setups[f]
        sc = to_batch_last(scenario_at(self.smap, jnp.asarray(xb)))
        sol = jax.device_get(simulate_batch_last(setup, sc))
        self.simulated[f] += len(xb)
        cols = metric_columns(to_batch_first(sol.metrics), setup.dt, setup.transient)
        cols["__status"] = np.asarray(sol.status)
        cols["__t_fail"] = np.asarray(sol.t_fail, np.float64)
        return cols


# --------------------------------------------------------------------------------------------------
# the gradient worst case of one specification at a given k


def ascent_objective(cond, names) -> WorstObjective | None:
    """What the ascent climbs for one specification: its metric; for "stable", the peak deflections over the fit
    window (a growing or oscillating loop has them large); None where nothing has a gradient."""
    if cond.metric == STABLE:
        terms = tuple(n for n in columns() if n.startswith("max_q_end_") and n in names)
        return WorstObjective(terms, (1.0,) * len(terms), (1.0,) * len(terms), penalty=1.0) if terms else None
    if not cond.gradient:
        return None
    return WorstObjective((cond.metric,), (1.0,), (1.0,), penalty=10.0 * max(abs(cond.bound), 1e-300))


def _loss(setup, obj, kb, k, u, smap):
    sc = to_batch_last(scenario_at(smap, physical(kb, k, u)))
    ev = evaluate(obj, run(setup, sc), setup.dt, setup.n_steps * setup.dt)
    return ev["J"], ev


@functools.partial(jax.jit, static_argnums=(0, 1))
def _vg_forward(setup, obj, kb, k, u, smap):
    (J, ev), g = gradients.per_sample_value_and_grad(
        lambda s, v: _loss(s, obj, kb, k, v, smap), setup, u, mode="forward"
    )
    return J, ev, g


@functools.partial(jax.jit, static_argnums=(0, 1))
def _vg_reverse(setup, obj, kb, k, u, smap):
    (J, ev), g = gradients.per_sample_value_and_grad(
        lambda s, v: _loss(s, obj, kb, k, v, smap), setup, u, mode="reverse"
    )
    return J, ev, g


def ascend_at(ms: MarginSpec, pb, obj: WorstObjective, kb: KBox, k: float, seed: int) -> np.ndarray:
    """(S, d) physical best points of a gradient ascent of ``obj`` over the k-box."""
    o = ms.options
    vg = _vg_forward if pb.mode == "forward" else _vg_reverse
    kj = jnp.asarray(k, jnp.float64)

    def f(u):
        J, ev, g = vg(pb.setup, obj, kb, kj, jnp.asarray(u, jnp.float64), pb.smap)
        return J, {"ok": ev["ok"]}, g

    u0 = lhs_starts(seed, ms.box.names, o["starts"])
    asc = ascend(f, u0, ms.worst.options["optimizer"], o["iterations"], label="afsmc margin")
    x = np.asarray(physical(kb, k, asc.best_u))
    # a start whose every evaluation was non-finite keeps no best point (nan): it is no point of the box
    return x[np.all(np.isfinite(x), axis=1)]


# --------------------------------------------------------------------------------------------------
# one k, and the bracket


@dataclasses.dataclass
class Probe:
    """What the search at one k found. points: how many were run at dt; worst: per specification, the largest
    value of its metric found in the k-box, among the runs that did not fail, over every point the whole search ran
    whose radius is at most k, whichever k it was drawn at (the degradation curve; nan if none: see
    :func:`worst_within`); failed: runs that failed; violation: the confirmed violating point of least radius (a
    dict) or None; unconfirmed: violations at dt that held at dt / dt_check."""

    k: float
    kind: str  # "search" | "certificate" | "nominal"
    points: int
    worst: dict
    failed: int
    violation: dict | None
    unconfirmed: int
    wall_s: float


def worst_within(radii: np.ndarray, values: np.ndarray, k: float) -> float:
    """The largest finite value among the points of radius <= k (nan if there is none): the worst found in the
    k-box. A point lies in every box of scale at least its radius, so over the points of a whole search this is
    non-decreasing in k, as the true worst case is; the worst of one k's own points alone need not be (a larger k
    draws other uniform points and ascent starts). The radius is compared with a relative slack of 1e-12 (a corner
    of the k-box has radius k up to rounding)."""
    radii, values = np.asarray(radii, np.float64), np.asarray(values, np.float64)
    v = values[(radii <= k * (1 + 1e-12)) & np.isfinite(values)]
    return float(v.max()) if v.size else math.nan


class Search:
    def __init__(self, ms: MarginSpec, progress=sys.stderr):
        self.ms, self.progress = ms, progress
        self.pb = problem(ms.worst, scales=[1.0] * len(ms.worst.objective.terms))
        self.kb = kbox_of(ms)
        self.ev = Evaluator(ms, self.pb, ms.options["samples"])
        names = set(self._names())
        self.objectives = [ascent_objective(c, names) if ms.options["gradient"] else None for c in ms.conditions]
        self.gradients = 0
        self.probes: list[Probe] = []
        self._seen: list[tuple[np.ndarray, dict]] = []  # per probe: its points' radii and metric values (nan: failed)
        self.rng = np.random.default_rng(ms.options["seed"])

    def _names(self):
        base = self.ms.worst.sweep.base
        return metric_names(int(base["plant"]["modes"]), int(base["controller"]["modes"]))

    def say(self, msg: str) -> None:
        if self.progress is not None:
            print(f"afsmc margin: {msg}", file=self.progress, flush=True)

    def _record(self, k, kind, x, res, t0) -> Probe:
        x = np.asarray(x)
        viol = res["violated"].any(axis=0)
        ok = res["status_code"] == 0
        seen = {}
        for cond in self.ms.conditions:
            v = stability_measure(res["columns"]) if cond.metric == STABLE else res["columns"][cond.metric]
            seen[cond.text] = np.where(ok, v, np.nan)
        finite = np.all(np.isfinite(x), axis=1)
        r_all = np.full(len(x), np.inf)
        r_all[finite] = radius(self.kb, x[finite])
        self._seen.append((r_all, seen))
        violation, unconfirmed = None, 0
        if viol.any():
            idx = np.nonzero(viol)[0]
            idx = idx[np.all(np.isfinite(x[idx]), axis=1)]  # only points of the box bound k* (never a nan)
        if viol.any() and idx.size:
            r = r_all[idx]  # idx holds finite points only, as r_all's radii
            order = idx[np.argsort(r, kind="stable")][: self.ev.batch]
            fine = self.ev(x[order], fine=True)
            held = fine["violated"].any(axis=0)
            unconfirmed = int((~held).sum())
            if held.any():
                j = int(np.nonzero(held)[0][0])
                i = int(order[j])
                violation = {
                    "radius": float(r_all[i]),
                    "point": {n: float(v) for n, v in zip(self.ms.box.names, x[i], strict=True)},
                    "unit": {n: float(v) for n, v in zip(self.ms.box.names, self._unit(x[i]), strict=True)},
                    "violates": [c.text for c, b in zip(self.ms.conditions, res["violated"][:, i], strict=True) if b],
                    "violates_fine": [
                        c.text for c, b in zip(self.ms.conditions, fine["violated"][:, j], strict=True) if b
                    ],
                    "status": res["status"][i],
                    "status_fine": fine["status"][j],
                    "t_fail": float(res["t_fail"][i]),
                    "values": self._values(res, i),
                    "values_fine": self._values(fine, j),
                }
        p = Probe(float(k), kind, len(x), {}, int((~ok).sum()), violation, unconfirmed, time.perf_counter() - t0)
        self.probes.append(p)
        self._update_worst()
        return p

    def _update_worst(self) -> None:
        """Every probe's worst values over every point run so far (a later k's points may lie in an earlier box)."""
        r = np.concatenate([rs for rs, _ in self._seen])
        for cond in self.ms.conditions:
            v = np.concatenate([vs[cond.text] for _, vs in self._seen])
            for p in self.probes:
                p.worst[cond.text] = worst_within(r, v, p.k)

    def _values(self, res, i) -> dict:
        """The specifications' metrics of run i; None for a run that failed (its reductions stop at the failure,
        so they are no value of the metric)."""
        out = {}
        failed = int(res["status_code"][i]) != 0
        for c in self.ms.conditions:
            name = "growth_rate_q" if c.metric == STABLE else c.metric
            v = float(res["columns"][name][i])
            out[name] = None if failed or not math.isfinite(v) else v
        return out

    def _unit(self, x):
        """Where x sits in its own radius's box, per dimension: -1 .. 1 (an edge of that box at +-1)."""
        y = np.where(self.kb.log, np.log(np.where(self.kb.log, x, 1.0)), x)
        r = max(float(radius(self.kb, x[None])[0]), 1e-300)
        return (y - self.kb.c) / (self.kb.h * r)

    def nominal(self) -> Probe:
        t0 = time.perf_counter()
        x = np.asarray(physical(self.kb, 0.0, np.full((1, self.ms.box.size), 0.5)))
        return self._record(0.0, "nominal", x, self.ev(x), t0)

    def probe(self, k: float) -> Probe:
        """Corners, uniform points and (where a specification has a gradient) the ascent, at one k; stops at the
        first stage that finds a confirmed violation."""
        t0 = time.perf_counter()
        d = self.ms.box.size
        uc, _ = corners(d, seed=self.ms.options["seed"])
        um = self.rng.uniform(size=(self.ms.options["samples"], d))
        x = np.asarray(physical(self.kb, k, np.concatenate([uc, um])))
        res = self.ev(x)
        p = self._record(k, "search", x, res, t0)
        if p.violation is None:
            for i, obj in enumerate(self.objectives):
                if obj is None:
                    continue
                xa = ascend_at(self.ms, self.pb, obj, self.kb, k, self.ms.options["seed"] + i)
                self.gradients += xa.shape[0] * (self.ms.options["iterations"] + 1)
                self.probes.pop()
                self._seen.pop()
                x, res = np.concatenate([x, xa]), _merge(res, self.ev(xa))
                p = self._record(k, "search", x, res, t0)
                if p.violation is not None:
                    break
        self.say(
            f"k = {k:.6g}: {len(x)} points, "
            + ("no violation" if p.violation is None else f"violation at radius {p.violation['radius']:.6g}")
            + (f" ({p.unconfirmed} not confirmed at dt / {self.ms.options['dt_check']})" if p.unconfirmed else "")
        )
        return p

    def certificate(self, k: float) -> Probe:
        t0 = time.perf_counter()
        u = np.random.default_rng([self.ms.options["seed"], 1]).uniform(
            size=(self.ms.options["certificate"], self.ms.box.size)
        )
        x = np.asarray(physical(self.kb, k, u))
        p = self._record(k, "certificate", x, self.ev(x), t0)
        self.say(
            f"certificate at k = {k:.6g}: {len(x)} uniform points, "
            + ("none violates" if p.violation is None else f"a violation at radius {p.violation['radius']:.6g}")
        )
        return p


class Margin(NamedTuple):
    k_lo: float
    k_hi: float | None  # None: no violation up to k_max
    nominal_violated: bool
    violation: dict | None  # the critical point (least radius confirmed)
    certificate: dict | None
    probes: list
    budget: dict


def find_margin(ms: MarginSpec, progress=sys.stderr) -> Margin:
    """Bracket k* (see module doc)."""
    t0 = time.perf_counter()
    s = Search(ms, progress)
    o = ms.options
    nom = s.nominal()
    if nom.violation is not None:
        s.say("the specification is violated at the nominal point: the margin is 0")
        return Margin(0.0, 0.0, True, nom.violation, None, s.probes, _budget(s, t0))
    hi, crit = None, None

    def lo_below(hi):
        clean = [p.k for p in s.probes if p.kind != "nominal" and p.violation is None and (hi is None or p.k < hi)]
        return max(clean, default=0.0)

    def take(p):
        nonlocal hi, crit
        if p.violation is not None and (hi is None or p.violation["radius"] < hi):
            hi, crit = p.violation["radius"], p.violation

    k = min(1.0, o["k_max"])
    while True:  # expansion: 1, 2, 4, ... k_max
        take(s.probe(k))
        if hi is not None or k >= o["k_max"]:
            break
        k = min(2.0 * k, o["k_max"])
    cert = None
    while True:
        while hi is not None and hi - lo_below(hi) > o["tolerance"] * hi:
            take(s.probe(0.5 * (lo_below(hi) + hi)))
        lo = lo_below(hi)
        if lo <= 0.0:
            break
        p = s.certificate(lo)
        if p.violation is None:
            n = o["certificate"]
            cert = {
                "k": lo,
                "samples": n,
                "beta": o["beta"],
                "violation_probability_bound": math.log(1.0 / o["beta"]) / n,
                "statement": (
                    f"{n} independent uniform points of the k = {lo:.6g} box, none violating: the probability that a "
                    f"uniform point of that box violates is below {math.log(1.0 / o['beta']) / n:.3g} at "
                    f"confidence {1 - o['beta']:.3g}. Not a proof that no point of the box violates."
                ),
            }
            break
        before = hi
        take(p)
        if hi == before:  # pragma: no cover - a certificate point lies in the k_lo-box, so its radius is below hi
            raise AssertionError("a violation of the certificate did not lower k_hi")
    return Margin(lo_below(hi), hi, False, crit, cert, s.probes, _budget(s, t0))


def _budget(s: Search, t0: float) -> dict:
    f = s.ms.options["dt_check"]
    return {
        "forward_points": s.ev.simulated[1],
        "forward_points_fine": s.ev.simulated[f],
        "gradient_points": s.gradients,
        "probes": len(s.probes),
        "wall_s": time.perf_counter() - t0,
    }
