"""The outputs of ``afsmc worstcase`` and :func:`run`, the whole pipeline writing them.

Outputs (written into a temporary directory next to DIR and moved into place at the end, ``worstcase.json`` last):

* ``worst.csv``: one row per distinct worst point, worst first: the start it came from, its iteration, the point
  (physical and unit-cube), J found by the ascent, and J, status and every objective term confirmed by a plain
  forward run at dt and at dt / dt_check, with their relative difference;
* ``history.csv`` / ``history.npz``: the whole ascent, one row per (iteration, start): u, x, J, J_true, the terms,
  ok, t_fail, the gradient, whether the update was skipped (non-finite gradient);
* ``ascent.png``: J of every start against the iteration, and the starts' paths in the plane of the two box
  dimensions that correlate most with J over the history;
* ``worst.toml``: a sweep config of the worst point (every box target fixed at its value, n = 1):
  ``afsmc sweep --config DIR/worst.toml`` reruns it with the sweep's machinery;
* ``worstcase.json``: box, objective and scales, options, the worst points with their confirmations, the nominal
  point, simulations spent, timings, the resolved config, versions.

And the report of ``experiments/worstcase.py``, the search against Monte Carlo for each controller
(:func:`experiment_report`, its figures :func:`plot_worst_vs_sims`, :func:`plot_trajectories`, :func:`plot_box`).
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys

import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.runtime.checkpoint import EVERY_S, Checkpoint, CheckpointError, fingerprint
from afsmc_jax.runtime.report import figure, num
from afsmc_jax.runtime.report import table as md_table
from afsmc_jax.studies.worstcase.search import (
    evaluate_corners,
    find_worst,
    forward_cost,
    is_corner,
    nominal_scenario,
    problem,
)


def _rel(a, b) -> float | None:
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    return abs(a - b) / max(abs(b), 1e-300)


def point_rows(pb, res) -> list[dict]:
    """One dict per reported worst point (JSON- and CSV-ready), worst first."""
    names, terms = pb.box.names, pb.objective.terms
    asc = res.ascent
    rows = []
    for r, i in enumerate(res.picked):
        c, f = res.confirm, res.confirm_fine
        row = {
            "rank": r + 1,
            "start": int(i),
            "iteration": int(asc.best_iteration[i]),
            **{n: float(v) for n, v in zip(names, res.x[r], strict=True)},
            **{f"u_{n}": float(v) for n, v in zip(names, res.u[r], strict=True)},
            "J_ascent": float(asc.J[asc.best_iteration[i], i]),
            "J": float(c["J_true"][r]),
            "status": c["status"][r],
            "t_fail": float(c["t_fail"][r]),
            "J_fine": float(f["J_true"][r]),
            "status_fine": f["status"][r],
            "J_rel_diff_fine": _rel(c["J_true"][r], f["J_true"][r]),
        }
        for k, t in enumerate(terms):
            row[t] = float(c["values"][k, r]) if c["ok"][r] else math.nan
            row[f"{t}_fine"] = float(f["values"][k, r]) if f["ok"][r] else math.nan
            row[f"{t}_rel_diff_fine"] = _rel(row[t], row[f"{t}_fine"])
        rows.append(row)
    return rows


def write_csv(path: str, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else ("" if v is None else v)) for k, v in r.items()})


def history_arrays(pb, asc) -> dict[str, np.ndarray]:
    """The ascent's history as arrays with a leading iteration axis (K = iterations + 1, S starts)."""
    x = np.asarray(pb.box.physical(jnp.asarray(asc.u)))
    return {
        "u": asc.u,
        "x": x,
        "J": asc.J,
        "J_true": asc.aux["J_true"],
        "values": asc.aux["values"],  # (K, k, S)
        "ok": asc.aux["ok"],
        "t_fail": asc.aux["t_fail"],
        "grad": asc.grad,
        "skipped": asc.skipped,
        "names": np.asarray(pb.box.names),
        "terms": np.asarray(pb.objective.terms),
    }


