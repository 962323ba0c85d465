"""``afsmc bench``: throughput of the batched closed loop against its alternatives, measured in one run.

Workload (issue "Performance"): the paper's closed loop -- AFSMC, consistent plant and controller model, RK4,
dt = 1 ms -- every sample with its own estimate factors (a_B up to 1.03, so some samples diverge) and gains,
metrics reduced inside the scan, no trajectory kept. Throughput is sample-steps per second (samples x steps
/ median wall time over repeats, compile excluded and reported apart). Measured side by side:

1. this project (:func:`simulate.simulate_batch`, batch on the last axis, chunked, sharded over all host
   devices), float32 and float64, several batch sizes;
2. :func:`numpy_reference.simulate_numpy`, the same loop in NumPy, batch on the last axis, structured solve;
3. scipy ``solve_ivp`` (RK45, rtol 1e-6) on one sample at a time;
4. a plain JAX formulation: ``vmap`` of a per-sample step that assembles D and uses ``jnp.linalg.solve``;
5. reverse-mode gradient of a batch-mean loss through the (checkpointed) scan, and its peak memory.

Writes ``results/bench/bench.json``, ``BENCHMARKS.md``, ``throughput.png`` and ``REPORT.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from afsmc_jax.core import model  # noqa: E402
from afsmc_jax.core.batch import simulate_batch, to_batch_last  # noqa: E402
from afsmc_jax.core.controllers import control  # noqa: E402
from afsmc_jax.core.integrators import rk4  # noqa: E402
from afsmc_jax.core.params import BoomParams, Estimate, Gains, as_dtype  # noqa: E402
from afsmc_jax.core.reference import paper_initial_state, paper_reference  # noqa: E402
from afsmc_jax.core.simulate import Scenario, SimSetup  # noqa: E402
from afsmc_jax.runtime.hostdevices import use_all_cores

DT = 1e-3


def workload(B: int, dtype, seed: int = 0) -> Scenario:
    """B samples with their own (a_D, a_C, a_B) and gains; a_B > ~1.005 leaves the bending modes with negative
    net stiffness ((1 - a_B) k_q + A lam < 0), so the a_B range [0.5, 1.03] makes some samples diverge."""
    rng = np.random.default_rng(seed)
    p = as_dtype(BoomParams(), dtype)
    z0, zd0 = paper_initial_state(dtype)
    lam = rng.uniform(60, 140, (B, 1)) * np.ones((1, 6))
    A = rng.uniform(2e4, 8e4, (B, 1)) * np.ones((1, 6))
    g = Gains.create()
    gains = Gains(
        lam=jnp.asarray(lam, dtype),
        A=jnp.asarray(A, dtype),
        K=jnp.broadcast_to(jnp.asarray(g.K, dtype), (B, 6)),
        phi=jnp.broadcast_to(jnp.asarray(g.phi, dtype), (B, 6)),
        gamma=jnp.broadcast_to(jnp.asarray(g.gamma, dtype), (B, 6)),
        centers=jnp.broadcast_to(jnp.asarray(g.centers, dtype), (B, 6, 5)),
        widths=jnp.broadcast_to(jnp.asarray(g.widths, dtype), (B, 6, 5)),
    )
    est = Estimate(
        a_D=jnp.asarray(rng.uniform(0.6, 1.2, B), dtype),
        a_C=jnp.asarray(rng.uniform(0.5, 1.2, B), dtype),
        a_B=jnp.asarray(rng.uniform(0.5, 1.03, B), dtype),
    )
    bcast = lambda t: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B, *jnp.shape(x))), t)  # noqa: E731
    return Scenario(plant=bcast(p), model=bcast(p), gains=gains, estimate=est, z0=bcast(z0), zdot0=bcast(zd0))


def _time(fn, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return first, float(np.median(ts)), ts


def bench_project(B, n_steps, dtype, chunk, repeats, devices):
    sc = workload(B, dtype)
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, transient=0.0)
    # one chunk per device at least, so every device has work
    ch = min(chunk, max(1, B // len(devices)))
    devs = devices if (len(devices) > 1 and B >= len(devices)) else None
    fn = lambda: simulate_batch(setup, sc, chunk_size=ch, devices=devs)  # noqa: E731
    first, med, ts = _time(fn, repeats)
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
        return (zdot, jnp.linalg.solve(D, rhs), out.theta_dot), out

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
    first, med, ts = _time(lambda: run(sc), repeats)
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        compile_plus_first_s=first,
        median_s=med,
        sample_steps_per_s=B * n_steps / med,
    )


def _numpy_leaves(sc):
    return [jax.tree_util.tree_map(np.asarray, x) for x in (sc.plant, sc.model, sc.gains, sc.estimate, sc.z0, sc.zdot0)]


def bench_numpy(B, n_steps, dtype, repeats):
    from afsmc_jax.numpy_reference import simulate_numpy

    leaves = _numpy_leaves(workload(B, dtype))
    fn = lambda: simulate_numpy(*leaves, dt=DT, n_steps=n_steps, dtype=dtype)  # noqa: E731
    first, med, ts = _time(fn, repeats)
    return dict(B=B, n_steps=n_steps, dtype=np.dtype(dtype).name, median_s=med, sample_steps_per_s=B * n_steps / med)


def bench_scipy(n_samples, t_final):
    from afsmc_jax.numpy_reference import simulate_scipy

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
    """XLA's cost analysis of one compiled RK4 step of the batched loop, divided by the batch size."""
    from afsmc_jax.core.batch import to_batch_last
    from afsmc_jax.core.simulate import run

    sc = to_batch_last(workload(B, dtype))
    setup = SimSetup(dt=DT, n_steps=1, save_every=0)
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


