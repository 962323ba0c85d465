"""Worst-case search against Monte Carlo: where is the steady theta2 error largest over the uncertainty box, and how
many simulations does each method need to find it?

``python experiments/worstcase.py [--out results/worstcase] [--mc 1000,10000] [--mc-big 0] [--starts 16]
[--iterations 15] [--tuned FILE] [--report-only]``

The box is ``configs/worstcase.toml`` (a_D, a_C, a_B of the controller's model and the real payload m, uniform;
metric max|e_theta2| over the steady window 2.5-3 s). For each controller -- the AFSMC at the paper's gains, the
AFSMC at the gains tuned by ``experiments/tuning.py`` (``results/tuning/run/tuned.toml``, if present) and SMC-sat --
it runs

* the worst-case search (``afsmc_jax.studies.worstcase.find_worst``: projected Adam from Latin-hypercube starts,
  forward-mode gradients through the loop), its worst points rerun at dt and dt / 4;
* Monte Carlo over the same box through the public batch API (``afsmc_jax.simulate_batch``, random design, the
  sweep's seeded draws): the worst of the first n samples for every n, so 1e3 is the first thousand of the 1e4;
  ``--mc-big N`` adds an N-sample run for the AFSMC at the paper's gains only;
* the trajectory of the worst point beside the nominal one, and each gain set at the other's worst point;
* the physics check: the uncompensated gravity torque (B_2(plant) - a_B B_2(model)) / (A lam) [(A + K / phi) lam for
  SMC-sat] at the end of the window, against the measured error of every Monte-Carlo sample.

Writes REPORT.md, worstcase.json, worst_vs_simulations.png, trajectories.png, box.png, config.toml (the box config),
versions.json and, per controller, the search's own outputs (``<controller>/``: worst.csv, history.csv, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import checked_out, publishing, save_report, save_versions

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
CONFIG = os.path.join(REPO, "configs", "worstcase.toml")
TUNED = os.path.join(REPO, "results", "tuning", "run", "tuned.toml")


LATE = ["sim.t_final=5.0", "sim.transient=4.5"]  # a window after every sample's reaching phase (physics check)


def controllers(tuned: str | None, late: bool) -> list[tuple[str, str, list[str], list[str]]]:
    """(key, label, config files, --set overrides) of each case studied."""
    out = [("afsmc_paper", "AFSMC, paper gains", [CONFIG], [])]
    if tuned:
        out.append(("afsmc_tuned", "AFSMC, tuned gains", [CONFIG, os.path.abspath(tuned)], []))
    out.append(("smc_sat", "SMC-sat", [CONFIG], ['controller.kind="smc_sat"']))
    if late:
        out.append(("afsmc_paper_late", "AFSMC, paper gains, window 4.5-5 s", [CONFIG], LATE))
    return out


def offset_prediction(pb, sc_first) -> np.ndarray:
    """(B,) predicted steady |e_theta2| [rad]: the gravity / elastic torque the controller's model leaves
    uncancelled, |B_2(plant) - a_B B_2(model)|, over the sliding dynamics' gain A lam ((A + K / phi) lam for SMC-sat,
    whose switching term adds K / phi inside its layer), at z_d(t_final)."""
    import jax
    import jax.numpy as jnp

    from afsmc_jax.core import model
    from afsmc_jax.core.reference import paper_reference

    zd, _, _ = paper_reference(jnp.asarray(pb.t_final))
    variant = pb.setup.plant_model
    cvariant = pb.setup.controller.model
    Bp = jax.vmap(lambda p: model.potential_forces(p, zd, variant)[1])(sc_first.plant)
    Bm = jax.vmap(lambda p: model.potential_forces(p, zd, cvariant)[1])(sc_first.model)
    aB = sc_first.estimate.a_B
    A, lam = sc_first.gains.A[:, 1], sc_first.gains.lam[:, 1]
    gain = A * lam
    if pb.setup.controller.kind == "smc_sat":
        gain = (A + sc_first.gains.K[:, 1] / sc_first.gains.phi[:, 1]) * lam
    return np.abs(np.asarray(Bp - aB * Bm)) / np.asarray(gain)


def monte_carlo(ws, pb, n: int, devices) -> dict:
    """n samples of the box (the sweep's seeded draws, random design) through ``afsmc_jax.simulate_batch``."""
    import jax

    import afsmc_jax as af
    from afsmc_jax.studies.sampling import draw, scenario_batch
    from afsmc_jax.studies.worstcase import evaluate

    spec = dataclasses.replace(ws.sweep, n=n, design="random")
    values = draw(spec, np.arange(n))
    _, sc = scenario_batch(spec, values)
    setup = dataclasses.replace(pb.setup, checkpoint=0, save_every=0)
    chunk = 1024 if n >= 2048 else max(1, n // max(1, len(devices)))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(af.simulate_batch(setup, sc, chunk_size=chunk, devices=devices))
    wall = time.perf_counter() - t0
    ev = evaluate(pb.objective, af.to_batch_last(sol), setup.dt, pb.t_final)
    pred = offset_prediction(pb, sc)
    return {
        "n": n,
        "wall_s": wall,
        "J": np.asarray(ev["J_true"]),
        "ok": np.asarray(ev["ok"]),
        "x": np.stack([values[name] for name in pb.box.names], axis=-1),
        "predicted": pred,
    }


def trajectory(pb, sc_one, dt_factor: int = 1):
    """(t, e_theta2, q21) of one batch-first sample (leading axis 1), recorded every 10 steps."""
    import jax

    import afsmc_jax as af
    from afsmc_jax.core.reference import paper_reference

    setup = dataclasses.replace(pb.setup, checkpoint=0, save_every=10)
    sol = af.simulate(setup, jax.tree_util.tree_map(lambda v: v[0], sc_one))
    t = np.asarray(sol.t)
    zd = np.asarray(jax.vmap(lambda tt: paper_reference(tt)[0])(sol.t))
    z = np.asarray(sol.z)
    return t, z[:, 1] - zd[:, 1], z[:, 4]


def spearman(a, b) -> float:
    ra = np.argsort(np.argsort(a))
    rb = np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def study(key, label, files, sets, args, devices, out_dir, progress) -> dict:
    from afsmc_jax.studies import worstcase as wc
    from afsmc_jax.studies.worstcase import report as wreport

    ws = wc.load_worstcase(files, [f"worstcase.starts={args.starts}", f"worstcase.iterations={args.iterations}", *sets])
    t0 = time.perf_counter()
    pb, res, summ = wreport.run(ws, os.path.join(out_dir, key), progress=progress)
    t_search = time.perf_counter() - t0
    mc_budgets = [min(n, args.late_mc) for n in args.mc] if key.endswith("_late") else args.mc
    mcs = [monte_carlo(ws, pb, max(mc_budgets), devices)]
    if args.mc_big and key == "afsmc_paper":
        mcs.append(monte_carlo(ws, pb, args.mc_big, devices))
    mc = mcs[0]
    S, K = res.ascent.J.shape[1], res.ascent.J.shape[0]
    asc_curve = np.maximum.accumulate(np.max(res.ascent.aux["J_true"], axis=1))  # worst so far after each iteration
    w0 = summ["worst"][0]
    nom = wc.nominal_scenario(ws)
    worst_sc = wc.scenario(pb, res.x[:1])
    traj = {"nominal": trajectory(pb, nom), "worst": trajectory(pb, worst_sc)}
    ratio = summ["cost"]["gradient_over_forward"]
    budget = res.simulations
    equal_compute = int(round(budget * ratio)) if ratio else None

    def mc_worst(m, n):
        n = min(n, m["J"].size)
        i = int(np.argmax(m["J"][:n]))
        return {
            "n": n,
            "J": float(m["J"][i]),
            "index": i,
            "x": dict(zip(pb.box.names, map(float, m["x"][i]), strict=True)),
        }

    # budgets the Monte-Carlo run covers (the late case runs fewer samples)
    budgets = sorted(n for n in {*mc_budgets, budget, equal_compute or 0} if 0 < n <= mc["J"].size)
    mc_at = {str(n): mc_worst(mc, n) for n in budgets}
    for m in mcs[1:]:
        mc_at[str(m["n"])] = {**mc_worst(m, m["n"]), "wall_s": m["wall_s"]}
    ok = mc["ok"]
    return {
        "key": key,
        "label": label,
        "files": [wreport.shown(f) for f in files],
        "sets": sets,
        "search": summ,
        "search_wall_s": t_search,
        "worst_so_far": asc_curve.tolist(),
        "simulations_per_iteration": S,
        "iterations": K - 1,
        "mc": {
            "n": int(mc["J"].size),
            "wall_s": mc["wall_s"],
            "failed": int((~ok).sum()),
            "median": float(np.median(mc["J"][ok])),
            "mean": float(np.mean(mc["J"][ok])),
            "p99": float(np.quantile(mc["J"][ok], 0.99)),
            "worst_at": mc_at,
            "running_max": np.maximum.accumulate(mc["J"]).tolist(),
            "spearman": {name: spearman(mc["x"][ok, j], mc["J"][ok]) for j, name in enumerate(pb.box.names)},
            "spearman_predicted": spearman(mc["predicted"][ok], mc["J"][ok]),
            "measured_over_predicted_median": float(np.median(mc["J"][ok] / mc["predicted"][ok])),
        },
        "budget": budget,
        "equal_compute_samples": equal_compute,
        "ratio_equal_sims": w0["J"] / mc_at[str(budget)]["J"],
        "ratio_equal_compute": (w0["J"] / mc_at[str(equal_compute)]["J"]) if str(equal_compute) in mc_at else None,
        "ratio_vs_mc_max": w0["J"] / mc_at[str(max(mc_budgets))]["J"],
        "window": [pb.setup.transient, pb.t_final],
        "corners": corner_counts(pb.box, res.ascent.best_u),
        "predicted_at_worst": float(offset_prediction(pb, worst_sc)[0]),
        "predicted_max_mc": float(np.max(mc["predicted"])),
        "predicted_argmax_mc": dict(
            zip(pb.box.names, map(float, mc["x"][int(np.argmax(mc["predicted"]))]), strict=True)
        ),
        "traj": {k: [a.tolist() for a in v] for k, v in traj.items()},
        "_pb": pb,
        "_res": res,
        "_mc": mc,
    }


def cross(results: dict) -> dict:
    """Each AFSMC gain set at the other's worst point (plain forward runs)."""
    from afsmc_jax.studies import worstcase as wc
    from afsmc_jax.studies.worstcase.report import tuned_ratios

    out = {}
    if "afsmc_paper" in results and "afsmc_tuned" in results:
        p, t = results["afsmc_paper"], results["afsmc_tuned"]
        out["tuned_at_paper_worst"] = float(wc.evaluate_points(t["_pb"], p["_res"].x[:1])["J_true"][0])
        out["paper_at_tuned_worst"] = float(wc.evaluate_points(p["_pb"], t["_res"].x[:1])["J_true"][0])
        out["ratios_tuned_over_paper"] = tuned_ratios(results, out)
    return out


def corner_counts(box, best_u) -> dict:
    """How many starts ended (their best point) within 0.02 of each (a_B, m) corner of the unit cube."""
    ia, im = box.names.index("estimate.a_B"), box.names.index("plant.m")
    ua, um = best_u[:, ia], best_u[:, im]
    near = lambda x, c: np.abs(x - c) < 0.02  # noqa: E731
    predicted = near(ua, 0) & near(um, 1)
    opposite = near(ua, 1) & near(um, 0)
    return {
        "predicted": int(predicted.sum()),
        "opposite": int(opposite.sum()),
        "elsewhere": int((~predicted & ~opposite).sum()),
        "starts": int(best_u.shape[0]),
    }


def rewrite_report(out: str) -> int:
    """REPORT.md again from the saved worstcase.json (the text only; the numbers and figures are the run's)."""
    from afsmc_jax.runtime.fileio import atomic_write
    from afsmc_jax.studies.worstcase.report import experiment_report

    with open(os.path.join(out, "worstcase.json")) as fh:
        data = json.load(fh)
    args = argparse.Namespace(**data["args"])
    tuned = None if data["tuned_file"] is None else os.path.join(REPO, data["tuned_file"])
    text = experiment_report(data["controllers"], data["cross"], args, tuned, data["total_wall_s"], TUNED)
    atomic_write(os.path.join(out, "REPORT.md"), lambda fh: fh.write(text.encode()))
    print(f"worstcase study: REPORT.md rewritten from {out}/worstcase.json", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(REPO, "results", "worstcase"))
    ap.add_argument("--mc", default="1000,10000", help="Monte-Carlo budgets reported (the largest is simulated)")
    ap.add_argument("--mc-big", type=int, default=0, help="an extra Monte-Carlo run of this many samples (paper AFSMC)")
    ap.add_argument("--late-mc", type=int, default=1000, help="Monte-Carlo samples of the late-window case")
    ap.add_argument("--no-late", action="store_true", help="skip the late-window case (physics check)")
    ap.add_argument("--starts", type=int, default=16)
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--tuned", default=TUNED, help="tuned.toml of experiments/tuning.py (skipped if missing)")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--report-only", action="store_true", help="rewrite OUT/REPORT.md from OUT/worstcase.json (no simulation)"
    )
    args = ap.parse_args(argv)
    if args.report_only:
        return rewrite_report(os.path.abspath(args.out))
    try:
        args.mc = sorted({int(x) for x in args.mc.split(",")})
        assert args.mc and args.mc[0] >= 1 and args.starts >= 1 and args.iterations >= 0 and args.mc_big >= 0
    except (ValueError, AssertionError):
        ap.error("--mc must be a comma-separated list of positive integers; --starts >= 1, --iterations >= 0")
    from afsmc_jax.runtime.hostdevices import use_all_cores

    use_all_cores()  # before JAX starts: the Monte-Carlo batches use both cores
    import jax

    from afsmc_jax.runtime.fileio import write_json
    from afsmc_jax.studies.worstcase import report as wreport

    out = checked_out(args.out, ap.error)
    tuned = args.tuned if args.tuned and os.path.exists(args.tuned) else None
    progress = None if args.quiet else sys.stderr
    t_all = time.perf_counter()
    results = {}
    command = "python experiments/worstcase.py " + " ".join(argv or sys.argv[1:])
    with publishing(out, command) as tmp:
        for key, label, files, sets in controllers(tuned, not args.no_late):
            if progress:
                print(f"worstcase study: {label}", file=progress, flush=True)
            results[key] = study(key, label, files, sets, args, jax.devices(), tmp, progress)
        crossed = cross(results)
        wreport.plot_worst_vs_sims(os.path.join(tmp, "worst_vs_simulations.png"), results)
        wreport.plot_trajectories(os.path.join(tmp, "trajectories.png"), results)
        wreport.plot_box(os.path.join(tmp, "box.png"), results)
        total = time.perf_counter() - t_all
        data = {
            "controllers": {
                k: {kk: vv for kk, vv in r.items() if not kk.startswith("_") and kk not in ("traj",)}
                for k, r in results.items()
            },
            "cross": crossed,
            "tuned_file": None if tuned is None else wreport.shown(tuned),
            "args": vars(args),
            "total_wall_s": total,
        }
        for r in data["controllers"].values():
            r["mc"] = {k: v for k, v in r["mc"].items() if k != "running_max"}
        write_json(os.path.join(tmp, "worstcase.json"), data)
        shutil.copyfile(CONFIG, os.path.join(tmp, "config.toml"))
        if tuned:
            shutil.copyfile(tuned, os.path.join(tmp, "tuned_gains.toml"))
        save_versions(tmp)
        save_report(tmp, wreport.experiment_report(results, crossed, args, tuned, total, TUNED))
    print(f"worstcase study: {total / 60:.1f} min -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
