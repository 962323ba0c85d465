"""``afsmc reproduce``: the paper's simulation (Section IV, Figs. 1-8) and SMC-sign beside it.

Writes into ``results/paper/`` (or ``--out``): ``fig1_theta2.png`` ... ``fig8_s2.png`` for the AFSMC,
``compare_fig1_theta2.png`` ... with SMC-sign (eq. 4) beside the AFSMC, ``metrics.json``, ``config.json``
(the resolved configs of every run), ``versions.json`` and ``REPORT.md``. All runs use the paper's scenario
(parameters, initial state, z_d, lam = 100, A = 5e4, estimates 0.9 D, 0.8 C, 0.7 B, 10 s) with RK4 at 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from afsmc_jax.runtime.fileio import OutputError, check_out, owned, publish_dir, staging_dir

KINDS = ("afsmc", "smc", "smc_sat", "fsmc")
LABELS = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (boundary layer)", "fsmc": "fixed fuzzy SMC"}
DEFAULT_OUT = "results/paper"
MARGIN = 0.5  # [s] the steady window starts this long after the last axis reached its boundary layer
COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")
CHATTER_CUTOFF_HZ = 20.0

FIGS = [
    ("fig1_theta2", "Fig. 1: tracking of theta2", "theta2 [rad]"),
    ("fig2_theta2_error", "Fig. 2: tracking error of theta2", "e_theta2 = theta2 - theta2_d [rad]"),
    ("fig3_platform", "Fig. 3: trajectory of the work platform", "y [m]"),
    ("fig4_platform_x_error", "Fig. 4: platform error in X", "x - x_d [m]"),
    ("fig5_q11", "Fig. 5: deflection q11", "q11 [m]"),
    ("fig6_u2", "Fig. 6: control input u2", "u2 [N m]"),
    ("fig7_k2", "Fig. 7: fuzzy / switching gain k2", "k2 [N m]"),
    ("fig8_s2", "Fig. 8: sliding variable s2", "s2 [rad/s]"),
]


def run_all(kinds=KINDS):
    """Every controller twice: the whole run, recorded at every step (the figures), then the metrics only over the
    steady window, which starts after the reaching phase measured in the first pass (:func:`steady_window`)."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import dataclasses

    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.metrics import metric_arrays, summarize
    from afsmc_jax.core.simulate import simulate

    runs = {}
    for kind in kinds:
        cfg = load_config(None, [f"controller.kind={kind}", "sim.save_every=1"])
        setup, sc = build_run(cfg)
        t0 = time.perf_counter()
        sol = simulate(setup, sc)
        sol.status.block_until_ready()
        wall = time.perf_counter() - t0
        traj = {k: np.asarray(getattr(sol, k)) for k in ("t", "z", "zdot", "u", "s", "k", "theta_k", "platform")}
        t_reach = metric_arrays(sol.metrics, setup.dt)["t_reach"]
        runs[kind] = dict(cfg=cfg, setup=setup, sc=sc, traj=traj, whole=summarize(sol, setup.dt), t_reach=t_reach)
        runs[kind]["wall"] = wall
    t_from = steady_window({k: r["t_reach"] for k, r in runs.items()})
    for kind, r in runs.items():
        setup = dataclasses.replace(r["setup"], save_every=0, transient=t_from)
        sol = simulate(setup, r["sc"])
        m = summarize(sol, setup.dt, setup.transient)
        m["window_start_s"] = t_from
        m["t_reach_s"] = {c: (float(x) if np.isfinite(x) else None) for c, x in zip(COORDS, r["t_reach"], strict=True)}
        m["wall_time_s"] = r["wall"]
        r["cfg"] = {**r["cfg"], "sim": {**r["cfg"]["sim"], "transient": t_from}}
        r["metrics"] = m
        print(
            f"  {LABELS[kind]:<22} status={m['status']}  rms e_theta2={m['rms_e']['theta2']:.3e} rad  "
            f"TV(u2)={m['tv_u_per_s']['theta2']:.3e} N m/s  ({r['wall']:.1f} s)",
            flush=True,
        )
    for kind, r in runs.items():
        r["caveat"] = sampled_noisy(kind, t_from)
    return runs


