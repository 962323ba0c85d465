"""This project's batched loop and its peers on the same workload: throughput, roofline and gradient cost.

1. this project (:func:`simulate.simulate_batch`, batch on the last axis, chunked, sharded over all host
   devices), float32 and float64, several batch sizes;
2. :func:`numpy_reference.simulate_numpy`, the same loop in NumPy, batch on the last axis, structured solve;
3. scipy ``solve_ivp`` (RK45, rtol 1e-6) on one sample at a time;
4. a plain JAX formulation: ``vmap`` of a per-sample step that assembles D and uses ``jnp.linalg.solve``;
5. reverse-mode gradient of a batch-mean loss through the (checkpointed) scan, and its peak memory
   (:mod:`afsmc_jax.bench.grad_memory`, in a process of its own);

and the roofline: XLA's flop count of one step against the flop rate of an FMA-bound loop.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench.workload import DT, time_median, workload
from afsmc_jax.core import model
from afsmc_jax.core.batch import simulate_batch, to_batch_last
from afsmc_jax.core.controllers import control
from afsmc_jax.core.integrators import rk4
from afsmc_jax.core.reference import paper_reference
from afsmc_jax.core.simulate import SimSetup, run
from afsmc_jax.twins.numpy_reference import simulate_numpy, simulate_scipy


def bench_project(B, n_steps, dtype, chunk, repeats, devices):
    sc = workload(B, dtype)
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, transient=0.0)
    # one chunk per device at least, so every device has work
    ch = min(chunk, max(1, B // len(devices)))
    devs = devices if (len(devices) > 1 and B >= len(devices)) else None
    fn = lambda: simulate_batch(setup, sc, chunk_size=ch, devices=devs)  # noqa: E731
    first, med, ts = time_median(fn, repeats)
    sol = fn()
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        chunk=ch,
        devices=len(devs) if devs else 1,
        compile_plus_first_s=first,
        compile_s=max(first - med, 0.0),
        median_s=med,
        times_s=ts,
        sample_steps_per_s=B * n_steps / med,
        failed=int(np.sum(np.asarray(sol.status) != 0)),
    )


def _plain_step_fn(setup):
    """A per-sample RK4 step that assembles the 6x6 D and calls jnp.linalg.solve (the plain formulation)."""

    def f(sc, t, x):
        z, zdot, theta = x
        out = control(setup.controller, sc.gains, sc.estimate, sc.model, paper_reference, t, z, zdot, theta)
        D = model.mass_matrix(sc.plant, z, "consistent")
        rhs = (
            out.u
            - model.coriolis_times(sc.plant, z, zdot, zdot, "consistent")
            - model.potential_forces(sc.plant, z, "consistent")
        )
        return (zdot, jnp.linalg.solve(D, rhs), out.state_dot), out

    def run(sc):
        x0 = (sc.z0, sc.zdot0, jnp.zeros((6, 5), sc.z0.dtype))

        def body(x, i):
            t = i.astype(sc.z0.dtype) * DT
            return rk4(lambda tt, xx: f(sc, tt, xx), t, x, DT)[0], None

        return jax.lax.scan(body, x0, jnp.arange(setup.n_steps))[0]

    return run


def bench_plain_jax(B, n_steps, dtype, repeats):
    sc = workload(B, dtype)
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0)
    run = jax.jit(jax.vmap(_plain_step_fn(setup)))
    first, med, ts = time_median(lambda: run(sc), repeats)
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        compile_plus_first_s=first,
        median_s=med,
        sample_steps_per_s=B * n_steps / med,
    )


def numpy_leaves(sc):
    """The leaves of a Scenario as NumPy arrays, in the order the twin and the native peers take them."""
    return [jax.tree_util.tree_map(np.asarray, x) for x in (sc.plant, sc.model, sc.gains, sc.estimate, sc.z0, sc.zdot0)]


def bench_numpy(B, n_steps, dtype, repeats):
    leaves = numpy_leaves(workload(B, dtype))
    fn = lambda: simulate_numpy(*leaves, dt=DT, n_steps=n_steps, dtype=dtype)  # noqa: E731
    first, med, ts = time_median(fn, repeats)
    return dict(B=B, n_steps=n_steps, dtype=np.dtype(dtype).name, median_s=med, sample_steps_per_s=B * n_steps / med)


def _numpy_chunk(args):
    """One worker's share of :func:`bench_numpy_pool`: its leaves, run once untimed, then timed."""
    leaves, n_steps, dtype, start = args
    run = lambda: simulate_numpy(*leaves, dt=DT, n_steps=n_steps, dtype=dtype)  # noqa: E731
    if start is None:  # warm-up call: imports done, caches filled
        run()
        return None
    while time.time() < start:  # every worker starts together
        time.sleep(1e-3)
    t0 = time.perf_counter()
    run()
    return time.perf_counter() - t0


