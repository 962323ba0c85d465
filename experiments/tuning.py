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
import math
import os
import shutil
import sys
import time

import numpy as np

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


def plot_landscape(path, maps):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(maps), figsize=(5.2 * len(maps), 4.2), squeeze=False)
    for ax, (title, m) in zip(axes.flat, maps.items(), strict=True):
        f = np.asarray(m["factors"])
        L = np.asarray(m["loss"])
        cs = ax.contourf(np.log2(f), np.log2(f), L.T, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=ax, label="training loss")
        ax.plot(0, 0, "w+", ms=12, mew=2, label="centre")
        a = m["argmin_factors"]
        ax.plot(np.log2(a[0]), np.log2(a[1]), "rx", ms=10, mew=2, label="grid minimum")
        ax.set(xlabel="log2 (lam / lam_centre)", ylabel="log2 (A / A_centre)", title=title)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _signed(x):
    return "n/a" if x is None else f"{x:+.1e}"


def _fmt(x, d=4):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}g}"


def _reaching_rate(ts, init: dict) -> float:
    """A / D_22 [1/s] at the initial state: the rate at which s of theta2 decays in the reaching phase."""
    import jax.numpy as jnp

    from afsmc_jax.core import model
    from afsmc_jax.core.params import BoomParams

    z0 = jnp.asarray(ts.train.base["initial"]["z0"], jnp.float64)
    D22 = float(model.mass_matrix(BoomParams(), z0)[1, 1])
    A = init.get("A_angles", init.get("A"))
    return float(A) / D22


def _pinned_text(rows) -> str:
    """'lam_modes (position 0.99999 of its log-range, dL/dlog x = -3.2e-3), ...' of the pinned gains."""
    return ", ".join(
        f"{r['name']} (at its {r['at']} bound {r['high' if r['at'] == 'upper' else 'low']:g}: position "
        f"{r['position']:.6f} of its log-range, dL/dlog x = {r['dloss_dlog']:.3g})"
        for r in rows
        if r["pinned"]
    )


def loop_text(base: dict) -> str:
    """The loop the gains are tuned in, in words, from the config's own tables (actuator, sensor, sampling)."""
    act, sen, sim = base.get("actuator", {}), base.get("sensor", {}), base.get("sim", {})
    parts = []
    if act.get("kind") == "lag":
        lim = [f"|u{i + 1}| <= {u:g}" for i, u in enumerate(np.atleast_1d(act.get("u_max", 0.0)).tolist()) if u]
        parts.append(
            f"first-order actuator lag tau = {1e3 * act['tau']:g} ms"
            + (f", limits {', '.join(lim)} (N m | N; 0 in the config: none)" if lim else "")
            + (f", rate limit {act['rate_max']:g}" if act.get("rate_max") else "")
        )
    if sim.get("control_period", 0.0) > 0:
        parts.append(
            f"the controller sampled every {1e3 * sim['control_period']:g} ms (zero-order hold)"
            + (f" on a measurement {sen['delay']} sample(s) old" if sen.get("delay") else "")
        )
    nz, nzd = (np.atleast_1d(sen.get(k, 0.0)) for k in ("noise_z", "noise_zdot"))
    if np.any(nz) or np.any(nzd):
        parts.append(
            f"white measurement noise (std {', '.join(f'{x:g}' for x in nz)} on z, "
            f"{', '.join(f'{x:g}' for x in nzd)} on zdot; seed {sen.get('seed', 0)}, the same draw at every iteration)"
        )
    if not parts:
        return "The loop is the paper's idealised one (continuous control, ideal actuators and sensors)."
    return (
        "The loop has the costs a real one puts on high gain: "
        + "; ".join(parts)
        + " (docs/realism.md). So large gains buy tracking at the price of noise amplified into u, saturation and "
        "the phase lag of the actuator and the sampling, which the objective sees."
    )


def bounds_rows(rows) -> str:
    return "\n".join(
        f"| {r['name']} | {r['low']:g} | {r['high']:g} | {r['value']:.6g} | {r['position']:.6f} | "
        f"{r['dloss_dlog']:.3g} | {'yes' if r['pinned'] else 'no'} |"
        for r in rows
        if r["bounded"]
    )


