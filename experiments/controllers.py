"""Every controller under one protocol -> results/controllers/REPORT.md.

``python experiments/controllers.py [--out results/controllers] [--heldout 10000] [--quick]``

The protocol (configs/controllers/: protocol.toml, tune.toml, worstcase.toml), the same for every controller:

1. **Tuning.** ``afsmc tune`` with one budget (L-BFGS with a backtracking line search, the iterations of tune.toml,
   three starts: the controller's defaults times 0.1, 1 and 10, inside the tuner's bounds; the start with the lowest
   validation loss is kept), the same 24 training and 16 validation samples of the box a_D ~ U[0.7, 1.1],
   a_C ~ U[0.5, 1.1], a_B ~ U[0.4, 1.0], on the realistic loop (1 kHz sampled control, sensor noise, a lag actuator
   with saturation and a rate limit), and one objective: the reaching and settled-window (t >= 2.5 s) tracking of
   the platform and the angles, effort, chattering, deflection, and a failure penalty. Its scales are fixed at the
   AFSMC's starting point (the AFSMC is tuned first and its scales given to all), so that every controller minimises
   the same function. Every gain the kind declares tunable is tuned, one value shared by all axes.
2. **Held-out sweep.** The tuned gains on the same ``--heldout`` samples of the box (one seed and sweep name for all:
   common random numbers), never used for tuning.
3. **Worst case.** ``afsmc worstcase`` over the box: the largest max |e_theta2| over the settled window.
4. **The paper's gains, ideal loop.** Every controller at its defaults (the paper's gains for the paper's family),
   continuous control, ideal sensors and actuators, on the same held-out samples.

``smc`` (K sgn s) has no gradient in s, so it is not tuned; it appears in the second table only.

Writes ``results.json`` (every number of the report), ``REPORT.md`` (written from it), ``config.json``,
``versions.json``; the per-run directories hold the tune, sweep and worst-case outputs (their per-sample files are
not committed: the command above regenerates them).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIGS = os.path.join(HERE, "..", "configs", "controllers")
PROTOCOL, TUNE, WORST = (os.path.join(CONFIGS, f) for f in ("protocol.toml", "tune.toml", "worstcase.toml"))
TUNED = ("afsmc", "smc_sat", "fsmc", "sta", "ntsm", "ctc", "pd")
PAPER = ("afsmc", "smc", "smc_sat", "fsmc", "sta", "ntsm", "ctc", "pd")
SEED = 7  # of the held-out samples
IDEAL = [  # the ideal loop: continuous control, ideal actuators and sensors
    "sim.control_period=0.0",
    "sensor.noise_z=0.0",
    "sensor.noise_zdot=0.0",
    'actuator.kind="ideal"',
    "actuator.tau=0.0",
    "actuator.u_max=0.0",
    "actuator.rate_max=0.0",
]
QUICK = ["sim.t_final=0.05", "sim.steady_start=0.03"]
QUICK_TUNE = ["tune.iterations=2", "tune.train=3", "tune.validation=3", "tune.heldout=3"]
QUICK_WORST = ["worstcase.starts=2", "worstcase.iterations=1", "sim.transient=0.03"]
ANGLES = ("theta1", "theta2")
N_BOOT = 2000
STARTS = (1.0, 0.1, 10.0)  # the tuning's starts: the defaults times each factor (1 first: it fixes the scales)


def afsmc(*argv):
    """One ``afsmc`` command in a process of its own (progress on stderr); a failure stops the experiment."""
    cmd = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", *argv]
    print("$ afsmc " + " ".join(argv), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True)


def sets(items):
    return [a for s in items for a in ("--set", s)]


def scale_sets(tune_dir: str) -> list[str]:
    """tune.scales.* of a finished tune run: the same objective for every controller."""
    with open(os.path.join(tune_dir, "tune.json")) as fh:
        scales = json.load(fh)["scales"]
    return [f"tune.scales.{k}={json.dumps(v)}" for k, v in scales.items()]


def start_sets(kind: str, factor: float) -> list[str]:
    """controller.<gain> = the default times ``factor`` for every gain the tuner tunes (tune.params' default for the
    kind), kept inside the tuner's bounds (a hundredth of a decade in): one start of the protocol."""
    if factor == 1.0:
        return []
    from afsmc_jax.config.schema import DEFAULTS
    from afsmc_jax.studies.tune.spec import DEFAULT_BOUNDS, default_params

    out = []
    for name in default_params(kind):
        lo, hi = DEFAULT_BOUNDS[name]
        v = np.clip(np.asarray(DEFAULTS["controller"][name], float) * factor, lo * 10**0.01, hi / 10**0.01)
        out.append(f"controller.{name}={json.dumps(v.tolist())}")
    return out


