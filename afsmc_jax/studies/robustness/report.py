"""REPORT.md of ``experiments/robustness.py`` and the files beside it (report_data.json, config.json, versions.json,
the figures), from the sweeps' results: every sentence with a number or a direction is derived from the data.

The files are written in place, each through a temporary file moved onto it (the sweeps' directories beside them
are resumable, so the output directory is not staged).
"""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.model import mass_matrix, modal_stiffness, potential_forces
from afsmc_jax.core.params import BoomParams
from afsmc_jax.core.solution import SETTLE_DRIFT
from afsmc_jax.runtime.fileio import atomic_write, json_safe
from afsmc_jax.runtime.provenance import versions
from afsmc_jax.runtime.report import figure, num, pct, table
from afsmc_jax.studies.robustness import KINDS, LABELS, MAPS, METRIC, REACH_METRIC, SCENARIOS

MIN_TREND_STEPS = 10  # a t_reach spread below this many time steps is reported as a spread, not a trend


def _g(x) -> str:
    """A number to 3 significant digits ("n/a" where there is none)."""
    return num(x, ".3g")


def _q(summary, metric, p):
    return summary["metrics_over_ok_samples"].get(metric, {}).get(f"p{p}")


def _spearman(x, y) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    rx = np.argsort(np.argsort(x[ok])).astype(float)
    ry = np.argsort(np.argsort(y[ok])).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def _rel_spread(summary, metric) -> float:
    """(p100 - p0) / p50 of a metric over the samples that did not fail."""
    q0, q50, q100 = (_q(summary, metric, p) for p in (0, 50, 100))
    if q0 is None or not q50:
        return float("nan")
    return (q100 - q0) / abs(q50)


def _trend(rho: float, what: str, var: str) -> str:
    """Words for a Spearman coefficient: its sign gives the direction, its magnitude the strength."""
    if not np.isfinite(rho):
        return f"{what} has no defined rank correlation with {var}"
    a = abs(rho)
    if a < 0.1:
        return f"{what} hardly depends on {var} (Spearman {rho:+.2f})"
    strength = "monotonically" if a >= 0.95 else "strongly" if a >= 0.7 else "moderately" if a >= 0.4 else "weakly"
    direction = "grows" if rho > 0 else "falls"
    return f"{what} {strength} {direction} as {var} grows (Spearman {rho:+.2f})"


def _correlations(spec, t, metric) -> dict:
    ok = (t["status"] == 0) & np.isfinite(t[metric])
    return {p: _spearman(t[p][ok], t[metric][ok]) for p in spec.names}


def _driver(corr: dict) -> str | None:
    fin = {p: c for p, c in corr.items() if np.isfinite(c)}
    return max(fin, key=lambda p: abs(fin[p])) if fin else None


def _boundary_aB() -> float:
    """The linearised a_B boundary 1 + A lam / max_j k_j of the nominal model at the paper's gains."""
    k = np.asarray(modal_stiffness(BoomParams()))
    return float(1 + 5e4 * 100 / k.max())


def _nominal_physics() -> dict:
    """Reaching rate and steady offsets of the nominal loop from the model (no simulation)."""

    p = BoomParams()
    D22 = float(np.asarray(mass_matrix(p, jnp.array([2 * np.pi / 3, 0.52, 0, 0, 0, 0.0])))[1, 1])
    B2 = float(np.asarray(potential_forces(p, jnp.array([2 * np.pi / 3, np.pi / 180 * 5.0, 0, 0, 0, 0.0])))[1])
    A, lam, K, phi, aB, aD = 5e4, 100.0, 25000.0, np.pi / 24, 0.7, 0.9
    return dict(
        D22=D22,
        rate=A / (aD * D22),
        t_reach_est=np.log(lam * 0.52 / 0.5) * aD * D22 / A,
        B2=B2,
        offset_afsmc=(1 - aB) * B2 / (A * lam),
        offset_sat=(1 - aB) * B2 / ((A + K / phi) * lam),
    )


def _aB_boundary(t, aB_star: float, sel=None) -> dict:
    """Largest a_B that held and smallest that failed physically (among ``sel``)."""
    sel = np.ones(len(t["status"]), bool) if sel is None else sel
    ok = sel & (t["status"] == 0)
    phys = sel & (t["failure_kind"] == 2)
    held = float(t["estimate.a_B"][ok].max()) if ok.any() else float("nan")
    failed = float(t["estimate.a_B"][phys].min()) if phys.any() else float("nan")
    return dict(
        held_max=held,
        failed_min=failed,
        mid=0.5 * (held + failed),
        sharp=bool(failed > held),
        contains_prediction=bool(held <= aB_star <= failed),
    )


def _boundary_words(b: dict, aB_star: float) -> str:
    if not (np.isfinite(b["held_max"]) and np.isfinite(b["failed_min"])):
        return "no boundary inside the sampled range"
    if b["sharp"]:
        w = (
            f"a sharp boundary between a_B = {b['held_max']:.4f} (largest that held) and {b['failed_min']:.4f} "
            "(smallest that failed)"
        )
    else:
        w = (
            f"an overlap: failures from a_B = {b['failed_min']:.4f}, survivors up to {b['held_max']:.4f} "
            "(the other sampled parameters matter there)"
        )
    if b["contains_prediction"]:
        return w + f", which brackets the prediction {aB_star:.4f}"
    return w + f", {b['mid'] - aB_star:+.4f} from the prediction {aB_star:.4f}"


