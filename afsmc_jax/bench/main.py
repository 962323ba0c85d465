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
5. reverse-mode gradient of a batch-mean loss through the (checkpointed) scan, and its peak memory;
6. the throughput against the number of assumed modes per beam, and the structured mass solve against batched LU
   (:mod:`afsmc_jax.bench.modes`);
7. diffrax (``vmap`` over ``diffeqsolve`` on the project's right-hand side: fixed-step RK4 and Tsit5 at rtol 1e-6)
   on one device against the project on one device (:mod:`afsmc_jax.bench.diffrax_peer`; the ``bench`` extra).

Writes ``results/bench/bench.json``, ``BENCHMARKS.md``, ``throughput.png`` and ``REPORT.md``.

Code: :mod:`afsmc_jax.bench.workload` (the workload and the timing), :mod:`~afsmc_jax.bench.peers` (1-5 and the
roofline), :mod:`~afsmc_jax.bench.levers` (levers, profile by named scope), :mod:`~afsmc_jax.bench.checks`
(machine, bit-identity, accuracy), :mod:`~afsmc_jax.bench.report` (the outputs); this module is the command line.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench import diffrax_peer, numba_peer, simd_peer
from afsmc_jax.bench.checks import check_dt_accuracy, check_f32_vs_f64, check_sharding_bit_identical, machine
from afsmc_jax.bench.cli import DEFAULT_OUT, check_args
from afsmc_jax.bench.generated import bench_generated
from afsmc_jax.bench.kinds import bench_kinds
from afsmc_jax.bench.levers import bench_levers, profile_by_scope
from afsmc_jax.bench.modes import bench_modes
from afsmc_jax.bench.peers import (
    bench_grad,
    bench_numpy,
    bench_numpy_pool,
    bench_plain_jax,
    bench_project,
    bench_scipy,
    flops_per_sample_step,
    fma_peak,
)
from afsmc_jax.bench.report import write_outputs
from afsmc_jax.bench.startup import bench_startup
from afsmc_jax.bench.workload import DT
from afsmc_jax.native import fused
from afsmc_jax.runtime.fileio import publish_dir, staging_dir


def _kernel_text() -> str:
    """How the project's rows integrate a step (the default sim.kernel = "auto")."""
    if fused.available():
        return f'the fused step (sim.kernel = "auto", the default: one native call per RK4 step, {fused.description()})'
    return f'the XLA loop (sim.kernel = "auto" without the fused step: {fused.description()})'


def run(ap: argparse.ArgumentParser, args, argv=None) -> int:
    """The bench of the parsed arguments (``afsmc bench``: :mod:`afsmc_jax.bench.cli` parses them)."""
    batches, modes = check_args(ap, args)
    if args.quick:
        batches, args.steps, args.repeats, args.grad_samples, args.grad_steps = [1, 64, 1024], 100, 1, 16, 200
        args.grad_small_samples, args.grad_small_steps = 8, 100
        args.memory_samples, args.memory_steps, args.lever_batch = 16, 400, 256
        args.modes_batch, modes, args.diffrax_batch = 64, [1, 2, 3], 16
    devices = jax.devices()
    argv = list(sys.argv[1:] if argv is None else argv)
    res = dict(
        command=" ".join(["afsmc", "bench", *argv]),
        machine=machine(),
        dt=DT,
        workload="AFSMC, consistent plant+model, RK4, dt=1 ms, own a_D/a_C/a_B "
        "(a_B in [0.5, 1.03]) and lam/A per sample, metrics reduced in the scan",
        kernel=_kernel_text(),
        project=[],
    )
    print(f"afsmc bench: {len(devices)} devices {[str(d) for d in devices]}", flush=True)
    say = _stages(2 * len(batches) + 25)  # one call per measurement below: a bar on a terminal, lines in a log
    for dtype in (jnp.float32, jnp.float64):
        for B in batches:
            n = max(10, min(args.steps, int(args.max_sample_steps // B)))
            r = bench_project(B, n, dtype, args.chunk, args.repeats, devices)
            res["project"].append(r)
            say(
                f"  project {r['dtype']} B={B:>6} steps={n}: {r['sample_steps_per_s']:.3g} sample-steps/s "
                f"(compile {r['compile_s']:.1f} s, {r['failed']} diverged)"
            )
    nb = min(1024, max(batches))
    # per core: the project on one device (chunks of --chunk), the batch of the NumPy and Numba rows
    res["project_one_device"] = [
        bench_project(
            nb, min(args.steps, max(10, int(args.max_sample_steps // nb))), dt, args.chunk, args.repeats, devices[:1]
        )
        for dt in (jnp.float32, jnp.float64)
    ]
    for r in res["project_one_device"]:
        say(f"  project one device {r['dtype']} B={r['B']}: {r['sample_steps_per_s']:.3g} sample-steps/s")
    res["numpy"] = [
        bench_numpy(nb, max(10, args.steps // 5), dt, max(1, args.repeats - 1)) for dt in (np.float32, np.float64)
    ]
    for r in res["numpy"]:
        say(f"  numpy   {r['dtype']} B={r['B']}: {r['sample_steps_per_s']:.3g} sample-steps/s")
    res["numpy_pool"] = [
        bench_numpy_pool(nb * args.numpy_workers, max(10, args.steps // 5), dt, args.numpy_workers)
        for dt in (np.float32, np.float64)
    ]
    say(
        f"  numpy x {args.numpy_workers} processes: "
        + ", ".join(f"{r['dtype']} {r['sample_steps_per_s']:.3g}" for r in res["numpy_pool"])
        + " sample-steps/s"
    )
    if numba_peer.available():
        res["numba"] = [numba_peer.bench_numba(nb, args.steps, dt, args.repeats) for dt in (np.float32, np.float64)]
        say(
            "  numba   "
            + ", ".join(
                f"{r['dtype']}: {r['all_threads']['sample_steps_per_s']:.3g} ({r['threads']} threads), "
                f"{r['one_thread']['sample_steps_per_s']:.3g} (one)"
                for r in res["numba"]
            )
            + " sample-steps/s"
        )
    else:
        res["numba"] = None
        say("  numba not installed (pip install -e '.[bench]'): not measured")
    if simd_peer.available():
        res["simd"] = [simd_peer.bench_simd(nb, args.steps, dt, args.repeats) for dt in (np.float32, np.float64)]
        say(
            "  simd    "
            + ", ".join(
                f"{r['dtype']} x {r['lanes']} lanes: {r['all_threads']['sample_steps_per_s']:.3g} ({r['threads']} "
                f"threads), {r['one_thread']['sample_steps_per_s']:.3g} (one)"
                for r in res["simd"]
            )
            + " sample-steps/s"
        )
    else:
        res["simd"] = None
        say(f"  simd kernel not measured: {simd_peer.why_not()}")
    res["plain_jax"] = [
        bench_plain_jax(args.plain_batch, max(10, args.steps // 10), dt, args.repeats)
        for dt in (jnp.float32, jnp.float64)
    ]
    for r in res["plain_jax"]:
        say(f"  plain   {r['dtype']} B={r['B']}: {r['sample_steps_per_s']:.3g} sample-steps/s")
    if diffrax_peer.available():
        nd = max(10, min(args.steps, 500))
        res["diffrax"] = [
            diffrax_peer.bench_diffrax(args.diffrax_batch, nd, dt, max(1, args.repeats - 1))
            for dt in (jnp.float32, jnp.float64)
        ]
        say(
            "  diffrax "
            + ", ".join(
                f"{r['dtype']}: rk4 {r['rk4']['sample_steps_per_s']:.3g}, tsit5 {r['tsit5']['sample_steps_per_s']:.3g}"
                for r in res["diffrax"]
            )
            + " sample-steps/s"
        )
    else:
        res["diffrax"] = None
        say("  diffrax not installed (pip install -e '.[bench]'): not measured")
    res["scipy"] = bench_scipy(2 if not args.quick else 1, 0.2 if not args.quick else 0.02)
    say(f"  scipy   {res['scipy']['s_per_sample']:.3g} s per sample for {res['scipy']['t_final']} s simulated")
    res["gradients"] = []
    for B, n, tangents in (
        (args.grad_small_samples, args.grad_small_steps, (1, 2, 4, 8)),
        (args.grad_samples, args.grad_steps, (2,)),
    ):
        ck = int(round(np.sqrt(n)))
        cases = [(n, "reverse", 2), (ck, "reverse", 2)] + [(0, "forward", p) for p in tangents]
        for c, mode, p in cases:
            r = bench_grad(B, n, c, mode, p)
            res["gradients"].append(r)
            say(
                f"  grad    {B} x {n} {mode} ({r['remat'] if mode == 'reverse' else f'{p} tangents'}): "
                f"{r['grad_over_forward']:.3g}x the forward, {r['grad_s']:.3g} s, "
                f"XLA {r['xla_temp_plus_output_mb']:.3g} MB"
            )
    ckm = int(round(np.sqrt(args.memory_steps)))
    res["grad_memory"] = bench_grad(args.memory_samples, args.memory_steps, ckm, "memory")
    say(f"  grad memory {res['grad_memory']}")
    res["levers"] = bench_levers(args.lever_batch, max(10, min(args.steps, 300)), jnp.float32, args.repeats)
    res["modes"] = bench_modes(args.modes_batch, max(10, min(args.steps, 300)), modes, jnp.float32, args.repeats)
    say(
        "  modes   "
        + ", ".join(f"n={r['n']}: {r['sample_steps_per_s']:.3g}" for r in res["modes"]["loop"])
        + " sample-steps/s"
    )
    res["kinds"] = bench_kinds(args.lever_batch, max(10, min(args.steps, 300)), jnp.float32, args.repeats)
    say(
        "  kinds   "
        + ", ".join(f"{r['kind']} ({r['backend']}): {r['sample_steps_per_s']:.3g}" for r in res["kinds"])
        + " sample-steps/s"
    )
    B, n, rounds = (512, 200, 1) if args.quick else (4096, 1000, args.repeats)
    res["generated"] = bench_generated(B, n, rounds)
    say(
        "  generated "
        + ", ".join(
            f"{r['config']} {r['dtype']}: x{r['generated_vs_xla']:.3g} of the XLA loop"
            for r in res["generated"]["rows"]
            if r["generated_vs_xla"] is not None
        )
    )
    res["profile"] = profile_by_scope(args.lever_batch, 50)
    say(f"  profile {res['profile']}")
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
    say(f"  dt vs dt/10: {res['dt_accuracy']}")
    res["startup"] = bench_startup(1 if args.quick else 3, ("sim.t_final=0.5",) if args.quick else ())
    say(
        "  startup afsmc simulate: "
        + ", ".join(
            f"{k}: cold {res['startup'][k]['cold_s']:.3g} s, warm {res['startup'][k]['warm_median_s']:.3g} s"
            for k in ("warm_start", "xla_cache_only")
        )
    )
    say.close()
    out = os.path.abspath(args.out)
    with staging_dir(out) as tmp:
        write_outputs(res, tmp)
        publish_dir(tmp, out, last="REPORT.md", command=res.get("command", "afsmc bench"))
    if out == os.path.abspath(DEFAULT_OUT):  # the top-level report only beside the default output, in results/
        from afsmc_jax.app import report  # deferred: the report assembler, only for the default output

        print(f"wrote {report.write(os.path.dirname(out), allow_mixed=True)}")  # one section updated
    return 0


def _stages(total: int):
    """say(line): one measurement done. On a terminal a tqdm bar over the measurements, the lines above it; in a
    log, the lines alone."""
    if not sys.stdout.isatty():

        def say(line: str) -> None:
            print(line, flush=True)

        say.close = lambda: None
        return say
    from tqdm import tqdm  # deferred: an optional or heavy dependency, loaded on use

    bar = tqdm(total=total, unit="measurement", desc="afsmc bench", file=sys.stdout)

    def say(line: str) -> None:
        bar.write(line)
        bar.update(1)

    say.close = bar.close
    return say


if __name__ == "__main__":  # pragma: no cover
    from afsmc_jax.bench.cli import main

    sys.exit(main())
