"""Projected gradient ascent from many starts at once, in the unit cube [0, 1]^d (any objective).

The starts are a Latin hypercube: start i's coordinate j sits in stratum perm_j[i] of S equal strata, at a uniform
position inside it -- the sweep's own LHS design (:func:`afsmc_jax.studies.sampling.lhs_strata`,
:func:`~afsmc_jax.studies.sampling.uniforms`, keyed by (seed, target name)), so the starts of a uniform box are the
samples ``afsmc sweep`` draws with ``design = "lhs"``, ``n = starts`` and the same seed.

Every start is its own optax optimiser: ``optax.apply_if_finite(adam(schedule))`` is ``vmap``-ed over the start
axis, so a non-finite gradient at one start skips that start's update only (and counts it), never the others'.
Ascent is descent on -J; after each update u is clipped to [0, 1] (the projection onto the box). Iteration k
evaluates J and its gradient at u_k; the last row (k = iterations) is an evaluation only. The best point each start
has visited is kept beside the whole history.

``value_and_grad(u) -> (J (S,), aux {name: (S, ...) array}, dJ/du (S, d))`` is all this module needs: the boom's
comes from :mod:`afsmc_jax.studies.worstcase.search`, the tests pass synthetic ones.
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from afsmc_jax.studies.sampling import lhs_strata, uniforms

SCHEDULES = ("constant", "cosine")
OPTIMIZERS = ("adam", "sgd")


def lhs_starts(seed: int, names, starts: int) -> np.ndarray:
    """(starts, d) Latin-hypercube points in (0, 1)^d, one stratum per start on every axis."""
    idx = np.arange(starts)
    cols = [(lhs_strata(seed, n, starts)[idx] + uniforms(seed, n, idx)) / starts for n in names]
    return np.stack(cols, axis=-1)


def make_optimizer(op: dict, iterations: int) -> optax.GradientTransformation:
    """apply_if_finite(adam | sgd(momentum 0.9) with a constant or cosine learning rate), for ONE start."""
    lr = op["learning_rate"]
    if op["schedule"] == "cosine":
        sched = optax.cosine_decay_schedule(lr, max(iterations, 1), alpha=op["final_fraction"])
    else:
        sched = optax.constant_schedule(lr)
    base = optax.adam(sched) if op["name"] == "adam" else optax.sgd(sched, momentum=0.9)
    return optax.apply_if_finite(base, op["max_consecutive_errors"])


class Ascent(NamedTuple):
    """The whole ascent. History arrays have a leading iteration axis of iterations + 1:
    u (K, S, d), J (K, S), grad (K, S, d), skipped (K, S) (update skipped: non-finite gradient), and every aux
    entry (K, S, ...). best_u (S, d), best_J (S,), best_iteration (S,): the best point each start visited."""

    u: np.ndarray
    J: np.ndarray
    grad: np.ndarray
    skipped: np.ndarray
    aux: dict
    best_u: np.ndarray
    best_J: np.ndarray
    best_iteration: np.ndarray
    timings: dict


@functools.lru_cache(maxsize=32)
def _stepper(op_items: tuple, iterations: int):
    """(optimizer, its compiled projected step) for one optimiser table: cached, so that repeated ascents with the
    same options (``afsmc margin`` ascends at every k) compile the step once."""
    opt = make_optimizer(dict(op_items), iterations)

    @jax.jit
    def step(g, state, u):
        # descent on -J; a start with a non-finite gradient has its update zeroed by apply_if_finite. The gradient
        # takes the dtype of u: a float32 simulation (sim.x64 = false) still moves float64 points.
        upd, state = jax.vmap(opt.update)(-jnp.asarray(g, u.dtype), state, u)
        # a finite gradient can still overflow Adam's moments (|g| ~ 1e300 at a cliff: inf / inf = nan): a start
        # whose step is not finite stays where it is, and counts as skipped, so no nan point is ever evaluated
        new = jnp.clip(u + upd, 0.0, 1.0)
        bad = ~jnp.all(jnp.isfinite(new), axis=-1)
        return jnp.where(bad[:, None], u, new), state, ~state.last_finite | bad

    return opt, step


def ascend(
    value_and_grad, u0, op: dict, iterations: int, progress=None, label: str = "worstcase", checkpoint=None
) -> Ascent:
    """Projected gradient ascent of ``value_and_grad`` from the starts u0 (S, d) (see module doc).

    ``checkpoint``: an :class:`afsmc_jax.runtime.checkpoint.Checkpoint`, or None. The state before an iteration
    (the points, the optimisers' states and the history so far) is saved there (at most every ``every_s``), and the
    finished ascent at the end; a checkpoint that was loaded continues from its iteration, so the ascent is the
    one an uninterrupted run makes (timings aside)."""
    opt, step = _stepper(tuple(sorted(op.items())), iterations)
    u = jnp.asarray(u0)
    state = jax.vmap(opt.init)(u)

    hist: dict[str, list] = {"u": [], "J": [], "grad": [], "skipped": []}
    aux_hist: dict[str, list] = {}
    times: list = []
    t_start, first = time.perf_counter(), 0
    ck = checkpoint if checkpoint is not None and checkpoint.resumed else None
    if ck is not None:
        first, times = ck.meta["iteration"], ck.meta["times"]
        u, state = ck.tree("u", u), ck.tree("state", state)
        if first:
            hist = {k: list(ck.array(f"hist/{k}")) for k in hist}
            aux_hist = {k: list(ck.array(f"aux/{k}")) for k in ck.meta["aux"]}
        t_start -= ck.meta["elapsed_s"]
        if progress:
            print(f"{label}: resuming at iteration {first} of {iterations} ({ck.path})", file=progress, flush=True)

    def save(it, force=False):
        if checkpoint is None or not (force or checkpoint.due()):
            return
        arrays = {f"hist/{k}": np.stack(v) for k, v in hist.items() if v}
        arrays.update({f"aux/{k}": np.stack(v) for k, v in aux_hist.items()})
        meta = {"iteration": it, "times": times, "elapsed_s": time.perf_counter() - t_start, "aux": list(aux_hist)}
        checkpoint.save(meta, {"u": u, "state": state}, arrays, force=True)

    for it in range(first, iterations + 1):
        save(it)  # the state before this iteration
        t0 = time.perf_counter()
        J, aux, g = jax.block_until_ready(value_and_grad(u))
        times.append(time.perf_counter() - t0)
        hist["u"].append(np.asarray(u))
        hist["J"].append(np.asarray(J))
        hist["grad"].append(np.asarray(g))
        for k, v in aux.items():
            aux_hist.setdefault(k, []).append(np.asarray(v))
        skipped = np.zeros(u.shape[0], bool)
        if it < iterations:
            u, state, sk = step(g, state, u)
            skipped = np.asarray(sk)
        hist["skipped"].append(skipped)
        if progress:
            Jn = np.asarray(J)
            print(
                f"{label}: it {it}/{iterations} J max {np.max(Jn):.4g} median {np.median(Jn):.4g} "
                f"skipped {int(skipped.sum())}  {time.perf_counter() - t_start:.1f} s",
                file=progress,
                flush=True,
            )
    save(iterations + 1, force=True)  # the finished ascent: a rerun that stops later starts after it
    Js = np.stack(hist["J"])
    # best per start; a non-finite J (it cannot be: failures cost a finite penalty) would never be chosen
    Jb = np.where(np.isfinite(Js), Js, -np.inf)
    best_it = np.argmax(Jb, axis=0)
    us = np.stack(hist["u"])
    S = us.shape[1]
    timings = {
        "first_s": times[0],
        "median_s": float(np.median(times[1:])) if len(times) > 1 else math.nan,
        "total_s": time.perf_counter() - t_start,
        **({"resumed_at": first} if ck is not None else {}),
    }
    return Ascent(
        u=us,
        J=Js,
        grad=np.stack(hist["grad"]),
        skipped=np.stack(hist["skipped"]),
        aux={k: np.stack(v) for k, v in aux_hist.items()},
        best_u=us[best_it, np.arange(S)],
        best_J=Js[best_it, np.arange(S)],
        best_iteration=best_it,
        timings=timings,
    )


def distinct_best(asc: Ascent, k: int, min_distance: float, failed=None) -> list[int]:
    """Up to k starts whose best points are the worst found, each at least ``min_distance`` (max-norm in the unit
    cube) from those picked before it: the distinct worst points. ``failed`` (S,) bool ranks failed points first."""
    key = asc.best_J.copy()
    order = np.lexsort((-key, ~np.asarray(failed, bool))) if failed is not None else np.argsort(-key, kind="stable")
    picked: list[int] = []
    for i in order:
        if all(np.max(np.abs(asc.best_u[i] - asc.best_u[j])) >= min_distance for j in picked):
            picked.append(int(i))
        if len(picked) == k:
            break
    return picked
