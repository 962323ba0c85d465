"""The training of ``afsmc tune``: the loss of a batch and its gradient (:func:`loss_fn`,
:func:`evaluate`, ``value_and_grad_*``), scale calibration, training batches, the optax optimiser and the
training loop (:func:`optimise`, no files).

Gradient: reverse mode through ``lax.scan`` with nested checkpointing (``SimSetup.checkpoint``, default
round(sqrt(n_steps))), or forward mode (``jax.jacfwd``, cost proportional to the number of raw parameters).
The optimiser is optax: clip_by_global_norm -> adam (or sgd) with a schedule, wrapped in apply_if_finite; or
optax.lbfgs with a backtracking line search on the training loss (``tune.optimizer.name = "lbfgs"``).
Common random numbers: every iteration evaluates the loss and its gradient on one batch shared by all
parameters; by default that batch is a fixed training set (sample-average approximation: a deterministic
objective, so Adam sees no sampling noise and the loss landscape of the report is the objective that was
minimised); ``tune.resample = true`` draws a fresh batch each iteration from the seeded training stream
instead (indices k B .. (k+1) B - 1 at iteration k). The validation set is never differentiated; the tuned
gains are those of the iteration with the lowest validation loss, and training stops after ``patience``
iterations without improvement.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.core import gradients
from afsmc_jax.core import simulate as loop
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.runtime.checkpoint import fingerprint
from afsmc_jax.studies import objective as objmod
from afsmc_jax.studies.objective import Objective, Scales
from afsmc_jax.studies.sampling import draw, nominal, scenario_batch
from afsmc_jax.studies.tune import minmax
from afsmc_jax.studies.tune.space import ParamSpace, apply_params, columns, init_raw
from afsmc_jax.studies.tune.spec import TuneSpec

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
    """(loss, Aux, d loss / d raw) by reverse mode through the (checkpointed) scan (core/gradients: the fused step's
    own adjoint where the fused step runs)."""
    (v, aux), g = gradients.value_and_grad(
        lambda s, r: loss_fn(s, space, obj, r, sc, scales), setup, raw, mode="reverse"
    )
    return v, aux, g


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def value_and_grad_forward(setup, space, obj, raw, sc, scales):
    """(loss, Aux, d loss / d raw) by forward mode (core/gradients: one tangent per raw scalar)."""
    (v, aux), g = gradients.value_and_grad(
        lambda s, r: loss_fn(s, space, obj, r, sc, scales), setup, raw, mode="forward"
    )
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
# batches and the optimiser


def batch(spec, indices):
    """Scenario of samples ``indices`` of a SweepSpec, batch on the LAST axis (the layout of ``_run``)."""
    _, sc = scenario_batch(spec, draw(spec, np.asarray(indices)))
    return to_batch_last(sc)


def make_optimizer(op: dict, iterations: int) -> tuple[optax.GradientTransformation, Any]:
    """(optimizer, schedule): clip_by_global_norm -> adam | sgd(momentum 0.9), inside apply_if_finite; or
    L-BFGS with a backtracking line search (``name = "lbfgs"``: no clipping, no schedule, the line search's step)."""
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
    if op["name"] == "lbfgs":
        # quasi-Newton on the deterministic training objective (fixed set): the step length comes from a backtracking
        # (Armijo) line search on the loss itself, values only, so the loss never rises from one iterate to the next
        ls = optax.scale_by_backtracking_linesearch(max_backtracking_steps=op["linesearch_steps"], store_grad=False)
        return optax.lbfgs(memory_size=op["memory"], linesearch=ls), optax.constant_schedule(1.0)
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
    searches: list = []  # [tune.minmax]: one dict per worst-case search (iteration, worst loss, points)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _lbfgs_update(setup, space, obj, opt, g, state, raw, v, sc, scales):
    """One L-BFGS update: the line search evaluates the training loss (forward only) along the direction."""

    def value_fn(r):
        return loss_fn(setup, space, obj, r, sc, scales)[0]

    return opt.update(g, state, raw, value=v, grad=g, value_fn=value_fn)


def grad_fn(mode: str):
    """The compiled (loss, Aux, gradient) of ``tune.mode`` ("reverse" or "forward")."""
    return value_and_grad_reverse if mode == "reverse" else value_and_grad_forward


def config_hash(ts: TuneSpec) -> str:
    """sha256 of what defines a tuning run's result: the config's tables with every --set, and [tune]."""
    return fingerprint({"data": ts.data, "tune": ts.options})


def _finished(ts: TuneSpec, ck, train0) -> TuneResult:
    """The TuneResult a finished optimisation left in its checkpoint (the run stopped in the held-out comparison)."""
    m = ck.meta
    raw = init_raw(ts.space, _nominal_gains(ts))  # the starting point: the config's, not stored
    scales = ck.tree("scales", _scales_template(ts)) if ts.scales is None else ts.scales
    raws = [raw, ck.tree("raw_best", raw), ck.tree("raw_last", raw)]
    timings = {**m["timings"], "resumed_at": m["iteration"]}
    return TuneResult(ts, *raws, m["best_iteration"], scales, m["rows"], train0, timings, m["searches"])


def _nominal_gains(ts: TuneSpec):
    return nominal(ts.train)[1].gains


def _scales_template(ts: TuneSpec) -> Scales:
    return objmod.unit_scales(n_dof=2 + 2 * ts.train.base["plant"]["modes"])


def optimise(ts: TuneSpec, progress=sys.stderr, checkpoint=None) -> TuneResult:
    """The optimisation loop (no files but the checkpoint): returns the log and the best-validation parameters.

    ``checkpoint``: an :class:`afsmc_jax.runtime.checkpoint.Checkpoint` of kind "tune" (with :func:`config_hash`),
    or None. The loop's state before an iteration is saved there (at most every ``every_s``; with [tune.minmax],
    only before an iteration that searches, which then searches again at the same gains), and the finished
    optimisation at the end; a checkpoint that was loaded continues from its iteration, so the run gives what an
    uninterrupted run gives (timings aside)."""
    o = ts.options
    B = o["train"]
    setup, space, obj = ts.setup, ts.space, ts.objective
    train0 = batch(ts.train, np.arange(B))
    val = batch(ts.validation, np.arange(o["validation"]))
    ck = checkpoint if checkpoint is not None and checkpoint.resumed else None
    if ck is not None and ck.meta.get("finished"):
        return _finished(ts, ck, train0)
    raw = init_raw(space, _nominal_gains(ts))
    raw_init = raw
    t0 = time.perf_counter()
    if ts.scales is not None:
        scales = ts.scales
    elif ck is not None:
        scales = ck.tree("scales", _scales_template(ts))
    else:  # effort and chattering: per axis of the plant
        _, aux0 = evaluate(setup, space, obj, raw, train0, _scales_template(ts))
        scales = calibrate(aux0)
    t_cal = time.perf_counter() - t0 if ck is None else ck.meta["t_cal"]
    mm = minmax.prepare(ts)
    if mm is not None and mm.options["every"] == 0:
        mm = None  # report only (studies/tune/report.py)
    worst, searches = None, []
    op = o["optimizer"]
    opt, sched = make_optimizer(op, o["iterations"])
    lbfgs = op["name"] == "lbfgs"
    # polish: after the first-order phase (its budget or its patience), L-BFGS for up to `polish` more iterations
    total = o["iterations"] + (op["polish"] if not lbfgs else 0)
    polish = make_optimizer({**op, "name": "lbfgs"}, 1)[0] if total > o["iterations"] else None
    stalled, stopped, phase_start, switched_at = False, None, 0, None
    state = opt.init(raw)
    grad = grad_fn(o["mode"])
    rows, best, best_it, best_raw = [], math.inf, 0, raw
    grad_times, val_times = [], []
    tty = bool(progress) and hasattr(progress, "isatty") and progress.isatty()
    bar = None
    if tty:  # a progress bar on a terminal (iterations/s, ETA, losses); plain lines in a log
        from tqdm import tqdm  # deferred: only a terminal shows a bar

        bar = tqdm(total=total + 1, unit="it", desc="afsmc tune", file=progress)
    start, first = time.perf_counter(), 0
    if ck is not None:  # continue before iteration `first`, in the state the checkpoint holds
        m = ck.meta
        first, best, best_it = m["iteration"], float(m["best"]), m["best_iteration"]
        phase_start, switched_at, rows, searches = m["phase_start"], m["switched_at"], m["rows"], m["searches"]
        grad_times, val_times = m["grad_times"], m["val_times"]
        if switched_at is not None:
            opt, lbfgs = polish, True
        raw, best_raw = ck.tree("raw", raw), ck.tree("best_raw", raw)
        state = ck.tree("state", opt.init(raw))
        start -= m["elapsed_s"]
        if progress:
            print(f"afsmc tune: resuming at iteration {first} of {total} ({ck.path})", file=progress, flush=True)
        if bar is not None:
            bar.update(first)

    def save(it, force=False, trees=None, **extra):
        if checkpoint is None or not (force or checkpoint.due()):
            return
        meta = {
            "iteration": it,
            "best": best,
            "best_iteration": best_it,
            "phase_start": phase_start,
            "switched_at": switched_at,
            "rows": rows,
            "searches": searches,
            "grad_times": grad_times,
            "val_times": val_times,
            "elapsed_s": time.perf_counter() - start,
            "t_cal": t_cal,
            **extra,
        }
        trees = {"raw": raw, "best_raw": best_raw, "state": state, "scales": scales, **(trees or {})}
        checkpoint.save(meta, trees, force=force)

    for it in range(first, total + 1):
        if mm is None or it % mm.options["every"] == 0:
            save(it)  # the state before this iteration
        sc = train0 if (not o["resample"] or it == 0) else batch(ts.train, np.arange(it * B, (it + 1) * B))
        if mm is not None:
            if it % mm.options["every"] == 0:  # the inner max, at the current gains (held fixed)
                found = minmax.search(ts, mm, raw, scales)
                worst = minmax.worst_batch(mm, found)
                searches.append(
                    {
                        "iteration": it,
                        "worst_loss": float(found.L[0]),
                        "failed": int(found.failed.sum()),
                        "points": found.x.tolist(),
                        "losses": found.L.tolist(),
                        "search_s": found.seconds,
                    }
                )
                if progress and bar is None:
                    print(
                        f"afsmc tune: it {it}: worst case of the loss over the box {found.L[0]:.4g} "
                        f"({int(found.failed.sum())} of {len(found.L)} points kept diverge; {found.seconds:.1f} s)",
                        file=progress,
                        flush=True,
                    )
            sc = minmax.join(sc, worst)
        t1 = time.perf_counter()
        v, aux, g = jax.block_until_ready(grad(setup, space, obj, raw, sc, scales))
        grad_times.append(time.perf_counter() - t1)
        t1 = time.perf_counter()
        vv, vaux = jax.block_until_ready(evaluate(setup, space, obj, raw, val, scales))
        val_times.append(time.perf_counter() - t1)
        gnorm = float(optax.tree.norm(g))
        skipped = False
        if float(vv) < best:
            best, best_it, best_raw = float(vv), it, raw
        if polish is not None and not lbfgs and (it == o["iterations"] or it - best_it >= o["patience"]):
            opt, state, lbfgs, phase_start, switched_at = polish, polish.init(raw), True, it, it
        if it < total:
            if lbfgs:
                finite = bool(np.isfinite(float(v))) and all(np.all(np.isfinite(x)) for x in jax.tree.leaves(g))
                if finite:
                    updates, new_state = _lbfgs_update(setup, space, obj, opt, g, state, raw, v, sc, scales)
                    # the line search found no decrease within its steps: optax would take its last, smallest step
                    # anyway; stay instead, and stop (the iterate is converged to the line search's resolution)
                    stalled = float(optax.tree.get(new_state, "decrease_error")) > 0.0
                    if stalled:
                        updates = jax.tree.map(jnp.zeros_like, raw)
                    else:
                        state = new_state
                else:  # nothing to search along: stay (apply_if_finite's rule for the first-order optimisers)
                    updates = jax.tree.map(jnp.zeros_like, raw)
                skipped = not finite or stalled
            else:
                updates, state = opt.update(g, state, raw)
                skipped = not bool(state.last_finite)
            new_raw = optax.apply_updates(raw, updates)
        row = {
            "iteration": it,
            "loss": float(v),
            "val_loss": float(vv),
            "grad_norm": gnorm,
            "lr": float(optax.tree.get(state, "learning_rate")) if lbfgs else float(sched(min(it, o["iterations"]))),
            "phase": "lbfgs" if lbfgs else op["name"],
            "skipped": int(skipped),
            "failed_train": int(np.sum(~np.asarray(aux.ok)[:B])),
            "failed_val": int(np.sum(~np.asarray(vaux.ok))),
            "wall_s": time.perf_counter() - start,
            **columns(space, raw),
        }
        if mm is not None:  # the loss of the worst points in the training set, at the current gains
            row["worst_loss"] = float(np.max(np.asarray(aux.per_sample)[B:]))
        rows.append(row)
        if progress:
            gains = "  ".join(f"{k}={x:.4g}" for k, x in list(columns(space, raw).items())[:4])
            line = (
                f"afsmc tune: it {it}/{total}{' lbfgs' if lbfgs else ''} loss {row['loss']:.4g} "
                f"val {row['val_loss']:.4g} "
                f"|g| {gnorm:.3g} failed {row['failed_train']}/{B}  {gains}  {row['wall_s']:.1f} s"
            )
            if bar is not None:
                bar.set_postfix_str(
                    f"loss {row['loss']:.4g} val {row['val_loss']:.4g} best@{best_it} failed {row['failed_train']}/{B}",
                    refresh=False,
                )
                bar.update(1)
            else:
                print(line, file=progress, flush=True)
        if it >= total or it - max(best_it, phase_start) >= o["patience"] or stalled:
            stopped = "stalled" if stalled and it < total else ("budget" if it >= total else "patience")
            break
        raw = new_raw
    if bar is not None:
        bar.close()
    timings = {
        "calibration_s": t_cal,
        "grad_first_s": grad_times[0],
        "grad_median_s": float(np.median(grad_times[1:])) if len(grad_times) > 1 else None,
        "val_first_s": val_times[0],
        "val_median_s": float(np.median(val_times[1:])) if len(val_times) > 1 else None,
        "loop_s": time.perf_counter() - start,
        "iterations_run": len(rows),
        "stopped": stopped,  # "budget" | "patience" | "stalled" (L-BFGS: no decrease along its direction)
        "lbfgs_from": switched_at if switched_at is not None else (0 if lbfgs else None),
        "worstcase_searches_s": float(sum(r["search_s"] for r in searches)),
    }
    if ck is not None:
        timings["resumed_at"] = first
    if checkpoint is not None:  # the finished optimisation: a rerun after a stop in the held-out part starts there
        save(len(rows), force=True, finished=True, timings=timings, trees={"raw_best": best_raw, "raw_last": raw})
    return TuneResult(ts, raw_init, best_raw, raw, best_it, scales, rows, train0, timings, searches)
