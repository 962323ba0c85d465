"""Robust gain tuning by gradient through the simulation -> results/tuning/REPORT.md.

Starts from the paper's gains (lam = 100, A = 5e4, widths = pi/24), tunes lam and A (per group: angles | modes)
and one shared membership width with ``afsmc tune`` for the widened uncertainty of the robustness experiment
(a_D ~ U[0.7, 1.1], a_C ~ U[0.5, 1.1], a_B ~ U[0.4, 1.05]) in a loop with the costs of high gain (actuator lag and
torque limits, 1 kHz sampled control on a delayed measurement, sensor noise; ``configs/tune/realistic.toml``;
``configs/tune/robust.toml`` is the same problem in the idealised loop), then

* compares starting and tuned gains on held-out samples (never used for gradients) at dt and dt/4, over the whole
  run and over the steady window;
* maps the training loss on a grid of lam and A factors around the paper's gains and around the tuned ones,
  to show the gradient stopped in a real minimum and not on a ridge;
* writes ``REPORT.md``, ``landscape.png``, ``landscape.json``, the config and versions beside the run.

Run: ``python experiments/tuning.py [--out results/tuning] [--config configs/tune/realistic.toml] [--quick]``.
``--quick``: 3 samples x 0.05 s, 2 iterations, 3x3 grid -- a smoke test of the pipeline, not a result.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import save_json, save_report, save_versions

QUICK_SETS = [
    "sim.t_final=0.05",
    "sim.steady_start=0.03",
    "tune.train=3",
    "tune.validation=3",
    "tune.heldout=3",
    "tune.iterations=2",
    'sweep.classify="none"',
]
HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_CONFIG = os.path.join(HERE, "..", "configs", "tune", "realistic.toml")


# One measurement per subprocess, so that ru_maxrss (a high-water mark) belongs to that case alone.
GRAD_CHILD = r"""
import dataclasses, json, resource, sys, time
import numpy as np, jax
from afsmc_jax.studies import tune, objective as om
from afsmc_jax.studies.sampling import nominal
cfg, B, n, mode, run_it = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5] == "1"
ts = tune.load_tune(cfg, [f"sim.t_final={n * 1e-3!r}", f"tune.train={B}", f'tune.mode="{mode}"'])
sc = tune.batch(ts.train, np.arange(B))
raw = tune.init_raw(ts.space, nominal(ts.train)[1].gains)
args = (ts.setup, ts.space, ts.objective, raw, sc, om.unit_scales())
fn = tune.value_and_grad_reverse if mode == "reverse" else tune.value_and_grad_forward
t0 = time.perf_counter(); c = fn.lower(*args).compile(); t_compile = time.perf_counter() - t0
ma = c.memory_analysis()
mem = {k: getattr(ma, k, None) for k in ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes",
                                          "generated_code_size_in_bytes")} if ma is not None else {}
