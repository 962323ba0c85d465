"""Min-max tuning: the worst case of the training loss over the uncertainty box, found by projected gradient ascent
(:mod:`afsmc_jax.studies.worstcase`), joins the training set; and the worst case before and after tuning.

With ``[tune.minmax]`` in a tune config, :func:`afsmc_jax.studies.tune.training.optimise` alternates::

    every `every` iterations (the first at iteration 0; every = 0: no worst case in training, the report only):
        x_1..x_k = the k distinct worst points of L(gains, .) over the box     (ascent, gains held fixed)
        training set = the fixed training samples + x_1..x_k                   (the slots are replaced each time)
    each iteration: one optax step on the aggregate loss of that set           (worst points held fixed)

The quantity maximised is the tuner's own per-sample loss L (``studies.objective``: the weighted, normalised terms,
a diverged point costs the tune penalty), so the outer and inner problems are one min-max problem. The box is the
training stream's ``[sample.*]`` box (``worstcase.box``: uniform / log-uniform / grid ranges, the central
``coverage`` quantile range of normal families). The training batch keeps one shape (train + points), so one
compilation serves the whole run.

The tuned gains are still picked by the validation loss, the average over random samples: min-max changes what is
trained on, not how the result is selected. The before / after report (:func:`worst_before_after`) says what that
choice gives at the worst point: a fresh search at the starting and at the tuned gains (same starts, same scales),
each point also evaluated at the other gains.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import gradients
from afsmc_jax.core import simulate as loop
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.studies import objective as objmod
from afsmc_jax.studies.tune.space import ParamSpace, apply_params, columns
from afsmc_jax.studies.worstcase.ascent import ascend, distinct_best, lhs_starts
from afsmc_jax.studies.worstcase.box import Box, box_of
from afsmc_jax.studies.worstcase.embed import ScenarioMap, scenario_at, scenario_map


class MinMax(NamedTuple):
    """The box of the training stream, its ScenarioMap, and the normalised [tune.minmax] options."""

    box: Box
    smap: ScenarioMap
    options: dict


def prepare(ts) -> MinMax | None:
    """The MinMax of a TuneSpec, or None without [tune.minmax]."""
    o = ts.options.get("minmax")
    if o is None:
        return None
    box = box_of(ts.train, o["coverage"])
    _, smap = scenario_map(ts.train, box)
    return MinMax(box, smap, o)


def _per_sample(setup, space: ParamSpace, obj, box: Box, raw, u, smap, scales):
    """(L (S,), ok (S,)) at unit-cube points u (S, d) with the gains of raw."""
    sc = to_batch_last(scenario_at(smap, box.physical(u)))
    sol = loop.run(setup, sc._replace(gains=apply_params(space, raw, sc.gains)))
    L, _, ok = objmod.per_sample_loss(obj, sol, sc.plant, setup.dt, setup.n_steps * setup.dt, scales)
    return L, ok


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))
def _value_and_grad(setup, space, obj, box, mode, raw, u, smap, scales):
    """(L (S,), ok (S,), dL/du (S, d)) in ``mode`` (core/gradients)."""
    f = lambda s, v: _per_sample(s, space, obj, box, raw, v, smap, scales)  # noqa: E731
    (L, ok), g = gradients.per_sample_value_and_grad(f, setup, u, mode=mode)
    return L, ok, g


class Found(NamedTuple):
    """One search: the k distinct worst points (unit cube u, physical x, worst first), their loss L, whether they
    diverged, the best loss of every start, and the ascent's wall time."""

    u: np.ndarray
    x: np.ndarray
    L: np.ndarray
    failed: np.ndarray
    best_L: np.ndarray
    seconds: float