def comparison_plots(results: dict, out: str) -> list[str]:
    """The figures of the report in ``out``: per scenario the CDF of the steady error of each controller
    (cdf_<scenario>.png), the CDFs of the reaching time (cdf_reaching.png), and the failures against a_B in (a)
    (failures_vs_aB.png). Returns their names."""
    files = []
    for name, title in SCENARIOS:
        f = f"cdf_{name}.png"
        with figure(os.path.join(out, f), figsize=(6.4, 4)) as (_, ax):
            tr = results[(name, "afsmc")]["spec"].base["sim"]["transient"]
            for kind in KINDS:
                t = results[(name, kind)]["res"].table
                x = np.sort(t[METRIC][(t["status"] == 0) & np.isfinite(t[METRIC])])
                if x.size:
                    ax.plot(
                        x,
                        np.arange(1, x.size + 1) / t[METRIC].size,
                        label=f"{LABELS[kind]} ({pct(1 - x.size / t[METRIC].size)} failed)",
                    )
            ax.set(
                xscale="log",
                xlabel=f"{METRIC}: max |e_theta2| over t >= {tr:g} s [rad]",
                ylabel="fraction of samples (failures excluded)",
                title=title,
                ylim=(0, 1),
            )
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        files.append(f)
    # reaching times
    with figure(os.path.join(out, "cdf_reaching.png"), 1, len(SCENARIOS), figsize=(13, 3.8), sharey=True) as (_, axes):
        for ax, (name, title) in zip(axes, SCENARIOS, strict=True):
            for kind in KINDS:
                t = results[("reach:" + name, kind)]["res"].table
                ok = t["status"] == 0
                x = np.sort(t[REACH_METRIC][ok & np.isfinite(t[REACH_METRIC])])
                if x.size:
                    ax.plot(x, np.arange(1, x.size + 1) / max(int(ok.sum()), 1), label=LABELS[kind])
            ax.set(
                xlabel="t_reach_theta2 [s] (|s2| <= reach_tol from then on)",
                title=title.split(" (")[0][:60],
                ylim=(0, 1),
            )
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("fraction of surviving samples")
        axes[0].legend(fontsize=8)
    files.append("cdf_reaching.png")
    # failure fraction against a_B in (a): the whole range, and zoomed onto the boundary with bins narrow enough to
    # separate the controllers' boundaries (every sample in the zoom drawn as a point: failed at 1, held at 0)
    with figure(os.path.join(out, "failures_vs_aB.png"), 1, 2, figsize=(11, 4)) as (_, axes):
        t0 = results[("paper_uncertainty", "afsmc")]["res"].table
        star = _boundary_aB()
        edges = np.linspace(t0["estimate.a_B"].min(), t0["estimate.a_B"].max(), 31)
        mid = 0.5 * (edges[1:] + edges[:-1])
        zoom = (star - 0.01, star + 0.01)
        for j, kind in enumerate(KINDS):
            t = results[("paper_uncertainty", kind)]["res"].table
            b = np.clip(np.digitize(t["estimate.a_B"], edges) - 1, 0, mid.size - 1)
            frac = [np.mean(t["failure_kind"][b == i] == 2) if np.any(b == i) else np.nan for i in range(mid.size)]
            axes[0].step(mid, frac, where="mid", label=LABELS[kind])
            aB, fail = t["estimate.a_B"], t["failure_kind"] == 2
            inz = (aB >= zoom[0]) & (aB <= zoom[1])
            axes[1].plot(aB[inz], fail[inz] + 0.04 * (j - 1), "|", ms=8, color=f"C{j}", label=LABELS[kind])
        for ax in axes:
            ax.axvline(star, color="k", ls="--", lw=0.8, label=f"linearised boundary a_B* = {star:.4f}")
            ax.grid(alpha=0.3)
        axes[0].set(
            xlabel="a_B [-]",
            ylabel="fraction failing physically [-]",
            title=f"(a) failures against a_B, bins of {edges[1] - edges[0]:.3f}",
        )
        axes[1].set(
            xlabel="a_B [-]",
            ylabel="failed (1) or held (0), offset per controller",
            title="zoom a_B* +- 0.01: every sample",
            xlim=zoom,
        )
        axes[0].legend(fontsize=8, loc="upper left")
        axes[1].legend(fontsize=7, loc="center left")
    files.append("failures_vs_aB.png")
    return files


SCENARIO_HEADER = (
    "controller", "n", "failed [Wilson 95 %]", "physical / numerical", "median max e_th2 [rad]", "p95", "max",
    "median RMS e_th2 [rad]", "p95 max platform err [m]", "median TV(u2) [N m/s]", "median u2 power > 20 Hz",
)  # fmt: skip


def scenario_table(results: dict, name: str) -> list[str]:
    """The table of a scenario's tracking over the window: one row per controller, from its summary."""
    rows = []
    for kind in KINDS:
        s = results[(name, kind)]["res"].summary
        lo, hi = s["failure_rate_wilson95"]
        fk = s["failure_kinds"]
        rows.append(
            [LABELS[kind], s["n"], f"{pct(s['failure_rate'])} [{pct(lo)}, {pct(hi)}]"]
            + [f"{fk['physical']} / {fk['numerical']}", *(_g(_q(s, METRIC, p)) for p in (50, 95, 100))]
            + [_g(_q(s, "rms_e_theta2", 50)), _g(_q(s, "max_platform_norm", 95))]
            + [_g(_q(s, "tv_u_per_s_theta2", 50)), _g(_q(s, "hf_frac_u_theta2", 50))]
        )
    return table(SCENARIO_HEADER, rows)


def settled_line(results: dict, name: str, tr: float, tf: float) -> str | None:
    """The settled-window sentence of a scenario from its summaries' steady_window (None for sweeps made before
    the settle measurement): per controller, the ok samples settled over the window, with the Wilson interval."""
    parts = []
    for kind in KINDS:
        sw = results[(name, kind)]["res"].summary.get("steady_window")
        if not sw or sw.get("n_settled") is None or not sw["of_ok"]:
            return None
        lo, hi = sw["settled_fraction_wilson95"]
        parts.append(f"{LABELS[kind]} {sw['n_settled']} of {sw['of_ok']} [{pct(lo)}, {pct(hi)}]")
    sw = results[(name, KINDS[0])]["res"].summary["steady_window"]
    return (
        f"Settled over {tr:g}-{tf:g} s (summary.json `steady_window`: the RMS error of each boom angle within "
        f"{100 * sw['drift']:g} % between the window's halves, or below {sw['e_floor_rad']:g} rad), of the ok samples: "
        + "; ".join(parts)
        + ". Where this is far below all, the window's statistics depend on where it starts.\n"
    )


