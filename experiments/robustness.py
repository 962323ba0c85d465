"""Robustness of the paper's AFSMC (and SMC-sign, SMC-sat on the same samples) -> results/robustness/.

Monte-Carlo sweeps (configs/sweeps/*.toml, common random numbers across controllers), each simulated for 12 s with
the metrics over 10-12 s (steady tracking: the AFSMC's error drifts to its offset for ~5-8 s after the reaching
phase, and the report gives the fraction of samples settled over the window):

(a) ``paper_uncertainty`` (10,000 samples): the model error (a_D, a_C, a_B) = (0.9, 0.8, 0.7) widened to ranges
    around it, a_B up to 1.1 (over-cancelled elastic forces);
(b) ``payload`` (10,000): real payload m in 1-300 kg, controller model nominal (150 kg);
(c) ``stiffness`` (10,000): real EI1, EI2 within +-20 %, controller model nominal;

the reaching phase of the first 512 samples of each (same samples: the draws depend on (seed, name, index) only)
rerun for 4 s with the metrics from t = 0, for ``t_reach`` (the reduction of t_reach starts at sim.transient
like every metric, so it cannot come from the 10 s-transient runs) -> ``reaching/<scenario>/<controller>/``;
plus 2-D grid maps (a_B x a_D for the three controllers; a_B x EI2, a_B x A, m x A for the AFSMC; 4 s, metrics
from t = 0, right panel: reaching time) compared with the linearised prediction (net modal stiffness
k - a_B k_hat + A lam < 0 -> unstable; docs/sweep.md).

Run: ``python experiments/robustness.py`` (~15 min on 2 CPU cores; resumable: rerun the same
command after an interruption and finished chunks are kept; ``--fresh`` starts over). ``--quick`` (200 samples,
0.6 s, coarse maps -> build/robustness_quick) checks that everything runs. Importable: ``main(argv)``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from afsmc_jax.studies.robustness import KINDS, MAPS, REACH_METRIC, SCENARIOS
from afsmc_jax.studies.robustness.report import write_report

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs", "sweeps")
# reaching sweeps: the first REACH["n"] samples of each scenario, metrics from t = 0, long enough for the slowest
# reaching seen (a_D = 1.2, a_B = 1.0, AFSMC: 2.98 s); chunk 256 = the maps' chunk (one compiled shape per kind)
REACH = dict(n=512, t_final=4.0, chunk=256)
QUICK = dict(n=200, t_final=0.6, transient=0.3, chunk=64, grid=(8, 4), reach_n=64)
# The checks the report quotes, measured by this script at every run (measure_checks; in report_data.json):
# float32 vs float64 at the nominal point of each controller, metrics over the sweeps' window;
PRECISION_KINDS = ("afsmc", "smc", "smc_sat")
# e_theta2 of the nominal AFSMC at the window's start, its end and SETTLING_AFTER s after it, in one run (metrics
# from t = 0), for these cases:
SETTLING_AFTER = 4.0
SETTLING_CASES = {
    "nominal": [],
    "m = 300 kg (plant and model)": ["plant.m=300.0"],
    "a_D = 1.2": ["controller.estimate=[1.2, 0.8, 0.7]"],
}


def measure_checks(quick: bool, tr: float, tf: float) -> dict:
    """{"precision": {kind: {"max_e": (f64, f32), "tv": (f64, f32)}}, "settling": {case: (e at each time)}}, over the
    sweeps' metric window tr-tf."""
    import jax

    import afsmc_jax as af
    from afsmc_jax.core.metrics import metric_columns
    from afsmc_jax.core.reference import paper_reference

    precision = {}
    for kind in PRECISION_KINDS:
        got = {}
        for x64 in (True, False):
            sets = [
                f"controller.kind={kind}",
                f"sim.t_final={tf}",
                f"sim.transient={tr}",
                f"sim.x64={str(x64).lower()}",
            ]
            setup, sc = af.build_run(af.load_config(None, sets))
            sol = af.simulate(setup, sc)
            met = jax.tree_util.tree_map(lambda v: np.asarray(v, np.float64)[None], sol.metrics)
            cols = metric_columns(met, setup.dt, setup.transient)
            got[x64] = (float(cols["max_e_theta2"][0]), float(cols["tv_u_per_s_theta2"][0]))
        precision[kind] = {"max_e": (got[True][0], got[False][0]), "tv": (got[True][1], got[False][1])}
    times = (tr, tf, tf + (0.15 if quick else SETTLING_AFTER))
    settling = {}
    for case, sets in SETTLING_CASES.items():
        setup, sc = af.build_run(af.load_config(None, [*sets, f"sim.t_final={times[-1]}", "sim.save_every=10"]))
        sol = af.simulate(setup, sc)
        t, z = np.asarray(sol.t), np.asarray(sol.z)
        e2 = z[:, 1] - np.asarray(jax.vmap(lambda tt: paper_reference(tt)[0][1])(sol.t))
        settling[case] = tuple(float(np.interp(tt, t, e2)) for tt in times)
    return {"precision": precision, "settling": settling, "settling_times": list(times)}


