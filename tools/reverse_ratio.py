"""A reverse-mode gradient against its forward run, for the generated and the fused adjoint, in one process:
``python tools/reverse_ratio.py B N``.

B samples of the bench workload (float64, every constant varied per sample), N steps, the loss the sum of the
ok samples' squared-error metric; each backend's forward run and its gradient (``SimSetup.reverse``) compiled, then
best of 3 of each, the backends one after the other. Prints seconds and the ratio gradient / forward of each.
(docs/performance.md, "The generated kernel": its own reverse mode.)
"""

import dataclasses
import sys
import time

import jax
import jax.numpy as jnp

import afsmc_jax  # noqa: F401  (float64)
from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import SimSetup, run

B = int(sys.argv[1]) if len(sys.argv) > 1 else 64
N = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
sc = to_batch_last(workload(B, jnp.float64))
base = SimSetup(dt=DT, n_steps=N, save_every=0, transient=0.5 * N * DT)


def loss(st, s):
    sol = run(st, s)
    return jnp.sum(jnp.where(sol.status == 0, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0))


def best(f, *a):
    jax.block_until_ready(f(*a))
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        times.append(time.perf_counter() - t0)
    return min(times)


for kern in ("generated", "fused"):
    st, fw = (dataclasses.replace(base, kernel=kern, reverse=r) for r in (True, False))
    tf = best(jax.jit(lambda s, fw=fw: loss(fw, s)), sc)
    tg = best(jax.jit(jax.grad(lambda s, st=st: loss(st, s))), sc)
    print(f"{kern}: {B} x {N}: forward {tf:.3f} s, gradient {tg:.3f} s, ratio {tg / tf:.2f}", flush=True)
