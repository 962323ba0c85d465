"""The generated kernel (``sim.kernel = "generated"``) against the XLA loop and the hand-written fused step, per
configuration and dtype, in one run; and the time to generate and compile it, cold and warm.

Every row runs the same batch (the bench's stable batch of the configuration: every sample with its own a_B in
[0.9, 1.0]) through :func:`~afsmc_jax.core.batch.simulate_batch` on every host device (chunks of ``chunk``), metrics
only. The kernels of one configuration are timed in alternating rounds (one call of each per round, ``repeats``
rounds, the median per kernel), so drift of the machine's speed hits all of them alike. The hand-written whole-run
SIMD peer (:mod:`afsmc_jax.bench.simd_peer`, the paper's loop only) runs the same batch on every core in the same
rounds: every ratio compares all cores of this machine for every system, on the same samples.

``python -m afsmc_jax.bench.generated [--quick] [--out DIR]`` runs this part alone (``afsmc bench`` runs it too).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

CONFIGS = {
    "paper (AFSMC)": [],
    "SMC-sat": ["controller.kind=smc_sat"],
    "AFSMC, 1 kHz sampled control": ["sim.control_period=0.001"],
    "AFSMC, lag actuator + saturation + sensor noise + 1 kHz sampled control": [
        "actuator.kind=lag",
        "actuator.tau=0.01",
        "actuator.u_max=[2.0e5, 2.0e5, 0.0, 0.0, 0.0, 0.0]",
        "sensor.noise_z=[1.0e-4, 1.0e-4, 0.0, 0.0, 0.0, 0.0]",
        "sim.control_period=0.001",
    ],
    "AFSMC, 4 modes per beam (dt 0.2 ms)": ["plant.modes=4", "controller.modes=4", "sim.dt=2.0e-4"],
}
KERNELS = ("xla", "fused", "generated")


def _setup(sets, kernel, x64):
    import afsmc_jax as af  # deferred: this module's --help answers without JAX

    cfg = af.load_config(None, [f'sim.kernel="{kernel}"', f"sim.x64={'true' if x64 else 'false'}", *sets])
    return af.build_run(cfg)


def bench_config(name, sets, B, n_steps, dtype, repeats, chunk=256) -> dict:
    """One configuration in one dtype: sample-steps/s of each kernel that can run it (alternating rounds)."""
    import jax
    import jax.numpy as jnp

    from afsmc_jax.bench import simd_peer
    from afsmc_jax.bench.peers import numpy_leaves
    from afsmc_jax.bench.workload import stable_batch
    from afsmc_jax.core import backends
    from afsmc_jax.core.batch import simulate_batch
    from afsmc_jax.native import generated

    x64 = np.dtype(dtype) == np.float64
    fns, why = {}, {}
    for kernel in KERNELS:
        try:
            setup, sc = _setup(sets, kernel, x64)
        except Exception as e:  # noqa: BLE001 - a kernel that cannot run the configuration: the row says why
            why[kernel] = str(e).split(": ", 1)[-1][:200]
            continue
        setup = dataclasses.replace(setup, n_steps=n_steps, save_every=0, transient=0.0)
        sc = stable_batch(sc, B, jnp.dtype(dtype))
        sc = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), sc)  # simulate_batch: the batch leads
        devs = jax.devices()
        fns[kernel] = lambda s=setup, c=sc, d=devs: simulate_batch(s, c, chunk_size=chunk, devices=d).status
        if kernel == "xla" and not sets and simd_peer.available():  # the paper's loop: the hand-written peer too
            leaves = numpy_leaves(sc)
            fns["simd_peer"] = lambda lv=leaves, s=setup: simd_peer.simulate_simd(
                *lv, dt=s.dt, n_steps=s.n_steps, dtype=np.dtype(dtype)
            )["status"]
    times = {k: [] for k in fns}
    first = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", backends.KernelFallbackWarning)
        for k, f in fns.items():
            t0 = time.perf_counter()
            st = np.asarray(jax.block_until_ready(f()))
            first[k] = (time.perf_counter() - t0, int(np.sum(st != 0)))
        for _ in range(repeats):
            for k, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f())
                times[k].append(time.perf_counter() - t0)
    rates = {k: B * n_steps / float(np.median(t)) for k, t in times.items()}
    row = dict(
        config=name,
        sets=list(sets),
        dtype=np.dtype(dtype).name,
        B=B,
        n_steps=n_steps,
        repeats=repeats,
        chunk=chunk,
        devices=len(jax.devices()),
        sample_steps_per_s=rates,
        times_s=times,
        first_call_s={k: v[0] for k, v in first.items()},
        failed={k: v[1] for k, v in first.items()},
        cannot_run=why,
        generated_vs_xla=rates["generated"] / rates["xla"] if "generated" in rates and "xla" in rates else None,
        generated_vs_fused=rates["generated"] / rates["fused"] if "generated" in rates and "fused" in rates else None,
        generated_vs_simd_peer=(
            rates["generated"] / rates["simd_peer"] if "generated" in rates and "simd_peer" in rates else None
        ),
        build={k.target: k.timings for k in generated._KERNELS.values() if isinstance(k, generated.Kernel)},
    )
    return row


_BUILD = """
import json, sys, time, dataclasses
t0 = time.perf_counter()
import jax
import afsmc_jax as af
from afsmc_jax.core import simulate as S
from afsmc_jax.native import generated
setup, sc = af.build_run(af.load_config(None, sys.argv[1:]))
t1 = time.perf_counter()
xs = dataclasses.replace(setup, kernel="xla")
k = generated.kernel(xs, sc, jax.eval_shape(lambda: S.init(xs, sc)), lambda s, st: S.step(xs, s, st))
t2 = time.perf_counter()
print(json.dumps(dict(kernel_s=t2 - t1, timings=k.timings, math=k.math)))
"""


def bench_build(sets=(), runs: int = 2) -> dict:
    """Generating and compiling the kernel of one configuration: a fresh process on an empty cache directory
    (cold), then ``runs - 1`` more on the same directory (warm: neither generated nor compiled again)."""
    out = []
    with tempfile.TemporaryDirectory(prefix="afsmc-gen-build-") as d:
        env = dict(os.environ, AFSMC_CACHE_DIR=d)
        for _ in range(runs):
            r = subprocess.run([sys.executable, "-c", _BUILD, *sets], env=env, capture_output=True, text=True)
            if r.returncode != 0:
                return dict(error=(r.stderr.strip().splitlines() or ["?"])[-1])
            out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return dict(sets=list(sets), cold=out[0], warm=out[1:])


def bench_generated(B=4096, n_steps=1000, repeats=3, dtypes=(np.float32, np.float64), configs=CONFIGS) -> dict:
    rows = [bench_config(n, s, B, n_steps, dt, repeats) for n, s in configs.items() for dt in dtypes]
    build = {n: bench_build(s) for n, s in configs.items()}
    return dict(rows=rows, build=build)


def table(res) -> str:
    """The markdown table of :func:`bench_generated`'s rows."""
    lines = [
        "| configuration | dtype | XLA loop | fused (hand-written) | generated | SIMD peer (hand-written, whole run) | "
        "generated / XLA | generated / fused | generated / SIMD peer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda x: f"{x:.3g}" if x is not None else "-"  # noqa: E731
    for r in res["rows"]:
        rt = r["sample_steps_per_s"]
        lines.append(
            f"| {r['config']} | {r['dtype']} | {fmt(rt.get('xla'))} | {fmt(rt.get('fused'))} | "
            f"{fmt(rt.get('generated'))} | {fmt(rt.get('simd_peer'))} | {fmt(r['generated_vs_xla'])} | "
            f"{fmt(r['generated_vs_fused'])} | {fmt(r['generated_vs_simd_peer'])} |"
        )
    lines += ["", "| configuration | generate + compile, cold [s] | of which the C++ compiler [s] | warm [s] |",
              "|---|---|---|---|"]  # fmt: skip
    for name, b in res.get("build", {}).items():
        if "error" in b:
            lines.append(f"| {name} | {b['error']} | | |")
            continue
        warm = ", ".join(f"{w['kernel_s']:.2f}" for w in b["warm"])
        lines.append(f"| {name} | {b['cold']['kernel_s']:.1f} | {b['cold']['timings']['compile_s']:.1f} | {warm} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afsmc_jax.bench.generated", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/bench/generated", help="output directory (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="B = 512, 200 steps, one round: a smoke run")
    ap.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS), metavar="NAME",
                    help="the configurations to measure (default: all)")  # fmt: skip
    args = ap.parse_args(argv)
    from afsmc_jax.runtime import fileio, hostdevices, provenance

    fileio.check_out(args.out)  # before any compute

    hostdevices.use_all_cores()

    B, n, rep = (512, 200, 1) if args.quick else (4096, 1000, 3)
    res = bench_generated(B, n, rep, configs={k: CONFIGS[k] for k in args.configs})
    res["command"] = " ".join(["python -m afsmc_jax.bench.generated", *(argv if argv is not None else sys.argv[1:])])
    res["versions"] = provenance.versions()
    with fileio.staging_dir(args.out) as tmp:
        fileio.write_json(os.path.join(tmp, "generated.json"), res, default=float)
        with open(os.path.join(tmp, "generated.md"), "w") as fh:
            fh.write(f"sample-steps/s on every core of this machine (B = {B}, {n} steps, median of {rep} alternating "
                     f"rounds; `{res['command']}`)\n\n" + table(res))  # fmt: skip
        fileio.write_json(os.path.join(tmp, "versions.json"), res["versions"])
        fileio.publish_dir(tmp, args.out, last="generated.md", command=res["command"])
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
