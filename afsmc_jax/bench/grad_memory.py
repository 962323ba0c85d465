"""Gradient cost and memory of the loop, measured in a process of its own (so its peak RSS is its own).

``python -m afsmc_jax.bench.grad_memory B N_STEPS CHECKPOINT MODE [TANGENTS]`` prints one JSON line. MODE:

* ``reverse`` -- d loss / d (every sample's lam and A): 12 B parameters, reverse mode through the checkpointed scan
  (``SimSetup.checkpoint = CHECKPOINT``: >= N_STEPS every step rematerialised, smaller nested blocks);
* ``forward`` -- d loss / d (TANGENTS common factors, default 2, on the rows of lam, then of A), forward mode
  (jacfwd: one tangent each);
* ``memory``  -- compile only: XLA's buffer sizes of the reverse-mode gradient at this size.

Every mode also reports what :func:`simulate.checkpoint_for` estimates the stored steps to take
(``estimated_store_mb``: n_steps x the bytes of one step's state), beside XLA's own buffer sizes.

The loss is the batch mean of the summed squared tracking error of the samples that did not fail.
:func:`afsmc_jax.bench.peers.bench_grad` runs it.
"""

from __future__ import annotations

import dataclasses
import json
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import FORWARD_MAX_TANGENTS, SimSetup, checkpoint_for, run, step_state_bytes
from afsmc_jax.runtime.quoted import Quoted


def buffers_mb(compiled) -> float | None:
    """XLA's temporary + output buffers of a compiled function [MiB]."""
    mem = compiled.memory_analysis()
    return None if mem is None else (mem.temp_size_in_bytes + mem.output_size_in_bytes) / 2**20