def write_report(out, ts, res, comp, maps, timings, quick, config_path, conv, shift):
    from afsmc_jax.core import simulate
    from afsmc_jax.studies import tune

    init, best = tune.columns(ts.space, res.raw_init), tune.columns(ts.space, res.raw_best)
    ideal = loop_text(ts.train.base).startswith("The loop is the paper's idealised")
    ideal_in = "In the paper's idealised loop " if ideal else ""
    ideal_note = (
        ""
        if ideal
        else ", a prediction for the idealised loop; the lag and the sampling move the boundary of this one, and the "
        "failures below are measured"
    )
    gains_rows = "\n".join(
        f"| {k} | {_fmt(init[k], 6)} | {_fmt(best[k], 6)} | {_fmt(best[k] / init[k], 3)} |" for k in init
    )
    ch = comp["change"]
    change_rows = "\n".join(
        f"| {m} | {_fmt(v['before_median'])} | {_fmt(v['after_median'])} | {_fmt(v['ratio'], 3)} | "
        f"{_fmt(comp['dt_check']['after'].get(m, {}).get('rel_diff'), 2)} |"
        for m, v in ch.items()
    )
    fr = comp["failure_rate"]
    runs = comp["runs"]
    o = ts.options
    sc = res.scales
    land = "\n".join(
        f"| {k} | {_fmt(m['centre_loss'])} | {_fmt(m['grid_min'])} | {m['argmin_factors'][0]:.3g}, "
        f"{m['argmin_factors'][1]:.3g} | {'yes' if m['centre_is_grid_min'] else 'no'} |"
        for k, m in maps.items()
    )
    last = res.rows[-1]
    md = comp["max_rel_diff_dt_check_after"]
    same_fail = runs["after"]["n_failed"] == runs["after_dt4"]["n_failed"]
    verdict = (
        "below 5 % and the same failures: the tuned gains do not exploit the integration error"
        if md is not None and md < 0.05 and same_fail
        else "NOT negligible: part of the improvement may come from the integration error at dt; check before use"
    )
    grad_s = res.timings.get("grad_median_s")
    n_raw = int(sum(np.size(v) for v in res.raw_init.values()))
    mode_text = (
        f"jax.jacfwd, {n_raw} tangents" if o["mode"] == "forward" else f"reverse, {simulate.remat_text(ts.setup)}"
    )
    # convergence is judged where the optimiser ended; the tuned gains are the best-validation iterate
    fine = maps.get("around the last iterate", maps["around the tuned gains"])
    where = "the last iterate" if "around the last iterate" in maps else "the tuned gains"
    last = res.rows[-1]
    picked = res.rows[res.best_iteration]
    pick_text = (
        ""
        if where == "the tuned gains"
        else f" The tuned gains are validation's pick, iteration {res.best_iteration} (validation loss "
        f"{picked['val_loss']:.5g} against {last['val_loss']:.5g} at the last iterate); their training loss is "
        f"{100 * (picked['loss'] / last['loss'] - 1):.2g} % above the last iterate's: the optimiser's further "
        f"progress on the {ts.options['train']} training samples is not confirmed by the "
        f"{ts.options['validation']} validation samples."
    )
    rt = {m: ch[m]["ratio"] for m in ("rms_e_theta2", "rms_u_theta2", "tv_u_per_s_theta2") if m in ch}
    trade_text = (
        "Tracking against effort and chattering (held-out medians, tuned / paper): "
        f"RMS e_theta2 x{_fmt(rt.get('rms_e_theta2'), 3)}, RMS u2 x{_fmt(rt.get('rms_u_theta2'), 3)}, "
        f"TV(u2) x{_fmt(rt.get('tv_u_per_s_theta2'), 3)}, at the effort and chattering weights "
        f"{o['weights']['effort']:g} and {o['weights']['chattering']:g}."
    )
    ph = comp.get("phases", {})
    phase_rows = "\n".join(
        f"| {k.replace('_', ' ')} | {v['window_s'][0]:g}-{v['window_s'][1]:g} s | {_fmt(v['before_median'])} | "
        f"{_fmt(v['after_median'])} | {_fmt(v['ratio'], 3)} |"
        for k, v in ph.items()
        if isinstance(v, dict)
    )
    phase_text = (
        "Which number measures what: the RMS columns of the table above are over the whole run, "
        f"0-{ts.setup.n_steps * ts.setup.dt:g} s, so they mix the reaching phase (how fast the initial error is "
        "removed) with steady tracking"
        + (
            ", and max_platform_norm, equal for both gain sets, is the initial error. "
            if ch.get("max_platform_norm", {}).get("ratio") == 1.0
            else ". "
        )
        + "Split at sim.steady_start, from the objective's own terms (RMS of the platform error norm [m] and of the "
        f"two angle errors' norm [rad]; medians over the {ph.get('n_both_ok')} held-out samples that survived both "
        "gain sets):\n\n| error | window | paper gains | tuned | ratio |\n|---|---|---|---|---|\n" + phase_rows
        if phase_rows
        else ""
    )
    conv_text = (
        f"Iterates 0 to {conv['last_iteration']} of a budget of {conv['budget']} iterations ({o['iterations']} "
        f"{o['optimizer']['name']}, then up to {o['optimizer']['polish']} L-BFGS"
        + (f", L-BFGS from iteration {conv['lbfgs_from']}" if conv["lbfgs_from"] is not None else "")
        + "; "
        + {
            "patience": "stopped by patience",
            "stalled": "stopped when L-BFGS's line search found no further decrease",
            "budget": "the whole budget",
        }[conv["stopped"]]
        + f", patience {conv['patience']}); "
        f"best validation loss at iteration {conv['best_iteration']} ({conv['best_before_end_by']} before the last). "
        f"Over the last {conv['window']} iterations the training loss changed by "
        f"{100 * conv['train_loss_rel_change_last_window']:.2g} %; the gradient norm went from "
        f"{conv['grad_norm_first']:.3g} to {conv['grad_norm_last']:.3g}. "
        + (
            "The optimiser stopped moving (the loss is flat at the end, or validation stopped improving well "
            "before it). "
            if conv["converged"]
            else "The loss was still falling at the end of the budget. "
        )
        + (
            f"Against the bounds (the gradient at the last iterate in each gain's log coordinate, `run/tune.json` "
            f'"bounds"): {_pinned_text(conv["bounds_last"])} pinned, so the grid minimum at the centre of the '
            "landscape below means nothing there (its points beyond the bounds are not evaluated). Verdict: "
            f"{conv['verdict']}: the optimum of this objective lies beyond the box in those gains; their tuned values "
            "are the bounds, not an optimum found."
            if conv["verdict"].startswith("bound-limited")
            else f"From outside the optimiser, the landscape around {where} (below) has its minimum at the "
            "centre: a local minimum in lam and A (points beyond the parameters' bounds are not evaluated), and no "
            f"gain is pinned at a bound. Verdict: {conv['verdict']}."
            if fine["centre_is_grid_min"] and conv["verdict"] == "converged (interior)"
            else f"From outside the optimiser, the landscape around {where} (below) finds a "
            f"{100 * (1 - fine['grid_min'] / fine['centre_loss']):.2g} % lower training loss at factors "
            f"(f_lam, f_A) = ({fine['argmin_factors'][0]:.3g}, {fine['argmin_factors'][1]:.3g}). Verdict: "
            + ("NOT converged." if not conv["converged"] else "stalled short of the minimum, NOT converged.")
        )
        + pick_text
    )
    brows = "\n".join(
        f"| {lab} | {b['A_modes']:.4g} | {b['lam_modes']:.4g} | {b['predicted']:.6f} | {_fmt(b['measured'], 7)} | "
        f"{_signed(b['error'])} | {b['grid'][2]:.2g} |"
        for lab, b in shift.items()
    )
    bp, bt = shift.get("paper", {}), shift.get("tuned", {})
    bound_text = (
        "Predicted a_B* = 1 + A_modes lam_modes / k_max (k_max the stiffest mode's, "
        f"{bp.get('k_max', float('nan')):.4g} N/m); measured by the growth test (failed, or |q| growing) on a grid "
        "across the prediction, 8 s runs with a 3 s fit window, the paper's scenario otherwise "
        "(`experiments/boundary.py`'s method).\n\n"
        "| gains | A_modes | lam_modes | predicted a_B* | measured | measured - predicted | grid step |\n"
        "|---|---|---|---|---|---|---|\n"
        f"{brows}\n\n"
        + (
            f"The tuned modal gains move the boundary from {bp['measured']:.6f} to {bt['measured']:.6f}, as "
            f"A lam / k predicts ({bp['predicted']:.6f} -> {bt['predicted']:.6f})."
            if bp.get("measured") is not None and bt.get("measured") is not None
            else "One of the grids found no boundary (see the table)."
        )
    )
    text = f"""# Robust gain tuning by gradient through the simulation
{"**QUICK SMOKE RUN (--quick): tiny sizes, not a result.**" if quick else ""}
Rerun: `python experiments/tuning.py{" --quick" if quick else ""}` (config `{os.path.relpath(config_path)}`, copied to
`config.toml`; versions in `versions.json`; the tuning run itself, with `log.csv`, `loss.png`, `tuned.toml`,
`comparison.json` and the held-out sweeps, in `run/`).

## Set-up

Uncertainty: {
        ", ".join(f"{p.target} ~ {p.dist}[{p.args.get('low', '')}, {p.args.get('high', '')}]" for p in ts.train.params)
    } (the controller's model-error factors, widened around the paper's
(0.9, 0.8, 0.7)); nominal plant, paper initial state, AFSMC, RK4, dt = {ts.setup.dt:g} s, t_final =
{ts.setup.n_steps * ts.setup.dt:g} s. {loop_text(ts.train.base)} Tuned: {
        ", ".join(f"{p.name} ({p.share}, bounds [{p.low:g}, {p.high:g}])" for p in ts.space.params)
    }.

Objective (`afsmc_jax/studies/objective.py`): per sample w_platform platform + w_angles angles + w_effort effort +
w_chattering chattering + w_vibration vibration with weights {o["weights"]}, each term divided by its mean at
the paper's gains on the training set (so the start is ~{sum(o["weights"].values()):g}): scales platform
{_fmt(float(sc.platform))} m^2, angles {_fmt(float(sc.angles))} rad^2, vibration {_fmt(float(sc.vibration))} J, effort
{np.array2string(np.asarray(sc.effort), precision=3)} (N m)^2 | N^2, chattering
{np.array2string(np.asarray(sc.chattering), precision=3)} (N m | N)/s. Aggregate: {o["aggregate"]}; a diverged
sample costs {o["penalty"]:g} (1 + (t_final - t_fail)/t_final).

Samples: {o["train"]} training (fixed set, common random numbers: every iteration sees the same samples, so the
objective is deterministic), {o["validation"]} validation (early stopping, patience {o["patience"]}), {o["heldout"]}
held-out; independent seeded streams ({o["seed"]}, {o["seed"] + 1}, {o["seed"] + 2}). Optimiser: {o["optimizer"]}.

Budget: gradient mode {o["mode"]} ({mode_text}), {o["iterations"]} iterations; measured here:
{_fmt(grad_s, 3)} s per gradient after a {_fmt(res.timings["grad_first_s"], 3)} s first call that includes the
compile (the gradient against a forward run of this problem, both modes: `--measure-gradients`, gradients.json).
The horizon, t_final = {ts.setup.n_steps * ts.setup.dt:g} s, holds the reaching phase and steady tracking, weighted
separately: with sim.steady_start = {ts.setup.steady_start:g} s the platform and angle terms are split into a reaching
part (t < {ts.setup.steady_start:g} s; weights platform {o["weights"]["platform"]:g}, angles {o["weights"]["angles"]:g})
and a steady part (t >= {ts.setup.steady_start:g} s; weights platform_steady {o["weights"]["platform_steady"]:g},
angles_steady {o["weights"]["angles_steady"]:g}), each normalised at the paper's gains (at the paper's gains s
decays from the start at ~A / D_22 = {_reaching_rate(ts, init):.3g} 1/s, D_22 the plant's at z0). {
        ideal_in
    }The a_B range crosses the stability boundary a_B* = 1 + A lam /
k_max ({shift.get("paper", {}).get("predicted", float("nan")):.4f} at the paper's gains{
        ideal_note
    }), so failure rates can change. A sample that fails costs the
penalty, which is constant in the gains: the gradient does not see a failure, only the growing deflection of samples
near the boundary (through the vibration term), and the validation loss does, through early stopping.

## Result

Iterations run: {len(res.rows)} (best validation at iteration {res.best_iteration}); training loss
{_fmt(res.rows[0]["loss"])} -> {_fmt(res.rows[res.best_iteration]["loss"])}, validation loss
{_fmt(res.rows[0]["val_loss"])} -> {_fmt(res.rows[res.best_iteration]["val_loss"])}; last gradient norm
{_fmt(last["grad_norm"], 3)}.

| gain | paper | tuned | ratio |
|---|---|---|---|
{gains_rows}

Against the bounds (verdict **{conv["verdict"]}**; a gain is pinned when it is within 1e-3 of a bound in its log-range
and the training loss still falls towards the bound, dL/dlog x < 0 at the upper and > 0 at the lower; the gradient
norm in the optimiser's sigmoid coordinate vanishes there whatever the loss does). The tuned gains:

| gain | low | high | tuned | position in log-range | dL/dlog x | pinned |
|---|---|---|---|---|---|---|
{bounds_rows(conv["bounds_tuned"])}

### Held-out samples ({comp["heldout"]["n"]}, never seen by the optimiser)

Objective {_fmt(comp["objective"]["before"]["loss"])} -> {
        _fmt(comp["objective"]["after"]["loss"])
    }; failure rate (|q| > 1 m)
{100 * fr["before"]:.3g} % -> {100 * fr["after"]:.3g} %, and {runs["before"].get("n_unstable_growing")} ->
{runs["after"].get("n_unstable_growing")} more samples still growing at the end (growth test; excluded from the
medians) (95 % Wilson on the failure rate: before
{[round(100 * x, 2) for x in runs["before"]["failure_rate_wilson95"]]} %, after
{[round(100 * x, 2) for x in runs["after"]["failure_rate_wilson95"]]} %).

| metric (median, surviving) | paper gains | tuned | ratio | tuned: rel. diff dt vs dt/{comp["dt_check_factor"]} |
|---|---|---|---|---|
{change_rows}

{trade_text}

{phase_text}

Simulator check: the held-out comparison rerun at dt/{comp["dt_check_factor"]} changes the tuned gains' medians by
at most
{_fmt(comp["max_rel_diff_dt_check_after"], 2)} (relative) and the failure rate from
{100 * runs["after"]["failure_rate"]:.3g} % to {100 * runs["after_dt4"]["failure_rate"]:.3g} % ({verdict}).
![comparison](run/comparison.png)

## Convergence

{conv_text}

## The a_B boundary at the paper's and at the tuned gains

{bound_text}

## Loss landscape

Training loss on a {len(next(iter(maps.values()))["factors"])}x{len(next(iter(maps.values()))["factors"])} grid of
factors on lam and A (all entries of each scaled together; the width fixed): 0.5-2x around the paper's gains, and
0.8-1.25x around the tuned gains (is the tuned iterate a local minimum of the training loss?):

| centre | loss at centre | grid minimum | argmin (f_lam, f_A) | centre is the grid minimum |
|---|---|---|---|---|
{land}

![landscape](landscape.png) ![loss](run/loss.png)

## Timings (this machine)

{json.dumps(timings, indent=1)}
"""
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write(text)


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

    from afsmc_jax.runtime import provenance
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
    from afsmc_jax.studies.tune.report import controller_table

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
    with open(os.path.join(args.out, "convergence.json"), "w") as fh:
        json.dump({"convergence": conv, "boundary": shift}, fh, indent=2)
    plot_landscape(os.path.join(args.out, "landscape.png"), maps)
    with open(os.path.join(args.out, "landscape.json"), "w") as fh:
        json.dump(maps, fh, indent=2)
    shutil.copyfile(args.config, os.path.join(args.out, "config.toml"))
    with open(os.path.join(args.out, "versions.json"), "w") as fh:
        json.dump({**provenance.versions(), "sets": sets}, fh, indent=2)
    timings = {
        "tune_run_s (optimise + held-out comparison + outputs)": round(t_tune, 1),
        "landscape_s": round(t_land, 1),
        "boundary_s": round(t_bound, 1),
        **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.timings.items()},
    }
    write_report(args.out, ts, res, comp, maps, timings, args.quick, args.config, conv, shift)
    print(f"wrote {args.out}/REPORT.md (tune {t_tune:.0f} s, landscape {t_land:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