def _settling_verdict(chk: dict) -> str:
    """The sentence on the settling runs: whether e_theta2 at the window's start and end is within the settle test's
    drift (SETTLE_DRIFT) of its value SETTLING_AFTER s later, for every case."""
    off = {k: max(abs(v[0] / v[2] - 1), abs(v[1] / v[2] - 1)) for k, v in chk.items()}
    worst = max(off, key=off.get)
    if off[worst] <= SETTLE_DRIFT:
        return (
            f"In every case the window's error is within {100 * SETTLE_DRIFT:g} % of the later value: over the window "
            "the AFSMC tracks at its settled offset."
        )
    return (
        f"For {worst} the window's error is {100 * off[worst]:.0f} % off the later value (more than "
        f"{100 * SETTLE_DRIFT:g} %): there the AFSMC's errors in this window are those of a loop still settling."
    )


def reach_stats(results: dict, name: str, kind: str) -> dict:
    r = results[("reach:" + name, kind)]
    t = r["res"].table
    ok = t["status"] == 0
    x = t[REACH_METRIC][ok]
    fin = x[np.isfinite(x)]
    corr = _correlations(r["spec"], t, REACH_METRIC)
    drv = _driver(corr)
    dt = float(r["spec"].base["sim"]["dt"])
    # t_reach is a step time: a spread of a few steps is resolution, not a trend, so no correlation is read from it
    steps = int(round((fin.max() - fin.min()) / dt)) if fin.size else 0
    return dict(
        spread_steps=steps,
        resolved=steps >= MIN_TREND_STEPS,
        n=int(len(t["status"])),
        n_ok=int(ok.sum()),
        n_not_reached=int(np.sum(~np.isfinite(x))),
        median=float(np.median(fin)) if fin.size else float("nan"),
        p95=float(np.quantile(fin, 0.95)) if fin.size else float("nan"),
        max=float(fin.max()) if fin.size else float("nan"),
        min=float(fin.min()) if fin.size else float("nan"),
        t_final=float(r["spec"].base["sim"]["t_final"]),
        corr=corr,
        driver=drv,
    )


def _reach_dependence(rs: dict) -> str:
    if rs["min"] == rs["max"]:
        return "none (the same in every sample)"
    if not rs["resolved"]:
        return f"t_reach spans only {rs['spread_steps']} time steps: no trend read from it"
    return _trend(rs["corr"][rs["driver"]], "t_reach", rs["driver"]) if rs["driver"] else "n/a"


def _map_numbers(m: dict) -> dict:
    F = np.asarray(m["physical_failure_fraction"], float)
    N = np.asarray(m["numerical_failure_fraction"], float)
    P = np.asarray(m["predicted_unstable_fraction"], float)
    M = np.asarray(m["metric_median"], float)
    xv, yv = np.asarray(m["x_values"]), np.asarray(m["y_values"])
    false_stable = np.argwhere((F > 0.5) & (P < 0.5))
    false_unstable = np.argwhere((F <= 0.5) & (P >= 0.5))
    num = np.argwhere(N > 0)
    return dict(
        x=m["x"],
        y=m["y"],
        x_step=float(np.median(np.diff(xv))) if xv.size > 1 else float("nan"),
        y_step=float(np.median(np.diff(yv))) if yv.size > 1 else float("nan"),
        cells=int(F.size),
        agreement=m["agreement_cells"],
        false_stable_cells=[(float(xv[i]), float(yv[j])) for i, j in false_stable],
        false_unstable_cells=[(float(xv[i]), float(yv[j])) for i, j in false_unstable],
        numerical_cells=[(float(xv[i]), float(yv[j])) for i, j in num],
        metric=m["metric"],
        metric_min=float(np.nanmin(M)) if np.isfinite(M).any() else float("nan"),
        metric_max=float(np.nanmax(M)) if np.isfinite(M).any() else float("nan"),
        cells_without_metric=int(np.sum(~np.isfinite(M) & ~(F > 0.5))),
    )


MAP_HEADER = (
    "map", "controller", "cells", "cells agreeing with the prediction", "cells failing where predicted stable",
    "cells surviving where predicted unstable", "physical / numerical failures", "median t_reach range [s]",
)  # fmt: skip


def _windows(results: dict) -> tuple[dict, dict]:
    """The [sim] of the robustness sweeps and of the reaching sweeps."""
    sim = results[("paper_uncertainty", "afsmc")]["spec"].base["sim"]
    return sim, results[("reach:paper_uncertainty", "afsmc")]["spec"].base["sim"]


def write_report(results: dict, checks: dict, out: str, quick: bool, wall: float, root: str) -> None:
    """The figures, REPORT.md, config.json (each sweep's config file relative to ``root``, its overrides and its
    resolved config), versions.json and report_data.json (every number the report quotes) in ``out``, from the
    sweeps' ``results`` ({(group, kind): {spec, res, sets, config, rel, wall}}), the ``checks`` the script measured
    (:func:`measure_checks` of the script: precision and settling) and the run's ``wall`` time."""
    comparison_plots(results, out)
    aB_star = _boundary_aB()
    phys = _nominal_physics()
    data: dict = {
        "wall_time_s": wall,
        "quick": quick,
        "aB_prediction": aB_star,
        "nominal_physics": phys,
        "checks": checks,
    }
    L = _intro(results, checks, phys, aB_star, quick, wall)
    conclusions = {}
    data["scenarios"] = {}
    for name, title in SCENARIOS:
        L += _scenario(results, name, title, aB_star, data, conclusions)
    L.append("\n![CDF of the reaching time](cdf_reaching.png)\n")
    L += _maps(results, out, data)
    L += _findings(results, data, conclusions, aB_star, phys)
    L += _compute(results, data)
    _replace(os.path.join(out, "REPORT.md"), "\n".join(L) + "\n")
    cfgs = {
        r["rel"]: {"config_file": os.path.relpath(r["config"], root), "sets": r["sets"], "resolved": r["spec"].raw}
        for r in results.values()
    }
    for fname, obj in (("config.json", cfgs), ("versions.json", versions()), ("report_data.json", json_safe(data))):
        _replace(os.path.join(out, fname), json.dumps(obj, indent=2))