def tune_summary(tune_dir: str) -> dict:
    """The numbers of one tuning run the report uses: its best validation loss, where it stopped, its bound verdicts,
    and the gradient norm at the tuned gains over the first (its convergence measure)."""
    with open(os.path.join(tune_dir, "tune.json")) as fh:
        tj = json.load(fh)
    with open(os.path.join(tune_dir, "log.csv")) as fh:
        log = {int(r["iteration"]): float(r["grad_norm"]) for r in csv.DictReader(fh)}
    return {
        "best_val_loss": float(tj["best_val_loss"]),
        "best_iteration": int(tj["best_iteration"]),
        # nan where the first gradient is 0 (a start whose every training sample fails: a flat penalty)
        "grad_ratio": log[int(tj["best_iteration"])] / log[0] if log[0] > 0 else float("nan"),
        "tuned": tj["tuned"],
        "bounds": tj["bounds"],
    }


def wilson(k: int, n: int) -> tuple[float, float]:
    from afsmc_jax.studies.sweep.outputs import wilson_interval

    return wilson_interval(k, n)


def summarise(sweep_dir: str) -> tuple[dict, dict]:
    """(table row, per-sample columns) of a finished sweep: medians over the samples that are ok, that is neither
    failed, nor growing, nor unsettled (the sweep's own verdicts, core/solution.py), each of those counted apart."""
    from afsmc_jax import load_samples
    from afsmc_jax.core.solution import column_verdicts

    df = load_samples(sweep_dir)
    with open(os.path.join(sweep_dir, "summary.json")) as fh:
        sim = json.load(fh)["config"]["base"]["sim"]
    col = lambda name: df[name].to_numpy(np.float64)  # noqa: E731
    status = np.where((df["status"] == "ok").to_numpy(), 0, 1)
    q_end = np.max([col(c) for c in df.columns if c.startswith("max_q_end_q")], axis=0)
    growing, unsettled = column_verdicts(status, df, sim["t_final"], sim["residual_window"])
    ok = (status == 0) & ~growing & ~unsettled
    per = {
        "ise": sum(col(f"ise_{a}") for a in ANGLES),
        "iae": sum(col(f"iae_{a}") for a in ANGLES),
        "itae": sum(col(f"itae_{a}") for a in ANGLES),
        "peak_q": np.max([col(c) for c in df.columns if c.startswith("max_q_q")], axis=0),
        "residual_q": q_end,
        "hf_frac_u2": col("hf_frac_u_theta2"),
        "rev_rate_u2": col("rev_rate_u_theta2"),
        "rms_u1": col("rms_u_theta1"),
        "rms_u2": col("rms_u_theta2"),
        "peak_u": np.max([col(f"max_u_{a}") for a in ANGLES], axis=0),
        "ok": ok,
    }
    row = {m: float(np.median(v[ok])) if ok.any() else float("nan") for m, v in per.items() if m != "ok"}
    n = len(df)
    row["n"] = n
    for name, mask in (("failed", status != 0), ("growing", growing), ("unsettled", unsettled)):
        k = int(mask.sum())
        lo, hi = wilson(k, n)
        row.update({name: k, f"{name}_lo": lo, f"{name}_hi": hi})
    return row, per


def paired(a: dict, b: dict, metric: str, seed: int = 0) -> dict:
    """Mean of b - a over the samples ok in both, with a 95 % percentile-bootstrap interval (paired samples)."""
    both = a["ok"] & b["ok"]
    d = b[metric][both] - a[metric][both]
    if d.size == 0:
        return {"n": 0, "mean": float("nan"), "lo": float("nan"), "hi": float("nan")}
    rng = np.random.default_rng(seed)
    boots = np.array([d[rng.integers(0, d.size, d.size)].mean() for _ in range(N_BOOT)])
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return {"n": int(d.size), "mean": float(d.mean()), "lo": float(lo), "hi": float(hi)}


def worst_j(worst_dir: str) -> float:
    with open(os.path.join(worst_dir, "worstcase.json")) as fh:
        w = json.load(fh)
    return float(max(r["J"] for r in w["worst"]))


