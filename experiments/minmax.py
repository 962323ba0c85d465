"""Min-max tuning against plain tuning on the robust-tuning box -> results/minmax/.

``python experiments/minmax.py [--out results/minmax] [--config configs/tune/robust.toml] [--iterations 60]
[--every 10] [--points 4] [--quick]``

Two runs of ``afsmc tune`` on the same config, the same training, validation and held-out samples and the same
starting gains, differing only in ``[tune.minmax]``:

* **plain**: ``every = 0``, the fixed training set only (the worst case is searched for the report only);
* **min-max**: ``every = --every``, the ``--points`` distinct worst points of the per-sample training loss over the
  box (projected gradient ascent from Latin-hypercube starts, the [tune.minmax] defaults, at the current gains)
  join the training set and are replaced at every search.

Both runs report the worst case of the loss over the box at the starting and at the tuned gains (a fresh search,
the same starts; the loss is normalised by the same scales, calibrated on the same training set at the same
starting gains, so the numbers of the two runs compare). Every worst point found is then evaluated at the gains of
both runs (a plain forward pass), and the held-out comparison of ``afsmc tune`` (tune.heldout samples, at dt and dt / 4)
gives the average and the failure rate.

Writes ``plain/`` and ``minmax/`` (each a complete ``afsmc tune`` output), ``results.json`` (every number),
``REPORT.md`` (from results.json alone), ``config.json`` and ``versions.json``. About 20 min on 2 CPU cores at the
defaults; ``--quick`` is a smoke test (3 iterations, 16 held-out samples, 1 s).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

RUNS = ("plain", "minmax")


def _run(config: str, sets: list[str], out: str) -> dict:
    from afsmc_jax.studies import tune
    from afsmc_jax.studies.tune import minmax

    ts = tune.load_tune(config, sets)
    t0 = time.perf_counter()
    res, comp = tune.run(ts, out, progress=sys.stderr)
    wall = time.perf_counter() - t0
    with open(os.path.join(out, "worstcase.json")) as fh:
        wc = json.load(fh)
    return {"ts": ts, "res": res, "comp": comp, "wc": wc, "mm": minmax.prepare(ts), "wall_s": wall}


def study(config: str, base_sets: list[str], every: int, points: int, out: str) -> dict:
    from afsmc_jax.studies.tune import minmax

    runs = {}
    for name in RUNS:
        sets = [*base_sets, "tune.minmax.report=true", f"tune.minmax.points={points}"]
        sets.append("tune.minmax.every=0" if name == "plain" else f"tune.minmax.every={every}")
        print(f"minmax: {name} run ({' '.join(sets)})", file=sys.stderr, flush=True)
        runs[name] = _run(config, sets, os.path.join(out, name))
    r0, r1 = runs["plain"], runs["minmax"]
    for k in ("platform", "angles", "vibration"):
        a, b = np.asarray(getattr(r0["res"].scales, k)), np.asarray(getattr(r1["res"].scales, k))
        assert np.allclose(a, b, rtol=1e-12), "the two runs must share the loss scales"
    # every worst point found (the starting gains' and each run's tuned gains') at the gains of both runs
    ts, mm, scales = r0["ts"], r0["mm"], r0["res"].scales
    points_found = {"starting gains": r0["wc"]["before"]["worst_point"]}
    for name in RUNS:
        points_found[f"{name} tuned"] = runs[name]["wc"]["after"]["worst_point"]
    names = list(mm.box.names)
    x = np.array([[p[n] for n in names] for p in points_found.values()])
    u = mm.box.unit(x)
    cross = {}
    for label, raw in (
        ("starting", r0["res"].raw_init),
        ("plain", r0["res"].raw_best),
        ("minmax", r1["res"].raw_best),
    ):
        L, ok = minmax.loss_at(ts, mm, raw, scales, u)
        cross[label] = {p: {"loss": float(L[i]), "failed": not bool(ok[i])} for i, p in enumerate(points_found)}
    out_runs = {}
    for name in RUNS:
        r = runs[name]
        res, comp, wc = r["res"], r["comp"], r["wc"]
        out_runs[name] = {
            "iterations_run": len(res.rows),
            "stopped": res.timings["stopped"],
            "lbfgs_from": res.timings["lbfgs_from"],
            "final_grad_norm": res.rows[-1]["grad_norm"],
            "best_iteration": res.best_iteration,
            "val_loss": [res.rows[0]["val_loss"], res.rows[res.best_iteration]["val_loss"]],
            "heldout_objective": [comp["objective"]["before"]["loss"], comp["objective"]["after"]["loss"]],
            "heldout_failure_rate": [comp["failure_rate"]["before"], comp["failure_rate"]["after"]],
            "worst_before": wc["before"],
            "worst_after": wc["after"],
            "searches": [{k: s[k] for k in ("iteration", "worst_loss", "failed", "search_s")} for s in wc["searches"]],
            "tuned": wc["after"]["gains"],
            "timings": res.timings,
            "wall_s": r["wall_s"],
        }
    return {
        "box": [[d.target, d.lo, d.hi] for d in mm.box.dims],
        "heldout": ts.options["heldout"],
        "dt_check": ts.options["dt_check"],
        "search": {k: mm.options[k] for k in ("starts", "iterations", "points", "distinct")},
        "points": points_found,
        "cross": cross,
        **out_runs,
    }


def _f(x, spec="{:.4g}"):
    return "–" if x is None else spec.format(x)


def write_report(d: dict) -> str:
    a = d["args"]
    p, m = d["plain"], d["minmax"]
    box = ", ".join(f"{t} ∈ [{lo:g}, {hi:g}]" for t, lo, hi in d["box"])
    lines = [
        "# Min-max tuning against plain tuning",
        "",
        f"`python experiments/minmax.py {' '.join(a['argv'])}` ({d['wall_s'] / 60:.0f} min on this machine).",
        "",
        f"Config `{a['config']}` with {' '.join(f'`--set {s}`' for s in a['sets']) or 'no overrides'}: the same "
        "training, validation and held-out samples and the same starting gains for both runs. The box searched is "
        f"the training box: {box}. **plain**: the fixed training set only. **min-max**: every {a['every']} "
        f"iterations the {a['points']} distinct worst points of the per-sample training loss over the box (projected "
        "gradient ascent at the current gains) replace the previous ones in the training set. The loss is the "
        "tuner's per-sample loss (weighted, normalised terms; a diverged point costs the tune penalty), normalised "
        "by the same scales in both runs, so the numbers compare.",
        "",
        "## The two runs",
        "",
        "| | plain | min-max |",
        "|---|---|---|",
        f"| iterations run (best; L-BFGS from; stopped by) | {p['iterations_run']} ({p['best_iteration']}; "
        f"{p['lbfgs_from']}; {p['stopped']}) | {m['iterations_run']} ({m['best_iteration']}; {m['lbfgs_from']}; "
        f"{m['stopped']}) |",
        f"| gradient norm at the last iterate | {p['final_grad_norm']:.3g} | {m['final_grad_norm']:.3g} |",
        f"| validation loss, start → best | {_f(p['val_loss'][0])} → {_f(p['val_loss'][1])} | {_f(m['val_loss'][0])} "
        f"→ {_f(m['val_loss'][1])} |",
        f"| held-out objective ({d['heldout']} samples), start → tuned | {_f(p['heldout_objective'][0])} → "
        f"{_f(p['heldout_objective'][1])} | {_f(m['heldout_objective'][0])} → {_f(m['heldout_objective'][1])} |",
        f"| held-out failures, start → tuned | {100 * p['heldout_failure_rate'][0]:.3g} % → "
        f"{100 * p['heldout_failure_rate'][1]:.3g} % | {100 * m['heldout_failure_rate'][0]:.3g} % → "
        f"{100 * m['heldout_failure_rate'][1]:.3g} % |",
        f"| worst loss over the box at the starting gains | {_f(p['worst_before']['worst_loss'])} | "
        f"{_f(m['worst_before']['worst_loss'])} |",
        f"| **worst loss over the box at the tuned gains** | **{_f(p['worst_after']['worst_loss'])}** | "
        f"**{_f(m['worst_after']['worst_loss'])}** |",
        f"| worst point at the tuned gains | {_pt(p['worst_after']['worst_point'])} | "
        f"{_pt(m['worst_after']['worst_point'])} |",
        f"| wall time (training, searches) | {p['wall_s']:.0f} s ({p['timings']['loop_s']:.0f} s, "
        f"{p['timings']['worstcase_searches_s']:.0f} s) | {m['wall_s']:.0f} s ({m['timings']['loop_s']:.0f} s, "
        f"{m['timings']['worstcase_searches_s']:.0f} s) |",
        "",
        "Tuned gains: plain " + _pt(p["tuned"]) + "; min-max " + _pt(m["tuned"]) + ".",
        "",
        "## Every worst point at every gains",
        "",
        "Each worst point found (by the search at the starting gains and at each run's tuned gains), evaluated by a "
        "plain forward pass at the gains of each row.",
        "",
        "| gains \\ point | " + " | ".join(f"{k}: {_pt(v)}" for k, v in d["points"].items()) + " |",
        "|---|" + "---|" * len(d["points"]),
    ]
    for label, row in d["cross"].items():
        cells = [f"{_f(c['loss'])}{' (diverged)' if c['failed'] else ''}" for c in row.values()]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    worst_p = max(d["cross"]["plain"].values(), key=lambda c: c["loss"])["loss"]
    worst_m = max(d["cross"]["minmax"].values(), key=lambda c: c["loss"])["loss"]
    mean_p, mean_m = p["heldout_objective"][1], m["heldout_objective"][1]
    lines += [
        "",
        "## What was measured",
        "",
        f"- Worst case of the loss over the box at the tuned gains (each run's own search): plain "
        f"{_f(p['worst_after']['worst_loss'])}, min-max {_f(m['worst_after']['worst_loss'])} "
        f"({_signed(m['worst_after']['worst_loss'] / p['worst_after']['worst_loss'] - 1)}).",
        f"- Over the three worst points above, the largest loss: plain {_f(worst_p)}, min-max {_f(worst_m)}.",
        f"- The price on average (held-out objective at the tuned gains): plain {_f(mean_p)}, min-max {_f(mean_m)} "
        f"({_signed(mean_m / mean_p - 1)}).",
        "- Searches during the min-max run (iteration: worst loss found): "
        + ", ".join(f"{s['iteration']}: {_f(s['worst_loss'])}" for s in m["searches"])
        + ".",
        "",
        f"The worst point is a point of a local search from {d['search']['starts']} starts and "
        f"{d['search']['iterations']} steps, not a certified maximum: a worse point may exist "
        "(the Monte-Carlo comparison of `results/worstcase` measures how often a search of this size beats sampling). "
        "Selection is by the validation loss (the average) in both runs. Both runs take Adam steps, then L-BFGS "
        '(`tune.optimizer.polish`) until its line search finds no decrease ("stalled") or the budget ends; in the '
        "min-max run the worst points keep changing at every search, so its L-BFGS phase optimises a moving set.",
        "",
        "Files: `plain/` and `minmax/` are complete `afsmc tune` outputs (`worstcase.json`, `log.csv` with the "
        "`worst_loss` column, `comparison.json`, `tuned.toml`); `results.json` holds every number above.",
    ]
    return "\n".join(lines) + "\n"


def _pt(d: dict) -> str:
    return ", ".join(f"{k.split('.')[-1]} = {v:.4g}" for k, v in d.items())


def _signed(x: float) -> str:
    return f"{100 * x:+.1f} %"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/minmax")
    ap.add_argument("--config", default="configs/tune/robust.toml")
    ap.add_argument("--iterations", type=int, default=60, help="tune.iterations of both runs (Adam)")
    ap.add_argument("--polish", type=int, default=30, help="tune.optimizer.polish of both runs (L-BFGS after Adam)")
    ap.add_argument("--every", type=int, default=10, help="tune.minmax.every of the min-max run")
    ap.add_argument("--points", type=int, default=4, help="tune.minmax.points")
    ap.add_argument("--quick", action="store_true", help="3 iterations, 16 held-out samples, 1 s (a smoke test)")
    args = ap.parse_args(argv)
    if args.iterations < 1 or args.every < 1 or args.points < 1:
        ap.error("need --iterations, --every and --points >= 1")
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    sets = [
        f"tune.iterations={args.iterations}",
        f"tune.patience={args.iterations}",
        f"tune.optimizer.polish={args.polish}",
    ]
    if args.quick:
        sets = [
            "tune.iterations=3",
            "tune.patience=3",
            "tune.heldout=16",
            "tune.train=4",
            "tune.validation=4",
            "sim.t_final=1.0",
            "sim.steady_start=0.8",
            "tune.minmax.starts=4",
            "tune.minmax.iterations=2",
            "tune.optimizer.polish=2",
        ]
        args.every, args.points = 1, min(args.points, 2)
    t0 = time.perf_counter()
    with staging_dir(out) as tmp:
        res = study(args.config, sets, args.every, args.points, tmp)
        res["wall_s"] = time.perf_counter() - t0
        res["args"] = {**vars(args), "sets": sets, "argv": argv}
        with open(os.path.join(tmp, "results.json"), "w") as fh:
            json.dump(res, fh, indent=1, allow_nan=False)
        with open(os.path.join(tmp, "results.json")) as fh:  # the report reads the data file, nothing else
            data = json.load(fh)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump({"config": args.config, "sets": sets, "every": args.every, "points": args.points}, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(write_report(data))
        publish_dir(tmp, out, last="REPORT.md", command="python experiments/minmax.py " + " ".join(argv))
    print(f"minmax -> {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