def bench_grad(B, n_steps, checkpoint, mode="reverse"):
    """Gradient cost in a fresh process (so its peak RSS is its own); mode "reverse" or "forward"."""
    env = dict(os.environ, XLA_FLAGS="")
    out = subprocess.run(
        [sys.executable, "-m", "afsmc_jax.bench.grad_memory", str(B), str(n_steps), str(checkpoint), mode],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_levers(B=2048, n_steps=300, dtype=jnp.float32, repeats=3):
    """The levers of the issue, one at a time, on one device and one compiled chunk of B (same run, same workload).

    Each row changes one thing against the shipped configuration (batch on the last axis, Schur solve, scan
    unroll 1, AFSMC): scan unroll, batch-first layout (``vmap`` of the per-sample code; the plain-JAX baseline
    adds the generic ``jnp.linalg.solve`` on the assembled D to it), no fuzzy basis (SMC-sat has the same
    loop without it: the difference is the basis's cost), the controller sampled once per step with zero-order
    hold (``control_every = 1``: a different closed loop, for digital controllers at 1/dt), the chunk size of
    ``simulate_batch`` on a batch of 4 B (cache), and batches where every sample diverges early or none does
    (frozen samples keep computing finite numbers: they should cost the same, not more).
    """
    from dataclasses import replace

    from afsmc_jax.core import simulate as sim
    from afsmc_jax.core.controllers import ControllerSpec

    base = SimSetup(dt=DT, n_steps=n_steps, save_every=0)
    sc = workload(B, dtype)
    last = to_batch_last(sc)
    fresh = lambda setup: jax.jit(lambda a: sim.run(setup, a))  # noqa: E731  (a new cache entry per lever)
    shipped = fresh(base)
    cases = [("shipped (batch last, Schur, unroll 1)", shipped, last, "")]
    for u in (2, 4):
        cases.append((f"scan unroll {u}", fresh(replace(base, unroll=u)), last, ""))
    cases.append(("batch first (vmap of one sample)", jax.jit(jax.vmap(lambda a: sim.run(base, a))), sc, ""))
    cases.append(
        (
            "no fuzzy basis (SMC-sat, same loop)",
            fresh(replace(base, controller=ControllerSpec(kind="smc_sat"))),
            last,
            "",
        )
    )
    cases.append(
        (
            "controller sampled every step (ZOH at dt)",
            fresh(replace(base, control_every=1)),
            last,
            "a different closed loop: u held over each step",
        )
    )
    big = workload(4 * B, dtype)
    for c in (B // 4, B, 4 * B):
        cases.append(
            (
                f"chunk {c} of a batch of {4 * B}",
                lambda a, c=c: simulate_batch(base, a, chunk_size=c),
                big,
                "simulate_batch, one device",
            )
        )
    for label, aB in (("every sample diverges early", 1.2), ("no sample diverges", 1.0)):
        est = sc.estimate
        sc2 = to_batch_last(sc._replace(estimate=type(est)(a_D=est.a_D, a_C=est.a_C, a_B=jnp.full_like(est.a_B, aB))))
        cases.append((label, shipped, sc2, ""))  # new values only: the same compiled function
    # compile everything first, then time the cases round-robin, so a slow drift of the machine's speed over the
    # run is shared by every row instead of biasing the later ones
    first = []
    for i, (label, run, arg, _) in enumerate(cases):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(run(arg))
        first.append(time.perf_counter() - t0)
        if "diverges" in label:
            cases[i] = (label, run, arg, f"{int(np.sum(np.asarray(sol.status) != 0))} of {B} diverged")
    times = [[] for _ in cases]
    for _ in range(max(1, repeats)):
        for i, (_, run, arg, _) in enumerate(cases):
            t0 = time.perf_counter()
            jax.block_until_ready(run(arg))
            times[i].append(time.perf_counter() - t0)
    rows = []
    for (label, _, arg, note), f, ts in zip(cases, first, times, strict=True):
        med = float(np.median(ts))
        n = 4 * B if arg is big else B
        rows.append(
            dict(
                lever=label,
                B=n,
                n_steps=n_steps,
                dtype=jnp.dtype(dtype).name,
                median_s=med,
                compile_s=max(f - med, 0.0),
                sample_steps_per_s=n * n_steps / med,
                note=note,
            )
        )
        print(f"  lever   {label:<38} {rows[-1]['sample_steps_per_s']:.3g} sample-steps/s", flush=True)
    return rows


def profile_by_scope(B=2048, n_steps=50, dtype=jnp.float32):
    """Where the time of one compiled chunk goes: XLA's per-kernel times (jax.profiler) summed by named scope.

    Each kernel of the compiled loop is attributed to the ``jax.named_scope`` of its root operation (from the
    compiled HLO's metadata): fuzzy basis, controller (the rest of the law), plant (dynamics and solve), metrics,
    status checks, and the rest (RK4 stage arithmetic, state freezing, loop). Returns None if the trace cannot
    be read on this JAX build.
    """
    import glob
    import gzip
    import re
    import tempfile

    from afsmc_jax.core import simulate as sim

    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0)
    last = to_batch_last(workload(B, dtype))
    run = jax.jit(lambda a: sim.run(setup, a))
    jax.block_until_ready(run(last))
    hlo = run.lower(last).compile().as_text()
    scope_of = {}
    for m in re.finditer(r"%([\w.\-]+) = [^\n]*?metadata=\{op_name=\"([^\"]*)\"", hlo):
        op = m.group(2)
        scope = next((k for k in ("fuzzy_basis", "controller", "plant", "metrics", "status") if k in op), "rest")
        scope_of[m.group(1)] = scope
    try:
        with tempfile.TemporaryDirectory() as d:
            with jax.profiler.trace(d, create_perfetto_trace=True):
                jax.block_until_ready(run(last))
            (path,) = glob.glob(os.path.join(d, "**", "*.trace.json.gz"), recursive=True)
            with gzip.open(path) as fh:
                trace = json.load(fh)
    except Exception as exc:  # the profiler is optional for the benchmark's other figures
        print(f"  profile: not available ({exc})", flush=True)
        return None
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    totals = {}
    for e in events:
        if e.get("ph") == "X" and e.get("name") in scope_of:
            totals[scope_of[e["name"]]] = totals.get(scope_of[e["name"]], 0.0) + e["dur"] * 1e-6
    total = sum(totals.values())
    n_kernels = len({e.get("name") for e in events if e.get("ph") == "X" and e.get("name") in scope_of})
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        kernels_per_step=n_kernels,
        seconds_by_scope=totals,
        share_by_scope={k: v / total for k, v in totals.items()} if total else {},
    )


