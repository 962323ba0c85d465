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
import os
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import checked_out, publishing, save_json, save_report, save_versions
from afsmc_jax.studies.sensitivity.report import summarize, write_report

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
    from afsmc_jax.studies.sampling import parse_sweep
    from afsmc_jax.studies.sensitivity import SensitivityData, analyze, analyze_sweep, load_sweep_data, write_outputs
    from afsmc_jax.studies.sweep import run_sweep

    out = checked_out(args.out, ap.error)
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
    summary = summarize(results, walls, cost, total, args.n)
    summary["linearised_large_n"] = big
    summary["settled_steady_window"] = settled  # per controller: the steady sweep's summary.json steady_window
    design = dict(factors=FACTORS, phases=PHASES, outputs=OUTPUTS, labels=LABELS, resamples=args.resamples)
    with publishing(out, "python experiments/sensitivity.py " + " ".join(argv or sys.argv[1:])) as tmp:
        for kind in KINDS:
            write_outputs(results[kind], os.path.join(tmp, kind))
        save_json(os.path.join(tmp, "sensitivity.json"), summary)
        save_json(os.path.join(tmp, "config.json"), configs)
        save_versions(tmp)
        save_report(tmp, write_report(summary, **design))
    print(f"sensitivity: {total / 60:.1f} min -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
