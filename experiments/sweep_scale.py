"""Sweeps at scale on this machine: peak memory, time and file sizes against n, and the Dask engine's overhead.

``python experiments/sweep_scale.py [--out results/sweep_scale] [--n 100000 1000000 4000000] [--t-final 0.01]
[--overhead-n 24576] [--overhead-t-final 0.5] [--rounds 2] [--scratch DIR] [--quick]``

1. Scale: the 3-parameter model-error sweep (configs/sweeps/paper_uncertainty.toml) with short runs
   (``--t-final``, a_B <= 1 so that nothing fails and no fine-step reruns blur the timing) at each ``--n``, each
   one ``afsmc sweep`` process of its own (``python -m afsmc_jax.app.sweep``, in-process engine, one host device
   per core). Measured: wall time, the peak RSS of that process (``os.wait4``'s ``ru_maxrss``), the time to write
   the per-sample table (printed by the sweep), the size of samples.parquet and of chunks/, and the time and peak
   RSS of reading two columns back (``afsmc_jax.load_samples``, ``pandas.read_parquet``).
2. Overhead: the same sweep (``--overhead-n`` samples of ``--overhead-t-final`` s, chunks of 2048, failures and
   their reruns included) run end to end in-process on 2 host devices and with ``--workers 2`` (a LocalCluster of
   2 Dask workers, one device each), alternating ``--rounds`` times in this one run; the medians are compared.

The sweeps' outputs go to ``--scratch`` (a temporary directory by default, removed after each measurement: at
4e6 samples chunks/ and samples.parquet are GBs); only the figures are kept: REPORT.md, scale.json, config.json,
versions.json in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, "configs", "sweeps", "paper_uncertainty.toml")
TABLE_RE = re.compile(r"\(table ([0-9.]+) s, all outputs ([0-9.]+) s\)")
READ_BACK = """
import resource, sys, time
t0 = time.perf_counter()
import afsmc_jax as af
t1 = time.perf_counter()
df = af.load_samples(sys.argv[1], columns=["estimate.a_B", "max_e_theta2"])
t2 = time.perf_counter()
print(len(df), t2 - t1, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def run_measured(cmd: list[str], env=None) -> dict:
    """Run ``cmd`` to the end: wall time, rc, output and the peak RSS [MB] of that process (``os.wait4``'s
    ``ru_maxrss``; Popen.wait would reap the child without its usage)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=fo, stderr=fe, text=True)
        _, status, ru = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        return dict(wall_s=wall, rc=proc.returncode, stdout=fo.read(), stderr=fe.read(), rss_mb=ru.ru_maxrss / 1024)


def dir_size(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def sweep_cmd(n: int, t_final: float, out: str, extra: list[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "afsmc_jax.app.sweep",
        "--config",
        CONFIG,
        "--set",
        f"sweep.n={n}",
        "--set",
        f"sim.t_final={t_final}",
        *extra,
        "--out",
        out,
        "--fresh",
    ]


def scale(ns, t_final: float, chunk: int, scratch: str, log) -> list[dict]:
    rows = []
    for n in ns:
        out = os.path.join(scratch, f"scale_{n}")
        extra = [
            "--set",
            "sim.transient=0",
            "--set",
            "sample.estimate.a_B.high=1.0",
            "--set",
            f"sweep.chunk_size={chunk}",
            "--set",
            "sweep.save_trajectories={}",
            "--no-csv",
        ]
        cmd = sweep_cmd(n, t_final, out, extra)
        r = run_measured(cmd)
        if r["rc"] != 0:
            raise RuntimeError(f"sweep n={n} failed:\n{r['stderr'][-3000:]}")
        m = TABLE_RE.search(r["stderr"])
        back = run_measured([sys.executable, "-c", READ_BACK, out])
        rows_read, read_s, _ = back["stdout"].split()
        row = dict(
            n=n,
            wall_s=r["wall_s"],
            peak_rss_mb=r["rss_mb"],
            table_write_s=float(m.group(1)) if m else None,
            outputs_s=float(m.group(2)) if m else None,
            parquet_mb=os.path.getsize(os.path.join(out, "samples.parquet")) / 1e6,
            chunks_mb=dir_size(os.path.join(out, "chunks")) / 1e6,
            read_two_columns_s=float(read_s),
            read_two_columns_rss_mb=back["rss_mb"],
            rows_read=int(rows_read),
            command=" ".join(os.path.relpath(c, REPO) if c.startswith(REPO) else c for c in cmd[1:]),
        )
        rows.append(row)
        print(f"sweep_scale: n={n}: {json.dumps({k: v for k, v in row.items() if k != 'command'})}", file=log)
        shutil.rmtree(out, ignore_errors=True)
    return rows


def overhead(n: int, t_final: float, rounds: int, scratch: str, log) -> dict:
    env = dict(os.environ, AFSMC_DEVICES="2")  # in-process: 2 host devices (what --workers 2 gets as 2 processes)
    extra = ["--set", f"sim.transient={t_final / 2}", "--set", "sweep.chunk_size=2048", "--quiet", "--no-csv"]
    times: dict[str, list[float]] = {"in-process (2 host devices)": [], "dask --workers 2": []}
    cmds = {}
    for i in range(rounds):
        for label, more in (("in-process (2 host devices)", []), ("dask --workers 2", ["--workers", "2"])):
            out = os.path.join(scratch, f"overhead_{i}_{len(more)}")
            cmd = sweep_cmd(n, t_final, out, extra + more)
            r = run_measured(cmd, env=env)
            if r["rc"] != 0:
                raise RuntimeError(f"{label} failed:\n{r['stderr'][-3000:]}")
            times[label].append(r["wall_s"])
            cmds[label] = " ".join(os.path.relpath(c, REPO) if c.startswith(REPO) else c for c in cmd[1:])
            print(f"sweep_scale: overhead round {i}: {label}: {r['wall_s']:.1f} s", file=log)
            if i == 0 and not more:
                ref = json.load(open(os.path.join(out, "summary.json")))
            elif i == 0:
                got = json.load(open(os.path.join(out, "summary.json")))
                same = {k: v for k, v in got.items() if k != "versions"} == {
                    k: v for k, v in ref.items() if k != "versions"
                }
            shutil.rmtree(out, ignore_errors=True)
    import statistics

    med = {k: statistics.median(v) for k, v in times.items()}
    a, b = med["in-process (2 host devices)"], med["dask --workers 2"]
    return dict(
        n=n,
        t_final=t_final,
        rounds=rounds,
        wall_s=times,
        median_s=med,
        ratio=b / a,
        commands=cmds,
        summaries_identical=same,
    )


def report(data: dict, argv: list[str]) -> str:
    cmd = "python experiments/sweep_scale.py " + " ".join(argv)
    L = [
        "# Sweeps at scale: memory, time and files against n; the Dask engine's overhead",
        "",
        f"Made by `{cmd}` (config in `config.json`, versions and commit in `versions.json`, every figure in "
        "`scale.json`). Machine: "
        f"{data['machine']['cpu_count']} cores, {data['machine']['mem_gb']:.0f} GB; the load average when it started "
        f"was {data['machine']['loadavg_start']} (other jobs share the machine, so the times are upper bounds).",
        "",
        "## Scale (in-process engine, one host device per core)",
        "",
        f"`configs/sweeps/paper_uncertainty.toml` (a_D, a_C, a_B sampled) with `sim.t_final={data['t_final']}` "
        f"(short runs: memory, not the physics, is measured), `sample.estimate.a_B.high=1.0` (no failures, no "
        f"fine-step reruns), `sweep.chunk_size={data['chunk']}`, no trajectories, `--no-csv`. Each n is one "
        "`afsmc sweep` process; peak RSS is that process's `ru_maxrss`; the table write time is the sweep's own "
        "(streaming every chunk file into samples.parquet with the summary's mergeable reductions); read-back is "
        "`af.load_samples(DIR, columns=[2 columns])` in a fresh process.",
        "",
        "| n | wall [s] | peak RSS [MB] | samples.parquet [MB] | chunks/ [MB] | table write [s] | all outputs [s] "
        "| read 2 columns [s] | read-back RSS [MB] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["scale"]:
        L.append(
            f"| {r['n']:,} | {r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} | {r['parquet_mb']:.1f} | {r['chunks_mb']:.0f} "
            f"| {r['table_write_s']} | {r['outputs_s']} | {r['read_two_columns_s']:.2f} "
            f"| {r['read_two_columns_rss_mb']:.0f} |"
        )
    L += ["", "Commands (from the repository root, `--out` a scratch directory):", ""]
    L += [f"* n = {r['n']:,}: `python {r['command']}`" for r in data["scale"]]
    o = data.get("overhead")
    if o:
        L += [
            "",
            "## Overhead of Dask: 2 workers against the in-process run on 2 host devices",
            "",
            f"The same sweep, {o['n']:,} samples of {o['t_final']} s (chunks of 2048, failures and their dt/refine "
            f"reruns included), end to end (start, compile, simulate, outputs), alternating {o['rounds']} times in "
            "this one run (`AFSMC_DEVICES=2`):",
            "",
            "| engine | wall per round [s] | median [s] |",
            "|---|---|---|",
        ]
        for k, v in o["wall_s"].items():
            L.append(f"| {k} | {', '.join(f'{x:.1f}' for x in v)} | {o['median_s'][k]:.1f} |")
        L += [
            "",
            f"Dask / in-process = **{o['ratio']:.3f}** (median wall). summary.json identical apart from `versions`: "
            f"{o['summaries_identical']}.",
            "",
        ]
        L += [f"* {k}: `python {c}`" for k, c in o["commands"].items()]
    L.append("")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/sweep_scale")
    ap.add_argument("--n", type=int, nargs="+", default=[100_000, 1_000_000, 4_000_000])
    ap.add_argument("--t-final", type=float, default=0.01, help="[s] of the scale sweeps")
    ap.add_argument("--chunk-size", type=int, default=8192, help="of the scale sweeps")
    ap.add_argument("--overhead-n", type=int, default=24576, help="samples of the overhead sweep (0: skip it)")
    ap.add_argument("--overhead-t-final", type=float, default=0.5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scratch", help="where the sweeps write (default: a temporary directory, removed)")
    ap.add_argument("--quick", action="store_true", help="small sizes: check the script itself")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.overhead_n, args.rounds, args.overhead_t_final = [4096, 8192], 4096, 1, 0.05
    if min(args.n) < 1 or args.t_final <= 0 or args.chunk_size < 1 or args.rounds < 1 or args.overhead_n < 0:
        ap.error("need --n >= 1, --t-final > 0, --chunk-size >= 1, --rounds >= 1, --overhead-n >= 0")
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    scratch = args.scratch or tempfile.mkdtemp(prefix="sweep_scale-")
    os.makedirs(scratch, exist_ok=True)
    machine = dict(
        cpu_count=os.cpu_count(),
        mem_gb=os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30,
        loadavg_start=[round(x, 2) for x in os.getloadavg()],
    )
    try:
        data = dict(machine=machine, t_final=args.t_final, chunk=args.chunk_size)
        data["scale"] = scale(args.n, args.t_final, args.chunk_size, scratch, sys.stderr)
        if args.overhead_n:
            data["overhead"] = overhead(args.overhead_n, args.overhead_t_final, args.rounds, scratch, sys.stderr)
        data["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    finally:
        if not args.scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    with staging_dir(out) as tmp:
        with open(os.path.join(tmp, "scale.json"), "w") as fh:
            json.dump(data, fh, indent=1)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump({"config_file": os.path.relpath(CONFIG, REPO), "args": vars(args)}, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(report(data, argv))
        publish_dir(tmp, out, last="REPORT.md", command="python experiments/sweep_scale.py " + " ".join(argv))
    print(f"sweep_scale: -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