def history_rows(pb, h: dict) -> list[dict]:
    names, terms = pb.box.names, pb.objective.terms
    K, S = h["J"].shape
    rows = []
    for it in range(K):
        for i in range(S):
            row = {"iteration": it, "start": i}
            row.update({f"u_{n}": float(h["u"][it, i, j]) for j, n in enumerate(names)})
            row.update({n: float(h["x"][it, i, j]) for j, n in enumerate(names)})
            row["J"] = float(h["J"][it, i])
            row["J_true"] = float(h["J_true"][it, i])
            row.update({t: float(h["values"][it, k, i]) for k, t in enumerate(terms)})
            row["ok"] = int(h["ok"][it, i])
            row["t_fail"] = float(h["t_fail"][it, i])
            row.update({f"grad_{n}": float(h["grad"][it, i, j]) for j, n in enumerate(names)})
            row["skipped"] = int(h["skipped"][it, i])
            rows.append(row)
    return rows


def influential_dims(h: dict) -> tuple[int, int]:
    """The two box dimensions whose coordinate correlates most (|Spearman|) with J over the whole history: the
    plane the paths are drawn in."""
    u = h["u"].reshape(-1, h["u"].shape[-1])
    J = h["J_true"].reshape(-1)
    rank = lambda v: np.argsort(np.argsort(v, kind="stable"), kind="stable")  # noqa: E731
    rJ = rank(J)
    score = []
    for j in range(u.shape[1]):
        ru = rank(u[:, j])
        c = np.corrcoef(ru, rJ)[0, 1] if np.std(ru) > 0 and np.std(rJ) > 0 else 0.0
        score.append(abs(c) if np.isfinite(c) else 0.0)
    j0, j1 = np.argsort(score, kind="stable")[::-1][:2]
    return int(min(j0, j1)), int(max(j0, j1))


def plot_ascent(path: str, pb, h: dict, picked: list) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    names = pb.box.names
    K, S = h["J"].shape
    fig, axes = plt.subplots(1, 2 if len(names) >= 2 else 1, figsize=(11 if len(names) >= 2 else 6, 4.2))
    axes = np.atleast_1d(axes)
    a = axes[0]
    it = np.arange(K)
    for i in range(S):
        a.plot(it, h["J_true"][:, i], "-", lw=0.8, color="C0" if i not in picked else "C3", alpha=0.6)
    a.plot(it, np.maximum.accumulate(np.max(h["J_true"], axis=1)), "k-", lw=1.5, label="worst so far")
    a.set(xlabel="iteration", ylabel="J (true metric)", title=f"ascent of {S} starts (red: reported)")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    if len(names) >= 2:
        b = axes[1]
        j0, j1 = influential_dims(h)
        for i in range(S):
            b.plot(h["x"][:, i, j0], h["x"][:, i, j1], "-", lw=0.7, color="C0", alpha=0.5)
        b.plot(h["x"][0, :, j0], h["x"][0, :, j1], "o", ms=3, color="C0", label="starts (Latin hypercube)")
        b.plot(h["x"][-1, :, j0], h["x"][-1, :, j1], "x", ms=5, color="C1", label="last iterate")
        for r, i in enumerate(picked):
            bi = int(np.argmax(h["J"][:, i]))
            b.plot(
                h["x"][bi, i, j0], h["x"][bi, i, j1], "*", ms=11, color="C3", label="worst points" if r == 0 else None
            )
        d0, d1 = pb.box.dims[j0], pb.box.dims[j1]
        b.set(xlim=(d0.lo, d0.hi), ylim=(d1.lo, d1.hi), xlabel=d0.target, ylabel=d1.target, title="paths in the box")
        if d0.log:
            b.set_xscale("log")
        if d1.log:
            b.set_yscale("log")
        b.grid(alpha=0.3)
        b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")  # pragma: no cover


def _table(name: str, t: dict) -> str:
    return f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in t.items())


def worst_toml(ws, x) -> str:
    """A sweep config of one point: the nominal sections, [sweep] n = 1, every box target fixed at x (d,)."""
    spec = ws.sweep
    text = (
        "# The worst point found by afsmc worstcase, as a sweep of one sample:\n"
        "#     afsmc sweep --config worst.toml --out DIR\n\n"
    )
    for section, table in spec.base.items():
        if isinstance(table, dict):
            text += _table(section, table) + "\n"
    text += _table("sweep", {"name": f"{spec.name}-worst", "n": 1, "seed": 0}) + "\n"
    value = dict(zip(ws.box.names, (float(v) for v in x), strict=True))
    for p in spec.params:
        t = {"dist": "fixed", "value": value.get(p.target, p.args.get("value", p.values[0] if p.values else None))}
        if p.feed is not None:
            t["feed"] = p.feed
        text += _table(f'sample."{p.target}"', t) + "\n"
    return text