def _intro(results: dict, checks: dict, phys: dict, aB_star: float, quick: bool, wall: float) -> list[str]:
    """The title, the rerun line, and the paragraphs on the scenario and window, its steadiness, the budget and
    precision, the failures and the linearised prediction."""
    sim, rsim = _windows(results)
    tr, tf = sim["transient"], sim["t_final"]
    n_a = results[("paper_uncertainty", "afsmc")]["res"].summary["n"]
    n_b = results[("payload", "afsmc")]["res"].summary["n"]
    n_r = results[("reach:paper_uncertainty", "afsmc")]["res"].summary["n"]
    L = []
    L.append("# Robustness of the AFSMC: Monte-Carlo sweeps and stability maps\n")
    L.append(
        f"Rerun: `python experiments/robustness.py{' --quick' if quick else ''}` (code: `experiments/robustness.py`, "
        "`afsmc_jax/studies/sweep/`, `afsmc_jax/studies/sampling/`; configs `configs/sweeps/*.toml` with the "
        "overrides listed and the resolved configs in `config.json`; versions in `versions.json`; every number quoted "
        f"below is also in `report_data.json`). Wall time of this run: {wall:.0f} "
        f"s{' (QUICK MODE: small, short sweeps)' if quick else ''}.\n"
    )
    L.append(
        "**Scenario and time window.** Every sample is the paper's scenario (theta2 ramp at 1 deg/s from a 0.52 rad "
        f"initial error, lam = 100, A = 5e4, RK4 at dt = {sim['dt'] * 1e3:g} ms, "
        f"{'float64' if sim['x64'] else 'float32'}). The reaching phase is slow: the sliding variable of theta2 "
        f"starts at lam * 0.52 = 52 and decays at about A / (a_D D_22) = {phys['rate']:.2g} 1/s (D_22 = "
        f"{phys['D22']:.3g} kg m^2 at the start; the uncompensated gravity torque (1 - a_B) B_2 pulls theta2 the same "
        "way and speeds it up), so it reaches the layer |s2| <= reach_tol = 0.5 after roughly "
        f"ln(104) / {phys['rate']:.2g} = {phys['t_reach_est']:.2g} s. The robustness sweeps therefore run "
        f"{tf:g} s and take every metric over t >= {tr:g} s (steady tracking after the reaching phase); the reaching "
        f"phase is measured separately: the first {n_r} samples of each sweep (the same samples -- a draw depends "
        f"only on (seed, name, index)) are rerun for {rsim['t_final']:g} s with the metrics from t = 0, for "
        "`t_reach_theta2`, the time after which |s2| <= 0.5 holds to the end (inf if it does not; "
        "`reaching/<scenario>/<controller>/`). It is a separate run because every in-scan reduction, t_reach "
        "included, starts at sim.transient.\n"
    )
    chk = checks["settling"]
    ts_ = checks["settling_times"]
    pc = checks["precision"]
    L.append(
        f"**Is {tr:g}-{tf:g} s steady?** The SMCs' steady errors are small (nominal, float64, max|e_theta2| over "
        f"the window: SMC-sign {pc['smc']['max_e'][0]:.3g}, SMC-sat {pc['smc_sat']['max_e'][0]:.3g} rad). The "
        "AFSMC has a slower second phase: after |s2| enters the layer its error drifts to the offset "
        "(1 - a_B) B_2 / (A lam) (one run per case, measured by this script, metrics from t = 0: e_theta2 = "
        + "; ".join(
            f"{k}: {v[0]:.3g}, {v[1]:.3g}, {v[2]:.3g} rad at {ts_[0]:g}, {ts_[1]:g}, {ts_[2]:g} s"
            for k, v in chk.items()
        )
        + f"; predicted nominal offset -{phys['offset_afsmc']:.3g} rad). At the window's start ({ts_[0]:g} s) its "
        "|e_theta2| is "
        + ", ".join(f"{100 * abs(v[0] / v[2]):.0f} % ({k})" for k, v in chk.items())
        + f" of the {ts_[2]:g} s value, at its end ({ts_[1]:g} s) "
        + ", ".join(f"{100 * abs(v[1] / v[2]):.0f} %" for v in chk.values())
        + ". "
        + _settling_verdict(chk)
        + " Each sweep gives below the fraction of its samples settled over the window (the per-sample test); the "
        "sweeps' settle test also counts, per sample, the runs whose s has not stayed in its layer over the last "
        "residual window (summary.json: n_unsettled).\n"
    )
    rel = max(abs(v["max_e"][1] / v["max_e"][0] - 1) for v in pc.values())
    L.append(
        f"**Budget and precision.** This run took {wall:.0f} s on this machine; a {tf:g} s sample "
        f"costs {tf / 2.5:.2g}x one of 2.5 s; the "
        "sample counts are "
        f"{n_a} for (a) (Wilson 95 % half-width ~{100 * 1.96 * (0.15 * 0.85 / n_a) ** 0.5:.2g} % at its ~15 % failure "
        f"rate) and {n_b} for (b), (c) (upper bound {100 * 3.84 / (n_b + 3.84):.2g} % if none fails), the maps 256 "
        "cells, failures are rerun at dt/2 where A = 5e4 (RK4's limit is 2.84 ms there) and at dt/4 in the maps over "
        f"A. At the nominal point (float64 / float32, metrics over {tr:g}-{tf:g} s) "
        "max|e_theta2| agrees to "
        + ", ".join(f"{LABELS[k]} {v['max_e'][0]:.4g} / {v['max_e'][1]:.4g}" for k, v in pc.items())
        + f" rad, i.e. <= {100 * rel:.2g} %. The chattering metrics of the *smooth* "
        "controllers are not resolved in float32 at steady state: TV(u2) "
        + ", ".join(f"{LABELS[k]} {v['tv'][0]:.4g} / {v['tv'][1]:.4g}" for k, v in pc.items())
        + " N m/s -- u2 carries the gravity torque, whose float32 rounding alone gives a TV of this size -- "
        "so only SMC-sign's (the largest by orders of magnitude) is meaningful below.\n"
    )
    L.append(
        "**Failures.** A sample *fails* when a state becomes non-finite or leaves |q| <= 1 m, |zdot| <= 1e3; each "
        "failure of a robustness sweep or map is rerun at dt/refine: **numerical** if that survives, **physical** if "
        "it fails again. The same sampled values are used for the three controllers (common random numbers).\n"
    )
    L.append(
        "**Linearised prediction.** About the slow reference the error of deflection mode j obeys "
        "M_j q'' + (a_D lam M_j + A) q' + (k_j - a_B k_hat_j + A lam) q = 0 (the controller cancels a_B times its "
        "model's elastic force and adds -A s). The damping is positive, so it is unstable exactly where a net "
        "stiffness is negative; with the nominal model (k_hat = k) that is a_B > 1 + A lam / max_j k_j = "
        f"{aB_star:.4f} (mode q12, the stiffest). The switching terms are bounded (K = 25,000 N) and so cannot hold a "
        "negative stiffness once |net k q| > K, but near the boundary they can hold small deflections; whether they "
        "shift the boundary is measured below.\n"
    )
    return L


