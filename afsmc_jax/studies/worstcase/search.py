"""The worst case of the boom over the box: J and its gradient through the simulation, the ascent, and the check
of the worst points by plain forward runs at dt and dt / dt_check.

The API, in the order a caller uses it (``afsmc worstcase`` does exactly this; a min-max tuner would call
:func:`find_worst` at its current gains every few iterations and add :func:`scenario` of the points found to its
training batch)::

    ws = load_worstcase("configs/worstcase.toml")
    pb = problem(ws)                           # setup, box, ScenarioMap, objective with its scales
    res = find_worst(pb, gains=None, ...)      # gains: a Gains of one sample to search at instead of the config's
    res.x                                      # (k, d) the distinct worst points, physical units, worst first
    sc = scenario(pb, res.x, gains)            # their batch-first Scenario

Gradient: ``mode = "forward"``: one jvp per box dimension, all starts in one batched pass (start i's J depends on
start i's point only, so the tangent "move coordinate j of every start" gives column j of every start's gradient;
d tangents instead of jacfwd's S d); ``mode = "reverse"``: ``value_and_grad`` of the sum over starts through the
checkpointed scan (``SimSetup.checkpoint``). Both through :func:`afsmc_jax.run`, the one loop.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.core import gradients
from afsmc_jax.core.batch import simulate_batch_last, to_batch_first, to_batch_last
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.core.simulate import SimSetup, checkpoint_for, run
from afsmc_jax.core.solution import STATUS_NAMES
from afsmc_jax.studies.sampling import nominal
from afsmc_jax.studies.worstcase.ascent import Ascent, ascend, distinct_best, lhs_starts
from afsmc_jax.studies.worstcase.box import Box
from afsmc_jax.studies.worstcase.embed import ScenarioMap, check_gains, scenario_at, scenario_map
from afsmc_jax.studies.worstcase.objective import WorstObjective, evaluate, with_scales


class Problem(NamedTuple):
    """What the search needs. setup: the ascent's SimSetup (metrics only; checkpointed in reverse mode); box;
    objective (scales filled); mode: "forward" | "reverse"; smap: the ScenarioMap (arrays); options: the
    [worstcase] table."""

    setup: SimSetup
    box: Box
    objective: WorstObjective
    mode: str
    smap: ScenarioMap
    options: dict

    @property
    def t_final(self) -> float:
        return self.setup.n_steps * self.setup.dt


def _plain(setup: SimSetup, dt_factor: int = 1) -> SimSetup:
    """The setup of a plain forward run (no checkpointing), at dt / dt_factor over the same time."""
    return dataclasses.replace(
        setup, checkpoint=0, save_every=0, dt=setup.dt / dt_factor, n_steps=setup.n_steps * dt_factor
    )


def scenario(pb: Problem, x, gains=None):
    """Batch-first Scenario (k, ...) at physical points x (k, d); ``gains``: see :func:`embed.scenario_at`."""
    if gains is not None:
        check_gains(pb.smap)
    return scenario_at(pb.smap, jnp.asarray(x, jnp.float64), gains)


def problem(ws, scales=None) -> Problem:
    """The Problem of a :class:`~afsmc_jax.studies.worstcase.spec.WorstCaseSpec`. The objective's scales: ``scales``
    if given (a tuner keeps them fixed across gains), else the spec's, else ("nominal") the terms' values at the
    nominal config, from one plain forward run; a nominal run that fails or a term that is 0 there is a ConfigError
    on worstcase.scales."""
    setup, smap = scenario_map(ws.sweep, ws.box)
    ck = ws.options["checkpoint"]
    if ws.mode == "reverse" and ck != "off":
        if ck == "auto":  # every step rematerialised if the starts' stored steps fit, else sqrt(n) nested blocks
            ck = checkpoint_for(setup, nominal(ws.sweep)[1], samples=ws.options["starts"])
        setup = dataclasses.replace(setup, checkpoint=ck)
    obj = ws.objective
    pb = Problem(setup, ws.box, obj, ws.mode, smap, ws.options)
    if scales is not None:
        return pb._replace(objective=with_scales(obj, scales))
    if obj.scales is not None:
        return pb
    ev = evaluate_scenario(pb._replace(objective=with_scales(obj, [1.0] * len(obj.terms))), nominal_scenario(ws))
    if not bool(ev["ok"][0]):
        raise ConfigError(
            "worstcase.scales",
            f'worstcase.scales = "nominal": the nominal config fails ({ev["status"][0]} at t = {ev["t_fail"][0]:g} s), '
            'so the terms cannot be normalised by it; give worstcase.scales as a table, or "none"',
        )
    vals = ev["values"][:, 0]
    for name, v in zip(obj.terms, vals, strict=True):
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(
                f"worstcase.scales.{name}",
                f'worstcase.scales = "nominal": {name} is {v:g} at the nominal config; give worstcase.scales as a '
                'table, or "none"',
            )
    return pb._replace(objective=with_scales(obj, vals))


def nominal_scenario(ws):
    """Batch-first Scenario (1, ...) of the nominal config (the sweep's nominal, not a point of the box)."""
    _, sc = nominal(ws.sweep)
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v)[None], sc)