def sampled_noisy(kind: str, t_from: float) -> dict:
    """The same steady window of the paper's scenario with the controller sampled at 1 kHz (zero-order hold) and the
    sensor noise of the realism setting "sensors" (core/realism.py): whether "chattering removed" survives what a
    real loop adds. {"hf_frac_u2", "rms_e_theta2", "status", "sets"}."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import json as _json

    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.metrics import summarize
    from afsmc_jax.core.realism import SETTINGS
    from afsmc_jax.core.simulate import simulate

    sen = SETTINGS["sensors"]["sensor"]
    sets = [
        f"controller.kind={kind}",
        "sim.control_period=0.001",
        f"sensor.noise_z={_json.dumps(sen['noise_z'])}",
        f"sensor.noise_zdot={_json.dumps(sen['noise_zdot'])}",
        f"sim.transient={t_from}",
    ]
    setup, sc = build_run(load_config(None, sets))
    m = summarize(simulate(setup, sc), setup.dt, setup.transient)
    return {
        "hf_frac_u2": m["hf_frac_u"]["theta2"],
        "rms_e_theta2": m["rms_e"]["theta2"],
        "status": m["status"],
        "sets": sets,
    }


def steady_window(t_reach: dict, margin: float = MARGIN, step: float = 0.5) -> float:
    """Start [s] of the steady window shared by every controller: the latest time any axis of any controller
    entered its boundary layer for good (|s_i| <= reach_tol to the end), plus ``margin``, rounded up to ``step``.
    An axis that never reached the layer is not steady anywhere: that is an error, not a window."""
    latest = max(float(np.max(np.asarray(v))) for v in t_reach.values())
    if not np.isfinite(latest):
        never = [k for k, v in t_reach.items() if not np.all(np.isfinite(np.asarray(v)))]
        raise RuntimeError(f"no steady window: {never} never entered the boundary layer for good")
    return float(np.ceil((latest + margin) / step) * step)


def desired(traj):
    t = traj["t"]
    th2d = np.pi * t / 180
    th1d = np.full_like(t, 2 * np.pi / 3)
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.core.params import BoomParams

    p = BoomParams()
    xd = p.l1 * np.cos(th1d) + p.l2 * np.cos(th2d)
    yd = p.l1 * np.sin(th1d) + p.l2 * np.sin(th2d)
    return th2d, xd, yd


def _series(traj, name):
    t = traj["t"]
    th2d, xd, yd = desired(traj)
    z = traj["z"]
    return {
        "fig1_theta2": (t, z[:, 1], th2d),
        "fig2_theta2_error": (t, z[:, 1] - th2d, None),
        "fig3_platform": (traj["platform"][:, 0], traj["platform"][:, 1], (xd, yd)),
        "fig4_platform_x_error": (t, traj["platform"][:, 0] - xd, None),
        "fig5_q11": (t, z[:, 2], None),
        "fig6_u2": (t, traj["u"][:, 1], None),
        "fig7_k2": (t, traj["k"][:, 1], None),
        "fig8_s2": (t, traj["s"][:, 1], None),
    }[name]


def _plot_one(ax, traj, name, label, color, t_from=None):
    x, y, ref = _series(traj, name)
    sel = slice(None) if t_from is None else traj["t"] >= t_from
    ax.plot(x[sel], y[sel], color=color, lw=0.7, label=label)
    if ref is not None:
        if isinstance(ref, tuple):
            ax.plot(ref[0][sel], ref[1][sel], "k--", lw=0.9, label="desired")
        else:
            ax.plot(x[sel], ref[sel], "k--", lw=0.9, label="desired")


def make_figures(runs, out):
    # deferred: an optional or heavy dependency, loaded on use
    import matplotlib

    matplotlib.use("Agg")
    # deferred: an optional or heavy dependency, loaded on use
    import matplotlib.pyplot as plt

    for name, title, ylabel in FIGS:
        xlabel = "x [m]" if name == "fig3_platform" else "t [s]"
        fig, ax = plt.subplots(figsize=(6, 3.6))
        _plot_one(ax, runs["afsmc"]["traj"], name, "AFSMC", "C0")
        ax.set(title=title + " (AFSMC)", xlabel=xlabel, ylabel=ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out, f"{name}.png"), dpi=110)
        plt.close(fig)

        # Top row: the whole run; bottom row: after the reaching phase, where chattering shows.
        fig, axes = plt.subplots(2, 2, figsize=(11, 6.4))
        for col, (kind, color) in enumerate(zip(("afsmc", "smc"), ("C0", "C3"), strict=True)):
            for row, t_from in enumerate((None, runs[kind]["metrics"]["window_start_s"])):
                ax = axes[row, col]
                _plot_one(ax, runs[kind]["traj"], name, LABELS[kind], color, t_from)
                span = "" if t_from is None else f", t >= {t_from:g} s"
                ax.set(title=f"{title.split(': ')[1]} - {LABELS[kind]}{span}", xlabel=xlabel, ylabel=ylabel)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=8)
        for row in range(2):  # same y-range for both controllers
            lo = min(a.get_ylim()[0] for a in axes[row])
            hi = max(a.get_ylim()[1] for a in axes[row])
            for a in axes[row]:
                a.set_ylim(lo, hi)
        fig.tight_layout()
        fig.savefig(os.path.join(out, f"compare_{name}.png"), dpi=110)
        plt.close(fig)


def _fmt(x):
    return "n/a" if x is None else f"{x:.3g}"


def _rk4_limit_s() -> float:
    """The linearised RK4 step limit of the paper's loop at its start [s] (core/stability)."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.stability import stable_dt_estimate

    return float(stable_dt_estimate(*build_run(load_config(None))))


