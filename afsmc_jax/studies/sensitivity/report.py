"""REPORT.md of ``experiments/sensitivity.py`` and the summary it is written from (sensitivity.json): per controller
and output the indices quoted, the factors that drive it, those not resolved at the design's N (with the N that
would resolve them), the convergence in N, and the physics checks.

The study's design (its factors, the phases of its runs, its outputs, its controllers) is the script's; it is
passed in.
"""

from __future__ import annotations

import os

import numpy as np

from afsmc_jax.runtime.report import table

# drivers of the steady error that the offset predicts (results/paper/REPORT.md, results/robustness/REPORT.md):
# AFSMC (1 - a_B) B_2 / (A lam); SMC-sat (1 - a_B) B_2 / ((A + K / phi) lam), where K / phi = 1.9e5 outweighs
# A = 3.5e4-6.5e4 (the denominator moves by +-6 % over A's range against +-30 % over lam's): A is not expected there
EXPECTED_E = {
    "afsmc": ("estimate.a_B", "plant.m", "gains.A", "gains.lam"),
    "smc_sat": ("estimate.a_B", "plant.m", "gains.lam"),
}
DRIVER = 0.05  # a factor "drives" an output when its ST is at least this


def _ix(res: dict, output: str, stat: str) -> dict[str, tuple]:
    """{factor: (value, half-width)} of one statistic of one output (None when the output has no indices)."""
    ind = res["outputs"][output].get("indices")
    if not ind:
        return {}
    return {f: (ind[stat][j], ind[f"{stat}_conf"][j]) for j, f in enumerate(res["factors"])}


def _resolved(v, c) -> bool:
    """An index is resolved when its 95 % interval excludes zero (value - half-width > 0)."""
    return v is not None and c is not None and v - c > 0


def _drivers(res: dict, output: str) -> list[str]:
    """Factors with ST >= DRIVER whose interval excludes zero, largest first: the only ones called drivers."""
    st = _ix(res, output, "ST")
    return [
        f
        for f, (v, c) in sorted(st.items(), key=lambda kv: -(kv[1][0] or 0))
        if v is not None and v >= DRIVER and _resolved(v, c)
    ]


def _n_to_resolve(n: int, v: float, c: float) -> int | None:
    """The smallest power of 2 at which the half-width c (at N = n), shrinking as 1 / sqrt(N), falls below the value
    v; None (no estimate) where v <= 0."""
    if v is None or c is None or v <= 0:
        return None
    need = n * (c / v) ** 2
    return 2 ** int(np.ceil(np.log2(max(need, n))))


def _unresolved_text(f: str, st: tuple, n_need: int | None) -> str:
    need = "no estimate: the value is not positive" if n_need is None else f"N ~ {n_need}"
    return f"{_short(f)} ({_fmt(*st)}; {need})"


def _unresolved(res: dict, output: str) -> list[str]:
    """Factors whose ST interval includes zero while the value or its upper end reaches DRIVER: at this N the data
    cannot tell a driver from no effect ("not resolved", never a driver)."""
    st = _ix(res, output, "ST")
    return [
        f
        for f, (v, c) in sorted(st.items(), key=lambda kv: -(kv[1][0] or 0))
        if v is not None and not _resolved(v, c) and v + (c or 0) >= DRIVER
    ]


def _convergence(res: dict, output: str) -> dict:
    """The ST of an output at N' = 16 .. N: the largest half-width at each N' and the largest change of the last
    doubling ({} where fewer than two N' were analysed)."""
    c = res["outputs"][output].get("convergence") or {}
    if len(c.get("n_base", [])) < 2:
        return {}
    st = np.array([[np.nan if v is None else v for v in row] for row in c["ST"]])
    conf = np.array([[np.nan if v is None else v for v in row] for row in c["ST_conf"]])
    return dict(
        n_base=c["n_base"],
        max_change_last_doubling=float(np.nanmax(np.abs(st[-1] - st[-2]))),
        max_st_half_width=[float(np.nanmax(r)) for r in conf],
    )