def summary(ws, pb, res, cost: dict, rows: list) -> dict:
    o = ws.options
    nom = res.nominal
    return {
        "box": pb.box.as_json(),
        "objective": {
            "terms": dict(zip(pb.objective.terms, pb.objective.weights, strict=True)),
            "scales": dict(zip(pb.objective.terms, pb.objective.scales, strict=True)),
            "scales_from": o["scales"] if isinstance(o["scales"], str) else "table",
            "penalty": pb.objective.penalty,
            "surrogate": pb.objective.surrogate,
        },
        "mode": pb.mode,
        "setup": {
            "dt": pb.setup.dt,
            "n_steps": pb.setup.n_steps,
            "t_final": pb.t_final,
            "transient": pb.setup.transient,
            "checkpoint": pb.setup.checkpoint,
            "dt_check": o["dt_check"],
        },
        "worst": rows,
        "nominal": None
        if nom is None
        else {
            "J": float(nom["J_true"][0]),
            "status": nom["status"][0],
            **{t: float(nom["values"][k, 0]) for k, t in enumerate(pb.objective.terms)},
        },
        "simulations": res.simulations,
        "starts": int(res.ascent.u.shape[1]),
        "iterations": int(res.ascent.u.shape[0] - 1),
        "skipped_updates": int(res.ascent.skipped.sum()),
        "failed_points_visited": int((~res.ascent.aux["ok"]).sum()),
        "cost": cost,
        "timings": res.timings,
        "options": o,
        "config": ws.data,
        "base": ws.sweep.base,
    }


def corner_record(pb, res, cor: dict, is_corner) -> dict:
    """The search against the box's corners: the worst corner, whether the search's worst point is a corner, and
    whether the search found more than every corner (its confirmed J at dt against the corners' at dt)."""
    names = pb.box.names
    w = cor["worst"]
    j_search = float(res.confirm["J_true"][0]) if len(res.picked) else math.nan
    return {
        "n": cor["n"],
        "exhaustive": cor["exhaustive"],
        "rule": "every corner of the box for d <= 10, else a seeded sample of 1024; plain forward runs at dt",
        "simulations": cor["n"],
        "worst_J": float(cor["J"][w]),
        "worst": {n: float(v) for n, v in zip(names, cor["x"][w], strict=True)},
        "search_J": j_search,
        "search_point_is_corner": bool(is_corner(res.u[:1])[0]) if len(res.picked) else None,
        "search_minus_worst_corner": j_search - float(cor["J"][w]),
    }


def config_hash(ws) -> str:
    """sha256 of what defines a worst-case search's result: the config's tables with every --set, and [worstcase]."""
    return fingerprint({"data": ws.data, "worstcase": ws.options})