# --------------------------------------------------------------------------------------------------
# J and its gradient at unit-cube points (compiled once per (setup, box, objective) and batch shape)


def _loss(setup, box, obj, u, smap, gains):
    sc = to_batch_last(scenario_at(smap, box.physical(u), gains))
    ev = evaluate(obj, run(setup, sc), setup.dt, setup.n_steps * setup.dt)
    return ev["J"], ev


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def value_and_grad_forward(setup, box, obj, u, smap, gains=None):
    """(J (S,), evaluation, dJ/du (S, d)) by forward mode (core/gradients: d jvps, one per box dimension, in one
    vmap)."""
    (J, ev), g = gradients.per_sample_value_and_grad(
        lambda s, v: _loss(s, box, obj, v, smap, gains), setup, u, mode="forward"
    )
    return J, ev, g


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def value_and_grad_reverse(setup, box, obj, u, smap, gains=None):
    """(J (S,), evaluation, dJ/du (S, d)) by reverse mode through the (checkpointed) scan (core/gradients: the fused
    step's own adjoint where the fused step runs)."""
    (J, ev), g = gradients.per_sample_value_and_grad(
        lambda s, v: _loss(s, box, obj, v, smap, gains), setup, u, mode="reverse"
    )
    return J, ev, g


def gradient_fn(pb: Problem, gains=None):
    """u (S, d) -> (J (S,), aux, dJ/du (S, d)): the ascent's view of the boom (aux: J_true, values, ok, t_fail)."""
    if gains is not None:
        check_gains(pb.smap)
    vg = value_and_grad_forward if pb.mode == "forward" else value_and_grad_reverse

    def f(u):
        J, ev, g = vg(pb.setup, pb.box, pb.objective, jnp.asarray(u, jnp.float64), pb.smap, gains)
        return J, {k: v for k, v in ev.items() if k != "J"}, g

    return f


# --------------------------------------------------------------------------------------------------
# plain forward runs


def evaluate_scenario(pb: Problem, sc, dt_factor: int = 1) -> dict:
    """A plain forward run (``simulate_batch_last``, no gradient, no checkpointing) of a batch-first Scenario at
    dt / dt_factor: {"J", "J_true", "values" (k, B), "ok", "t_fail", "status" (names), "columns" {name: (B,)}},
    NumPy."""
    setup = _plain(pb.setup, dt_factor)
    sol = simulate_batch_last(setup, to_batch_last(sc))
    ev = jax.device_get(evaluate(pb.objective, sol, setup.dt, setup.n_steps * setup.dt))
    out = {k: np.asarray(v) for k, v in ev.items()}
    out["status"] = [STATUS_NAMES[int(s)] for s in np.asarray(sol.status)]
    out["columns"] = metric_columns(to_batch_first(sol.metrics), setup.dt, setup.transient)
    return out


def evaluate_points(pb: Problem, x, gains=None, dt_factor: int = 1) -> dict:
    """:func:`evaluate_scenario` at physical points x (k, d)."""
    return evaluate_scenario(pb, scenario(pb, x, gains), dt_factor)


MAX_CORNER_DIMS = 10  # up to 2^10 = 1024 corners are all evaluated; beyond, a seeded sample of CORNER_SAMPLE
CORNER_SAMPLE = 1024


def corners(d: int, seed: int = 0, max_dims: int = MAX_CORNER_DIMS, sample: int = CORNER_SAMPLE):
    """(u (k, d) in {0, 1}^d, exhaustive): every corner of the unit cube for d <= max_dims, else ``sample`` distinct
    corners drawn uniformly with ``seed``."""
    if d <= max_dims:
        k = np.arange(2**d)
        return ((k[:, None] >> np.arange(d)[None, :]) & 1).astype(np.float64), True
    rng = np.random.default_rng(seed)
    u = np.unique(rng.integers(0, 2, size=(4 * sample, d)), axis=0)
    return u[rng.permutation(len(u))[:sample]].astype(np.float64), False