def search(ts, mm: MinMax, raw: dict, scales, points: int | None = None, progress=None) -> Found:
    """The ``points`` distinct worst points of the per-sample training loss at the gains of ``raw``."""
    o = mm.options
    k = o["points"] if points is None else points
    setup, space, obj = ts.setup, ts.space, ts.objective
    # as afsmc worstcase's mode "auto": forward mode costs a tangent per dimension, reverse mode about a constant
    mode = gradients.resolve("auto", setup, mm.box.size)

    def f(u):
        L, ok, g = _value_and_grad(setup, space, obj, mm.box, mode, raw, jnp.asarray(u, jnp.float64), mm.smap, scales)
        return L, {"ok": ok}, g

    u0 = lhs_starts(o["seed"], mm.box.names, o["starts"])
    asc = ascend(f, u0, o["optimizer"], o["iterations"], progress=progress, label="afsmc tune: worst case")
    S = u0.shape[0]
    failed = ~asc.aux["ok"][asc.best_iteration, np.arange(S)]
    picked = distinct_best(asc, k, o["distinct"], failed=failed)
    while len(picked) < k:  # fewer distinct points than slots: repeat the worst (the batch keeps its shape)
        picked.append(picked[len(picked) % max(len(picked), 1)])
    u = asc.best_u[picked]
    x = np.asarray(mm.box.physical(jnp.asarray(u)))
    return Found(u, x, asc.best_J[picked], failed[picked], asc.best_J, asc.timings["total_s"])


def worst_batch(mm: MinMax, found: Found) -> Any:
    """The batch-last Scenario of the points found (config gains; the tuner substitutes its own)."""
    return to_batch_last(scenario_at(mm.smap, jnp.asarray(found.x, jnp.float64)))


def join(a, b):
    """Two batch-last Scenarios as one (samples on the last axis)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.concatenate([jnp.asarray(x), jnp.asarray(y)], axis=-1), a, b)


def loss_at(ts, mm: MinMax, raw: dict, scales, u) -> tuple[np.ndarray, np.ndarray]:
    """(L, ok) at unit-cube points u (k, d) with the gains of raw (forward only)."""
    L, ok, _ = _value_and_grad(
        ts.setup, ts.space, ts.objective, mm.box, "forward", raw, jnp.asarray(u, jnp.float64), mm.smap, scales
    )
    return np.asarray(L), np.asarray(ok)


def worst_before_after(ts, mm: MinMax, raw_init: dict, raw_best: dict, scales, progress=None) -> dict:
    """A fresh search at the starting and at the tuned gains (the same starts and scales), the worst point of each
    evaluated at both gains: what ``worstcase.json`` holds."""
    out: dict[str, Any] = {"box": mm.box.as_json(), "options": mm.options}
    found = {}
    for label, raw in (("before", raw_init), ("after", raw_best)):
        f = search(ts, mm, raw, scales, points=1, progress=progress)
        found[label] = f
    for label in ("before", "after"):
        f = found[label]
        L_b, ok_b = loss_at(ts, mm, raw_init, scales, f.u[:1])
        L_a, ok_a = loss_at(ts, mm, raw_best, scales, f.u[:1])
        out[label] = {
            "gains": columns(ts.space, raw_init if label == "before" else raw_best),
            "worst_point": dict(zip(mm.box.names, f.x[0].tolist(), strict=True)),
            "worst_loss": float(f.L[0]),
            "worst_failed": bool(f.failed[0]),
            "at_initial_gains": {"loss": float(L_b[0]), "failed": not bool(ok_b[0])},
            "at_tuned_gains": {"loss": float(L_a[0]), "failed": not bool(ok_a[0])},
            "median_best_loss_over_starts": float(np.median(f.best_L)),
            "search_s": f.seconds,
        }
    return out


def describe(wc: dict) -> str:
    """Two lines for stderr / the report: the worst loss found before and after."""
    b, a = wc["before"], wc["after"]
    pt = lambda d: ", ".join(f"{k} = {v:.4g}" for k, v in d.items())  # noqa: E731
    dv = lambda r: " (diverged)" if r["worst_failed"] else ""  # noqa: E731
    return (
        f"worst case before: loss {b['worst_loss']:.4g}{dv(b)} at {pt(b['worst_point'])}"
        f" (tuned gains there: {b['at_tuned_gains']['loss']:.4g})\n"
        f"worst case after:  loss {a['worst_loss']:.4g}{dv(a)} at {pt(a['worst_point'])}"
        f" (starting gains there: {a['at_initial_gains']['loss']:.4g})"
    )


__all__ = ["Found", "MinMax", "describe", "join", "loss_at", "prepare", "search", "worst_batch", "worst_before_after"]