def write_report(runs, out):
    """REPORT.md of the paper's runs; the numbers its sentences derive are recorded in quoted.json beside it."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.runtime.quoted import Quoted

    q = Quoted()
    dt_limit = _rk4_limit_s()
    rows = []
    for kind, r in runs.items():
        m = r["metrics"]
        rows.append(
            f"| {LABELS[kind]} | {m['status']} | {_fmt(m['rms_e']['theta1'])} | {_fmt(m['rms_e']['theta2'])} | "
            f"{_fmt(m['max_e']['theta2'])} | {_fmt(m['rms_platform_x'])} | {_fmt(m['rms_platform_y'])} | "
            f"{_fmt(m['rms_platform_norm'])} | {_fmt(m['max_platform_norm'])} | "
            f"{_fmt(m['max_q']['q11'])} | {_fmt(m['residual_q']['q11'])} | {_fmt(m['rms_u']['theta2'])} | "
            f"{_fmt(m['tv_u_per_s']['theta2'])} | {_fmt(m['hf_frac_u']['theta2'])} |"
        )
    a, s, b = runs["afsmc"]["metrics"], runs["smc"]["metrics"], runs["smc_sat"]["metrics"]
    t_win = a["window_start_s"]
    t_last = max(float(np.max(r["t_reach"])) for r in runs.values())
    traj = runs["afsmc"]["traj"]
    t = traj["t"]
    th2d, _, _ = desired(traj)
    e2 = traj["z"][:, 1] - th2d
    e2_end = e2[-1]
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.core.params import BoomParams

    p = BoomParams()
    e2_pred = 0.3 * (p.m2 / 2 + p.m) * p.g * p.l2 * np.cos(th2d[-1]) / (5e4 * 100)
    k2 = traj["k"][:, 1]
    q11 = traj["z"][:, 2]
    whole = runs["afsmc"]["whole"]  # in-scan reductions over every step of the whole run
    peak = whole["max_q"]["q11"]
    above = np.nonzero(np.abs(q11) > 0.05 * peak)[0]
    t_settle_q = t[above[-1]] if above.size else 0.0
    s2 = traj["s"][:, 1]
    s2_rms_late = float(np.sqrt(np.mean(s2[t >= 2.0] ** 2)))
    text = (
        f"""# Reproduction of the paper's simulation (Hu et al., Section IV, Figs. 1-8)