def run(ws, out: str, progress=sys.stderr, *, fresh: bool = False, allow_mixed: bool = False, every_s=None):
    """Search, confirm and write every output into ``out`` atomically; returns (Problem, WorstCase, summary).

    The ascent resumes from ``out``'s checkpoint (:mod:`afsmc_jax.runtime.checkpoint`, saved at most every
    ``every_s`` seconds) unless ``fresh``; one made by another code version is refused unless ``allow_mixed``, and
    then worstcase.json's ``code_versions`` lists both."""
    out = os.path.abspath(out)
    try:
        fileio.check_out(out)
        ck = Checkpoint(out, "worstcase", config_hash(ws), fresh=fresh,
                        allow_mixed=allow_mixed, command="afsmc worstcase",
                        every_s=EVERY_S if every_s is None else every_s)  # fmt: skip
    except (fileio.OutputError, CheckpointError) as exc:
        raise ConfigError("--out", str(exc)) from None
    pb = problem(ws)
    res = find_worst(pb, progress=progress, nominal_sc=nominal_scenario(ws), checkpoint=ck)
    t_fwd = forward_cost(pb, res.ascent.u[0])
    cost = {
        "forward_batch_s": t_fwd,
        "gradient_batch_s": res.timings["median_s"],
        "gradient_over_forward": res.timings["median_s"] / t_fwd if t_fwd > 0 else None,
    }
    rows = point_rows(pb, res)
    h = history_arrays(pb, res.ascent)
    summ = summary(ws, pb, res, cost, rows)
    summ["corners"] = corner_record(pb, res, evaluate_corners(pb, seed=ws.options["seed"]), is_corner)
    summ["versions"] = provenance.versions()
    summ["code_versions"] = ck.codes  # every code version that ran part of the ascent (resumed: timings.resumed_at)
    with fileio.staging_dir(out) as tmp:
        write_csv(os.path.join(tmp, "worst.csv"), rows)
        write_csv(os.path.join(tmp, "history.csv"), history_rows(pb, h))
        with open(os.path.join(tmp, "history.npz"), "wb") as fh:
            np.savez(fh, **h)
        plot_ascent(os.path.join(tmp, "ascent.png"), pb, h, res.picked)
        with open(os.path.join(tmp, "worst.toml"), "w") as fh:
            fh.write(worst_toml(ws, res.x[0]))
        fileio.write_json(os.path.join(tmp, "worstcase.json"), summ)
        fileio.publish_dir(tmp, out, last="worstcase.json", command="afsmc worstcase")
    return pb, res, summ


# ------------------------------------------------------------------------------------------------------------------
# experiments/worstcase.py: the search against Monte Carlo, for each controller (results/worstcase/REPORT.md)


def shown(path: str) -> str:
    """A path as the report shows it: relative to the repository if inside it."""
    rel = os.path.relpath(os.path.abspath(path), provenance.REPO)
    return path if rel.startswith("..") else rel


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
    """Per controller: the worst value found against the simulations spent, Monte Carlo against the ascent."""
    with figure(path, 1, len(results), figsize=(5 * len(results), 3.9), squeeze=False) as (fig, axes):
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


def plot_trajectories(path, results):
    """Per controller: e_theta2 and q21 of the worst point beside the nominal one, the metric's window shaded."""
    with figure(path, 2, len(results), figsize=(5 * len(results), 6), squeeze=False) as (fig, axes):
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


def plot_box(path, results):
    """Monte-Carlo samples in (a_B, m) coloured by the error, with the ascent's worst points."""
    with figure(path, 1, len(results), figsize=(5 * len(results), 3.9), squeeze=False) as (fig, axes):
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


def _gains(r) -> str:
    c = r["search"]["base"]["controller"]

    def v(x):
        return f"{x:.4g}" if not isinstance(x, list) else "[" + ", ".join(f"{y:.4g}" for y in x) + "]"

    return f"lam = {v(c['lam'])}, A = {v(c['A'])}, widths = {v(c['widths'])}"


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