def _quick_sets(t_final: float, transient: float) -> list[str]:
    return [f"sim.t_final={t_final}", f"sim.transient={transient}"]


def plan(quick: bool) -> list[tuple[tuple[str, str], str, list[str], str]]:
    """[((group, kind), config file, --set overrides, output dir relative to the experiment's)] of every sweep."""
    runs = []
    for name, _ in SCENARIOS:
        for kind in KINDS:
            sets = [f"controller.kind={kind}"]
            if quick:
                sets += [f"sweep.n={QUICK['n']}", f"sweep.chunk_size={QUICK['chunk']}"]
                sets += _quick_sets(QUICK["t_final"], QUICK["transient"])
            runs.append(((name, kind), os.path.join(CONFIGS, f"{name}.toml"), sets, os.path.join(name, kind)))
    for name, _ in SCENARIOS:
        for kind in KINDS:
            n = QUICK["reach_n"] if quick else REACH["n"]
            sets = [
                f"controller.kind={kind}",
                f"sweep.name={name}_reaching",
                f"sweep.n={n}",
                f"sweep.chunk_size={QUICK['chunk'] if quick else REACH['chunk']}",
                "sweep.classify=none",  # failures are classified by the main sweep (same samples)
                f"sweep.worst_by={REACH_METRIC}",
                "sweep.save_trajectories={ worst = 0 }",
            ]
            sets += _quick_sets(QUICK["t_final"] if quick else REACH["t_final"], 0.0)
            runs.append(
                (
                    ("reach:" + name, kind),
                    os.path.join(CONFIGS, f"{name}.toml"),
                    sets,
                    os.path.join("reaching", name, kind),
                )
            )
    for name, kinds in MAPS:
        for kind in kinds:
            sets = [f"controller.kind={kind}"]
            if quick:
                from afsmc_jax.studies.sampling import load_sweep

                axes = load_sweep(os.path.join(CONFIGS, f"{name}.toml")).grid_axes
                sets += [f"sample.{a.target}.num={g}" for a, g in zip(axes, QUICK["grid"], strict=True)]
                sets += [f"sweep.chunk_size={int(np.prod(QUICK['grid']))}"]
                sets += _quick_sets(QUICK["t_final"], 0.0)
            runs.append(((name, kind), os.path.join(CONFIGS, f"{name}.toml"), sets, os.path.join(name, kind)))
    return runs


def run_all(out: str, quick: bool, fresh: bool) -> dict:
    from afsmc_jax.studies.sampling import load_sweep
    from afsmc_jax.studies.sweep import run_sweep

    results = {}
    for key, path, sets, rel in plan(quick):
        spec = load_sweep(path, sets)
        t0 = time.perf_counter()
        res = run_sweep(spec, os.path.join(out, rel), fresh=fresh)
        results[key] = dict(spec=spec, res=res, sets=sets, config=path, rel=rel, wall=time.perf_counter() - t0)
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="robustness", description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="output directory (default results/robustness; --quick: build/robustness_quick)")
    ap.add_argument("--quick", action="store_true", help="200 samples, 0.6 s, 8 x 4 maps: a smoke test")
    ap.add_argument("--fresh", action="store_true", help="discard finished chunks instead of resuming")
    args = ap.parse_args(argv)
    out = os.path.abspath(
        args.out or os.path.join(ROOT, "build/robustness_quick" if args.quick else "results/robustness")
    )
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    results = run_all(out, args.quick, args.fresh)
    wall = time.perf_counter() - t0
    sim = results[("paper_uncertainty", "afsmc")]["spec"].base["sim"]
    checks = measure_checks(args.quick, sim["transient"], sim["t_final"])
    write_report(results, checks, out, args.quick, wall, ROOT)
    print(f"wrote {os.path.join(out, 'REPORT.md')} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
