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
        "files": [_shown(f) for f in files],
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

    out = {}
    if "afsmc_paper" in results and "afsmc_tuned" in results:
        p, t = results["afsmc_paper"], results["afsmc_tuned"]
        out["tuned_at_paper_worst"] = float(wc.evaluate_points(t["_pb"], p["_res"].x[:1])["J_true"][0])
        out["paper_at_tuned_worst"] = float(wc.evaluate_points(p["_pb"], t["_res"].x[:1])["J_true"][0])
        out["ratios_tuned_over_paper"] = tuned_ratios(results, out)
    return out


def tuned_ratios(results: dict, crossed: dict) -> dict:
    """The tuned / paper ratios the findings print, in the data beside them (worstcase.json "cross")."""
    p, t = results["afsmc_paper"], results["afsmc_tuned"]
    pw, tw = p["search"]["worst"][0]["J"], t["search"]["worst"][0]["J"]
    r = {
        "mc_median": t["mc"]["median"] / p["mc"]["median"],
        "mc_mean": t["mc"]["mean"] / p["mc"]["mean"],
        "worst": tw / pw,
        "mc_p99": t["mc"]["p99"] / p["mc"]["p99"],
        "tuned_at_paper_worst": crossed["tuned_at_paper_worst"] / pw,
        "tuned_worst_over_paper_there": tw / crossed["paper_at_tuned_worst"],
        "paper_worst_over_median": pw / p["mc"]["median"],
        "tuned_worst_over_median": tw / t["mc"]["median"],
    }
    if "afsmc_paper_late" in results:
        r["worst_over_paper_late"] = tw / results["afsmc_paper_late"]["search"]["worst"][0]["J"]
    return r