def _scenario(results: dict, name: str, title: str, aB_star: float, data: dict, conclusions: dict) -> list[str]:
    """A scenario's section: its table, the settled fraction, each controller's failures and trend (into
    ``data["scenarios"][name]`` and ``conclusions``), the a_B boundary per third of a_D and a_C in (a), and the
    reaching phase."""
    sim, rsim = _windows(results)
    tr, tf = sim["transient"], sim["t_final"]
    n_r = results[("reach:paper_uncertainty", "afsmc")]["res"].summary["n"]
    L = [f"\n## {title}\n"]
    L.append(f"Tracking over {tr:g}-{tf:g} s (samples that did not fail):\n")
    L.extend(scenario_table(results, name))
    settled = settled_line(results, name, tr, tf)
    if settled:
        L.append("\n" + settled)
    L.append(f"\n![CDF of {METRIC}](cdf_{name}.png)\n")
    spec = results[(name, "afsmc")]["spec"]
    dsc = data["scenarios"][name] = {}
    for kind in KINDS:
        r = results[(name, kind)]
        t, s = r["res"].table, r["res"].summary
        lp = s["linear_prediction"]
        ok = t["status"] == 0
        corr = _correlations(spec, t, METRIC)
        drv = _driver(corr)
        d = dsc[kind] = dict(
            n=s["n"],
            n_failed=s["n_failed"],
            failure_rate=s["failure_rate"],
            wilson95=s["failure_rate_wilson95"],
            failure_kinds=s["failure_kinds"],
            linear_prediction=lp,
            spearman_max_e_theta2=corr,
            max_e_theta2={p: _q(s, METRIC, p) for p in (0, 50, 95, 100)},
            tv_u2_median=_q(s, "tv_u_per_s_theta2", 50),
            hf_u2_median=_q(s, "hf_frac_u_theta2", 50),
            in_layer_whole_window=float(np.mean(t[REACH_METRIC][ok] == 0)) if ok.any() else float("nan"),
        )
        line = (
            f"* {LABELS[kind]}: {s['n_failed']} of {s['n']} failed ({s['failure_kinds']['physical']} physical, "
            f"{s['failure_kinds']['numerical']} numerical); the linear prediction agrees on "
            f"{pct(lp['agreement_samples'])} of samples ({lp['false_stable']} failures it calls stable, "
            f"{lp['false_unstable']} survivors it calls unstable)."
        )
        if "estimate.a_B" in spec.names and s["n_failed"]:
            b = d["boundary"] = _aB_boundary(t, aB_star)
            line += f" The simulation shows {_boundary_words(b, aB_star)}."
        if ok.any() and drv and _rel_spread(s, METRIC) < 0.01:
            line += (
                f" Among survivors {METRIC} varies by only {pct(_rel_spread(s, METRIC))} across the samples "
                f"(p0-p100 relative to the median; rank correlation with {drv} {corr[drv]:+.2f})."
            )
        elif ok.any() and drv:
            line += (
                " Among survivors "
                + _trend(corr[drv], METRIC, drv)
                + " ("
                + ", ".join(f"{p} {c:+.2f}" for p, c in corr.items())
                + ")."
            )
            line += f" |s2| stayed <= 0.5 throughout the window in {pct(d['in_layer_whole_window'])} of them."
        elif ok.any():
            line += f" Among survivors {METRIC} is the same in every sample ({_g(_q(s, METRIC, 50))} rad)."
        L.append(line)
        conclusions[(name, kind)] = (s, corr, drv)
    if name == "paper_uncertainty":
        L.append("\n![failures against a_B](failures_vs_aB.png)\n")
        # does a_D or a_C move the boundary? thirds of each
        t = results[(name, "afsmc")]["res"].table
        moves = {}
        for pname in ("estimate.a_D", "estimate.a_C"):
            v = t[pname]
            e = np.quantile(v, [0, 1 / 3, 2 / 3, 1])
            mids = []
            for i in range(3):
                sel = (v >= e[i]) & (v <= e[i + 1])
                mids.append(_aB_boundary(t, aB_star, sel))
            moves[pname] = dict(edges=e.tolist(), boundaries=mids)
        data["boundary_by_third"] = moves
        parts = []
        for pname, mv in moves.items():
            mm = [b["mid"] for b in mv["boundaries"]]
            ed = mv["edges"]
            thirds = ", ".join(f"{ed[i]:.2f}-{ed[i + 1]:.2f}" for i in range(3))
            parts.append(
                f"per third of {pname} ({thirds}) "
                f"the AFSMC's boundary (midpoint of largest held / smallest failed a_B) is "
                + ", ".join(f"{x:.4f}" for x in mm)
                + f" (spread {np.nanmax(mm) - np.nanmin(mm):.4f})"
            )
        gap = np.nanmean([b["failed_min"] - b["held_max"] for mv in moves.values() for b in mv["boundaries"]])
        L.append(
            "* Does a_D or a_C move the boundary? "
            + "; ".join(parts)
            + f"; the resolution of these estimates is the sample spacing near the boundary, ~{abs(gap):.4f}"
            + (
                ": within it, neither moves the boundary detectably."
                if max(
                    np.nanmax([b["mid"] for b in mv["boundaries"]]) - np.nanmin([b["mid"] for b in mv["boundaries"]])
                    for mv in moves.values()
                )
                <= abs(gap)
                else "."
            )
        )
    L.append(f"\nReaching phase (first {n_r} samples, {rsim['t_final']:g} s, metrics from t = 0):\n")
    header = ["controller", "samples", "survivors", "median t_reach_theta2 [s]", "p95", "max"]
    header += [f"not reached in {rsim['t_final']:g} s", "strongest dependence"]
    rows = []
    dsc["reaching"] = {}
    for kind in KINDS:
        rs = dsc["reaching"][kind] = reach_stats(results, name, kind)
        rows.append([LABELS[kind], rs["n"], rs["n_ok"], _g(rs["median"]), _g(rs["p95"]), _g(rs["max"])])
        rows[-1] += [rs["n_not_reached"], _reach_dependence(rs)]
    L.extend(table(header, rows))
    return L