def machine():
    flags = set()
    model_name = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
                if line.startswith("model name"):
                    model_name = line.split(":", 1)[1].strip()
    except OSError:
        pass
    from afsmc_jax.runtime.provenance import versions

    return dict(
        cpu=model_name,
        cores=os.cpu_count(),
        simd=sorted(f for f in flags if f in {"sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16"}),
        **versions(),
    )


def _identical(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    )


def check_sharding_bit_identical(B=512, n_steps=100):
    """{dtype: {"chunks_over_devices": bool, "spmd_named_sharding": bool}} against one device, same chunk size.

    The first is what :func:`simulate_batch` does with ``devices``; the second splits one chunk's batch axis
    with a NamedSharding (the SPMD partitioner compiles its own program) and is measured for comparison.
    """
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from afsmc_jax.core.batch import simulate_batch_last, to_batch_first, to_batch_last

    devs = jax.devices()
    if len(devs) < 2:
        return None
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        sc = workload(B, dtype)
        setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0)
        ch = B // len(devs)
        one = simulate_batch(setup, sc, chunk_size=ch, devices=None)
        spread = simulate_batch(setup, sc, chunk_size=ch, devices=devs)
        mesh = Mesh(np.array(devs), ("batch",))
        last = jax.tree_util.tree_map(
            lambda x: jax.device_put(x, NamedSharding(mesh, PartitionSpec(*([None] * (x.ndim - 1)), "batch"))),
            to_batch_last(sc),
        )
        spmd = to_batch_first(simulate_batch_last(setup, last))
        full = simulate_batch(setup, sc, chunk_size=B, devices=None)
        out[jnp.dtype(dtype).name] = dict(
            chunks_over_devices=_identical(one, spread), spmd_named_sharding=_identical(full, spmd)
        )
    return out


