"""Where the time of the loop goes: the levers of the issue one at a time, and kernel time by named scope."""

from __future__ import annotations

import glob
import gzip
import json
import os
import re
import tempfile
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.core import simulate as sim
from afsmc_jax.core.batch import simulate_batch, to_batch_last
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.native import fused


def bench_levers(B=2048, n_steps=300, dtype=jnp.float32, repeats=3):
    """The levers of the issue, one at a time, on one device and one compiled chunk of B (same run, same workload).

    Each row changes one thing against the XLA loop (``sim.kernel = "xla"``: batch on the last axis, Schur
    solve, scan unroll 1, AFSMC): the fused step (``sim.kernel = "auto"``, the default: one native call per RK4
    step, :mod:`afsmc_jax.native.fused`), scan unroll, batch-first layout (``vmap`` of the per-sample code; the
    plain-JAX baseline adds the generic ``jnp.linalg.solve`` on the assembled D to it), no fuzzy basis (SMC-sat
    has the same loop without it: the difference is the basis's cost), the controller sampled once per step
    with zero-order hold (``control_every = 1``: a different closed loop, for digital controllers at 1/dt), the
    chunk size of ``simulate_batch`` on a batch of 4 B (cache), and batches where every sample diverges early
    or none does (frozen samples keep computing finite numbers: they should cost the same, not more).
    """
    base = SimSetup(dt=DT, n_steps=n_steps, save_every=0, kernel="xla")
    sc = workload(B, dtype)
    last = to_batch_last(sc)
    fresh = lambda setup: jax.jit(lambda a: sim.run(setup, a))  # noqa: E731  (a new cache entry per lever)
    shipped = fresh(base)
    cases = [("XLA loop (batch last, Schur, unroll 1)", shipped, last, 'sim.kernel = "xla"')]

    if fused.available():
        cases.append(("fused step (the default where it applies)", fresh(replace(base, kernel="auto")), last, ""))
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

    The XLA loop (``sim.kernel = "xla"``). Each kernel of the compiled loop is attributed to the
    ``jax.named_scope`` of its root operation (from the
    compiled HLO's metadata): fuzzy basis, controller (the rest of the law), plant (dynamics and solve), metrics,
    status checks, and the rest (RK4 stage arithmetic, state freezing, loop). Returns None if the trace cannot
    be read on this JAX build.
    """
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, kernel="xla")  # the XLA loop's kernels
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
    ran = {e.get("name") for e in events if e.get("ph") == "X" and e.get("name") in scope_of}
    kernels_by_scope = {}
    for name in ran:
        kernels_by_scope[scope_of[name]] = kernels_by_scope.get(scope_of[name], 0) + 1
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        kernels_per_step=len(ran),
        kernels_by_scope=kernels_by_scope,
        seconds_by_scope=totals,
        share_by_scope={k: v / total for k, v in totals.items()} if total else {},
    )
