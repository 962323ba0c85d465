"""Global sensitivity of the AFSMC and SMC-sat to ten uncertain inputs (Sobol' indices) -> results/sensitivity/.

``python experiments/sensitivity.py [--out results/sensitivity] [--work build/sensitivity] [--n 512] [--fresh]``

Ten factors, uniform unless said otherwise: the model-error factors a_D in [0.7, 1.1], a_C in [0.6, 1.0],
a_B in [0.8, 1.02] (above a_B* ~ 1 + A lam / k_max ~ 1.0045 the loop is predicted unstable); the payload m in
[100, 200] kg (the real plant's; the controller keeps the nominal 150 kg); EI1, EI2 within +-20 % (plant and
controller model both: the stiffness error of the controller is a_B alone); the gains lam in [70, 130] and A in
[3.5e4, 6.5e4] (all axes); the adaptation gain gamma log-uniform in [0.1, 10]; the initial theta2 in
[0.35, 0.7] rad (the offset from the reference, which starts at 0).

Each controller runs one Saltelli design (``sweep.design = "sobol"``, N rows, N (d + 2) samples, the same samples
for both: common random numbers) twice through the sweep machinery (``afsmc_jax.studies.sweep.run_sweep``, chunked
and resumable, in --work): PHASES["steady"] (12 s runs, the metrics over their last second, where the AFSMC's slow
drift to its offset has settled (the report gives the fraction of samples that did, per the sweeps' settle
test): steady tracking max|e_theta2|, residual deflection max|q11|, total variation of u2,
failure), and 1 s with the metrics from t = 0 (the peak deflection max|q11| of the reaching phase). Failures
(status != ok) come from the steady runs.
The analysis (``afsmc_jax.studies.sensitivity``) runs on the combined arrays; indices at N' = 16 .. N come from the
first N' rows of the same runs. Physics checks: the linearised boundary (k - a_B k_hat + A lam < 0, the sweep's
``predicted_unstable``) is analysed like the simulated failure indicator; gamma does not enter SMC-sat at all, so
its indices there must vanish.

Writes REPORT.md, sensitivity.json (the indices quoted), <controller>/sensitivity.{json,csv} and the plots,
config.json, versions.json. Float64, RK4 at 1 ms.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KINDS = ("afsmc", "smc_sat")
LABELS = {"afsmc": "AFSMC", "smc_sat": "SMC-sat"}
FACTORS = {
    "estimate.a_D": {"dist": "uniform", "low": 0.7, "high": 1.1},
    "estimate.a_C": {"dist": "uniform", "low": 0.6, "high": 1.0},
    "estimate.a_B": {"dist": "uniform", "low": 0.8, "high": 1.02},
    "plant.m": {"dist": "uniform", "low": 100.0, "high": 200.0},
    "plant.EI1": {"dist": "uniform", "low": 4.8e8, "high": 7.2e8, "feed": "both"},
    "plant.EI2": {"dist": "uniform", "low": 4.0e8, "high": 6.0e8, "feed": "both"},
    "gains.lam": {"dist": "uniform", "low": 70.0, "high": 130.0},
    "gains.A": {"dist": "uniform", "low": 3.5e4, "high": 6.5e4},
    "gains.gamma": {"dist": "log-uniform", "low": 0.1, "high": 10.0},
    "initial.z0[1]": {"dist": "uniform", "low": 0.35, "high": 0.7},
}
# steady: 12 s runs, metrics over the last second. The AFSMC's error drifts to its offset (1 - a_B) B_2 / (A lam)
# after the reaching phase; a window inside the drift ranks the factors by its rate (A / (a_D D_22)), not by the
# offset (symmetric in A and lam). Over 7-8 s 74.7-77 % of the AFSMC's samples were settled (results/sensitivity at
# d3611b3); at the slow corner of the box (a_D 1.1, m 200 kg, A 3.5e4, gamma 0.1) the error's drift between the
# halves of a 1 s window is 0.15 over 9-10 s and 0.036 over 11-12 s (the settle test allows 0.1).
PHASES = {"steady": dict(t_final=12.0, transient=11.0), "peak": dict(t_final=1.0, transient=0.0)}
_W = f"{PHASES['steady']['transient']:g}-{PHASES['steady']['t_final']:g} s"  # the steady window, for the labels
# the outputs: name -> (phase, metric column, what it is)
OUTPUTS = {
    "max_e_theta2": ("steady", "max_e_theta2", f"steady max|e_theta2| over {_W} [rad]"),
    "peak_q11": ("peak", "max_q_q11", "peak |q11| over 0-1 s (reaching phase) [m]"),
    "residual_q11": ("steady", "max_q_end_q11", f"residual max|q11| over {_W} [m]"),
    "tv_u2": ("steady", "tv_u_per_s_theta2", f"total variation of u2 over {_W}, per s [N m/s]"),
}
# drivers of the steady error that the offset predicts (results/paper/REPORT.md, results/robustness/REPORT.md):
# AFSMC (1 - a_B) B_2 / (A lam); SMC-sat (1 - a_B) B_2 / ((A + K / phi) lam), where K / phi = 1.9e5 outweighs
# A = 3.5e4-6.5e4 (the denominator moves by +-6 % over A's range against +-30 % over lam's): A is not expected there
EXPECTED_E = {
    "afsmc": ("estimate.a_B", "plant.m", "gains.A", "gains.lam"),
    "smc_sat": ("estimate.a_B", "plant.m", "gains.lam"),
}
DRIVER = 0.05  # a factor "drives" an output when its ST is at least this
PREDICTED_N = 8192  # rows of the design on which the linearised prediction alone is analysed (no simulation)


def sweep_config(kind: str, phase: str, n: int, seed: int) -> dict:
    ph = PHASES[phase]
    return {
        "controller": {"kind": kind},
        "sim": {"t_final": ph["t_final"], "transient": ph["transient"], "x64": True},
        "sweep": {
            "name": f"sensitivity_{kind}_{phase}",
            "n": n,
            "seed": seed,
            "design": "sobol",
            "chunk_size": 1024,
            "refine": 2,  # A <= 6.5e4: RK4 at 1 ms is well inside its limit, dt/2 separates the failure kinds
        },
        "sample": copy.deepcopy(FACTORS),
    }


def predicted_indices(n: int, seed: int) -> dict:
    """Sobol' indices of the linearised prediction (net modal stiffness < 0) on a design of N = n rows: no simulation,
    so N can be large -- what the simulated failure indicator should reproduce, up to its own noise."""
    from afsmc_jax.studies.sampling import draw, parse_sweep, scenario_batch
    from afsmc_jax.studies.sensitivity import sobol_indices
    from afsmc_jax.studies.sweep import net_modal_stiffness

    spec = parse_sweep(sweep_config("afsmc", "steady", n, seed))
    ys = []
    for lo in range(0, spec.n, 16384):
        _, sc = scenario_batch(spec, draw(spec, np.arange(lo, min(lo + 16384, spec.n))))
        ys.append(net_modal_stiffness(sc).min(axis=1) < 0)
    y = np.concatenate(ys).astype(np.float64)
    res = sobol_indices(y, len(spec.factors), num_resamples=200, seed=0)
    return dict(
        n_base=n,
        n_samples=spec.n,
        fraction=float(y.mean()),
        **{
            k: {p.target: (float(res[k][j]), float(res[f"{k}_conf"][j])) for j, p in enumerate(spec.factors)}
            for k in ("S1", "ST")
        },
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "sensitivity"))
    ap.add_argument("--work", default=os.path.join(ROOT, "build", "sensitivity"), help="the sweeps (resumable)")
    ap.add_argument("--n", type=int, default=512, help="Saltelli base size N (a power of 2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--fresh", action="store_true", help="discard the sweeps in --work")
    args = ap.parse_args(argv)

    from afsmc_jax.runtime.hostdevices import use_all_cores

    use_all_cores()
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions
    from afsmc_jax.studies.sampling import parse_sweep
    from afsmc_jax.studies.sensitivity import SensitivityData, analyze, analyze_sweep, load_sweep_data, write_outputs
    from afsmc_jax.studies.sweep import run_sweep

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    configs, walls, results, cost, settled = {}, {}, {}, {}, {}
    t_all = time.perf_counter()
    for kind in KINDS:
        data = {}
        for phase in PHASES:
            cfg = sweep_config(kind, phase, args.n, args.seed)
            spec = parse_sweep(copy.deepcopy(cfg))
            configs[f"{kind}/{phase}"] = cfg
            d = os.path.join(os.path.abspath(args.work), kind, phase)
            t0 = time.perf_counter()
            swept = run_sweep(spec, d, fresh=args.fresh, progress=sys.stderr)
            if phase == "steady" and swept.summary.get("steady_window"):  # the settle measurement of its window
                settled[kind] = swept.summary["steady_window"]
            walls[f"{kind}/{phase}"] = dict(
                samples=spec.n, t_final=PHASES[phase]["t_final"], wall_s=time.perf_counter() - t0
            )
            data[phase] = load_sweep_data(d)
        st, pk = data["steady"], data["peak"]
        if not np.array_equal(st.units, pk.units):
            raise RuntimeError("the steady and peak sweeps do not share their samples")
        # the whole step a finished sobol sweep gets (afsmc sensitivity DIR), on the steady sweep, for its cost
        t0 = time.perf_counter()
        analyze_sweep(os.path.join(os.path.abspath(args.work), kind, "steady"), num_resamples=args.resamples)
        cost[kind] = dict(afsmc_sensitivity_dir_s=time.perf_counter() - t0)
        combined = SensitivityData(
            design="sobol",
            factors=st.factors,
            n_base=st.n_base,
            units=st.units,
            metrics={name: data[ph].metrics[col] for name, (ph, col, _) in OUTPUTS.items()},
            failed=st.failed,
            indicators={"predicted_unstable": st.indicators["predicted_unstable"]},
            info={**st.info, "peak_sweep": pk.info},
        )
        t0 = time.perf_counter()
        res = analyze(combined, list(OUTPUTS), num_resamples=args.resamples, seed=0)
        cost[kind]["analysis_s"] = time.perf_counter() - t0
        res["agreement_failed_vs_predicted"] = float(np.mean(st.failed == (st.indicators["predicted_unstable"] > 0)))
        res["failure_kinds"] = {k: st.info[k] for k in ("n_physical_failures", "n_numerical_failures")}
        results[kind] = res
    t0 = time.perf_counter()
    big = predicted_indices(PREDICTED_N, args.seed)
    big["wall_s"] = time.perf_counter() - t0
    total = time.perf_counter() - t_all
    summary = _summary(results, walls, cost, total, args)
    summary["linearised_large_n"] = big
    summary["settled_steady_window"] = settled  # per controller: the steady sweep's summary.json steady_window
    with staging_dir(out) as tmp:
        for kind in KINDS:
            write_outputs(results[kind], os.path.join(tmp, kind))
        with open(os.path.join(tmp, "sensitivity.json"), "w") as fh:
            json.dump(summary, fh, indent=1)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump(configs, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(_report(summary, results, args))
        publish_dir(
            tmp, out, last="REPORT.md", command="python experiments/sensitivity.py " + " ".join(argv or sys.argv[1:])
        )
    print(f"sensitivity: {total / 60:.1f} min -> {args.out}", file=sys.stderr)
    return 0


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


def _summary(results, walls, cost, total, args) -> dict:
    out = {"n_base": args.n, "total_wall_min": total / 60, "sweeps": walls, "analysis_cost": cost, "controllers": {}}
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
                "n_to_resolve": {f: _n_to_resolve(args.n, *st[f]) for f in unresolved},
                "convergence": _convergence(res, name),
            }
        out["controllers"][kind] = r
    return out


def _fmt(v, c) -> str:
    if v is None:
        return "n/a"
    return f"{v:.2f} ± {c:.2f}"


def _short(f: str) -> str:
    return f.split(".", 1)[1]


def _report(s: dict, results: dict, args) -> str:
    factors = list(FACTORS)
    w = []
    w.append("# Global sensitivity: which uncertainties drive tracking error, vibration, chattering and failure\n")
    w.append(
        "Rerun: `python experiments/sensitivity.py` (code: `experiments/sensitivity.py`; the sweeps are kept, "
        "resumable, in `build/sensitivity/`; indices in `sensitivity.json` and `<controller>/sensitivity.{json,csv}`, "
        "configs in `config.json`, versions and commit in `versions.json`). Analysis: `afsmc_jax.studies.sensitivity` "
        "(SALib Sobol', docs/sensitivity.md).\n"
    )
    n = s["n_base"]
    d = len(factors)
    w.append(
        f"Design: Saltelli on a scrambled Sobol' sequence, N = {n} rows, d = {d} factors, N (d + 2) = {n * (d + 2)} "
        "samples per controller and run, the same samples for both controllers. Float64, RK4 at 1 ms. Steady metrics "
        f"over {PHASES['steady']['transient']:g}-{PHASES['steady']['t_final']:g} s of a "
        f"{PHASES['steady']['t_final']:g} s run; the peak deflection from a 1 s run with metrics from t = 0 (same "
        "samples). "
        "Intervals: 95 % bootstrap over the rows (SALib, "
        f"{args.resamples} resamples; value ± half-width). Failure policy: the failure indicator (status != ok in "
        f"the {PHASES['steady']['t_final']:g} s run) on all samples; each metric on the Saltelli rows none of "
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
    w.append("| factor | distribution |\n|---|---|")
    for f, t in FACTORS.items():
        dist = t["dist"] + " " + ", ".join(f"{k} = {v:g}" for k, v in t.items() if k not in ("dist", "feed"))
        feed = f" (feed {t['feed']})" if "feed" in t else ""
        w.append(f"| {f} | {dist}{feed} |")
    w.append("")
    outputs = {
        "failed": f"failure indicator ({PHASES['steady']['t_final']:g} s run)",
        "predicted_unstable": "linearised prediction, same samples",
    }
    outputs.update({k: v[2] for k, v in OUTPUTS.items()})
    for kind in KINDS:
        r = s["controllers"][kind]
        w.append(f"## {LABELS[kind]}\n")
        w.append(
            f"{r['n_samples']} samples; failed {100 * r['failure_fraction']:.2f} % (physical "
            f"{r['failure_kinds']['n_physical_failures']}, numerical {r['failure_kinds']['n_numerical_failures']}); "
            f"the linearised prediction agrees with the simulated failure on "
            f"{100 * r['agreement_failed_vs_predicted']:.2f} % of the samples.\n"
        )
        w.append(f"![indices]({kind}/sensitivity_indices.png)\n")
        head = " | ".join(_short(f) for f in factors)
        w.append("Total-order ST (first-order S1 below it), ± the 95 % half-width:\n")
        w.append(f"| output | rows used | {head} |\n|---|---|" + "---|" * len(factors))
        for name, label in outputs.items():
            o = r["outputs"][name]
            st, s1 = o["ST"], o["S1"]
            if not st:
                w.append(f"| {label} | {o['n_blocks_used']} | " + " | ".join("n/a" for _ in factors) + " |")
                continue
            w.append(f"| {label}: ST | {o['n_blocks_used']} | " + " | ".join(_fmt(*st[f]) for f in factors) + " |")
            w.append("| S1 | | " + " | ".join(_fmt(*s1[f]) for f in factors) + " |")
        w.append("")
        w.append(
            f"Drivers (ST >= {DRIVER} with the 95 % interval excluding zero, largest first, at N = {s['n_base']}): "
            + "; ".join(
                f"{name}: {', '.join(_short(f) for f in r['outputs'][name]['drivers_ST_ge_0.05']) or 'none'}"
                for name in outputs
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
                for name in outputs
            )
            + ".\n"
        )
    w.append("## Physics checks\n")
    w.extend(_checks(s))
    w.append("\n## Convergence in N and cost\n")
    w.append("![convergence, AFSMC](afsmc/sensitivity_convergence.png)\n")
    w.append(
        "| controller | output | N' | largest ST half-width at each N' | largest change of ST, N/2 -> N |\n"
        "|---|---|---|---|---|"
    )
    for kind in KINDS:
        for name in outputs:
            c = s["controllers"][kind]["outputs"][name]["convergence"]
            if not c:
                continue
            w.append(
                f"| {LABELS[kind]} | {name} | {', '.join(map(str, c['n_base']))} | "
                f"{', '.join(f'{x:.2f}' for x in c['max_st_half_width'])} | {c['max_change_last_doubling']:.3f} |"
            )
    w.append("")
    w.append("| sweep | samples | t_final [s] | wall [s] |\n|---|---|---|---|")
    for k, v in s["sweeps"].items():
        w.append(f"| {k} | {v['samples']} | {v['t_final']:g} | {v['wall_s']:.0f} |")
    for kind, c in s["analysis_cost"].items():
        w.append(
            f"| analysis {kind} (4 metrics + 2 indicators, convergence) | | | {c['analysis_s']:.1f} |\n"
            f"| `afsmc sensitivity` on {kind}/steady (default metrics) | | | {c['afsmc_sensitivity_dir_s']:.1f} |"
        )
    w.append(
        f"\nTotal {s['total_wall_min']:.1f} min on this machine ({os.cpu_count()} CPU cores, shared with other jobs), "
        "sweeps included (each sweep's wall time includes its compile and the dt/2 reruns of its failures).\n"
    )
    return "\n".join(w) + "\n"


def _checks(s: dict) -> list[str]:
    out = []
    for kind in KINDS:
        r = s["controllers"][kind]["outputs"]
        fst, pst = r["failed"]["ST"], r["predicted_unstable"]["ST"]
        if not fst:
            out.append(f"* {LABELS[kind]}: the failure indicator has no indices (no failures?).")
            continue
        top = max(fst, key=lambda f: fst[f][0] or 0)
        m, c = fst["plant.m"]
        out.append(
            f"* **{LABELS[kind]}, failure.** The largest total index of the failure indicator is {_short(top)}'s "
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
    for kind in KINDS:
        drv = s["controllers"][kind]["outputs"]["max_e_theta2"]["drivers_ST_ge_0.05"]
        unres = s["controllers"][kind]["outputs"]["max_e_theta2"]["not_resolved"]
        exp = EXPECTED_E[kind]
        formula = (
            "(1 - a_B) B_2 / (A lam)" if kind == "afsmc" else "(1 - a_B) B_2 / ((A + K / phi) lam), K / phi = 1.9e5"
        )
        out.append(
            f"* **{LABELS[kind]}, steady max|e_theta2|.** The steady offset {formula} predicts "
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


if __name__ == "__main__":
    sys.exit(main())