def plot_worst_vs_sims(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.9), squeeze=False)
    for a, r in zip(axes[0], results.values(), strict=True):
        rm = np.asarray(r["mc"]["running_max"])
        a.semilogx(np.arange(1, rm.size + 1), rm * 1e3, "C0-", label="Monte Carlo: worst of first n")
        sims = r["simulations_per_iteration"] * np.arange(1, len(r["worst_so_far"]) + 1)
        a.semilogx(sims, np.asarray(r["worst_so_far"]) * 1e3, "C3o-", ms=3, label="gradient ascent: worst so far")
        if r["equal_compute_samples"]:
            ec = r["equal_compute_samples"]
            a.axvline(ec, color="C3", ls=":", lw=0.8, label=f"ascent's compute = {ec} forward sims")
        for n, w in r["mc"]["worst_at"].items():
            if int(n) > rm.size:
                a.plot([int(n)], [w["J"] * 1e3], "C0s", ms=5, label=f"Monte Carlo {int(n):.0e}")
        lo, hi = r["window"]
        a.set(xlabel="simulations", ylabel=f"worst max|e_theta2| over {lo:g}-{hi:g} s [mrad]", title=r["label"])
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectories(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(5 * len(results), 6), squeeze=False)
    for j, r in enumerate(results.values()):
        for which, style in (("nominal", "k-"), ("worst", "C3-")):
            t, e2, q21 = (np.asarray(v) for v in r["traj"][which])
            x = r["search"]["worst"][0]
            lab = (
                "nominal"
                if which == "nominal"
                else "worst: " + ", ".join(f"{k.split('.')[-1]}={x[k]:.3g}" for k in r["_pb"].box.names)
            )
            axes[0, j].plot(t, e2 * 1e3, style, lw=1, label=lab)
            axes[1, j].plot(t, q21 * 1e3, style, lw=1)
        axes[0, j].set(ylabel="e_theta2 [mrad]", title=r["label"])
        axes[0, j].axvspan(*r["window"], color="0.9", zorder=0)
        axes[0, j].set_ylim(-8, 8)
        axes[1, j].set(xlabel="t [s]", ylabel="q21 [mm]")
        axes[0, j].legend(fontsize=7)
        for a in axes[:, j]:
            a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_box(path, results):
    """Monte-Carlo samples in (a_B, m) coloured by the error, with the ascent's worst points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.9), squeeze=False)
    for a, r in zip(axes[0], results.values(), strict=True):
        names = r["_pb"].box.names
        ia, im = names.index("estimate.a_B"), names.index("plant.m")
        mc = r["_mc"]
        ok = mc["ok"]
        sc = a.scatter(mc["x"][ok, ia], mc["x"][ok, im], c=mc["J"][ok] * 1e3, s=2, cmap="viridis")
        fig.colorbar(sc, ax=a, label="max|e_theta2| [mrad]")
        for k, w in enumerate(r["search"]["worst"]):
            a.plot(w["estimate.a_B"], w["plant.m"], "r*", ms=12 if k == 0 else 7, mec="k")
        wm = r["mc"]["worst_at"][str(r["mc"]["n"])]["x"]
        a.plot(wm["estimate.a_B"], wm["plant.m"], "ws", ms=7, mec="k", label="Monte-Carlo worst")
        a.set(xlabel="a_B", ylabel="payload m [kg]", title=r["label"] + " (red: ascent)")
        a.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _shown(path: str) -> str:
    """A path as the report shows it: relative to the repository if inside it."""
    rel = os.path.relpath(os.path.abspath(path), REPO)
    return path if rel.startswith("..") else rel


def _gains(r) -> str:
    c = r["search"]["base"]["controller"]

    def v(x):
        return f"{x:.4g}" if not isinstance(x, list) else "[" + ", ".join(f"{y:.4g}" for y in x) + "]"

    return f"lam = {v(c['lam'])}, A = {v(c['A'])}, widths = {v(c['widths'])}"


def _fmt(x, spec="{:.4g}"):
    return "n/a" if x is None else spec.format(x)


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


def _corner(w) -> bool:
    return w["u_estimate.a_B"] < 0.02 and w["u_plant.m"] > 0.98


def late_sentence(results) -> str:
    if "afsmc_paper_late" not in results or "afsmc_paper" not in results:
        return ""
    late, early = results["afsmc_paper_late"], results["afsmc_paper"]
    w = late["search"]["worst"][0]
    return (
        f" With the window moved to {late['window'][0]:g}-{late['window'][1]:g} s (same gains), the worst point is "
        + ("the predicted corner" if _corner(w) else "still not the predicted corner")
        + f" (u = ({w['u_estimate.a_B']:.2f}, {w['u_plant.m']:.2f})), and the Spearman correlation of the "
        f"Monte-Carlo error with the predicted offset is {late['mc']['spearman_predicted']:+.2f} "
        f"(against {early['mc']['spearman_predicted']:+.2f} over {early['window'][0]:g}-{early['window'][1]:g} s)."
    )


def late_row(results) -> list[str]:
    """The steady-offset worst case of both gain sets, each in a window after its own reaching phase: the tuned gains
    reach in ~0.5 s (their 2.5-3 s window is steady), the paper gains need the late window."""
    if "afsmc_paper_late" not in results:
        return []
    pl, t = results["afsmc_paper_late"], results["afsmc_tuned"]
    plw, tw = pl["search"]["worst"][0]["J"], t["search"]["worst"][0]["J"]
    return [
        f"| worst case after reaching (paper: {pl['window'][0]:g}-{pl['window'][1]:g} s, tuned: "
        f"{t['window'][0]:g}-{t['window'][1]:g} s) [mrad] | {plw * 1e3:.4f} | {tw * 1e3:.4f} | {tw / plw:.3f} |"
    ]


def _corner_text(label: str, c: dict) -> str:
    where = "is a corner" if c["search_point_is_corner"] else "is not a corner"
    return (
        f"{label}: {c['n']} corners, worst corner {c['worst_J'] * 1e3:.4f} mrad, search {c['search_J'] * 1e3:.4f} "
        f"mrad, search - corner {c['search_minus_worst_corner'] * 1e3:+.4f} mrad, the search's worst point {where}"
    )


def findings(results, crossed) -> list[str]:
    """The headline sentences, from the numbers (so a rerun rewrites them)."""
    rs = list(results.values())

    def span(key):
        v = [r[key] for r in rs if r[key] is not None]
        return f"{min(v):.3f}-{max(v):.3f}" if v else "n/a"

    short = [r["label"] for r in rs if r["ratio_vs_mc_max"] < 1.0]
    out = [
        f"* **Search against Monte Carlo.** With {rs[0]['budget']} simulations the search's worst is "
        f"{span('ratio_equal_sims')} times the worst of as many Monte-Carlo samples, {span('ratio_equal_compute')} "
        f"times the worst at equal compute (the gradient's cost counted in forward runs), and "
        f"{span('ratio_vs_mc_max')} times the worst of the largest "
        "Monte-Carlo run ("
        + ", ".join(f"{r['label']}: n = {r['mc']['n']}" for r in rs)
        + "). "
        + (
            "In every case the search found a point at least as bad as the largest Monte-Carlo run."
            if not short
            else "It fell short of the largest Monte-Carlo run for " + ", ".join(short) + "."
        ),
    ]
    out.append(
        "* **Search against the corners.** Every corner of the box evaluated by a plain forward run at dt ("
        + "; ".join(_corner_text(r["label"], r["search"]["corners"]) for r in rs)
        + "). Where the worst point is a corner, the corners find it with 2^d forward runs: the search's value "
        "there is in locating it without enumerating them, which matters only as d grows."
    )
    loc = []
    for r in rs:
        w = r["search"]["worst"][0]
        box = {d["target"]: d for d in r["search"]["box"]}
        wx = r["mc"]["worst_at"][str(r["mc"]["n"])]["x"]
        u_mc = [(wx[n] - box[n]["lo"]) / (box[n]["hi"] - box[n]["lo"]) for n in ("estimate.a_B", "plant.m")]
        c = r["corners"]
        loc.append(
            f"{r['label']}: worst point {'at' if _corner(w) else 'not at'} the predicted corner (u(a_B), u(m) = "
            f"{w['u_estimate.a_B']:.2f}, {w['u_plant.m']:.2f}); of {c['starts']} starts {c['predicted']} ended at the "
            f"predicted corner, {c['opposite']} at the opposite one (u = (1, 0)), {c['elsewhere']} elsewhere; "
            f"Monte-Carlo worst at ({u_mc[0]:.2f}, {u_mc[1]:.2f})"
        )
    out.append(
        "* **Location against the physics** (predicted: the steady offset (B_2(plant) - a_B B_2(model)) / (A lam) is "
        "largest at low a_B and a heavy payload, the corner u(a_B), u(m) = (0, 1)). "
        + "; ".join(loc)
        + ". Where the worst point is the opposite corner (a_B = 1, the lightest payload), it is the reaching phase, "
        "not the offset: there the model over-cancels the real arm's gravity torque, which then acts against the "
        "reaching, and the window 2.5-3 s catches the end of a slower reaching (see the trajectories)."
        + late_sentence(results)
    )
    if "afsmc_paper" in results and "afsmc_tuned" in results:
        r = crossed.get("ratios_tuned_over_paper") or tuned_ratios(results, crossed)
        out.append(
            f"* **Tuned gains.** Monte-Carlo median tuned / paper = {r['mc_median']:.3f}, "
            f"mean {r['mc_mean']:.3f}; worst case tuned / paper = {r['worst']:.3f} "
            f"({'smaller' if r['worst'] < 1 else 'larger'} at the worst point); at the paper gains' worst point the "
            f"tuned gains give {r['tuned_at_paper_worst']:.3f} times the paper gains' error."
            + (
                " Much of that is the paper gains' slow reaching, which the window 2.5-3 s still sees; the steady "
                f"offset alone, each gain set after its own reaching phase: tuned / paper = "
                f"{r['worst_over_paper_late']:.3f} at the worst point."
                if "worst_over_paper_late" in r
                else ""
            )
        )
    return out


def report_md(results, crossed, args, tuned, total_s) -> str:
    lines = [
        "# Worst-case search against Monte Carlo",
        "",
        "Rerun: `python experiments/worstcase.py"
        + (f" --mc {','.join(map(str, args.mc))}" if args.mc != [1000, 10000] else "")
        + (f" --mc-big {args.mc_big}" if args.mc_big else "")
        + (f" --tuned {_shown(args.tuned)}" if tuned and os.path.abspath(args.tuned) != TUNED else "")
        + "`"
        + (
            " (`--tuned results/worstcase/tuned_gains.toml` reruns with the same tuned gains; without `--tuned`, "
            "those of results/tuning/run/tuned.toml)"
            if tuned
            else ""
        )
        + " (box: `configs/worstcase.toml`, copied to `config.toml`; every number below in `worstcase.json`; "
        "versions and commit in `versions.json`; each search's own outputs -- worst.csv, history.csv, ascent.png -- "
        "in `<controller>/`). Total wall time of this run: "
        f"{total_s / 60:.1f} min on this machine (2 CPU cores shared with other jobs).",
        "",
        "## Findings",
        "",
        *findings(results, crossed),
        "",
        "## Set-up",
        "",
        "Box (uniform): estimate.a_D in [0.7, 1.1], estimate.a_C in [0.5, 1.1], estimate.a_B in [0.4, 1.0] (the "
        "tuning experiment's model-error box) and the real payload plant.m in [75, 300] kg (the controller keeps its "
        "150 kg model). Metric: max|e_theta2| over 2.5-3 s (t_final = 3 s, RK4, dt = 1 ms, float64): the end of "
        "the reaching phase and the start of steady tracking (s enters its layer shortly before the window and "
        "the error still settles in it, so the window holds both; the late case below looks later). "
        "Gains: "
        + ", ".join(f"{r['label']} ({', '.join(r['files'] + r['sets'])})" for r in results.values())
        + (
            f". Tuned gains: `{_shown(tuned)}`, copied to `tuned_gains.toml` ({_gains(results['afsmc_tuned'])}; "
            f"paper: {_gains(results['afsmc_paper'])})."
            if tuned and "afsmc_tuned" in results
            else "; no tuned gains: results/tuning/run/tuned.toml is missing."
        ),
        "",
        f"Search: {args.starts} Latin-hypercube starts x {args.iterations + 1} evaluations = "
        f"{args.starts * (args.iterations + 1)} simulations per controller, each with its gradient ("
        + ", ".join(f"{r['label']}: {r['search']['mode']} mode" for r in results.values())
        + ", as worstcase.json records); projected Adam (learning rate 0.1 of the box, cosine decay to 0.01), "
        "optax.apply_if_finite per start; a failed run would cost 10-20 rad. Monte Carlo: the same box sampled "
        f"at random (the sweep's seeded draws), {max(args.mc)} samples per controller through "
        "`afsmc_jax.simulate_batch` (both cores); the worst of its first n samples is the Monte-Carlo worst at "
        "budget n.",
        "",
        "## Worst value against simulations spent",
        "",
        "| case | search: worst [mrad] | at (a_D, a_C, a_B, m) | dt/4 rel. diff | MC worst at the search's "
        "simulations | at equal compute | "
        + " | ".join(f"MC {n:.0e}" for n in args.mc)
        + " | search / MC (equal sims, equal compute, largest MC) | MC's worst at u(a_B), u(m) |",
        "|---|---|---|---|---|---|" + "---|" * len(args.mc) + "---|---|",
    ]
    for r in results.values():
        w = r["search"]["worst"][0]
        names = [d["target"] for d in r["search"]["box"]]
        at = ", ".join(f"{w[n]:.3g}" for n in names)
        wa = r["mc"]["worst_at"]
        ec = r["equal_compute_samples"]
        big_n = str(r["mc"]["n"])
        box = {d["target"]: d for d in r["search"]["box"]}
        wx = wa[big_n]["x"]
        u_at = ", ".join(
            f"{(wx[n] - box[n]['lo']) / (box[n]['hi'] - box[n]['lo']):.2f}" for n in ("estimate.a_B", "plant.m")
        )
        lines.append(
            f"| {r['label']} | {w['J'] * 1e3:.4f} | {at} | {_fmt(w['J_rel_diff_fine'], '{:.1e}')} | "
            f"{wa[str(r['budget'])]['J'] * 1e3:.4f} (n = {r['budget']}) | "
            + (f"{wa[str(ec)]['J'] * 1e3:.4f} (n = {ec})" if str(ec) in wa else f"beyond the MC run (n = {ec})")
            + " | "
            + " | ".join(f"{wa[str(n)]['J'] * 1e3:.4f}" if str(n) in wa else "-" for n in args.mc)
            + f" | {r['ratio_equal_sims']:.3f}, {_fmt(r['ratio_equal_compute'], '{:.3f}')}, "
            f"{r['ratio_vs_mc_max']:.3f} (n = {big_n}) | {u_at} |"
        )
    big = [(r, n, w) for r in results.values() for n, w in r["mc"]["worst_at"].items() if "wall_s" in w]
    for r, n, w in big:
        lines.append("")
        lines.append(
            f"Monte Carlo with {int(n)} samples ({r['label']}): worst {w['J'] * 1e3:.4f} mrad in {w['wall_s']:.0f} s; "
            f"the search's worst / this = {r['search']['worst'][0]['J'] / w['J']:.4f}."
        )
    lines += [
        "",
        "![worst against simulations](worst_vs_simulations.png)",
        "",
        f"Cost: one ascent iteration (value + 4-tangent gradient of the {args.starts}-start batch) took "
        + "; ".join(
            f"{r['label']} {r['search']['cost']['gradient_batch_s']:.2f} s = "
            f"{_fmt(r['search']['cost']['gradient_over_forward'], '{:.1f}')} plain forward runs of the batch"
            for r in results.values()
        )
        + " (medians; compile excluded), so the search's compute equals that many Monte-Carlo samples (the 'equal "
        "compute' column). Whole search incl. compile and the dt/4 check: "
        + ", ".join(f"{r['search_wall_s']:.0f} s" for r in results.values())
        + "; Monte Carlo: "
        + ", ".join(f"{r['mc']['wall_s']:.0f} s ({r['mc']['n']} samples)" for r in results.values())
        + ".",
        "",
        "## Where the worst point is, against the physics",
        "",
        "After reaching, the theta2 error drifts to the offset (B_2(plant) - a_B B_2(model)) / (A lam): the torque of "
        "gravity and the elastic forces that the controller's model leaves uncancelled, over the gain of the sliding "
        "dynamics (SMC-sat: (A + K / phi) lam inside its layer). It grows as a_B falls and as the real payload grows "
        "above the modelled 150 kg, so the worst point should be the corner a_B = 0.4, m = 300 kg, with a_D and a_C "
        "of second order.",
        "",
        "| case | search's worst point: u(a_B), u(m) (0 = low end, 1 = high end) | u(a_D), u(a_C) | at the "
        "predicted corner? | predicted offset there [mrad] | largest predicted offset over the MC samples [mrad] | "
        "Spearman of the MC error with a_D, a_C, a_B, m | with the predicted offset | measured / predicted (MC "
        "median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results.values():
        w = r["search"]["worst"][0]
        corner = w["u_estimate.a_B"] < 0.02 and w["u_plant.m"] > 0.98
        sp = r["mc"]["spearman"]
        lines.append(
            f"| {r['label']} | {w['u_estimate.a_B']:.3f}, {w['u_plant.m']:.3f} | {w['u_estimate.a_D']:.3f}, "
            f"{w['u_estimate.a_C']:.3f} | {'yes' if corner else 'no'} | {r['predicted_at_worst'] * 1e3:.3f} | "
            f"{r['predicted_max_mc'] * 1e3:.3f} | "
            + ", ".join(f"{sp[n]:+.2f}" for n in ("estimate.a_D", "estimate.a_C", "estimate.a_B", "plant.m"))
            + f" | {r['mc']['spearman_predicted']:+.2f} | {r['mc']['measured_over_predicted_median']:.2f} |"
        )
    lines += [
        "",
        "![Monte-Carlo samples and the worst points in (a_B, m)](box.png)",
        "",
        "## The worst point's trajectory beside the nominal one",
        "",
        "![trajectories](trajectories.png)",
        "",
        "Grey: the steady window of the metric.",
        "",
        "## Are the tuned gains robust at the worst point?",
        "",
    ]
    if "afsmc_tuned" in results:
        p, t = results["afsmc_paper"], results["afsmc_tuned"]
        pw, tw = p["search"]["worst"][0]["J"], t["search"]["worst"][0]["J"]
        r = crossed.get("ratios_tuned_over_paper") or tuned_ratios(results, crossed)
        lines += [
            "| | paper gains | tuned gains | tuned / paper |",
            "|---|---|---|---|",
            f"| Monte Carlo median [mrad] | {p['mc']['median'] * 1e3:.4f} | {t['mc']['median'] * 1e3:.4f} | "
            f"{r['mc_median']:.3f} |",
            f"| Monte Carlo mean [mrad] | {p['mc']['mean'] * 1e3:.4f} | {t['mc']['mean'] * 1e3:.4f} | "
            f"{r['mc_mean']:.3f} |",
            f"| Monte Carlo p99 [mrad] | {p['mc']['p99'] * 1e3:.4f} | {t['mc']['p99'] * 1e3:.4f} | {r['mc_p99']:.3f} |",
            f"| worst case (search) [mrad] | {pw * 1e3:.4f} | {tw * 1e3:.4f} | {r['worst']:.3f} |",
            f"| worst / median | {r['paper_worst_over_median']:.2f} | {r['tuned_worst_over_median']:.2f} | |",
            f"| at the paper gains' worst point [mrad] | {pw * 1e3:.4f} | {crossed['tuned_at_paper_worst'] * 1e3:.4f} "
            f"| {r['tuned_at_paper_worst']:.3f} |",
            f"| at the tuned gains' worst point [mrad] | {crossed['paper_at_tuned_worst'] * 1e3:.4f} | "
            f"{tw * 1e3:.4f} | {r['tuned_worst_over_paper_there']:.3f} |",
            *late_row(results),
            "",
            "The tuned gains come from experiments/tuning.py (its config and report: results/tuning/config.toml, "
            "REPORT.md, at the time of this run): tuned over the model-error factors at the nominal 150 kg payload, "
            "with their own objective and horizon, so the payload axis of this box and this metric were not what "
            "they were trained on; the table says how their steady error behaves on average and at the worst point.",
        ]
    else:
        lines.append("Not measured: results/tuning/run/tuned.toml is missing (run experiments/tuning.py first).")
    return "\n".join(lines) + "\n"


def rewrite_report(out: str) -> int:
    """REPORT.md again from the saved worstcase.json (the text only; the numbers and figures are the run's)."""
    from afsmc_jax.runtime.fileio import atomic_write

    with open(os.path.join(out, "worstcase.json")) as fh:
        data = json.load(fh)
    args = argparse.Namespace(**data["args"])
    tuned = None if data["tuned_file"] is None else os.path.join(REPO, data["tuned_file"])
    text = report_md(data["controllers"], data["cross"], args, tuned, data["total_wall_s"])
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

    from afsmc_jax.runtime.fileio import OutputError, check_out, json_safe, publish_dir, staging_dir, write_json
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    tuned = args.tuned if args.tuned and os.path.exists(args.tuned) else None
    progress = None if args.quiet else sys.stderr
    t_all = time.perf_counter()
    results = {}
    with staging_dir(out) as tmp:
        for key, label, files, sets in controllers(tuned, not args.no_late):
            if progress:
                print(f"worstcase study: {label}", file=progress, flush=True)
            results[key] = study(key, label, files, sets, args, jax.devices(), tmp, progress)
        crossed = cross(results)
        plot_worst_vs_sims(os.path.join(tmp, "worst_vs_simulations.png"), results)
        plot_trajectories(os.path.join(tmp, "trajectories.png"), results)
        plot_box(os.path.join(tmp, "box.png"), results)
        total = time.perf_counter() - t_all
        data = {
            "controllers": {
                k: {kk: vv for kk, vv in r.items() if not kk.startswith("_") and kk not in ("traj",)}
                for k, r in results.items()
            },
            "cross": crossed,
            "tuned_file": None if tuned is None else _shown(tuned),
            "args": vars(args),
            "total_wall_s": total,
        }
        for r in data["controllers"].values():
            r["mc"] = {k: v for k, v in r["mc"].items() if k != "running_max"}
        write_json(os.path.join(tmp, "worstcase.json"), data)
        shutil.copyfile(CONFIG, os.path.join(tmp, "config.toml"))
        if tuned:
            shutil.copyfile(tuned, os.path.join(tmp, "tuned_gains.toml"))
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(json_safe(versions()), fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(report_md(results, crossed, args, tuned, total))
        publish_dir(
            tmp, out, last="REPORT.md", command="python experiments/worstcase.py " + " ".join(argv or sys.argv[1:])
        )
    print(f"worstcase study: {total / 60:.1f} min -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
