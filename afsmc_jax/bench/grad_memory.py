"""Gradient cost and memory of the loop, measured in a process of its own (so its peak RSS is its own).

``python -m afsmc_jax.bench.grad_memory B N_STEPS CHECKPOINT MODE`` prints one JSON line. MODE:

* ``reverse`` -- d loss / d (every sample's lam and A): 12 B parameters, reverse mode through the checkpointed scan;
* ``forward`` -- d loss / d (common factors on lam and A): 2 parameters, forward mode (jacfwd: 2 tangents);
* ``memory``  -- compile only: XLA's buffer sizes of the reverse-mode gradient at this size.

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
from afsmc_jax.core.simulate import SimSetup, run


def buffers_mb(compiled) -> float | None:
    """XLA's temporary + output buffers of a compiled function [MiB]."""
    mem = compiled.memory_analysis()
    return None if mem is None else (mem.temp_size_in_bytes + mem.output_size_in_bytes) / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(B: int, n: int, ck: int, mode: str) -> dict:
    sc = to_batch_last(workload(B, jnp.float64))
    setup = SimSetup(dt=DT, n_steps=n, save_every=0, checkpoint=ck if mode in ("reverse", "memory") else 0)

    def loss(lam, A):
        sol = run(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam, A=A)))
        ok = sol.status == 0
        return jnp.sum(jnp.where(ok, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0)) / B

    base = dict(B=B, n_steps=n, mode=mode, checkpoint=setup.checkpoint)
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
        args = (jnp.float64(1.0), jnp.float64(1.0))

        def scaled(f_lam, f_A):
            return loss(f_lam * sc.gains.lam, f_A * sc.gains.A)

        fwd = jax.jit(scaled)
        grad = jax.jit(jax.jacfwd(scaled, argnums=(0, 1)))

    def timed(fn):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        return out, time.perf_counter() - t0

    timed(fwd)
    _, tf = timed(fwd)
    _, tg0 = timed(grad)
    g, tg = timed(grad)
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    B, n, ck, mode = int(argv[0]), int(argv[1]), int(argv[2]), argv[3]
    if mode not in ("reverse", "forward", "memory"):
        raise SystemExit(f"MODE must be reverse, forward or memory, got {mode!r}")
    print(json.dumps(measure(B, n, ck, mode)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