res = dict(B=B, n_steps=n, mode=mode, checkpoint=ts.setup.checkpoint, n_raw=int(sum(np.size(v) for v in raw.values())),
           compile_s=t_compile, xla_memory=mem,
           rss_after_compile_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
if run_it:
    ts_ = []
    for _ in range(3):
        t0 = time.perf_counter(); jax.block_until_ready(c(*args[3:])); ts_.append(time.perf_counter() - t0)
    def forward(setup):  # the forward run of the loss: the XLA loop (what forward mode differentiates), the default
        # (the fused step where it runs, whose own adjoint reverse mode runs)
        a = (setup,) + args[1:]
        ev = tune.evaluate.lower(*a).compile()
        jax.block_until_ready(ev(*a[3:]))
        tf = []
        for _ in range(3):
            t0 = time.perf_counter(); jax.block_until_ready(ev(*a[3:])); tf.append(time.perf_counter() - t0)
        return float(np.median(tf))
    f_xla, f_default = forward(dataclasses.replace(ts.setup, kernel="xla")), forward(ts.setup)
    res.update(grad_s=float(np.median(ts_)), forward_s=f_xla, forward_default_s=f_default,
               default_kernel=ts.setup.kernel, grad_over_forward=float(np.median(ts_) / f_xla),
               grad_over_default_forward=float(np.median(ts_) / f_default),
               peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
print(json.dumps(res))
"""


def measure_gradients(config, out, cases):
    """Reverse vs forward gradient wall time and memory, one subprocess per case -> out/gradients.json."""
    import subprocess

    rows = []
    for B, n, mode, run_it in cases:
        r = subprocess.run(
            [sys.executable, "-c", GRAD_CHILD, config, str(B), str(n), mode, "1" if run_it else "0"],
            capture_output=True,
            text=True,
            check=True,
        )
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(f"  {rows[-1]}", file=sys.stderr, flush=True)
    from afsmc_jax.runtime.fileio import write_json

    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "gradients.json"), rows)  # atomic: a stopped run leaves the previous file whole
    return rows


def landscape(ts, res, raw_centre, factors):
    """Training loss on a grid lam x f_lam, A x f_A (all entries of each scaled together) around raw_centre."""
    import jax.numpy as jnp

    from afsmc_jax.studies import tune

    phys = tune.physical(ts.space, raw_centre)
    spec = {p.name: p for p in ts.space.params}
    L = np.full((len(factors), len(factors)), np.nan)
    for i, fl in enumerate(factors):
        for j, fa in enumerate(factors):
            raw = dict(raw_centre)
            inside = True
            for name, f in (("lam", fl), ("A", fa)):
                p = spec[name]
                x = np.asarray(phys[name], np.float64) * f
                inside &= bool(np.all((x > p.low) & (x < p.high)))
                raw[name] = jnp.asarray(
                    tune.from_bounded(np.clip(x, p.low * (1 + 1e-12), p.high * (1 - 1e-12)), p.low, p.high)
                )
            if inside:
                v, _ = tune.evaluate(ts.setup, ts.space, ts.objective, raw, res.train_batch, res.scales)
                L[i, j] = float(v)
    k = len(factors) // 2
    imin = np.unravel_index(np.nanargmin(L), L.shape)
    return {
        "factors": list(map(float, factors)),
        "loss": L.tolist(),
        "centre_loss": float(L[k, k]),
        "grid_min": float(np.nanmin(L)),
        "argmin_factors": [float(factors[imin[0]]), float(factors[imin[1]])],
        "centre_is_grid_min": bool(imin == (k, k)),
    }


def convergence(
    rows: list, best_it: int, patience: int, iterations: int, window: int = 20, stopped=None, lbfgs_from=None
) -> dict:
    """Did the optimiser converge? The best validation iterate against the end, and the last window's changes.
    ``iterations``: the whole budget (Adam + L-BFGS polish); ``stopped``: "budget" | "patience" | "stalled"."""
    tail = rows[-window:] if len(rows) > window else rows
    L = np.array([r["loss"] for r in tail], np.float64)
    rel_change = float(abs(L[-1] - L[0]) / max(abs(L[0]), 1e-300))
    stopped_early = rows[-1]["iteration"] < iterations  # patience ran out (or L-BFGS stalled) before the budget
    return dict(
        budget=int(iterations),
        stopped=stopped or ("patience" if stopped_early else "budget"),
        lbfgs_from=lbfgs_from,
        iterations_run=len(rows),
        best_iteration=int(best_it),
        last_iteration=int(rows[-1]["iteration"]),
        best_before_end_by=int(rows[-1]["iteration"] - best_it),
        patience=int(patience),
        train_loss_rel_change_last_window=rel_change,
        window=int(len(tail)),
        grad_norm_first=float(rows[0]["grad_norm"]),
        grad_norm_last=float(rows[-1]["grad_norm"]),
        stopped_early=bool(stopped_early),
        converged=bool(rel_change < 1e-3 or rows[-1]["iteration"] - best_it >= patience // 2 or stopped == "stalled"),
    )


def boundary_shift(ts, ctrl_tables: dict, half_width: float = 1.5e-4, step: float = 5e-6, t_final: float = 8.0):
    """The a_B stability boundary at each set of gains: predicted 1 + A lam / k_max and measured by the growth
    test on a grid across it (experiments/boundary.py's method: 8 s runs, 3 s fit window, the paper's scenario)."""
    import dataclasses
    import importlib.util

    import jax
    import jax.numpy as jnp

    import afsmc_jax as af
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import is_growing

    spec = importlib.util.spec_from_file_location("boundary_exp", os.path.join(HERE, "boundary.py"))
    bexp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bexp)
    out = {}
    for label, ctrl in ctrl_tables.items():
        sets = [f"sim.t_final={t_final}", "sim.residual_window=3.0"]
        sets += [f"controller.{k}={json.dumps(v)}" for k, v in ctrl.items() if k in ("lam", "A", "widths")]
        setup, sc = af.build_run(af.load_config(None, sets))
        setup = dataclasses.replace(setup, save_every=0)
        p = bexp.predicted(sc)
        # near a_B* the critical mode's growth rate rises as k (a_B - a_B*) / (a_D lam M + A): a grid as resolvable
        # as the paper's (whose scale is a_D lam M + A at lam = 100, A = 5e4, a_D = 0.9) is wider by that ratio
        ratio = (p["a_D"] * p["lam"] * p["M"] + p["A"]) / (0.9 * 100.0 * p["M"] + 5e4)
        n = int(round(half_width / step))
        aB = p["aB_star"] + ratio * step * np.arange(-n, n + 1)
        B = aB.size
        batch = jax.tree_util.tree_map(lambda x, B=B: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), sc)
        batch = batch._replace(estimate=dataclasses.replace(batch.estimate, a_B=jnp.asarray(aB)))
        sol = jax.block_until_ready(af.simulate_batch(setup, batch))
        status = np.asarray(sol.status)
        arrs = metric_arrays(sol.metrics, setup.dt)
        unstable = (status != af.STATUS_OK) | is_growing(
            status, arrs["growth_rate_q"], arrs["max_q_end"], arrs["growth_rate_ms"]
        )
        b = bexp.boundary(aB, unstable)
        out[label] = dict(
            A_modes=p["A"],
            lam_modes=p["lam"],
            k_max=p["k"],
            predicted=p["aB_star"],
            measured=b["mid"],
            error=None if b["mid"] is None else b["mid"] - p["aB_star"],
            sharp=b["sharp"],
            grid=[float(aB[0]), float(aB[-1]), float(ratio * step)],
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/tuning.py", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/tuning")
    ap.add_argument("--config", default=DEFAULT_CONFIG)
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test of the pipeline")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra overrides, as afsmc tune --set")
    ap.add_argument(
        "--measure-gradients",
        action="store_true",
        help="only measure reverse vs forward gradients (time, XLA memory, peak RSS) -> OUT/gradients.json",
    )
    args = ap.parse_args(argv)
    if args.measure_gradients:
        cases = [(48, 4000, "reverse", True), (48, 4000, "forward", True), (256, 10000, "reverse", False)]
        if args.quick:
            cases = [(3, 50, "reverse", True), (3, 50, "forward", True)]
        measure_gradients(args.config, args.out, cases)
        return 0

    from afsmc_jax.studies import tune

    sets = (QUICK_SETS if args.quick else []) + args.sets
    ts = tune.load_tune(args.config, sets)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    res, comp = tune.run(ts, os.path.join(args.out, "run"))
    t_tune = time.perf_counter() - t0
    factors = np.geomspace(0.5, 2.0, 3 if args.quick else 7)
    fine = np.geomspace(0.8, 1.25, 3 if args.quick else 7)  # the tuned iterate's neighbourhood: is it a minimum?
    t0 = time.perf_counter()
    maps = {
        "around the paper's gains": landscape(ts, res, res.raw_init, factors),
        "around the tuned gains": landscape(ts, res, res.raw_best, fine),
    }
    if res.best_iteration != res.rows[-1]["iteration"]:
        # the optimiser's own end point: where convergence is judged (the tuned gains are validation's pick)
        maps["around the last iterate"] = landscape(ts, res, res.raw_last, fine)
    t_land = time.perf_counter() - t0
    conv = convergence(
        res.rows,
        res.best_iteration,
        ts.options["patience"],
        ts.options["iterations"] + ts.options["optimizer"]["polish"],
        stopped=res.timings["stopped"],
        lbfgs_from=res.timings["lbfgs_from"],
    )
    from afsmc_jax.studies.tune.report import controller_table, experiment_report, plot_landscape

    t0 = time.perf_counter()
    shift = boundary_shift(
        ts,
        {"paper": controller_table(ts, res.raw_init), "tuned": controller_table(ts, res.raw_best)},
        t_final=2.0 if args.quick else 8.0,
    )
    t_bound = time.perf_counter() - t0
    with open(os.path.join(args.out, "run", "tune.json")) as fh:
        bounds = json.load(fh)["bounds"]
    conv["bounds_last"], conv["bounds_tuned"] = bounds["last"], bounds["tuned"]
    # the verdict: against the bounds first (a pinned gain is never "converged"), then the optimiser's own stop
    conv["verdict"] = tune.verdict(conv["converged"], bounds["last"] + bounds["tuned"])
    save_json(os.path.join(args.out, "convergence.json"), {"convergence": conv, "boundary": shift}, indent=2)
    plot_landscape(os.path.join(args.out, "landscape.png"), maps)
    save_json(os.path.join(args.out, "landscape.json"), maps, indent=2)
    shutil.copyfile(args.config, os.path.join(args.out, "config.toml"))
    save_versions(args.out, indent=2, sets=sets)
    timings = {
        "tune_run_s (optimise + held-out comparison + outputs)": round(t_tune, 1),
        "landscape_s": round(t_land, 1),
        "boundary_s": round(t_bound, 1),
        **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.timings.items()},
    }
    save_report(args.out, experiment_report(ts, res, comp, maps, timings, args.quick, args.config, conv, shift))
    print(f"wrote {args.out}/REPORT.md (tune {t_tune:.0f} s, landscape {t_land:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