def _maps(results: dict, out: str, data: dict) -> list[str]:
    """The stability maps' section: one row per map and controller (into ``data["maps"]``), their resolution, and
    the maps' plots."""
    from afsmc_jax.studies.sweep.plots import safe_name  # deferred: the sweep package loads JAX

    msim = results[(MAPS[0][0], MAPS[0][1][0])]["spec"].base["sim"]
    L = ["\n## Stability maps\n"]
    L.append(
        f"{msim['t_final']:g} s runs, metrics from t = 0. Colour: fraction of a cell's samples that fail physically; "
        "blue dots: numerical failures (RK4 at 1 ms unstable, dt/refine fine); dashed: the linearised boundary; "
        "right: median reaching time t_reach_theta2 of the cell's survivors (blank: failed, or not reached within "
        "the run).\n"
    )
    rows, map_lines = [], []
    data["maps"] = {}
    for name, kinds in MAPS:
        for kind in kinds:
            r = results[(name, kind)]
            s = r["res"].summary
            for m in s["maps"]:
                mn = _map_numbers(m)
                data["maps"][f"{name}/{kind}"] = dict(mn, failure_kinds=s["failure_kinds"])
                rows.append([f"{m['x']} x {m['y']}", LABELS[kind], mn["cells"], pct(mn["agreement"])])
                rows[-1] += [len(mn["false_stable_cells"]), len(mn["false_unstable_cells"])]
                rows[-1] += [f"{s['failure_kinds']['physical']} / {s['failure_kinds']['numerical']}"]
                rows[-1] += [f"{_g(mn['metric_min'])}-{_g(mn['metric_max'])}"]
                rel = os.path.relpath(
                    os.path.join(r["res"].out, "plots", f"map_{safe_name(m['x'])}__{safe_name(m['y'])}.png"), out
                )
                map_lines.append(f"![{name} {kind}]({rel})")
    L.extend(table(MAP_HEADER, rows))
    steps = sorted(
        {(m2["x"], m2["x_step"]) for m2 in data["maps"].values()}
        | {(m2["y"], m2["y_step"]) for m2 in data["maps"].values()}
    )
    L.append(
        "\nResolution: the maps' cells are "
        + ", ".join(
            f"{' or '.join(_g(w) for a2, w in steps if a2 == ax)} wide in {ax}"
            for ax in sorted({a2 for a2, _ in steps})
        )
        + " (depending on the map), so a map places a boundary only to within half a cell (the a_B boundary to about +-"
        + _g(0.5 * max((w for ax, w in steps if ax == "estimate.a_B"), default=float("nan")))
        + "); the boundary itself is checked to 1e-5 in a_B by the zoomed grid of `results/boundary/`.\n"
    )
    L.extend(map_lines)
    return L