def run_all(out: str, n: int, quick: bool, compute: bool = True) -> dict:
    """Every run of the protocol into ``out`` (``compute`` False: only collect the finished runs there)."""
    quick_sets = QUICK if quick else []
    res: dict = {"tuned": {}, "paper": {}, "scales_from": "afsmc", "heldout": n}
    per_t, per_p, scales = {}, {}, []
    for kind in TUNED:
        d = os.path.join(out, kind)
        base = [f'controller.kind="{kind}"', *quick_sets]
        t0 = time.perf_counter()
        run = afsmc if compute else (lambda *a: None)
        starts = {}
        for f in STARTS:
            sd = os.path.join(d, "tune", f"start_x{f:g}")
            run("tune", "--config", PROTOCOL, "--config", TUNE, *sets(base + scales + start_sets(kind, f)
                  + (QUICK_TUNE if quick else [])), "--out", sd, "--quiet")  # fmt: skip
            if kind == "afsmc" and f == 1.0:
                scales = scale_sets(sd)
            starts[f] = tune_summary(sd)
        best = min(starts, key=lambda f: starts[f]["best_val_loss"])
        tune_dir = os.path.join(d, "tune", f"start_x{best:g}")
        tuned = os.path.join(tune_dir, "tuned.toml")
        held = [*quick_sets, f"sweep.n={n}", f"sweep.seed={SEED}", "sweep.chunk_size=500"]
        run("sweep", "--config", PROTOCOL, "--config", tuned, *sets(held), "--out", os.path.join(d, "heldout"),
              "--fresh", "--quiet")  # fmt: skip
        wset = [f"sim.transient={2.5 if not quick else 0.03}", *quick_sets, *(QUICK_WORST if quick else [])]
        run("worstcase", "--config", PROTOCOL, "--config", tuned, "--config", WORST, *sets(wset),
              "--out", os.path.join(d, "worstcase"), "--quiet")  # fmt: skip
        row, per_t[kind] = summarise(os.path.join(d, "heldout"))
        row.update(starts[best], start=best, starts={f"{f:g}": starts[f] for f in STARTS})
        row.update(worst_J=worst_j(os.path.join(d, "worstcase")), wall_s=time.perf_counter() - t0)
        res["tuned"][kind] = row
        print(f"{kind}: tuned, held-out and worst case in {row['wall_s']:.0f} s", file=sys.stderr, flush=True)
    for kind in PAPER:
        d = os.path.join(out, kind, "paper_gains")
        held = [f'controller.kind="{kind}"', *IDEAL, *quick_sets, f"sweep.n={n}", f"sweep.seed={SEED}"]
        if compute:
            afsmc("sweep", "--config", PROTOCOL, *sets(held), "--out", d, "--fresh", "--quiet")
        res["paper"][kind], per_p[kind] = summarise(d)
    for table, per in (("tuned", per_t), ("paper", per_p)):
        res[f"{table}_paired_vs_afsmc"] = {
            k: {m: paired(per["afsmc"], per[k], m) for m in ("iae", "ise", "hf_frac_u2", "rev_rate_u2", "rms_u2")}
            for k in per
            if k != "afsmc"
        }
    return res


COLS = (
    ("ise", "ISE [rad^2 s]"),
    ("iae", "IAE [rad s]"),
    ("itae", "ITAE [rad s^2]"),
    ("peak_q", "peak q [m]"),
    ("residual_q", "residual q [m]"),
    ("hf_frac_u2", "u2 power > 20 Hz"),
    ("rev_rate_u2", "u2 reversals [1/s]"),
    ("rms_u2", "RMS u2 [N m]"),
    ("peak_u", "peak u [N m]"),
)


def _g(x) -> str:
    """A number of the report (3 significant digits); "n/a" where it has none (no sample ok: null in results.json)."""
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3g}"


def _table(rows: dict, worst: bool) -> list[str]:
    verdicts = ("failed", "growing", "unsettled")
    head = (
        "| controller | " + " | ".join(c for _, c in COLS) + " | " + " | ".join(f"{v} (95 % Wilson)" for v in verdicts)
    )
    head += " |" + (" worst J [rad] |" * worst)
    lines = [head, "|" + "---|" * (len(COLS) + 4 + worst)]
    for kind, r in rows.items():
        cells = " | ".join(_g(r[m]) for m, _ in COLS)
        counts = " | ".join(f"{r[v]}/{r['n']} ({100 * r[v + '_lo']:.3g}-{100 * r[v + '_hi']:.3g} %)" for v in verdicts)
        lines.append(f"| {kind} | {cells} | {counts} |" + (f" {_g(r['worst_J'])} |" if worst else ""))
    return lines