def experiment_report(results, crossed, args, tuned, total_s, default_tuned) -> str:
    """REPORT.md of experiments/worstcase.py from its results (a run's, or worstcase.json's "controllers") and its
    arguments; ``default_tuned``: the tuned gains it reads without ``--tuned``."""
    tuned_opt = f" --tuned {shown(args.tuned)}" if tuned and os.path.abspath(args.tuned) != default_tuned else ""
    lines = [
        "# Worst-case search against Monte Carlo",
        "",
        "Rerun: `python experiments/worstcase.py"
        + (f" --mc {','.join(map(str, args.mc))}" if args.mc != [1000, 10000] else "")
        + (f" --mc-big {args.mc_big}" if args.mc_big else "")
        + tuned_opt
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
            f". Tuned gains: `{shown(tuned)}`, copied to `tuned_gains.toml` ({_gains(results['afsmc_tuned'])}; "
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
    ]
    header = ["case", "search: worst [mrad]", "at (a_D, a_C, a_B, m)", "dt/4 rel. diff"]
    header += ["MC worst at the search's simulations", "at equal compute", *(f"MC {n:.0e}" for n in args.mc)]
    header += ["search / MC (equal sims, equal compute, largest MC)", "MC's worst at u(a_B), u(m)"]
    rows = []
    for r in results.values():
        w = r["search"]["worst"][0]
        names = [d["target"] for d in r["search"]["box"]]
        wa = r["mc"]["worst_at"]
        ec = r["equal_compute_samples"]
        big_n = str(r["mc"]["n"])
        box = {d["target"]: d for d in r["search"]["box"]}
        wx = wa[big_n]["x"]
        u_at = ", ".join(
            f"{(wx[n] - box[n]['lo']) / (box[n]['hi'] - box[n]['lo']):.2f}" for n in ("estimate.a_B", "plant.m")
        )
        rows.append(
            [r["label"], f"{w['J'] * 1e3:.4f}", ", ".join(f"{w[n]:.3g}" for n in names)]
            + [num(w["J_rel_diff_fine"], ".1e"), f"{wa[str(r['budget'])]['J'] * 1e3:.4f} (n = {r['budget']})"]
            + [f"{wa[str(ec)]['J'] * 1e3:.4f} (n = {ec})" if str(ec) in wa else f"beyond the MC run (n = {ec})"]
            + [f"{wa[str(n)]['J'] * 1e3:.4f}" if str(n) in wa else "-" for n in args.mc]
            + [
                f"{r['ratio_equal_sims']:.3f}, {num(r['ratio_equal_compute'], '.3f')}, "
                f"{r['ratio_vs_mc_max']:.3f} (n = {big_n})",
                u_at,
            ]
        )
    lines += md_table(header, rows)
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
            f"{num(r['search']['cost']['gradient_over_forward'], '.1f')} plain forward runs of the batch"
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
    ]
    header = ["case", "search's worst point: u(a_B), u(m) (0 = low end, 1 = high end)", "u(a_D), u(a_C)"]
    header += ["at the predicted corner?", "predicted offset there [mrad]"]
    header += ["largest predicted offset over the MC samples [mrad]", "Spearman of the MC error with a_D, a_C, a_B, m"]
    header += ["with the predicted offset", "measured / predicted (MC median)"]
    rows = []
    for r in results.values():
        w = r["search"]["worst"][0]
        sp = r["mc"]["spearman"]
        rows.append(
            [r["label"], f"{w['u_estimate.a_B']:.3f}, {w['u_plant.m']:.3f}"]
            + [f"{w['u_estimate.a_D']:.3f}, {w['u_estimate.a_C']:.3f}", "yes" if _corner(w) else "no"]
            + [f"{r['predicted_at_worst'] * 1e3:.3f}", f"{r['predicted_max_mc'] * 1e3:.3f}"]
            + [", ".join(f"{sp[n]:+.2f}" for n in ("estimate.a_D", "estimate.a_C", "estimate.a_B", "plant.m"))]
            + [f"{r['mc']['spearman_predicted']:+.2f}", f"{r['mc']['measured_over_predicted_median']:.2f}"]
        )
    lines += md_table(header, rows)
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
        tpw, ptw = crossed["tuned_at_paper_worst"], crossed["paper_at_tuned_worst"]
        rows = [
            [f"Monte Carlo {k} [mrad]", f"{p['mc'][k] * 1e3:.4f}", f"{t['mc'][k] * 1e3:.4f}", f"{r['mc_' + k]:.3f}"]
            for k in ("median", "mean", "p99")
        ]
        rows += [
            ["worst case (search) [mrad]", f"{pw * 1e3:.4f}", f"{tw * 1e3:.4f}", f"{r['worst']:.3f}"],
            ["worst / median", f"{r['paper_worst_over_median']:.2f}", f"{r['tuned_worst_over_median']:.2f}", ""],
            ["at the paper gains' worst point [mrad]", f"{pw * 1e3:.4f}", f"{tpw * 1e3:.4f}"]
            + [f"{r['tuned_at_paper_worst']:.3f}"],
            ["at the tuned gains' worst point [mrad]", f"{ptw * 1e3:.4f}", f"{tw * 1e3:.4f}"]
            + [f"{r['tuned_worst_over_paper_there']:.3f}"],
        ]
        lines += [
            *md_table(["", "paper gains", "tuned gains", "tuned / paper"], rows),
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