def _findings(results: dict, data: dict, conclusions: dict, aB_star: float, phys: dict) -> list[str]:
    """Where the controller holds and where it fails, in plain words, each with the numbers that decide it."""
    sim, _ = _windows(results)
    tr, tf = sim["transient"], sim["t_final"]
    L = ["\n## Where the controller holds and where it fails\n"]
    af = {n: conclusions[(n, "afsmc")][0] for n, _ in SCENARIOS}
    sa = af["paper_uncertainty"]
    lo, hi = sa["failure_rate_wilson95"]
    b_af = data["scenarios"]["paper_uncertainty"]["afsmc"].get("boundary")
    corr_a, drv_a = conclusions[("paper_uncertainty", "afsmc")][1:]
    lp = sa["linear_prediction"]
    txt = (
        f"* **Model error (a).** The AFSMC fails in {pct(sa['failure_rate'])} of the samples (95 % CI "
        f"{pct(lo)}-{pct(hi)}; {sa['failure_kinds']['physical']} physical, {sa['failure_kinds']['numerical']} "
        "numerical)"
    )
    if b_af:
        txt += (
            f": {_boundary_words(b_af, aB_star)} -- where the feed-forward B_hat over-cancels the beams' elastic force "
            f"so that the net modal stiffness (1 - a_B) k + A lam turns negative; the linearisation agrees on "
            f"{pct(lp['agreement_samples'])} of samples ({lp['false_stable']} failures it calls stable). "
            "k is the stiffest mode the controller models: this boundary is the paper's 2-mode truncation's. The "
            "same controller keeps it on a plant with 3, 4 or 6 modes per beam, and a controller that models n modes "
            "has a margin a_B* - 1 that falls as 1/n^4 (`results/modes/`)."
        )
    else:
        txt += "."
    if np.isfinite(_q(sa, METRIC, 50) or np.nan):
        txt += (
            f" The survivors' steady error max|e_theta2| over {tr:g}-{tf:g} s is {_g(_q(sa, METRIC, 50))} rad "
            f"(median), {_g(_q(sa, METRIC, 95))} (p95), {_g(_q(sa, METRIC, 100))} at worst; "
            + (_trend(corr_a[drv_a], "it", drv_a) if drv_a else "")
            + f" -- the offset (1 - a_B) B_2 / (A lam) (nominal prediction {phys['offset_afsmc']:.3g} rad) that the "
            "AFSMC's fuzzy term, small inside its ZE set, does not remove."
        )
    L.append(txt)
    for name, label, var in (("payload", "Payload (b)", "plant.m"), ("stiffness", "Stiffness (c)", None)):
        s = af[name]
        lo, hi = s["failure_rate_wilson95"]
        corr, drv = conclusions[(name, "afsmc")][1:]
        fails = (
            f"never fails in {s['n']} samples (95 % CI upper bound {pct(hi)})"
            if s["n_failed"] == 0
            else f"fails in {pct(s['failure_rate'])} (95 % CI {pct(lo)}-{pct(hi)})"
        )
        where = "for m in 1-300 kg" if name == "payload" else "for EI1, EI2 within +-20 %"
        txt = f"* **{label}.** With the paper's estimates the AFSMC {fails} {where}"
        if name == "stiffness":
            pred = data["scenarios"][name]["afsmc"]["linear_prediction"]["predicted_unstable"]
            txt += (
                f"; the linearisation predicts {pred} unstable samples (at a_B = 0.7 the net stiffness stays "
                "positive down to EI ~ 0.70 EI_nominal)"
            )
        txt += (
            f". Steady error: {_g(_q(s, METRIC, 50))} rad (median), {_g(_q(s, METRIC, 95))} (p95), "
            f"{_g(_q(s, METRIC, 100))} at worst"
        )
        v = var or drv
        if _rel_spread(s, METRIC) < 0.01:
            txt += f", i.e. it varies by only {pct(_rel_spread(s, METRIC))} across the samples"
        elif v and np.isfinite(corr.get(v, np.nan)):
            txt += "; " + _trend(corr[v], "it", v)
            if var is None:
                txt += " (" + ", ".join(f"{p} {c:+.2f}" for p, c in corr.items()) + ")"
        L.append(txt + ".")
    # against SMC
    a = {k: conclusions[("paper_uncertainty", k)][0] for k in KINDS}
    b_sm = {k: data["scenarios"]["paper_uncertainty"][k].get("boundary") for k in KINDS}
    txt = (
        f"* **Against SMC, stability.** On the same samples SMC-sign fails in {pct(a['smc']['failure_rate'])} and "
        f"SMC-sat in {pct(a['smc_sat']['failure_rate'])} (AFSMC {pct(a['afsmc']['failure_rate'])})."
    )
    if all(b_sm.values()):
        shift = {k: b_sm[k]["mid"] - b_sm["afsmc"]["mid"] for k in ("smc", "smc_sat")}
        txt += (
            " Observed boundaries (midpoints): "
            + ", ".join(f"{LABELS[k]} {b_sm[k]['mid']:.4f}" for k in KINDS)
            + f" (prediction {aB_star:.4f}). "
        )
        if max(abs(x) for x in shift.values()) < 0.002:
            txt += "The switching law hardly moves it: the boundary is set by a_B."
        else:
            txt += (
                "The switching terms move it up by "
                + ", ".join(f"{shift[k]:+.4f} ({LABELS[k]})" for k in shift)
                + ": near the boundary the net negative stiffness is small, and K = 25,000 N holds small deflections "
                "against it; the boundary is still set by a_B, and none of the three survives far beyond it."
            )
    L.append(txt)
    med = {k: _q(a[k], METRIC, 50) for k in KINDS}
    if all(v for v in med.values()) and med["afsmc"] > 2 * max(med["smc_sat"], med["smc"]):
        L.append(
            f"* **Against SMC, steady tracking.** The median steady error of the AFSMC in (a) is "
            f"{med['afsmc'] / med['smc_sat']:.3g}x SMC-sat's and {med['afsmc'] / med['smc']:.3g}x SMC-sign's "
            f"({_g(med['afsmc'])}, {_g(med['smc_sat'])}, {_g(med['smc'])} rad): the fixed switching gain K exceeds "
            "the gravity-estimate error (1 - a_B) |B_2| and cancels it (SMC-sat up to its boundary layer: nominal "
            f"prediction (1 - a_B) B_2 / ((A + K / phi) lam) = {phys['offset_sat']:.3g} rad), while the AFSMC's "
            "adaptive fuzzy gain does not."
        )
    tv = {k: _q(a[k], "tv_u_per_s_theta2", 50) for k in KINDS}
    hf = {k: _q(a[k], "hf_frac_u_theta2", 50) for k in KINDS}
    if all(v for v in tv.values()):
        txt = (
            f"* **Chattering.** Over {tr:g}-{tf:g} s SMC-sign's median total variation of u2 is {_g(tv['smc'])} N m/s, "
            f"{tv['smc'] / tv['afsmc']:.3g}x the AFSMC's ({_g(tv['afsmc'])}), with {pct(hf['smc'])} of its u2 power "
            f"above 20 Hz (AFSMC {_g(hf['afsmc'])}, SMC-sat {_g(hf['smc_sat'])})"
            + (": it chatters; " if tv["smc"] > 10 * tv["afsmc"] and hf["smc"] > 0.1 else "; ")
        )
        if max(tv["afsmc"], tv["smc_sat"]) < 300:
            txt += (
                f"SMC-sat's and the AFSMC's ({_g(tv['smc_sat'])} and {_g(tv['afsmc'])} N m/s) are both at float32's "
                "rounding floor (see the precision check), so the data do not rank those two."
            )
        else:
            txt += f"SMC-sat's is {tv['smc_sat'] / tv['afsmc']:.3g}x the AFSMC's."
        L.append(txt)
    # reaching
    ra = data["scenarios"]["paper_uncertainty"]["reaching"]
    L.append(
        "* **Reaching phase.** In (a) the median time until |s2| stays <= 0.5 is "
        + ", ".join(f"{LABELS[k]} {_g(ra[k]['median'])} s (p95 {_g(ra[k]['p95'])})" for k in KINDS)
        + (
            "; " + _trend(ra["afsmc"]["corr"][ra["afsmc"]["driver"]], "the AFSMC's t_reach", ra["afsmc"]["driver"])
            if ra["afsmc"]["driver"] and ra["afsmc"]["resolved"]
            else "; " + _reach_dependence(ra["afsmc"])
        )
        + (
            " (the decay rate of s is ~A / (a_D D_22): a larger a_D slows it)"
            if ra["afsmc"]["driver"] == "estimate.a_D" and ra["afsmc"]["corr"]["estimate.a_D"] > 0
            else ""
        )
        + ". In (b) "
        + (
            _trend(
                data["scenarios"]["payload"]["reaching"]["afsmc"]["corr"].get("plant.m", np.nan),
                "the AFSMC's t_reach",
                "plant.m",
            )
            if "plant.m" in data["scenarios"]["payload"]["reaching"]["afsmc"]["corr"]
            and data["scenarios"]["payload"]["reaching"]["afsmc"]["resolved"]
            else _reach_dependence(data["scenarios"]["payload"]["reaching"]["afsmc"])
        )
        + (
            " (only the plant's m changes: the controller compensates a_B times the 150 kg model's gravity, so a "
            "heavier payload's extra weight pulls theta2 towards the reference faster, outweighing its inertia)"
            if data["scenarios"]["payload"]["reaching"]["afsmc"]["corr"].get("plant.m", 0) < 0
            else " (the larger inertia D_22 slows the decay of s)"
        )
        + f"; median {_g(data['scenarios']['payload']['reaching']['afsmc']['median'])} s, "
        f"max {_g(data['scenarios']['payload']['reaching']['afsmc']['max'])} s."
    )
    # numerical limits from the A maps
    for key in ("map_aB_A/afsmc", "map_m_A/afsmc"):
        mn = data["maps"].get(key)
        if not mn:
            continue
        A_num = sorted({y for _, y in mn["numerical_cells"]})
        Ay = results[(key.split("/")[0], "afsmc")]["res"].summary["maps"][0]["y_values"]
        A_clean = [y for y in Ay if y not in A_num]
        mn["A_with_numerical_failures"] = A_num
        if A_num:
            below = [y for y in A_clean if y < min(A_num)]
            L.append(
                f"* **Numerical limits ({key.split('/')[0]}).** Numerical failures (RK4 at 1 ms diverges, dt/4 "
                f"survives) appear for A >= {min(A_num):.3g}"
                + (f" (none at A <= {max(below):.3g})" if below else "")
                + ": the stiff loop leaves RK4's stability region; they are not counted as controller failures."
            )
        if mn["false_stable_cells"]:
            L.append(
                f"* **{key.split('/')[0]}: {len(mn['false_stable_cells'])} cells fail physically where the "
                "linearisation predicts stability** ("
                + ", ".join(f"({x:.3g}, {y:.3g})" for x, y in mn["false_stable_cells"][:6])
                + (" ..." if len(mn["false_stable_cells"]) > 6 else "")
                + "; x, y as in the map)"
                + (
                    ": all at A where RK4 at 1 ms already fails numerically elsewhere in the map, so dt/4 may not be "
                    "fine enough there either and these may be numerical too."
                    if A_num and all(y >= min(A_num) for _, y in mn["false_stable_cells"])
                    else "."
                )
            )
    return L