Rerun: `afsmc reproduce` (code: `afsmc_jax/app/reproduce.py`; resolved configs in `config.json`, versions in
`versions.json`). Paper scenario: m1 = 650 kg, m2 = 550 kg, m = 150 kg, l1 = 7.5 m, l2 = 8.5 m, EI1 = 6e8, EI2 = 5e8 N m^2,
theta(0) = (2 pi/3, 0.52) rad, `z_d = [2 pi/3, pi t/180, 0, 0, 0, 0]`, lam = 100, A = 5e4, estimates 0.9 D, 0.8 C,
0.7 B, five Gaussian sets (`centres 0, +-pi/12, +-pi/6; width pi/24`); plant and controller model "consistent"
(the paper's D and B, Christoffel C); RK4, dt = 1 ms (linearised RK4 limit {q("rk4_limit_ms", 1e3 * dt_limit, ".3g")} ms), 10 s, float64.
Sign convention e = z - z_d (the paper's figures use z_d - z, so error curves are mirrored).

## Metrics over the steady window t >= {t_win:g} s

The window starts {MARGIN:g} s after the last axis of any controller entered its boundary layer for good
(|s_i| <= 0.5 to the end; latest: {t_last:.3g} s), rounded up to 0.5 s, so it holds tracking, not reaching. Every
number is an in-scan reduction over every step of the window (peaks included). The chattering index is the
fraction of the power of u2 - mean(u2) above {CHATTER_CUTOFF_HZ:g} Hz, from a 2nd-order Butterworth high-pass run in
the scan (`core/metrics.py`; tested on signals of known spectrum). Platform errors are of the tip position (x, y)
and its Euclidean norm.

| controller | status | RMS e_theta1 [rad] | RMS e_theta2 [rad] | max e_theta2 [rad] | RMS platform x err [m] | RMS platform y err [m] | RMS platform err norm [m] | max platform err norm [m] | max q11 [m] | final q11 [m] | RMS u2 [N m] | TV(u2) [N m/s] | u2 power > {CHATTER_CUTOFF_HZ:g} Hz |
|---|---|---|---|---|---|---|---|---|---|---|---|---|---|
"""  # noqa: E501 (markdown: table rows and prose lines as written)
        + "\n".join(rows)
        + f"""

(max q11 is over t >= {t_win:g} s; over the whole run the AFSMC's peak |q11| is {peak:.3g} m, reached
at t = {q("t_peak_q11_s", t[np.argmax(np.abs(q11))], ".3g")} s.)

## What the figures show, against what the paper claims

* **Tracking (Figs. 1-4).** theta2 starts 0.52 rad above z_d and reaches it within about
  {
            q("t_e_theta2_below_0.01_s", t[np.argmax(np.abs(e2) < 0.01)], ".2g")
        } s (|e_theta2| < 0.01 rad). After that the AFSMC tracks with a small error that
  does not vanish in 10 s: e_theta2(10 s) = {
            q("e_theta2_end_rad", e2_end, ".3g")
        } rad. This is the uncompensated 30 % of gravity,
  (1 - a_B) B_2 / (A lam) = {
            q("e_theta2_predicted_rad", e2_pred, ".3g")
        } rad, which the adaptive gain k removes only slowly because its update
  rate is gamma s xi and s = lam e is ~ {
            q("s2_end_rad_per_s", 100 * abs(e2_end), ".2g")
        } rad/s near steady state. The paper says the errors are
  "very small"; that holds at the level of ~1e-3 rad (the platform error is {a["rms_platform_x"]:.2g} m RMS in x,
  {a["rms_platform_y"]:.2g} m in y, {a["rms_platform_norm"]:.2g} m as a norm over the steady window),
  not asymptotically within the simulated 10 s.
* **Vibration (Fig. 5).** q11 is excited by the {
            q("reaching_torque_A_s2_0", 5e4 * s2[0], ".2g")
        } N m reaching torque (A s_2(0) with s_2(0) =
  {q("s2_0", s2[0], ".3g")}) to {peak:.2g} m and stays below 5 % of that after t = {
            q("t_q11_settled_s", t_settle_q, ".2g")
        } s, ending at {q("q11_end_m", abs(q11[-1]), ".2g")} m, a small steady value, as the paper
  describes ("converges to a small steady state value with a transient").
* **Control and gain (Figs. 6-8).** u2 is dominated by -A s at the start ({
            q("peak_u2_whole_run", whole["max_u"]["theta2"], ".3g")
        } N m
  peak). k2 moves from 0 to {
            q("k2_extreme", k2[np.argmax(np.abs(k2))], ".3g")
        } N m during the reaching phase and then drifts slowly
  (k2(10 s) = {q("k2_end", k2[-1], ".3g")} N m), so the fuzzy term is small next to A s here. s2 falls from {
            q("s2_0", s2[0], ".3g")
        } to ~0 in the
  reaching phase and stays near zero (RMS {q("s2_rms_after_2s", s2_rms_late, ".2g")} rad/s for t >= 2 s), as in Fig. 8.
* **Chattering (compare_*.png).** SMC with sign switching (K = 2.5e4, see docs/model.md) drives u2 with a
  total variation of {s["tv_u_per_s"]["theta2"]:.3g} N m/s against {a["tv_u_per_s"]["theta2"]:.3g} N m/s for the AFSMC
  ({
            q(
                "tv_u2_ratio_smc_sign_to_afsmc",
                s["tv_u_per_s"]["theta2"] / max(a["tv_u_per_s"]["theta2"], 1e-300),
                ".3g",
            )
        }x), and puts
  {100 * s["hf_frac_u"]["theta2"]:.3g} % of u2's power above {CHATTER_CUTOFF_HZ:g} Hz against
  {
            100
            * a["hf_frac_u"][
                "theta2"
            ]:.4g} % (over the steady window). That is the chattering the paper set out to remove; the AFSMC's u is
  smooth. The boundary-layer SMC and the fixed fuzzy SMC are smooth too.

## What the paper's claims become

* **"lim z = z_d" (asymptotic tracking).** Not in these runs: the AFSMC holds a steady offset,
  e_theta2(10 s) = {
            q("e_theta2_end_rad", e2_end, ".3g")
        } rad, which matches the uncompensated gravity (1 - a_B) B_2 / (A lam) =
  {
            q("e_theta2_predicted_rad", e2_pred, ".3g")
        } rad. The proof's step (13) assumes |Delta f_i - theta_kid^T xi(s_i)| <= eps_i <= eta_i |s_i| with
  0 < eta_i < 1, i.e. that the fuzzy approximation error vanishes with s. The gravity error Delta f_2 = (a_B - 1)
  B_2 (about {
            q("gravity_error_N_m", abs(e2_pred) * 5e4 * 100, ".3g")
        } N m here) does not vanish as s -> 0, and the fuzzy term cannot cancel it
  near s = 0 at gamma = 1 (k2(10 s) = {
            q("k2_end", k2[-1], ".3g")
        } N m), so (13) cannot hold in a neighbourhood of s = 0, and the
  argument gives only convergence of s to a set of size ~|Delta f_2| / A around 0: e_theta2 -> offset, as measured.
* **"Chattering removed".** True of the AFSMC (u2 power above {CHATTER_CUTOFF_HZ:g} Hz {_fmt(a["hf_frac_u"]["theta2"])}
  against SMC-sign's {_fmt(s["hf_frac_u"]["theta2"])}), but a boundary-layer SMC, with no fuzzy system and no
  adaptation, achieves the same ({_fmt(b["hf_frac_u"]["theta2"])}) with better tracking: RMS e_theta2 over the
  steady window {_fmt(b["rms_e"]["theta2"])} rad against the AFSMC's {_fmt(a["rms_e"]["theta2"])} rad
  ({
            q("rms_e_theta2_ratio_afsmc_to_smc_sat", a["rms_e"]["theta2"] / b["rms_e"]["theta2"], ".2g")
        }x smaller), platform error norm {_fmt(b["rms_platform_norm"])} m
  against {_fmt(a["rms_platform_norm"])} m. At the paper's gains the fuzzy term is a small part of u (ablations:
  `results/ablations/REPORT.md`, gamma = 0 gives the same tracking), so the smoothness comes from replacing
  K sgn(s) by a continuous law, not from the fuzzy adaptation. And only in the ideal loop of the paper's Simulink
  model: with the controller sampled at 1 kHz and the sensor noise of the realism setting "sensors" (same window,
  `caveat.json`), the u2 power above {CHATTER_CUTOFF_HZ:g} Hz is {
            ", ".join(f"{LABELS[k]} {_fmt(r['caveat']['hf_frac_u2'])}" for k, r in runs.items())
        } (results/ablations/REPORT.md, section 2, traces the noise's path through each term of the law).

## Differences from the paper's set-up

* The paper's printed C violates its own Property 2 (docs/model.md); the runs here use the consistent C. Choose
  `--set plant.model=paper --set controller.model=paper` in `afsmc simulate` for the printed model.
* The paper gives no initial deflections; they are zero here. It does not say how Simulink integrated; here RK4
  at 1 ms, checked against dt/10 in the tests.
"""  # noqa: E501 (markdown: table rows and prose lines as written)
    )
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write(text)
    q.write(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="afsmc reproduce", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out",
        default=DEFAULT_OUT,
        help=f"output directory (default: {DEFAULT_OUT}; only with the default is results/REPORT.md reassembled)",
    )
    args = ap.parse_args(argv)
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    print(f"afsmc reproduce: 4 controllers x 10 s of the paper's scenario -> {args.out}", flush=True)
    runs = run_all()
    with staging_dir(out) as tmp:
        make_figures(runs, tmp)
        write_report(runs, tmp)
        with open(os.path.join(tmp, "metrics.json"), "w") as fh:
            json.dump({k: r["metrics"] for k, r in runs.items()}, fh, indent=2)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump({k: r["cfg"] for k, r in runs.items()}, fh, indent=2)
        with open(os.path.join(tmp, "caveat.json"), "w") as fh:
            json.dump({k: r["caveat"] for k, r in runs.items()}, fh, indent=2)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=2)
        publish_dir(tmp, out, command="afsmc reproduce")  # its own stale outputs go, nothing else
    print(f"wrote {len(owned(out))} files to {args.out}")
    if out == os.path.abspath(DEFAULT_OUT):  # the top-level report only beside the default output, in results/
        # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
        from afsmc_jax.app import report

        print(f"wrote {report.write(os.path.dirname(out), allow_mixed=True)}")  # one section updated
    return 0


if __name__ == "__main__":
    sys.exit(main())