def bench_numpy_pool(B, n_steps, dtype, workers, repeats=2):
    """The NumPy twin on all cores: B samples dealt to ``workers`` processes (spawned, so none inherits JAX's
    threads), each running its share as one batch; rate = B x n_steps / the slowest worker's time (median over
    ``repeats``). The processes are started and warmed before the clock runs."""
    leaves = numpy_leaves(workload(B, dtype))
    share = -(-B // workers)
    parts = [
        [jax.tree_util.tree_map(lambda x, lo=lo: x[lo : lo + share], t) for t in leaves] for lo in range(0, B, share)
    ]
    with mp.get_context("spawn").Pool(len(parts)) as pool:
        pool.map(_numpy_chunk, [(p, n_steps, dtype, None) for p in parts])
        walls = []
        for _ in range(repeats):
            start = time.time() + 0.5
            walls.append(max(pool.map(_numpy_chunk, [(p, n_steps, dtype, start) for p in parts])))
    med = float(np.median(walls))
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=np.dtype(dtype).name,
        workers=len(parts),
        median_s=med,
        sample_steps_per_s=B * n_steps / med,
    )


def bench_scipy(n_samples, t_final):
    sc = workload(n_samples, jnp.float64)
    per = []
    nfev = []
    for i in range(n_samples):
        one = [
            jax.tree_util.tree_map(lambda x, i=i: np.asarray(x)[i], x)
            for x in (sc.plant, sc.model, sc.gains, sc.estimate, sc.z0, sc.zdot0)
        ]
        t0 = time.perf_counter()
        r = simulate_scipy(*one, t_final=t_final, rtol=1e-6)
        per.append(time.perf_counter() - t0)
        nfev.append(int(r.get("nfev", -1)))
    s_per_sample = float(np.median(per))
    # the same simulated time at dt = 1 ms is t_final / DT sample-steps
    return dict(
        n_samples=n_samples,
        t_final=t_final,
        s_per_sample=s_per_sample,
        nfev=nfev,
        equivalent_sample_steps_per_s=(t_final / DT) / s_per_sample,
    )


def flops_per_sample_step(B=1024, dtype=jnp.float32):
    """XLA's cost analysis of one compiled RK4 step of the batched loop, divided by the batch size: the XLA loop
    (``sim.kernel = "xla"``), whose graph holds the whole step -- XLA cannot count inside the fused step's native
    call, so the flop count of the default loop would be that of the metrics around it only."""
    sc = to_batch_last(workload(B, dtype))
    setup = SimSetup(dt=DT, n_steps=1, save_every=0, kernel="xla")
    c = jax.jit(lambda s: run(setup, s)).lower(sc).compile()
    ca = c.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca.get("flops", float("nan"))) / B, float(ca.get("transcendentals", 0.0)) / B


def fma_peak(dtype=jnp.float32, n=1 << 14, iters=4000):
    """Flop rate XLA reaches on an FMA-bound elementwise loop on all devices (the roofline ceiling used)."""
    devs = jax.devices()

    @jax.jit
    def k(x):
        def body(i, x):
            return x * 0.999 + 0.001, None

        return jax.lax.fori_loop(0, iters, lambda i, x: body(i, x)[0], x)

    xs = [jax.device_put(jnp.ones(n, dtype), d) for d in devs]
    jax.block_until_ready([k(x) for x in xs])
    t0 = time.perf_counter()
    jax.block_until_ready([k(x) for x in xs])
    dt = time.perf_counter() - t0
    return 2.0 * n * iters * len(devs) / dt


def bench_grad(B, n_steps, checkpoint, mode="reverse", tangents=2):
    """Gradient cost in a fresh process (so its peak RSS is its own); mode "reverse", "forward" (with ``tangents``)
    or "memory" (compile only)."""
    env = dict(os.environ, XLA_FLAGS="")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "afsmc_jax.bench.grad_memory",
            str(B),
            str(n_steps),
            str(checkpoint),
            mode,
            str(tangents),
        ],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])
