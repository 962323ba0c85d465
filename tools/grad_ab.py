"""Interleaved A/B of the reverse-mode rematerialisation variants, in one process, against the forward run.

    python tools/grad_ab.py B N_STEPS [--rounds 4]

Compiles the forward run and the gradient (of the bench's loss: the batch mean of the summed squared tracking error
of the samples that held, with respect to every sample's lam and A) with every step rematerialised
(``SimSetup.checkpoint = N_STEPS``) and with nested blocks of round(sqrt(N_STEPS)), then times the three in turn,
``--rounds`` times, and prints one JSON line: the best time of each and the gradient / forward ratios. In one
process and interleaved, the machine's drift (which moves ``afsmc bench``'s rows, each timed in a process of its
own, by +-20 %) falls on the three alike. Float64, one device.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from afsmc_jax.bench.workload import DT, workload  # noqa: E402
from afsmc_jax.core.batch import to_batch_last  # noqa: E402
from afsmc_jax.core.simulate import SimSetup, run  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("B", type=int)
    ap.add_argument("n_steps", type=int)
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args(argv)
    if a.B < 1 or a.n_steps < 2 or a.rounds < 1:
        ap.error("B >= 1, N_STEPS >= 2 and --rounds >= 1")
    sc = to_batch_last(workload(a.B, jnp.float64))

    def loss_at(ck):
        setup = SimSetup(dt=DT, n_steps=a.n_steps, save_every=0, checkpoint=ck)

        def loss(lam, A):
            sol = run(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam, A=A)))
            return jnp.sum(jnp.where(sol.status == 0, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0)) / a.B

        return loss

    args = (sc.gains.lam, sc.gains.A)
    k = int(round(np.sqrt(a.n_steps)))
    fns = {
        "forward": jax.jit(loss_at(0)),
        "every_step": jax.jit(jax.grad(loss_at(a.n_steps), argnums=(0, 1))),
        f"nested_{k}": jax.jit(jax.grad(loss_at(k), argnums=(0, 1))),
    }
    for f in fns.values():
        jax.block_until_ready(f(*args))
    times = {name: [] for name in fns}
    for _ in range(a.rounds):
        for name, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[name].append(time.perf_counter() - t0)
    best = {name: min(ts) for name, ts in times.items()}
    ratio = {name: best[name] / best["forward"] for name in fns if name != "forward"}
    print(json.dumps(dict(B=a.B, n_steps=a.n_steps, best_s=best, over_forward=ratio, times_s=times)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
