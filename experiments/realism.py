"""Beyond the paper: joint-only actuation, actuator limits, sensor noise and parameter drift -> results/realism/.

Runs the paper's scenario (Section IV) in the idealised setting and with the options of docs/realism.md,
and the parameter-drift demonstration of the adaptive law under persistent disturbance, and writes
``REPORT.md``, figures, ``config.json`` (every run's resolved config) and ``versions.json``.

Run: ``python experiments/realism.py [--out DIR] [--quick]`` (``--quick``: 0.5 s runs, for the tests).
The named settings are :data:`afsmc_jax.realism.SETTINGS` (config overrides, the hook for sweeps / tuning).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def _merge(*overs):
    out: dict = {}
    for o in overs:
        for sec, table in o.items():
            out.setdefault(sec, {}).update(table)
    return out


def _sets(over: dict) -> list[str]:
    return [f"{sec}.{k}={json.dumps(v)}" for sec, table in over.items() for k, v in table.items()]


CASES = {
    "paper (ideal, all 6 actuated)": "paper",
    "joints only": "joints",
    "joints + deflection-rate feedback": "joints_qdot",
    "actuator lag + limits": "actuators",
    "sampled 1 ms + noise + 1-sample delay": "sensors",
    "joints+feedback, actuators, sensors": "realistic",
}

# Persistent disturbance for the drift demonstration: random wind at the platform + measurement noise.
DRIFT_BASE = {
    "disturbance": {"kind": "wind", "force": [0.0, -2000.0], "wind_std": [3000.0, 3000.0], "wind_cutoff": 2.0},
    "sensor": {"noise_z": [1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5], "noise_zdot": [2e-2, 2e-2, 1e-3, 1e-3, 1e-3, 1e-3], "seed": 1},
}
DRIFT = {
    "plain law": {},
    "sigma-modification (sigma = 0.5 /s)": {"controller": {"adaptation": ["sigma"], "sigma": 0.5}},
    "projection (|theta| <= 2000)": {"controller": {"adaptation": ["projection"], "theta_max": 2000.0}},
    "dead zone (|s| < 0.02)": {"controller": {"adaptation": ["deadzone"], "deadzone": 0.02}},
}


def run_case(sets: list[str], t_final: float):
    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.simulate import simulate

    cfg = load_config(None, [f"sim.t_final={t_final}", "sim.save_every=10", *sets])
    setup, sc = build_run(cfg)
    t0 = time.perf_counter()
    sol = simulate(setup, sc)
    sol.z.block_until_ready()
    return cfg, setup, sol, time.perf_counter() - t0


def case_metrics(sol, dt: float, t_after: float) -> dict:
    from afsmc_jax.metrics import summarize
    from afsmc_jax.reference import paper_reference

    m = summarize(sol, dt)
    t = np.asarray(sol.t)
    z = np.asarray(sol.z)
    zd = np.stack([np.asarray(paper_reference(np.float64(x))[0]) for x in t])
    late = t >= t_after
    e = z[late] - zd[late]
    q = np.abs(z[:, 2:])
    return {
        "status": m["status"],
        "rms_e_theta1_late": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "rms_e_theta2_late": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "peak_q": float(q.max()),
        "peak_q_after": float(q[late].max()),
        "residual_q_last1s": float(max(m["max_q_end"].values())),
        "max_platform_err": m["max_platform_norm"],
        "tv_u1_per_s": m["tv_u_per_s"]["theta1"],
        "tv_u2_per_s": m["tv_u_per_s"]["theta2"],
        "hf_frac_u2": m["hf_frac_u"]["theta2"],
        "max_u1": m["max_u"]["theta1"],
        "max_u2": m["max_u"]["theta2"],
        "theta_norm_final": float(np.linalg.norm(np.asarray(sol.final[2]))),
        "theta_abs_max": float(np.abs(np.asarray(sol.theta_k)).max()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/realism")
    ap.add_argument("--quick", action="store_true", help="0.5 s runs (a smoke test)")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from afsmc_jax import realism
    from afsmc_jax.provenance import versions

    t_final = 0.5 if args.quick else 10.0
    t_drift = 0.5 if args.quick else 20.0
    t_after = 0.2 if args.quick else 2.0
    os.makedirs(args.out, exist_ok=True)
    configs, results, trajs, wall = {}, {}, {}, {}
    for label, name in CASES.items():
        cfg, setup, sol, w = run_case(realism.as_sets(name), t_final)
        configs[label], wall[label] = cfg, w
        results[label] = case_metrics(sol, setup.dt, t_after)
        trajs[label] = (np.asarray(sol.t), np.asarray(sol.z), np.asarray(sol.u))
        print(f"{label}: {results[label]['status']}, peak q {results[label]['peak_q']:.3g} m, {w:.1f} s", flush=True)
    drift, dtraj = {}, {}
    for label, over in DRIFT.items():
        sets = _sets(_merge(DRIFT_BASE, over))
        cfg, setup, sol, w = run_case(sets, t_drift)
        configs["drift: " + label], wall["drift: " + label] = cfg, w
        drift[label] = case_metrics(sol, setup.dt, t_after)
        th = np.asarray(sol.theta_k)
        dtraj[label] = (np.asarray(sol.t), np.sqrt(np.sum(th**2, axis=(1, 2))), np.abs(th).max(axis=(1, 2)))
        print(f"drift {label}: |theta| {drift[label]['theta_norm_final']:.4g}, {w:.1f} s", flush=True)

    # figures
    fig, axs = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for label, (t, z, u) in trajs.items():
        zd2 = np.pi / 180 * t
        axs[0].plot(t, z[:, 1] - zd2, label=label, lw=0.8)
        axs[1].plot(t, z[:, 2] * 1e3, lw=0.8)
        axs[2].plot(t, z[:, 4] * 1e3, lw=0.8)
    axs[0].set_ylabel("e_theta2 [rad]")
    axs[0].set_ylim(-0.05, 0.6)
    axs[1].set_ylabel("q11 [mm]")
    axs[2].set_ylabel("q21 [mm]")
    axs[2].set_xlabel("t [s]")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "cases.png"), dpi=120)
    plt.close(fig)
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.5))
    for label, (t, nrm, mx) in dtraj.items():
        axs[0].plot(t, nrm, label=label)
        axs[1].plot(t, mx)
    axs[0].set_ylabel("||theta_k|| (Frobenius)")
    axs[1].set_ylabel("max |theta_k|")
    for a in axs:
        a.set_xlabel("t [s]")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "drift.png"), dpi=120)
    plt.close(fig)

    with open(os.path.join(args.out, "config.json"), "w") as fh:
        json.dump({"cases": CASES, "settings": realism.SETTINGS, "drift_base": DRIFT_BASE, "drift": DRIFT, "configs": configs}, fh, indent=1, default=str)
    with open(os.path.join(args.out, "versions.json"), "w") as fh:
        json.dump(versions(), fh, indent=1)
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump({"cases": results, "drift": drift, "wall_s": wall}, fh, indent=1)

    cols = [("status", "{}"), ("rms_e_theta1_late", "{:.3g}"), ("rms_e_theta2_late", "{:.3g}"), ("peak_q", "{:.3g}"),
            ("peak_q_after", "{:.3g}"), ("residual_q_last1s", "{:.3g}"), ("max_platform_err", "{:.3g}"),
            ("tv_u2_per_s", "{:.3g}"), ("hf_frac_u2", "{:.3g}"), ("max_u1", "{:.3g}")]
    lines = [
        "# Beyond the paper: joint-only actuation, actuators, sensors, parameter drift",
        "",
        f"Generated by `python experiments/realism.py{' --quick' if args.quick else ''}`; t_final = {t_final} s, "
        f"dt = 1 ms, RK4, the paper's scenario (Section IV). Settings: `afsmc_jax.realism.SETTINGS` (config "
        "overrides); every resolved config is in `config.json`, versions in `versions.json`. See docs/realism.md.",
        "",
        f"Units: errors rad, deflections m, u N m; 'late' = t >= {t_after} s; residual = peak |q| over the last 1 s; "
        "tv_u2 = total variation of u2 per second (chattering), hf_frac_u2 = fraction of the power of u2 above 20 Hz.",
        "",
        "| case | " + " | ".join(c for c, _ in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for label, r in results.items():
        lines.append(f"| {label} | " + " | ".join(f.format(r[c]) for c, f in cols) + " |")
    lines += [
        "",
        "![cases](cases.png)",
        "",
        "## Parameter drift of the adaptive law under persistent disturbance",
        "",
        f"Random wind at the platform (mean {DRIFT_BASE['disturbance']['force']} N, std {DRIFT_BASE['disturbance']['wind_std']} N, "
        f"{DRIFT_BASE['disturbance']['wind_cutoff']} Hz) and measurement noise, t_final = {t_drift} s.",
        "",
        "| adaptive law | ||theta_k|| at the end | max |theta_k| | rms e_theta2 (late) | tv_u2 per s |",
        "|---|---|---|---|---|",
    ]
    for label, r in drift.items():
        lines.append(f"| {label} | {r['theta_norm_final']:.4g} | {r['theta_abs_max']:.4g} | {r['rms_e_theta2_late']:.3g} | {r['tv_u2_per_s']:.3g} |")
    lines += ["", "![drift](drift.png)", ""]
    with open(os.path.join(args.out, "REPORT.md"), "w") as fh:
        fh.write("\n".join(lines))
    print(f"wrote {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