def summarize(results: dict, walls: dict, cost: dict, total: float, n_base: int) -> dict:
    """sensitivity.json (less what the script adds): the design's N, the sweeps' and the analyses' cost, and per
    controller its failures and, per output, S1 and ST, the drivers, the factors not resolved at N = ``n_base`` and
    the convergence, from the analyses ``results`` ({kind: :func:`~afsmc_jax.studies.sensitivity.analyze`'s
    result})."""
    out = {"n_base": n_base, "total_wall_min": total / 60, "sweeps": walls, "analysis_cost": cost, "controllers": {}}
    for kind, res in results.items():
        r = {
            "n_samples": res["n_samples"],
            "failure_fraction": res["failure_fraction"],
            "failure_kinds": res["failure_kinds"],
            "agreement_failed_vs_predicted": res["agreement_failed_vs_predicted"],
            "outputs": {},
        }
        for name, o in res["outputs"].items():
            unresolved, st = _unresolved(res, name), _ix(res, name, "ST")
            r["outputs"][name] = {
                "n_blocks_used": o["n_blocks_used"],
                "S1": _ix(res, name, "S1"),
                "ST": _ix(res, name, "ST"),
                "drivers_ST_ge_0.05": _drivers(res, name),
                "not_resolved": unresolved,
                # the N at which each of them would be resolved, if its value holds (_n_to_resolve)
                "n_to_resolve": {f: _n_to_resolve(n_base, *st[f]) for f in unresolved},
                "convergence": _convergence(res, name),
            }
        out["controllers"][kind] = r
    return out


def _fmt(v, c) -> str:
    """An index with its half-width: ``0.44 ± 0.07`` ("n/a" where there is none)."""
    if v is None:
        return "n/a"
    return f"{v:.2f} ± {c:.2f}"


def _short(f: str) -> str:
    """A factor without its section: ``estimate.a_B`` -> ``a_B``."""
    return f.split(".", 1)[1]