def reduced_metrics(sc: Scenario, dt: float, t_final: float = 3.0, transient: float = 1.0) -> dict:
    """RMS and peak tracking error, peak deflection and RMS u of one run (metrics over t >= transient)."""
    from afsmc_jax.core.simulate import simulate

    m = simulate(SimSetup(dt=dt, n_steps=int(round(t_final / dt)), save_every=0, transient=transient), sc).metrics
    n = np.asarray(m.n)
    return dict(
        rms_e=np.sqrt(np.asarray(m.sum_e2) / n),
        max_e=np.asarray(m.max_e),
        max_q=np.asarray(m.max_q),
        rms_u=np.sqrt(np.asarray(m.sum_u2) / n),
    )


def check_dt_accuracy() -> dict:
    """{dtype: largest relative difference of :func:`reduced_metrics` between dt = 1 ms and dt / 10} (paper run)."""
    from afsmc_jax.core.reference import paper_initial_state

    out = {}
    for dtype in (jnp.float64, jnp.float32):
        p = as_dtype(BoomParams(), dtype)
        z0, zd0 = paper_initial_state(dtype)
        sc = Scenario(
            plant=p,
            model=p,
            gains=as_dtype(Gains.create(), dtype),
            estimate=as_dtype(Estimate(), dtype),
            z0=z0,
            zdot0=zd0,
        )
        coarse, fine = reduced_metrics(sc, DT), reduced_metrics(sc, DT / 10)
        out[jnp.dtype(dtype).name] = max(float(np.max(np.abs(coarse[k] / fine[k] - 1))) for k in coarse)
    return out


def check_f32_vs_f64(B=256, n_steps=1000):
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, transient=0.5)
    a = simulate_batch(setup, workload(B, jnp.float64))
    b = simulate_batch(setup, workload(B, jnp.float32))
    ok = (np.asarray(a.status) == 0) & (np.asarray(b.status) == 0)

    def rms(s):  # samples that failed before the transient reduced no step (n = 0): nan, excluded below by ok
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(np.asarray(s.metrics.sum_e2)[:, :2] / np.asarray(s.metrics.n)[:, None])

    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(rms(b) - rms(a)) / rms(a)
    return dict(
        samples=B,
        both_ok=int(ok.sum()),
        status_agree=int(np.sum(np.asarray(a.status) == np.asarray(b.status))),
        max_rel_diff_rms_e_theta=float(rel[ok].max()) if ok.any() else None,
    )