def _peak_rss_mb() -> float:
    """This process's peak resident memory [MB]: VmHWM, which starts afresh at exec (ru_maxrss would carry the
    peak of the process that started this one)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(B: int, n: int, ck: int, mode: str, tangents: int = 2) -> dict:
    sc = to_batch_last(workload(B, jnp.float64))
    # the default loop (the fused step here, where it builds): the forward run is the one a user gets, reverse
    # mode goes through the fused step's own adjoint (SimSetup.reverse), forward mode through the XLA step's
    # derivatives (native/fused.py)
    rev = mode in ("reverse", "memory")
    setup = SimSetup(dt=DT, n_steps=n, save_every=0, checkpoint=ck if rev else 0, reverse=rev)
    # the stored steps as checkpoint_for counts them (it picks every step when this fits its budget)
    plain = dataclasses.replace(setup, checkpoint=0)
    est_mb = n * step_state_bytes(plain, sc) / 2**20

    def loss(lam, A):
        sol = run(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam, A=A)))
        ok = sol.status == 0
        return jnp.sum(jnp.where(ok, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0)) / B

    base = dict(
        B=B,
        n_steps=n,
        mode=mode,
        checkpoint=setup.checkpoint,
        remat="every step" if setup.checkpoint >= n else (f"nested, blocks of {setup.checkpoint}" if ck else "none"),
        estimated_store_mb=est_mb,
        auto_checkpoint=checkpoint_for(plain, sc),
        tangents=tangents if mode == "forward" else None,
    )
    if mode == "memory":
        args = (sc.gains.lam, sc.gains.A)
        t0 = time.perf_counter()
        mb = buffers_mb(jax.jit(jax.grad(loss, argnums=(0, 1))).lower(*args).compile())
        return dict(base, compile_s=time.perf_counter() - t0, xla_temp_plus_output_mb=mb, peak_rss_mb=_peak_rss_mb())
    if mode == "reverse":
        args = (sc.gains.lam, sc.gains.A)
        fwd = jax.jit(loss)
        grad = jax.jit(jax.grad(loss, argnums=(0, 1)))
    else:
        # factor j scales row j of lam (j < 6), then row j - 6 of A
        args = (jnp.ones(tangents, jnp.float64),)

        def scaled(f):
            pad = jnp.ones(12 - tangents, f.dtype)
            g = jnp.concatenate([f, pad])[:, None]
            return loss(g[:6] * sc.gains.lam, g[6:] * sc.gains.A)

        fwd = jax.jit(scaled)
        grad = jax.jit(jax.jacfwd(scaled))

    def timed(fn):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        return out, time.perf_counter() - t0

    timed(fwd)
    tf = min(timed(fwd)[1] for _ in range(3))
    _, tg0 = timed(grad)
    g, tg = timed(grad)
    tg = min(tg, timed(grad)[1])  # the best of two: a ratio of best times on a shared machine
    return dict(
        base,
        forward_s=tf,
        grad_s=tg,
        grad_over_forward=tg / tf,
        grad_compile_plus_first_s=tg0,
        finite=bool(all(np.all(np.isfinite(np.asarray(x))) for x in g)),
        xla_temp_plus_output_mb=buffers_mb(grad.lower(*args).compile()),
        peak_rss_mb=_peak_rss_mb(),
    )


def crossover(rows) -> dict | None:
    """Forward mode's cost against its tangents, a + b p forward runs (least squares over the forward rows of one
    size), and the p at which it reaches the every-step reverse-mode gradient of that size."""
    fw = [r for r in rows if r["mode"] == "forward"]
    rv = [r for r in rows if r["mode"] == "reverse" and r["checkpoint"] >= r["n_steps"]]
    if len(fw) < 2 or not rv:
        return None
    b, a = np.polyfit([r["tangents"] for r in fw], [r["grad_over_forward"] for r in fw], 1)
    R = rv[0]["grad_over_forward"]
    return dict(a=float(a), b=float(b), reverse=R, p_equal=float((R - a) / b) if b > 0 else float("inf"))


def text(res, q=None) -> str:
    """The bench report's section; ``q`` (a runtime.quoted.Quoted) records the numbers it derives (the fit)."""
    q = q or Quoted()
    rows = res.get("gradients") or []
    if not rows:
        return "(gradients not measured)"

    def mb(x):
        return "n/a" if x is None else f"{x:.3g} MB"

    body = "\n".join(
        f"| {r['B']} x {r['n_steps']} | {r['mode']}"
        + (f", {r['tangents']} tangent{'s' if r['tangents'] > 1 else ''}" if r["mode"] == "forward" else "")
        + f" | {r['remat']} | **{r['grad_over_forward']:.2g}x** | {r['grad_s']:.3g} | {r['forward_s']:.3g} "
        f"| {r['grad_compile_plus_first_s']:.1f} | {mb(r.get('xla_temp_plus_output_mb'))} "
        f"| {mb(r['estimated_store_mb']) if r['mode'] == 'reverse' else '-'} | {r['peak_rss_mb']:.0f} MB "
        f"| {r['finite']} |"
        for r in rows
    )
    sizes = sorted({(r["B"], r["n_steps"]) for r in rows})
    cross = [(s, crossover([r for r in rows if (r["B"], r["n_steps"]) == s])) for s in sizes]

    def verdict(c, k):  # where the two lines cross; below one tangent, reverse mode is the cheaper for every p
        k += "p_equal"
        if c["p_equal"] >= 1:
            return f"equal at p = {q(k, c['p_equal'], '.1f')}"
        return f"reverse mode is the cheaper at every p >= 1 (the lines cross at p = {q(k, c['p_equal'], '.1f')})"

    def fit(s, c):
        k = f"gradient_crossover.{s[0]}x{s[1]}."
        a, b, rev = q(k + "a", c["a"], ".2g"), q(k + "b", c["b"], ".2g"), q(k + "reverse", c["reverse"], ".2g")
        return (
            f"At {s[0]} x {s[1]}, forward mode costs {a} + {b} p forward runs for p tangents and reverse mode {rev}: "
            f"{verdict(c, k)}"
        )

    cross_txt = "; ".join(fit(s, c) for s, c in cross if c is not None)
    return (
        "Float64, the loss is the batch mean of the summed squared tracking error of the samples that held; reverse "
        "mode differentiates every sample's own lam and A (12 B parameters), forward mode p common factors on rows of "
        "lam and A. The forward run is the default loop's (the fused step where it builds); reverse mode goes "
        "through the fused step's own adjoint (`SimSetup.reverse`: the step recomputed and its stages run "
        "backwards, each the hand-written vector-Jacobian product of the right-hand side, native/adjoint.h), "
        "forward mode through the XLA step's derivatives (native/fused.py). Each row ran in a process of its own "
        "(`python -m afsmc_jax.bench.grad_memory`), on one device, "
        "times the best of two (gradient) and three (forward) runs after the first:\n\n"
        "| samples x steps | mode | rematerialisation | gradient / forward | gradient [s] | forward [s] "
        "| compile + first [s] | XLA buffers | stored steps, estimated | peak RSS | finite |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n" + body + "\n\n"
        "'every step': `SimSetup.checkpoint >= n_steps`, each step rematerialised, the state of every step stored "
        "(the estimate is `simulate.checkpoint_for`'s: n_steps x one step's state; it picks this variant when that "
        "fits 1 GiB); 'nested': blocks of sqrt(n) steps, both levels rematerialised, one more forward pass for "
        f'O(sqrt(n)) memory.\n\n{cross_txt}. The shipped rule of every mode "auto" (tune, worstcase, min-max; '
        "`simulate.forward_max_tangents`): reverse mode for any number of parameters where the fused step runs (its "
        f"own adjoint), forward mode up to {FORWARD_MAX_TANGENTS} tangents through the XLA loop (measured there, "
        "docs/performance.md)."
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    B, n, ck, mode = int(argv[0]), int(argv[1]), int(argv[2]), argv[3]
    tangents = int(argv[4]) if len(argv) > 4 else 2
    if mode not in ("reverse", "forward", "memory"):
        raise SystemExit(f"MODE must be reverse, forward or memory, got {mode!r}")
    if not 1 <= tangents <= 12:
        raise SystemExit(f"TANGENTS must be in 1..12, got {tangents}")
    print(json.dumps(measure(B, n, ck, mode, tangents)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