def _wins(rows: dict, paired_rows: dict) -> list[str]:
    """Which controller is lowest on each metric, and where the AFSMC is beaten beyond the paired interval."""
    out = []
    for m, label in COLS:
        have = {k: r[m] for k, r in rows.items() if r[m] is not None and np.isfinite(r[m])}
        if not have:
            out.append(f"- {label}: no controller has a sample ok")
            continue
        best = min(have, key=have.get)
        tied = sorted(k for k, v in have.items() if _g(v) == _g(have[best]))  # equal at the printed precision
        if len(tied) > 1:  # e.g. every controller at the actuator's limit: no winner to name
            out.append(f"- {label}: a tie at {_g(have[best])} between {', '.join(tied)}")
            continue
        out.append(f"- lowest median {label}: **{best}** ({_g(have[best])}; the AFSMC {_g(rows['afsmc'][m])})")
    for k, d in paired_rows.items():
        for m in ("iae", "hf_frac_u2", "rev_rate_u2"):
            p = d[m]
            if p["n"] and p["hi"] is not None and p["hi"] < 0:
                out.append(
                    f"- {k} has a lower {m} than the AFSMC beyond the noise: mean paired difference {_g(p['mean'])} "
                    f"(95 % bootstrap {_g(p['lo'])} to {_g(p['hi'])}, {p['n']} samples ok in both)"
                )
    return out


def write_report(out: str, res: dict) -> None:
    n = res["heldout"]
    lines = [
        "# Controllers compared under one protocol",
        "",
        "Made by `python experiments/controllers.py` (the protocol in its docstring and configs/controllers/). Numbers "
        "are medians over the held-out samples that are ok, neither failed nor growing nor unsettled (each counted "
        f"apart; {n} samples of a_D ~ U[0.7, 1.1], "
        "a_C ~ U[0.5, 1.1], a_B ~ U[0.4, 1.0], the same for every controller); ISE, IAE and ITAE are summed over the "
        "two angles over the whole 4 s run; peak and residual deflection are the largest over the four modes (the "
        "residual over the last second); the chattering measures are of u2. Every number below is read from "
        "results.json.",
        "",
        "## Tuned, realistic loop (1 kHz sampled control, sensor noise, lag actuator with saturation and rate limit)",
        "",
        *_table(res["tuned"], worst=True),
        "",
        *_wins(res["tuned"], res["tuned_paired_vs_afsmc"]),
        "",
        "## Defaults (the paper's gains for the paper's family), ideal loop",
        "",
        *_table(res["paper"], worst=False),
        "",
        *_wins(res["paper"], res["paper_paired_vs_afsmc"]),
        "",
        "Tuning: "
        + "; ".join(
            f"{k} kept the start x{r['start']:g} (best validation loss {_g(r['best_val_loss'])}, at iteration "
            f"{r['best_iteration']}; {r['bounds']['verdict']} by its run's rule; gradient at the tuned gains "
            f"{_g(r['grad_ratio'])} of the first; the other starts' validation losses "
            + ", ".join(f"x{f}: {_g(s['best_val_loss'])}" for f, s in r["starts"].items() if float(f) != r["start"])
            + ")"
            for k, r in res["tuned"].items()
        )
        + ". A run counts as converged only where that ratio is at most 1e-2 (studies/tune/bounds.py).",
        "",
        "A winner above is the lowest median only; a difference counts as beyond the noise only where the paired "
        "bootstrap interval of the mean difference excludes zero (listed). The tuning's verdicts (bound-limited or "
        "interior) are in results.json (tuned.<kind>.bounds).",
    ]
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(HERE, "..", "results", "controllers"))
    ap.add_argument("--heldout", type=int, default=10000, help="held-out samples per controller (default 10000)")
    ap.add_argument("--quick", action="store_true", help="a smoke test of the pipeline (0.05 s runs), not a result")
    ap.add_argument(
        "--collect", action="store_true", help="no runs: rewrite the report from the finished runs in --out"
    )
    args = ap.parse_args(argv)
    if args.heldout < 1:
        ap.error("--heldout must be >= 1")
    from afsmc_jax.runtime import fileio, provenance

    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    res = run_all(out, 20 if args.quick else args.heldout, args.quick, compute=not args.collect)
    res["wall_s"] = time.perf_counter() - t0
    fileio.write_json(os.path.join(out, "results.json"), res)
    cfg = {"protocol": PROTOCOL, "tune": TUNE, "worstcase": WORST, "ideal": IDEAL, "seed": SEED, "quick": args.quick}
    for name in ("protocol.toml", "tune.toml", "worstcase.toml"):
        shutil.copy(os.path.join(CONFIGS, name), os.path.join(out, name))
    fileio.write_json(os.path.join(out, "config.json"), cfg)
    fileio.write_json(os.path.join(out, "versions.json"), provenance.versions())
    with open(os.path.join(out, "results.json")) as fh:
        write_report(out, json.load(fh))
    print(f"-> {out} in {res['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