def _compute(results: dict, data: dict) -> list[str]:
    """The wall time of every sweep (into ``data["walls"]``) and the files of the output."""
    L = ["\n## Compute\n"]
    rows = []
    data["walls"] = {}
    for r in results.values():
        data["walls"][f"{r['rel']}"] = r["wall"]
        rows.append([r["rel"], r["res"].summary["n"], f"{r['spec'].base['sim']['t_final']:g}", f"{r['wall']:.0f}"])
    L.extend(table(["sweep", "samples", "t_final [s]", "wall [s]"], rows))
    L.append(
        "\n## Files\n\nCommitted (self-sufficient): this REPORT.md, the top-level plots, `report_data.json`, "
        "`config.json`, `versions.json`, and in every sweep directory (`<scenario>/<controller>/`, "
        "`reaching/<scenario>/<controller>/`, `<map>/<controller>/`) `summary.json` (quantiles of every metric, "
        "worst samples, Wilson intervals, per-cell map data, resolved config, config hash) and `plots/`. "
        "Not committed, regenerated by the rerun command above (or one sweep with `afsmc sweep --config "
        "configs/sweeps/<scenario>.toml --set controller.kind=<kind> [the overrides in config.json] --out DIR`): "
        "`samples.csv` (every sample's parameters and metrics), `chunks/`, `manifest.json` and `trajectories.npz` "
        "(the worst samples' trajectories); the draws and metrics are reproducible bit for bit from the seed "
        "(docs/sweep.md).\n"
    )
    return L


def _replace(path: str, text: str) -> None:
    """``path`` holding ``text``, written beside it and moved onto it (never seen half-written)."""
    atomic_write(path, lambda fh: fh.write(text.encode()))