def write_report(s: dict, *, factors: dict, phases: dict, outputs: dict, labels: dict, resamples: int) -> str:
    """The report from the summary ``s`` and the study's design: ``factors`` ({target: its distribution}),
    ``phases`` ({"steady" / "peak": {t_final, transient}}), ``outputs`` ({name: (phase, metric column, what it
    is)}), ``labels`` ({controller kind: its name}, in the report's order) and the bootstrap's ``resamples``."""
    names = list(factors)
    w = []
    w.append("# Global sensitivity: which uncertainties drive tracking error, vibration, chattering and failure\n")
    w.append(
        "Rerun: `python experiments/sensitivity.py` (code: `experiments/sensitivity.py`; the sweeps are kept, "
        "resumable, in `build/sensitivity/`; indices in `sensitivity.json` and `<controller>/sensitivity.{json,csv}`, "
        "configs in `config.json`, versions and commit in `versions.json`). Analysis: `afsmc_jax.studies.sensitivity` "
        "(SALib Sobol', docs/sensitivity.md).\n"
    )
    n = s["n_base"]
    d = len(names)
    w.append(
        f"Design: Saltelli on a scrambled Sobol' sequence, N = {n} rows, d = {d} factors, N (d + 2) = {n * (d + 2)} "
        "samples per controller and run, the same samples for both controllers. Float64, RK4 at 1 ms. Steady metrics "
        f"over {phases['steady']['transient']:g}-{phases['steady']['t_final']:g} s of a "
        f"{phases['steady']['t_final']:g} s run; the peak deflection from a 1 s run with metrics from t = 0 (same "
        "samples). "
        "Intervals: 95 % bootstrap over the rows (SALib, "
        f"{resamples} resamples; value ± half-width). Failure policy: the failure indicator (status != ok in "
        f"the {phases['steady']['t_final']:g} s run) on all samples; each metric on the Saltelli rows none of "
        "whose samples failed (the metric's sensitivity among the runs that survive).\n"
    )
    sw = s.get("settled_steady_window") or {}
    if sw and all(v.get("n_settled") is not None and v["of_ok"] for v in sw.values()):
        w.append(
            "Settled over the steady window (the sweep's `steady_window`: the RMS error of each boom angle within "
            f"{100 * next(iter(sw.values()))['drift']:g} % between the window's halves), of the samples that did not "
            "fail: "
            + "; ".join(
                f"{k}: {v['n_settled']} of {v['of_ok']} [{100 * v['settled_fraction_wilson95'][0]:.1f} %, "
                f"{100 * v['settled_fraction_wilson95'][1]:.1f} %]"
                for k, v in sw.items()
            )
            + ". The steady indices rest on that fraction.\n"
        )
    rows = []
    for f, t in factors.items():
        dist = t["dist"] + " " + ", ".join(f"{k} = {v:g}" for k, v in t.items() if k not in ("dist", "feed"))
        rows.append([f, dist + (f" (feed {t['feed']})" if "feed" in t else "")])
    w.extend(table(["factor", "distribution"], rows))
    w.append("")
    what = {
        "failed": f"failure indicator ({phases['steady']['t_final']:g} s run)",
        "predicted_unstable": "linearised prediction, same samples",
    }
    what.update({k: v[2] for k, v in outputs.items()})
    for kind in labels:
        r = s["controllers"][kind]
        w.append(f"## {labels[kind]}\n")
        w.append(
            f"{r['n_samples']} samples; failed {100 * r['failure_fraction']:.2f} % (physical "
            f"{r['failure_kinds']['n_physical_failures']}, numerical {r['failure_kinds']['n_numerical_failures']}); "
            f"the linearised prediction agrees with the simulated failure on "
            f"{100 * r['agreement_failed_vs_predicted']:.2f} % of the samples.\n"
        )
        w.append(f"![indices]({kind}/sensitivity_indices.png)\n")
        w.append("Total-order ST (first-order S1 below it), ± the 95 % half-width:\n")
        rows = []
        for name, label in what.items():
            o = r["outputs"][name]
            st, s1 = o["ST"], o["S1"]
            if not st:
                rows.append([label, o["n_blocks_used"], *("n/a" for _ in names)])
                continue
            rows.append([f"{label}: ST", o["n_blocks_used"], *(_fmt(*st[f]) for f in names)])
            rows.append(["S1", "", *(_fmt(*s1[f]) for f in names)])
        w.extend(table(["output", "rows used", *(_short(f) for f in names)], rows))
        w.append("")
        w.append(
            f"Drivers (ST >= {DRIVER} with the 95 % interval excluding zero, largest first, at N = {s['n_base']}): "
            + "; ".join(
                f"{name}: {', '.join(_short(f) for f in r['outputs'][name]['drivers_ST_ge_0.05']) or 'none'}"
                for name in what
            )
            + ". Not resolved at this N (the interval includes zero, its upper end reaches "
            f"{DRIVER}; neither a driver nor shown to be none; in brackets the N at which the half-width, shrinking as "
            "1 / sqrt(N), would fall below the value, if the value holds): "
            + "; ".join(
                f"{name}: "
                + (
                    ", ".join(
                        _unresolved_text(f, r["outputs"][name]["ST"][f], r["outputs"][name]["n_to_resolve"][f])
                        for f in r["outputs"][name]["not_resolved"]
                    )
                    or "none"
                )
                for name in what
            )
            + ".\n"
        )
    w.append("## Physics checks\n")
    w.extend(_checks(s, labels))
    w.append("\n## Convergence in N and cost\n")
    w.append("![convergence, AFSMC](afsmc/sensitivity_convergence.png)\n")
    rows = []
    for kind in labels:
        for name in what:
            c = s["controllers"][kind]["outputs"][name]["convergence"]
            if c:
                rows.append([labels[kind], name, ", ".join(map(str, c["n_base"]))])
                rows[-1] += [
                    ", ".join(f"{x:.2f}" for x in c["max_st_half_width"]),
                    f"{c['max_change_last_doubling']:.3f}",
                ]
    header = ["controller", "output", "N'", "largest ST half-width at each N'", "largest change of ST, N/2 -> N"]
    w.extend(table(header, rows))
    w.append("")
    rows = [[k, v["samples"], f"{v['t_final']:g}", f"{v['wall_s']:.0f}"] for k, v in s["sweeps"].items()]
    for kind, c in s["analysis_cost"].items():
        rows.append([f"analysis {kind} (4 metrics + 2 indicators, convergence)", "", "", f"{c['analysis_s']:.1f}"])
        rows.append(
            [f"`afsmc sensitivity` on {kind}/steady (default metrics)", "", "", f"{c['afsmc_sensitivity_dir_s']:.1f}"]
        )
    w.extend(table(["sweep", "samples", "t_final [s]", "wall [s]"], rows))
    w.append(
        f"\nTotal {s['total_wall_min']:.1f} min on this machine ({os.cpu_count()} CPU cores, shared with other jobs), "
        "sweeps included (each sweep's wall time includes its compile and the dt/2 reruns of its failures).\n"
    )
    return "\n".join(w) + "\n"