def _check_args(ap: argparse.ArgumentParser, args) -> list[int]:
    """The batch sizes; every bad option is reported (naming it) before anything is compiled or written."""
    try:
        batches = [int(b) for b in args.batches.split(",")]
    except ValueError:
        ap.error(f"--batches must be a comma-separated list of positive integers, got {args.batches!r}")
    if not batches or min(batches) < 1:
        ap.error(f"--batches must be a comma-separated list of positive integers, got {args.batches!r}")
    for name in (
        "steps",
        "chunk",
        "repeats",
        "plain_batch",
        "grad_samples",
        "grad_steps",
        "memory_samples",
        "memory_steps",
        "lever_batch",
    ):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not args.max_sample_steps >= 1:
        ap.error(f"--max-sample-steps must be >= 1, got {args.max_sample_steps}")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        ap.error(f"--out: {args.out} exists and is not a directory")
    return batches


def main(argv=None) -> int:
    # one host device per core, requested before the JAX backend starts (importing this module does not start it)
    use_all_cores()
    ap = argparse.ArgumentParser(prog="afsmc bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--batches", default="1,64,1024,4096,16384,65536")
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed run (sample-steps/s is reported)")
    ap.add_argument("--max-sample-steps", type=float, default=2e7, help="cap on B x steps per timed run")
    ap.add_argument("--chunk", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plain-batch", type=int, default=256, help="batch of the plain vmap+solve baseline")
    ap.add_argument("--grad-samples", type=int, default=256)
    ap.add_argument("--grad-steps", type=int, default=10_000)
    ap.add_argument("--memory-samples", type=int, default=256, help="size of the compile-only gradient memory check")
    ap.add_argument("--memory-steps", type=int, default=10_000)
    ap.add_argument("--lever-batch", type=int, default=2048, help="batch (one chunk, one device) of the lever table")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = ap.parse_args(argv)
    batches = _check_args(ap, args)
    if args.quick:
        batches, args.steps, args.repeats, args.grad_samples, args.grad_steps = [1, 64, 1024], 100, 1, 16, 200
        args.memory_samples, args.memory_steps, args.lever_batch = 16, 400, 256
    devices = jax.devices()
    argv = list(sys.argv[1:] if argv is None else argv)
    res = dict(
        command=" ".join(["afsmc", "bench", *argv]),
        machine=machine(),
        dt=DT,
        workload="AFSMC, consistent plant+model, RK4, dt=1 ms, own a_D/a_C/a_B "
        "(a_B in [0.5, 1.03]) and lam/A per sample, metrics reduced in the scan",
        project=[],
    )
    print(f"afsmc bench: {len(devices)} devices {[str(d) for d in devices]}", flush=True)
    for dtype in (jnp.float32, jnp.float64):
        for B in batches:
            n = max(10, min(args.steps, int(args.max_sample_steps // B)))
            r = bench_project(B, n, dtype, args.chunk, args.repeats, devices)
            res["project"].append(r)
            print(
                f"  project {r['dtype']} B={B:>6} steps={n}: {r['sample_steps_per_s']:.3g} sample-steps/s "
                f"(compile {r['compile_s']:.1f} s, {r['failed']} diverged)",
                flush=True,
            )
    nb = min(1024, max(batches))
    res["numpy"] = [
        bench_numpy(nb, max(10, args.steps // 5), dt, max(1, args.repeats - 1)) for dt in (np.float32, np.float64)
    ]
    for r in res["numpy"]:
        print(f"  numpy   {r['dtype']} B={r['B']}: {r['sample_steps_per_s']:.3g} sample-steps/s", flush=True)
    res["plain_jax"] = [
        bench_plain_jax(args.plain_batch, max(10, args.steps // 10), dt, args.repeats)
        for dt in (jnp.float32, jnp.float64)
    ]
    for r in res["plain_jax"]:
        print(f"  plain   {r['dtype']} B={r['B']}: {r['sample_steps_per_s']:.3g} sample-steps/s", flush=True)
    res["scipy"] = bench_scipy(2 if not args.quick else 1, 0.2 if not args.quick else 0.02)
    print(
        f"  scipy   {res['scipy']['s_per_sample']:.3g} s per sample for {res['scipy']['t_final']} s simulated",
        flush=True,
    )
    ck = int(round(np.sqrt(args.grad_steps)))
    res["grad"] = bench_grad(args.grad_samples, args.grad_steps, ck, "reverse")
    print(f"  grad    {res['grad']}", flush=True)
    res["grad_forward"] = bench_grad(args.grad_samples, args.grad_steps, ck, "forward")
    print(f"  grad fwd {res['grad_forward']}", flush=True)
    ckm = int(round(np.sqrt(args.memory_steps)))
    res["grad_memory"] = bench_grad(args.memory_samples, args.memory_steps, ckm, "memory")
    print(f"  grad memory {res['grad_memory']}", flush=True)
    res["levers"] = bench_levers(args.lever_batch, max(10, min(args.steps, 300)), jnp.float32, args.repeats)
    res["profile"] = profile_by_scope(args.lever_batch, 50)
    print(f"  profile {res['profile']}", flush=True)
    fl, tr = flops_per_sample_step()
    res["roofline"] = dict(
        flops_per_sample_step=fl,
        transcendentals_per_sample_step=tr,
        fma_peak_flops_f32=fma_peak(jnp.float32),
        fma_peak_flops_f64=fma_peak(jnp.float64),
    )
    res["sharding_bit_identical"] = check_sharding_bit_identical()
    res["f32_vs_f64"] = check_f32_vs_f64()
    res["dt_accuracy"] = check_dt_accuracy()
    print(f"  dt vs dt/10: {res['dt_accuracy']}", flush=True)
    write_outputs(res, args.out)
    from afsmc_jax.app import report

    print(f"wrote {report.write(os.path.dirname(os.path.abspath(args.out)))}")
    return 0


def _grad_memory_text(res) -> str:
    gm = res.get("grad_memory")
    if not gm:
        return ""
    return (
        f"Gradient memory at the issue's size ({gm['B']} samples x {gm['n_steps']} steps = {gm['n_steps'] * DT:g} s, "
        f"reverse mode, nested checkpointing with blocks of {gm['checkpoint']}; compiled, not run): XLA's buffers "
        f"{_fmt_mb(gm.get('xla_temp_plus_output_mb'))} (target <= 2 GB); compile {gm['compile_s']:.0f} s, peak RSS of "
        f"that process {gm['peak_rss_mb']:.0f} MB. Scheme: sqrt(n) blocks, each block and each step inside it "
        "rematerialised, so the backward pass keeps n/k block carries and k step carries."
    )


def _lever_text(res) -> str:
    rows = res.get("levers") or []
    if not rows:
        return "(not measured)"
    base = rows[0]["sample_steps_per_s"]
    body = "\n".join(
        f"| {r['lever']} | {r['B']} | {r['sample_steps_per_s']:.3g} | {r['sample_steps_per_s'] / base:.2f} | "
        f"{r['compile_s']:.1f} | {r['note']} |"
        for r in rows
    )
    return (
        "| lever | batch | sample-steps/s | vs shipped | compile [s] | note |\n|---|---|---|---|---|---|\n"
        + body
        + "\n\n"
        f"{rows[0]['n_steps']} steps. The structured (Schur) solve against a generic one is "
        "the plain-JAX row above (batch first + `jnp.linalg.solve`) against the batch-first row here."
    )


def _profile_text(res) -> str:
    pr = res.get("profile")
    if not pr:
        return ""
    order = sorted(pr["share_by_scope"].items(), key=lambda kv: -kv[1])
    names = dict(
        fuzzy_basis="fuzzy basis xi(s) (30 Gaussians per stage)",
        controller="rest of the control law",
        plant="plant dynamics and Schur solve",
        metrics="in-scan metrics",
        status="divergence checks",
        rest="RK4 stage sums, state freezing, loop",
    )
    body = "\n".join(f"| {names.get(k, k)} | {100 * v:.0f} % |" for k, v in order)
    return (
        f"Where the time goes (XLA's per-kernel times from `jax.profiler`, summed by `jax.named_scope`; B = {pr['B']}, "
        f"{pr['n_steps']} steps, {pr['dtype']}, {pr['kernels_per_step']} distinct kernels in the loop body):\n\n"
        "| part | share |\n|---|---|\n" + body
    )


def _best(res, dtype):
    rows = [r for r in res["project"] if r["dtype"] == dtype]
    return max(rows, key=lambda r: r["sample_steps_per_s"])


def _dt_text(res) -> str:
    acc = res.get("dt_accuracy") or {}
    return ", ".join(f"{100 * v:.2g} % ({k})" for k, v in acc.items()) or "not measured"


def _fmt_mb(x):
    return "n/a" if x is None else f"{x:.3g} MB"


def write_outputs(res, out):
    os.makedirs(out, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for dtype, c in (("float32", "C0"), ("float64", "C1")):
        rows = [r for r in res["project"] if r["dtype"] == dtype]
        ax.loglog(
            [r["B"] for r in rows], [r["sample_steps_per_s"] for r in rows], "o-", color=c, label=f"afsmc_jax {dtype}"
        )
    for r, ls in zip(res["numpy"], ("--", ":"), strict=True):
        ax.axhline(r["sample_steps_per_s"], color="C2", ls=ls, label=f"NumPy reference {r['dtype']} (B={r['B']})")
    for r, ls in zip(res["plain_jax"], ("--", ":"), strict=True):
        ax.axhline(r["sample_steps_per_s"], color="C3", ls=ls, label=f"plain JAX vmap+solve {r['dtype']} (B={r['B']})")
    ax.axhline(res["scipy"]["equivalent_sample_steps_per_s"], color="C4", label="scipy solve_ivp RK45 (per sample)")
    ax.set(xlabel="batch size", ylabel="sample-steps / s", title="Closed-loop throughput (this machine)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "throughput.png"), dpi=110)
    plt.close(fig)

    b32, b64 = _best(res, "float32"), _best(res, "float64")
    np32 = res["numpy"][0]["sample_steps_per_s"]
    np64 = res["numpy"][1]["sample_steps_per_s"]
    pj32 = res["plain_jax"][0]["sample_steps_per_s"]
    pj64 = res["plain_jax"][1]["sample_steps_per_s"]
    sp = res["scipy"]["equivalent_sample_steps_per_s"]
    rf = res["roofline"]
    rows = "\n".join(
        f"| {r['dtype']} | {r['B']} | {r['n_steps']} | {r['chunk']} | {r['devices']} | {r['sample_steps_per_s']:.3g} | "
        f"{r['compile_s']:.1f} | {r['failed']} |"
        for r in res["project"]
    )
    big = [r for r in res["project"] if r["B"] >= 1024]
    flat = {
        d: min(r["sample_steps_per_s"] for r in big if r["dtype"] == d) / _best(res, d)["sample_steps_per_s"]
        for d in ("float32", "float64")
        if any(r["dtype"] == d for r in big)
    }
    g = res["grad"]
    gf = res.get("grad_forward") or dict(
        grad_s=float("nan"), grad_over_forward=float("nan"), finite=None, peak_rss_mb=float("nan")
    )
    m = res["machine"]
    text = f"""# Benchmark: batched closed-loop throughput

Rerun: `{res.get("command", "afsmc bench")}` (code: `afsmc_jax/bench/main.py`; raw numbers and machine in `bench.json`). Machine: {m["cpu"]},
{m["cores"]} cores, SIMD {", ".join(m["simd"])}; jax {m["jax"]}, {len(m["devices"])} host devices. Workload: {res["workload"]}.
Medians over repeats, compile reported apart, `block_until_ready`.

| dtype | batch | steps | chunk | devices | sample-steps/s | compile [s] | diverged |
|---|---|---|---|---|---|---|---|
{rows}

## Against the alternatives (same workload, same run)

| | float32 | float64 |
|---|---|---|
| afsmc_jax, best batch | {b32["sample_steps_per_s"]:.3g} (B={b32["B"]}) | {b64["sample_steps_per_s"]:.3g} (B={b64["B"]}) |
| NumPy reference, batch on last axis (B={res["numpy"][0]["B"]}) | {np32:.3g} ({b32["sample_steps_per_s"] / np32:.2g}x) | {np64:.3g} ({b64["sample_steps_per_s"] / np64:.2g}x) |
| plain JAX, vmap + jnp.linalg.solve (B={res["plain_jax"][0]["B"]}) | {pj32:.3g} ({b32["sample_steps_per_s"] / pj32:.2g}x) | {pj64:.3g} ({b64["sample_steps_per_s"] / pj64:.2g}x) |
| scipy solve_ivp RK45 rtol 1e-6, one sample | | {sp:.3g} equivalent ({b64["sample_steps_per_s"] / sp:.3g}x; {res["scipy"]["s_per_sample"]:.3g} s per sample per {res["scipy"]["t_final"]} s) |

Throughput over batch sizes 1024-65536, worst as a fraction of best: {", ".join(f"{k} {v:.2f}" for k, v in flat.items())}.

Gradient (reverse mode through the scan, nested checkpointing with blocks of {g["checkpoint"]} steps, float64,
{g["B"]} samples x {g["n_steps"]} steps): forward {g["forward_s"]:.3g} s, gradient {g["grad_s"]:.3g} s
(**{g["grad_over_forward"]:.2g}x** the forward), finite: {g["finite"]}, peak RSS of the process {g["peak_rss_mb"]:.0f} MB
(compilation included), XLA's buffers of the compiled gradient {_fmt_mb(g.get("xla_temp_plus_output_mb"))}. The gradient is
with respect to every sample's own lam and A (12 B parameters), so reverse mode is the only sensible mode.
Forward mode for two common factors on lam and A (`jax.jacfwd`, 2 tangents, no checkpointing needed), as a tuner
with few shared gains would use it: gradient {gf["grad_s"]:.3g} s (**{gf["grad_over_forward"]:.2g}x** the forward),
finite: {gf["finite"]}, peak RSS {gf["peak_rss_mb"]:.0f} MB, XLA buffers {_fmt_mb(gf.get("xla_temp_plus_output_mb"))}.

Roofline: XLA's cost analysis counts {rf["flops_per_sample_step"]:.0f} flops and {rf["transcendentals_per_sample_step"]:.0f}
transcendentals per sample-step; at the best float32 rate that is {rf["flops_per_sample_step"] * b32["sample_steps_per_s"] / 1e9:.2g}
GFLOP/s against {rf["fma_peak_flops_f32"] / 1e9:.3g} GFLOP/s that XLA reaches on an FMA-bound loop on all devices
({100 * rf["flops_per_sample_step"] * b32["sample_steps_per_s"] / rf["fma_peak_flops_f32"]:.2g} %); float64
{rf["flops_per_sample_step"] * b64["sample_steps_per_s"] / 1e9:.2g} of {rf["fma_peak_flops_f64"] / 1e9:.3g} GFLOP/s.

{_grad_memory_text(res)}

## Levers (one at a time; one device, one compiled chunk, float32, same run)

{_lever_text(res)}

{_profile_text(res)}

## Accuracy kept

RK4 at dt = 1 ms against dt = 0.1 ms (paper scenario, metrics over 1-3 s): RMS and peak tracking error, peak
deflection and RMS u agree within 1 % in float64 and float32 (`tests/test_simulate.py::test_default_dt_agrees_with_a_tenth_of_it`);
largest relative difference in this run: {_dt_text(res)}. float32 against float64: `test_float32_matches_float64` (RMS angle error within 1 %) and
the line below.

## Accelerators

{res.get("accelerator") or "No accelerator was lent to the session that ran this benchmark, so there are no GPU figures. Nothing in the hot path is CPU-specific (chunks are dealt to whatever `jax.devices()` lists), but it has not been run on a GPU."}

## Devices and bit-identity

Chunks spread over {len(m["devices"])} host devices vs one device (same chunk size), bit-identical: {res["sharding_bit_identical"]}
(`chunks_over_devices` is what `simulate_batch(devices=...)` does; `spmd_named_sharding`, one chunk split with a
NamedSharding, is shown for comparison).
float32 vs float64 on the same {res["f32_vs_f64"]["samples"]} samples: status agrees on {res["f32_vs_f64"]["status_agree"]},
max relative difference of RMS angle error over samples ok in both {res["f32_vs_f64"]["max_rel_diff_rms_e_theta"]:.2g}.

![throughput](throughput.png)
"""
    with open(os.path.join(out, "BENCHMARKS.md"), "w") as fh:
        fh.write(text)
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write(text.replace("# Benchmark: batched closed-loop throughput", "# Performance benchmark"))
    from afsmc_jax.runtime.fileio import write_json

    write_json(os.path.join(out, "bench.json"), res, default=str)
    print(f"wrote {out}/bench.json, BENCHMARKS.md, throughput.png")


if __name__ == "__main__":
    sys.exit(main())