def is_corner(u, tol: float = 1e-3) -> np.ndarray:
    """(k,) whether each unit-cube point (k, d) lies on a corner (every coordinate within tol of 0 or 1)."""
    u = np.asarray(u, np.float64)
    return np.all((u <= tol) | (u >= 1 - tol), axis=-1)


def evaluate_corners(pb: Problem, gains=None, seed: int = 0, chunk: int = 256) -> dict:
    """J at the corners of the box (:func:`corners`) by plain forward runs at dt: the baseline the search must beat
    where the worst case sits on a corner. {"n", "exhaustive", "J" (k,), "u" (k, d), "worst": index}."""
    u, exhaustive = corners(pb.box.size, seed)
    x = np.asarray(pb.box.physical(jnp.asarray(u)))
    J = np.concatenate([evaluate_points(pb, x[i : i + chunk], gains)["J_true"] for i in range(0, len(x), chunk)])
    return {"n": len(u), "exhaustive": exhaustive, "J": J, "u": u, "x": x, "worst": int(np.nanargmax(J))}


# --------------------------------------------------------------------------------------------------
# the search


class WorstCase(NamedTuple):
    """The result of :func:`find_worst`. ascent: the whole history (:class:`~.ascent.Ascent`); picked: the starts
    whose best points are reported, worst first; u, x (k, d): those points (unit cube, physical); confirm,
    confirm_fine: :func:`evaluate_points` at them at dt and dt / dt_check; nominal: at the nominal config;
    simulations: points simulated by the ascent (starts x (iterations + 1)), each with its gradient."""

    ascent: Ascent
    picked: list
    u: np.ndarray
    x: np.ndarray
    confirm: dict
    confirm_fine: dict
    nominal: dict
    simulations: int
    timings: dict


def find_worst(
    pb: Problem,
    gains=None,
    *,
    starts: int | None = None,
    iterations: int | None = None,
    seed: int | None = None,
    report: int | None = None,
    progress=sys.stderr,
    nominal_sc=None,
    checkpoint=None,
) -> WorstCase:
    """Projected gradient ascent of J from Latin-hypercube starts (the options of ``pb`` unless given), then the
    distinct worst points rerun by plain forward simulation at dt and dt / dt_check. ``gains``: a Gains of one
    sample to search at (a tuner's current gains) instead of the config's. ``nominal_sc``: a batch-first Scenario
    of one sample to report beside the worst points (e.g. :func:`nominal_scenario`). ``checkpoint``: where the ascent
    saves its state and resumes from (:func:`afsmc_jax.studies.worstcase.ascent.ascend`)."""
    o = pb.options
    S = o["starts"] if starts is None else starts
    K = o["iterations"] if iterations is None else iterations
    seed = o["seed"] if seed is None else seed
    k = o["report"] if report is None else report
    u0 = lhs_starts(seed, pb.box.names, S)
    asc = ascend(gradient_fn(pb, gains), u0, o["optimizer"], K, progress=progress, checkpoint=checkpoint)
    failed_best = ~asc.aux["ok"][asc.best_iteration, np.arange(S)]
    picked = distinct_best(asc, k, o["distinct"], failed=failed_best)
    u = asc.best_u[picked]
    x = np.asarray(pb.box.physical(jnp.asarray(u)))
    t0 = time.perf_counter()
    confirm = evaluate_points(pb, x, gains)
    t1 = time.perf_counter()
    fine = evaluate_points(pb, x, gains, o["dt_check"])
    t2 = time.perf_counter()
    nom = None
    if nominal_sc is not None:
        if gains is not None:
            nominal_sc = nominal_sc._replace(gains=jax.tree_util.tree_map(lambda g: jnp.asarray(g)[None], gains))
        nom = evaluate_scenario(pb, nominal_sc)
    timings = {**asc.timings, "confirm_s": t1 - t0, "confirm_fine_s": t2 - t1}
    return WorstCase(asc, picked, u, x, confirm, fine, nom, S * (K + 1), timings)


def forward_cost(pb: Problem, u, gains=None, repeats: int = 3) -> float:
    """Median wall time [s] of one plain forward run of the batch u (S, d) (compiled first): the yardstick of a
    gradient's cost in forward simulations."""
    sc = to_batch_last(scenario(pb, np.asarray(pb.box.physical(jnp.asarray(u))), gains))
    setup = _plain(pb.setup)
    jax.block_until_ready(simulate_batch_last(setup, sc))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(simulate_batch_last(setup, sc))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


__all__ = [
    "Problem",
    "WorstCase",
    "evaluate_points",
    "evaluate_scenario",
    "find_worst",
    "forward_cost",
    "gradient_fn",
    "nominal_scenario",
    "problem",
    "scenario",
    "value_and_grad_forward",
    "value_and_grad_reverse",
]