def _checks(s: dict, labels: dict) -> list[str]:
    """The physics checks: the failure indicator against the linearised boundary, the boundary alone at a large N,
    gamma in SMC-sat, and the drivers of the steady error against those its offset predicts."""
    out = []
    for kind in labels:
        r = s["controllers"][kind]["outputs"]
        fst, pst = r["failed"]["ST"], r["predicted_unstable"]["ST"]
        if not fst:
            out.append(f"* {labels[kind]}: the failure indicator has no indices (no failures?).")
            continue
        top = max(fst, key=lambda f: fst[f][0] or 0)
        m, c = fst["plant.m"]
        out.append(
            f"* **{labels[kind]}, failure.** The largest total index of the failure indicator is {_short(top)}'s "
            f"(ST = {_fmt(*fst[top])}); m's is {_fmt(m, c)}"
            + (
                " -- zero within its interval, as the linearised boundary (1 - a_B) k + A lam < 0 predicts "
                "(m is not in it)."
                if abs(m) <= c + 0.01
                else " -- NOT zero within its interval, against the linearised boundary."
            )
            + " A, lam, EI1 (which set the boundary a_B* = 1 + A lam / k_max): ST = "
            + ", ".join(
                f"{_short(f)} {_fmt(*fst[f])} (S1 {_fmt(*r['failed']['S1'][f])})"
                for f in ("gains.A", "gains.lam", "plant.EI1")
            )
            + ". The same indices of the linearised prediction on the same samples: "
            + ", ".join(
                f"{_short(f)} {_fmt(*pst[f])}" for f in ("estimate.a_B", "gains.A", "gains.lam", "plant.EI1", "plant.m")
            )
            + "."
        )
    big = s["linearised_large_n"]
    out.append(
        f"* **The linearised boundary alone, N = {big['n_base']}** ({big['n_samples']} samples, no simulation, "
        f"{big['wall_s']:.0f} s; predicted unstable fraction {100 * big['fraction']:.2f} %): ST = "
        + ", ".join(
            f"{_short(f)} {_fmt(*big['ST'][f])}"
            for f in ("estimate.a_B", "gains.A", "gains.lam", "plant.EI1", "plant.m")
        )
        + "; S1 = "
        + ", ".join(f"{_short(f)} {_fmt(*big['S1'][f])}" for f in ("estimate.a_B", "gains.A", "gains.lam", "plant.EI1"))
        + ". Over these ranges the boundary a_B* = 1 + A lam / k_max moves by less than 0.01 while a_B spans 0.22, so "
        "A, lam and EI1 act only together with a_B (ST > S1 ~ 0): a small interaction share, which N = "
        f"{s['n_base']} resolves only to within the intervals above; m does not enter."
    )
    g = s["controllers"]["smc_sat"]["outputs"]
    vals = {name: g[name]["ST"].get("gains.gamma") for name in g if g[name]["ST"]}
    bad = [n for n, v in vals.items() if v is not None and abs(v[0]) > v[1] + 0.01]
    out.append(
        "* **SMC-sat, gamma.** SMC-sat has no adaptive law, so gamma cannot matter: its ST is "
        + ", ".join(f"{n} {_fmt(*v)}" for n, v in vals.items() if v is not None)
        + (
            " -- zero within the intervals for every output (a check of the estimator's noise floor)."
            if not bad
            else f" -- not zero within the interval for {', '.join(bad)}."
        )
    )
    for kind in labels:
        drv = s["controllers"][kind]["outputs"]["max_e_theta2"]["drivers_ST_ge_0.05"]
        unres = s["controllers"][kind]["outputs"]["max_e_theta2"]["not_resolved"]
        exp = EXPECTED_E[kind]
        formula = (
            "(1 - a_B) B_2 / (A lam)" if kind == "afsmc" else "(1 - a_B) B_2 / ((A + K / phi) lam), K / phi = 1.9e5"
        )
        out.append(
            f"* **{labels[kind]}, steady max|e_theta2|.** The steady offset {formula} predicts "
            f"{', '.join(_short(f) for f in exp)} as drivers (B_2 is gravity: m; results/robustness/REPORT.md); "
            f"measured (ST >= {DRIVER}, interval excluding zero): {', '.join(_short(f) for f in drv) or 'none'}"
            f" -- predicted and found: {', '.join(_short(f) for f in exp if f in drv) or 'none'}; predicted, not "
            f"resolved at N = {s['n_base']}: {', '.join(_short(f) for f in exp if f in unres) or 'none'}; predicted, "
            f"resolved below {DRIVER}: {', '.join(_short(f) for f in exp if f not in {*drv, *unres}) or 'none'}; "
            f"found, not predicted: {', '.join(_short(f) for f in drv if f not in exp) or 'none'}."
            + (
                " a_D is not in the offset, but a_D sets the rate A / (a_D D_22) of the reaching phase and of the "
                "drift after it, so where the window has not settled it sees that too."
                if "estimate.a_D" in drv
                else ""
            )
        )
    return out
