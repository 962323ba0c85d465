"""Beyond the paper: joint-only actuation, actuator limits, sensor noise and parameter drift -> results/realism/.

Runs the paper's scenario (Section IV) in the idealised setting and with the options of docs/realism.md, an
ablation of the combined setting (one option removed at a time), the parameter-drift demonstration of the
adaptive law under persistent disturbance, and the robustness sweep over the paper's widened model error with
the idealised and the joint-only realistic setting (``sweep.run_sweep``, configs/sweeps/realism_*.toml, common
random numbers), and writes ``REPORT.md``, figures, ``config.json`` (every run's resolved config),
``results.json``, ``versions.json`` and the two sweeps' outputs (``sweep_paper/``, ``sweep_joints/``).

Run: ``python experiments/realism.py [--out DIR] [--quick]`` (``--quick``: short runs and 8-sample sweeps,
a smoke test). About 5 min on 2 CPU cores.
The named settings are :data:`afsmc_jax.core.realism.SETTINGS` (config overrides, the hook for sweeps / tuning).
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
    "the same with a 1 ms actuator lag": "realistic_1ms",
}

# Ablation of the combined setting ("realistic"): one option removed (or changed) at a time. Each group is one
# compiled batch (its static options); the variants change leaves (values) only. A lag of 1 ms stands in for
# "no lag" (the lag actuator needs tau >= dt), u_max = inf for "no torque limit".
ABLATION = [
    # (group label, config overrides on top of "realistic", [(variant label, {leaf: value})])
    (
        "all options (joints + K_qd, 10 ms lag + u_max, sampled 1 ms + noise + delay 1)",
        {},
        [
            ("all options", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
            ("K_qd = 30", {"control.qdot_gain": 30.0}),
            ("K_qd = 100", {"control.qdot_gain": 100.0}),
            ("no noise", {"sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0}),
            ("no torque limit", {"actuator.u_max": float("inf")}),
            ("lag 1 ms", {"actuator.tau": 1e-3}),
            ("lag 2 ms", {"actuator.tau": 2e-3}),
            ("lag 5 ms", {"actuator.tau": 5e-3}),
            ("lag 1 ms, K_qd = 0", {"actuator.tau": 1e-3, "control.qdot_gain": 0.0}),
        ],
    ),
    (
        "no delay (sampled 1 ms + noise)",
        {"sensor": {"delay": 0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "continuous controller (no sampling, no delay; noise)",
        {"sim": {"control_period": 0.0}, "sensor": {"delay": 0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "ideal actuator (sampled 1 ms + noise + delay 1)",
        {"actuator": {"kind": "ideal", "u_max": 0.0, "tau": 0.0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "all six axes actuated (10 ms lag + u_max, sensors)",
        {"controller": {"actuated": "all", "qdot_feedback": 0.0}},
        [
            ("all actuated", {}),
        ],
    ),
]

# Persistent disturbance for the drift demonstration: random wind at the platform + measurement noise.
DRIFT_BASE = {
    "disturbance": {"kind": "wind", "force": [0.0, -2000.0], "wind_std": [3000.0, 3000.0], "wind_cutoff": 2.0},
    "sensor": {
        "noise_z": [1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5],
        "noise_zdot": [2e-2, 2e-2, 1e-3, 1e-3, 1e-3, 1e-3],
        "seed": 1,
    },
    # one compiled batch: every modification switched on, each variant sets its values (neutral = off)
    "controller": {"adaptation": ["sigma", "deadzone", "projection"], "theta_max": 1e30},
}
# (label, adaptation gain gamma, {leaf: value}); neutral values (sigma 0, no bound, no dead zone) = the plain law
DRIFT = [
    ("gamma = 1 (paper), plain law", 1.0, {}),
    ("gamma = 1, sigma = 0.05 /s", 1.0, {"control.sigma": 0.05}),
    ("gamma = 1, sigma = 0.5 /s", 1.0, {"control.sigma": 0.5}),
    ("gamma = 1, projection |theta| <= 10", 1.0, {"control.theta_max": 10.0}),
    ("gamma = 1, dead zone |s| < 1", 1.0, {"control.deadzone": 1.0}),
    ("gamma = 1e4, plain law", 1e4, {}),
    ("gamma = 1e4, sigma = 0.05 /s", 1e4, {"control.sigma": 0.05}),
    ("gamma = 1e4, sigma = 0.5 /s", 1e4, {"control.sigma": 0.5}),
    ("gamma = 1e4, projection |theta| <= 5e4", 1e4, {"control.theta_max": 5e4}),
    ("gamma = 1e4, dead zone |s| < 0.2", 1e4, {"control.deadzone": 0.2}),
    (
        "gamma = 1, no wind, no noise (the paper's scenario)",
        1.0,
        {"disturbance.force": 0.0, "disturbance.wind_std": 0.0, "sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0},
    ),
    (
        "gamma = 1e4, no wind, no noise",
        1e4,
        {"disturbance.force": 0.0, "disturbance.wind_std": 0.0, "sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0},
    ),
    ("gamma = 1, noise only (no wind)", 1.0, {"disturbance.force": 0.0, "disturbance.wind_std": 0.0}),
    ("gamma = 1e4, noise only (no wind)", 1e4, {"disturbance.force": 0.0, "disturbance.wind_std": 0.0}),
]
SWEEPS = {
    "paper (ideal, all 6 actuated)": "realism_paper_uncertainty",
    "joints + limits + sensors (realistic_1ms)": "realism_joints_uncertainty",
}


def _set_leaves(r, changes: dict):
    """Realism r with leaves replaced: {"section.field": value} (broadcast to the leaf's shape and dtype)."""
    import dataclasses

    import jax.numpy as jnp

    for path, v in changes.items():
        sec, key = path.split(".")
        sub = getattr(r, sec)
        old = jnp.asarray(getattr(sub, key))
        r = dataclasses.replace(
            r, **{sec: dataclasses.replace(sub, **{key: jnp.broadcast_to(jnp.asarray(v, old.dtype), old.shape)})}
        )
    return r


def run_batch(sets: list[str], variants: list, t_final: float, save_every: int = 10, transient: float = 3.0):
    """One compiled batch of the config ``sets``: variant j = (label, {leaf: value}) or (label, gamma, {leaf: value}).
    Returns (cfg, setup, batched Scenario, Solution with the batch first, wall seconds)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.batch import simulate_batch

    cfg = load_config(
        None, [f"sim.t_final={t_final}", f"sim.save_every={save_every}", f"sim.transient={transient}", *sets]
    )
    setup, sc = build_run(cfg)
    scs = []
    for v in variants:
        changes, gamma = (v[2], v[1]) if len(v) == 3 else (v[1], None)
        one = sc._replace(realism=_set_leaves(sc.realism, changes))
        if gamma is not None:
            one = one._replace(gains=dataclasses.replace(one.gains, gamma=jnp.full_like(one.gains.gamma, gamma)))
        scs.append(one)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scs)
    t0 = time.perf_counter()
    sol = simulate_batch(setup, batch)
    sol.z.block_until_ready()
    return cfg, setup, batch, sol, time.perf_counter() - t0


def batch_metrics(setup, batch, sol, j: int) -> dict:
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import STATUS_NAMES

    m = metric_arrays(sol.metrics, setup.dt, setup.transient)
    u_max = np.asarray(batch.realism.actuator.u_max)[j]
    u = np.abs(np.asarray(sol.u)[j])
    t = np.asarray(sol.t)[j]
    late = t >= setup.transient
    sat = [float(np.mean(u[late, i] >= 0.999 * u_max[i])) if np.isfinite(u_max[i]) else 0.0 for i in (0, 1)]
    out = {
        "status": STATUS_NAMES[int(np.asarray(sol.status)[j])],
        "rms_e_theta1_late": float(m["rms_e"][j, 0]),
        "rms_e_theta2_late": float(m["rms_e"][j, 1]),
        "peak_q_late": float(np.max(m["max_q"][j])),
        "residual_q_last1s": float(np.max(m["max_q_end"][j])),
        "max_u1_late": float(m["max_u"][j, 0]),
        "max_u2_late": float(m["max_u"][j, 1]),
        "sat_frac_u2": sat[1],
        "tv_u2_per_s": float(m["tv_u_per_s"][j, 1]),
        "rms_platform_late": float(m["rms_platform_norm"][j]),
    }
    z = np.asarray(sol.z)[j]
    if late.sum() > 16 and out["status"] == "ok":  # dominant frequency of q11 over the late window
        dt_s = float(t[1] - t[0])
        q = z[late, 2] - z[late, 2].mean()
        P = np.abs(np.fft.rfft(q * np.hanning(q.size))) ** 2
        out["f_q11_Hz"] = float(np.fft.rfftfreq(q.size, dt_s)[1 + np.argmax(P[1:])])
    return out


def run_case(sets: list[str], t_final: float):
    import dataclasses

    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.simulate import simulate

    # every step recorded: the first beam mode (~75-83 Hz) is drawn without aliasing (1 kHz samples)
    cfg = load_config(None, [f"sim.t_final={t_final}", "sim.save_every=1", *sets])
    setup, sc = build_run(cfg)
    t0 = time.perf_counter()
    sol = simulate(setup, sc)
    sol.z.block_until_ready()
    wall = time.perf_counter() - t0
    # the whole-run peaks from the scan's own maxima (every step), in a metrics-only pass without the transient
    whole = simulate(dataclasses.replace(setup, save_every=0, transient=0.0), sc)
    return cfg, setup, (sol, whole), wall


FINE = 4  # each case is rerun at dt / FINE (metrics only): a result that holds only at dt = 1 ms is flagged


def fine_check(sets: list[str], t_final: float, dt0: float, t_after: float) -> dict:
    """Status, time of failure and late RMS errors of the case at dt / FINE (from its config with only sim.dt
    changed: the control period, the delay in samples and every other option as they were; metrics only): the
    integration error's part in the 1 ms result."""
    import dataclasses

    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core.metrics import summarize
    from afsmc_jax.core.simulate import simulate

    dt = dt0 / FINE
    setup, sc = build_run(load_config(None, [f"sim.t_final={t_final}", *sets, f"sim.dt={dt}"]))
    m = summarize(simulate(dataclasses.replace(setup, save_every=0), sc), dt, t_after)
    return {
        "dt": dt,
        "status": m["status"],
        "t_fail": m["t_fail"],
        "rms_e_theta1_late": m["rms_e"]["theta1"],
        "rms_e_theta2_late": m["rms_e"]["theta2"],
    }


def fine_batch(sets: list[str], variants: list, t_final: float, dt0: float, t_after: float) -> list[dict]:
    """The ablation batch of ``sets`` rerun at dt / FINE (metrics only): per variant, its status, time of failure and
    late RMS e_theta2."""
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import STATUS_NAMES

    fine = [*sets, f"sim.dt={dt0 / FINE}"]
    _, setup, _, sol, _ = run_batch(fine, variants, t_final, save_every=100, transient=t_after)
    m = metric_arrays(sol.metrics, setup.dt, setup.transient)
    st, tf = np.asarray(sol.status), np.asarray(sol.t_fail, np.float64)
    return [
        {
            "status": STATUS_NAMES[int(st[j])],
            "t_fail": float(tf[j]) if np.isfinite(tf[j]) else None,
            "rms_e_theta2_late": float(m["rms_e"][j, 1]),
        }
        for j in range(len(variants))
    ]


def sweep_fine_words(sweeps: dict) -> str:
    """The sentence on each sweep's dt / FINE rerun of its first samples, from the data."""
    parts = []
    for label, v in sweeps.items():
        f = v.get("fine") if isinstance(v, dict) else None
        if not f:
            continue
        lo, hi = f["lost_fraction_wilson95"] or (float("nan"), float("nan"))
        parts.append(
            f"{label}: of its first {f['n']} samples, {f['ok_at_dt_failed_fine']} of the {f['ok_at_dt']} ok at "
            f"dt = 1 ms fail at dt = {f['dt'] * 1e3:g} ms ({100 * lo:.3g}-{100 * hi:.3g} %, Wilson 95 %), "
            f"{f['failed_at_dt_ok_fine']} failed at 1 ms hold there"
        )
    if not parts:
        return ""
    return (
        f"**At a finer step** (the first samples of each sweep rerun at dt / {FINE}, the same draws, every other "
        "setting as it was; `sweep_*_fine/`): " + "; ".join(parts) + ". Where samples ok at 1 ms fail at the finer "
        "step, the sweep's failure rate at 1 ms understates the loop's."
    )


def fine_words(results: dict) -> str:
    """The sentence on the dt / FINE reruns: which cases change status, from the data."""
    changed = [k for k, r in results.items() if "fine" in r and r["fine"]["status"] != r["status"]]
    if not changed:
        return (
            f"Every row has the same status at dt / {FINE} as at dt = 1 ms (columns 'at dt/{FINE}'): no status "
            "of this table rests on the integration error."
        )
    parts = []
    for k in changed:
        f = results[k]["fine"]
        when = f" at t = {f['t_fail']:.3g} s" if f["t_fail"] is not None else ""
        parts.append(f"{k} ({results[k]['status']} at 1 ms, {f['status']}{when} at dt/{FINE})")
    return (
        f"Changed status at dt / {FINE}: " + "; ".join(parts) + ". Such a case's 1 ms result rests on the "
        "integration error (docs/realism.md: a delayed sampled loop stable only at the coarse step), not on the loop."
    )


def case_metrics(sols, dt: float, t_after: float) -> dict:
    """The case's numbers, all from the scan's reductions over every step: late = over t >= t_after (the run's
    sim.transient), peak_q = over the whole run (the metrics-only pass)."""
    from afsmc_jax.core.metrics import summarize

    sol, whole = sols
    m = summarize(sol, dt, t_after)
    w = summarize(whole, dt)
    return {
        "status": m["status"],
        "rms_e_theta1_late": m["rms_e"]["theta1"],
        "rms_e_theta2_late": m["rms_e"]["theta2"],
        "peak_q": float(max(w["max_q"].values())),
        "peak_q_after": float(max(m["max_q"].values())),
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


def _fit_slope(t, y, t0):
    sel = t >= t0
    return float(np.polyfit(t[sel], y[sel], 1)[0]) if sel.sum() > 2 else float("nan")


def ab_boundary(a_b: np.ndarray, failed: np.ndarray, width: float = 0.02) -> dict:
    """Where failures set in along a_B: the largest a_B that worked, the smallest that failed, and the first bin
    (of ``width``) whose failure fraction reaches 50 %."""
    edges = np.arange(0.5, 1.1 + 1e-9, width)
    first50 = None
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (a_b >= lo) & (a_b < hi)
        if sel.sum() and failed[sel].mean() >= 0.5:
            first50 = float(lo)
            break
    return {
        "max_a_B_ok": float(a_b[~failed].max()) if (~failed).any() else None,
        "min_a_B_failed": float(a_b[failed].min()) if failed.any() else None,
        "first_bin_50pct_failed": first50,
    }


FINE_N = 256  # the first FINE_N samples of each sweep are rerun at dt / FINE


def _ok(tab) -> np.ndarray:
    st = np.asarray(tab["status"])
    return st == "ok" if st.dtype.kind in "USO" else st == 0


def fine_sweep(spec, path: str, sets: list[str], ok: np.ndarray, out: str, name: str, quick: bool, progress) -> dict:
    """The first FINE_N samples of a sweep (the same draws: they depend on (seed, name, index) only) rerun at
    dt / FINE, everything else as it was: how many of those ok at dt fail at the finer step, and the reverse."""
    import shutil

    from afsmc_jax.studies import sampling, sweep

    n = min(8 if quick else FINE_N, spec.n)
    dt = float(spec.base["sim"]["dt"]) / FINE
    extra = [f"sweep.n={n}", f"sweep.chunk_size={n}", f"sim.dt={dt}", "sweep.classify=none"]
    fspec = sampling.load_sweep(path, [*sets, *extra])
    fdir = os.path.join(out, "sweep_" + name.split("_")[1] + "_fine")
    r = sweep.run_sweep(fspec, fdir, fresh=True, progress=progress)
    shutil.rmtree(os.path.join(r.out, sweep.CHUNKS), ignore_errors=True)
    fok, cok = _ok(r.table), ok[:n]
    lost = int(np.sum(cok & ~fok))
    return {
        "n": n,
        "dt": dt,
        "ok_at_dt": int(cok.sum()),
        "ok_at_dt_failed_fine": lost,
        "failed_at_dt_ok_fine": int(np.sum(~cok & fok)),
        "lost_fraction_wilson95": list(sweep.wilson_interval(lost, int(cok.sum()))) if cok.any() else None,
    }


def run_sweeps(out: str, quick: bool, progress) -> dict:
    import shutil

    from afsmc_jax.studies import sampling, sweep

    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "sweeps")
    sets = ["sweep.n=8", "sweep.chunk_size=8", "sim.t_final=0.2", "sim.transient=0.1"] if quick else []
    res = {}
    for label, name in SWEEPS.items():
        spec = sampling.load_sweep(os.path.join(root, f"{name}.toml"), sets)
        t0 = time.perf_counter()
        r = sweep.run_sweep(spec, os.path.join(out, "sweep_" + name.split("_")[1]), fresh=True, progress=progress)
        wall = time.perf_counter() - t0
        shutil.rmtree(os.path.join(r.out, sweep.CHUNKS), ignore_errors=True)  # samples.csv holds every result
        tab, summ = r.table, r.summary
        ok = _ok(tab)
        q = np.max(np.stack([tab[f"max_q_{c}"] for c in ("q11", "q12", "q21", "q22")]), axis=0)
        med = lambda x, ok=ok: float(np.median(x[ok])) if ok.any() else float("nan")  # noqa: E731
        p95 = lambda x, ok=ok: float(np.percentile(x[ok], 95)) if ok.any() else float("nan")  # noqa: E731
        fine = fine_sweep(spec, os.path.join(root, f"{name}.toml"), sets, ok, out, name, quick, progress)
        res[label] = {
            "fine": fine,
            "config": f"configs/sweeps/{name}.toml",
            "out": os.path.relpath(r.out, out),
            "n": summ["n"],
            "n_failed": summ["n_failed"],
            "failure_rate": summ["failure_rate"],
            "failure_rate_wilson95": summ["failure_rate_wilson95"],
            "failure_kinds": summ["failure_kinds"],
            "a_B": ab_boundary(np.asarray(tab["estimate.a_B"]), ~ok),
            "median_rms_e_theta1": med(tab["rms_e_theta1"]),
            "median_rms_e_theta2": med(tab["rms_e_theta2"]),
            "p95_rms_e_theta2": p95(tab["rms_e_theta2"]),
            "median_max_q": med(q),
            "p95_max_q": p95(q),
            "median_max_q_end": med(
                np.max(np.stack([tab[f"max_q_end_{c}"] for c in ("q11", "q12", "q21", "q22")]), axis=0)
            ),
            "median_rms_platform": med(tab["rms_platform_norm"]),
            "median_max_u_theta2": med(tab["max_u_theta2"]),
            "wall_s": wall,
            "_ok": ok,
        }
    a, b = (res[k].pop("_ok") for k in SWEEPS)
    res["_common"] = {
        "ok_both": int(np.sum(a & b)),
        "fail_both": int(np.sum(~a & ~b)),
        "fail_only_paper": int(np.sum(~a & b)),
        "fail_only_joints": int(np.sum(a & ~b)),
    }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/realism")
    ap.add_argument("--quick", action="store_true", help="short runs and 8-sample sweeps (a smoke test)")
    ap.add_argument("--report-only", action="store_true", help="rewrite REPORT.md from OUT/results.json (no runs)")
    args = ap.parse_args(argv)
    if args.report_only:
        with open(os.path.join(args.out, "results.json")) as fh:
            d = json.load(fh)
        t = d.get("times", {"t_final": 10.0, "t_abl": 8.0, "t_drift": 60.0, "t_after": 3.0})
        write_report(
            args,
            d["cases"],
            d["ablation"],
            d["drift"],
            d["sweeps"],
            t["t_final"],
            t["t_abl"],
            t["t_drift"],
            t["t_after"],
            d["total_wall_s"],
        )
        print(f"rewrote {args.out}/REPORT.md")
        return 0

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from afsmc_jax.core import realism
    from afsmc_jax.runtime.fileio import json_safe
    from afsmc_jax.runtime.provenance import versions

    t_start = time.perf_counter()
    t_final = 0.5 if args.quick else 10.0
    t_abl = 0.5 if args.quick else 8.0
    t_drift = 0.5 if args.quick else 60.0
    t_after = 0.2 if args.quick else 3.0
    os.makedirs(args.out, exist_ok=True)
    configs, results, trajs, wall = {}, {}, {}, {}
    for label, name in CASES.items():
        sets = [*realism.as_sets(name), f"sim.transient={t_after}"]
        cfg, setup, sol, w = run_case(sets, t_final)
        configs[label], wall[label] = cfg, w
        results[label] = case_metrics(sol, setup.dt, t_after)
        results[label]["fine"] = fine_check(sets, t_final, setup.dt, t_after)
        trajs[label] = (np.asarray(sol[0].t), np.asarray(sol[0].z), np.asarray(sol[0].u))
        print(f"{label}: {results[label]['status']}, peak q {results[label]['peak_q']:.3g} m, {w:.1f} s", flush=True)

    # ablation of the combined setting
    ablation = {}
    base = realism.overrides("realistic")
    for group, over, variants in ABLATION:
        merged = _merge(base, *[{sec: tab} for sec, tab in over.items()])
        cfg, setup, batch, sol, w = run_batch(_sets(merged), variants, t_abl, save_every=1, transient=t_after)
        configs["ablation: " + group], wall["ablation: " + group] = cfg, w
        ablation[group] = {v[0]: batch_metrics(setup, batch, sol, j) for j, v in enumerate(variants)}
        for v, fine in zip(variants, fine_batch(_sets(merged), variants, t_abl, setup.dt, t_after), strict=True):
            ablation[group][v[0]]["fine"] = fine
        print(f"ablation {group}: {w:.1f} s", flush=True)

    # drift of the adaptive law
    dcfg, dsetup, dbatch, dsol, w = run_batch(_sets(DRIFT_BASE), DRIFT, t_drift, save_every=100, transient=t_after)
    configs["drift"], wall["drift"] = dcfg, w
    th = np.asarray(dsol.theta_k)
    td = np.asarray(dsol.t)[0]
    s_abs = np.abs(np.asarray(dsol.s))
    drift, dtraj = {}, {}
    for j, (label, gamma, _) in enumerate(DRIFT):
        nrm = np.sqrt(np.sum(th[j] ** 2, axis=(1, 2)))
        m = batch_metrics(dsetup, dbatch, dsol, j)
        late = td >= t_after
        drift[label] = {
            "gamma": gamma,
            "status": m["status"],
            "norm_at": {f"{x:g}": float(np.interp(x, td, nrm)) for x in np.linspace(t_drift / 6, t_drift, 6)},
            "theta_norm_final": float(nrm[-1]),
            "theta_abs_max": float(np.abs(th[j]).max()),
            "slope_per_10s": 10 * _fit_slope(td, nrm, t_drift / 3),
            "median_abs_s2_late": float(np.median(s_abs[j, late, 1])),
            "rms_e_theta2_late": m["rms_e_theta2_late"],
            "rms_platform_late": m["rms_platform_late"],
            "tv_u2_per_s": m["tv_u2_per_s"],
            "k2_rms_late": float(np.sqrt(np.mean(np.asarray(dsol.k)[j, late, 1] ** 2))),
        }
        dtraj[label] = (td, nrm)
        print(f"drift {label}: |theta| {drift[label]['theta_norm_final']:.4g}", flush=True)
    print(f"drift batch: {w:.1f} s", flush=True)

    sweeps = run_sweeps(args.out, args.quick, sys.stderr)
    for k, v in sweeps.items():
        if not k.startswith("_"):
            print(f"sweep {k}: {v['n_failed']}/{v['n']} failed, {v['wall_s']:.1f} s", flush=True)

    # figures
    fig, axs = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for label, (t, z, _u) in trajs.items():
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
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    for label, (t, nrm) in dtraj.items():
        g = drift[label]["gamma"]
        ax = axs[0] if g == 1.0 else axs[1]
        ax.plot(t, nrm, label=label.split(", ", 1)[1] if ", " in label else label)
    axs[0].set_title("gamma = 1 (paper)")
    axs[1].set_title("gamma = 1e4")
    for a in axs:
        a.set_xlabel("t [s]")
        a.set_ylabel("||theta_k|| (Frobenius)")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "drift.png"), dpi=120)
    plt.close(fig)

    total = time.perf_counter() - t_start
    with open(os.path.join(args.out, "config.json"), "w") as fh:
        # strict JSON: an unlimited torque (u_max = inf, a leaf value of the ablation) is written as "inf"
        json.dump(
            json_safe(
                {
                    "cases": CASES,
                    "settings": realism.SETTINGS,
                    "ablation": ABLATION,
                    "drift_base": DRIFT_BASE,
                    "drift": DRIFT,
                    "sweeps": SWEEPS,
                    "configs": configs,
                },
                "string",
            ),
            fh,
            indent=1,
            default=str,
            allow_nan=False,
        )
    with open(os.path.join(args.out, "versions.json"), "w") as fh:
        json.dump(versions(), fh, indent=1)
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        times = {"t_final": t_final, "t_abl": t_abl, "t_drift": t_drift, "t_after": t_after}
        json.dump(
            {
                "cases": results,
                "ablation": ablation,
                "drift": drift,
                "sweeps": sweeps,
                "wall_s": wall,
                "total_wall_s": total,
                "times": times,
            },
            fh,
            indent=1,
            default=str,
        )
    write_report(args, results, ablation, drift, sweeps, t_final, t_abl, t_drift, t_after, total)
    print(f"wrote {args.out}/REPORT.md ({total:.0f} s)")
    return 0


def analysis_ablation(ab: dict) -> str:
    """The reading of the ablation table, with its numbers."""
    g = list(ab)
    A, nodelay, cont, ideal, allax = (ab[k] for k in g)
    e2 = lambda m: _f(m["rms_e_theta2_late"])  # noqa: E731
    return (
        "**Reading.** The combined case does not fail because of the deflection-rate feedback alone, nor because of "
        "the noise: it is the **10 ms actuator lag together with the sampled, one-sample-delayed measurement** on the "
        "joint-only loop. Removing one option at a time (rms e_theta2 over the late window; the paper's idealised "
        "value is ~0.0019):\n\n"
        f"* all options: {e2(A['all options'])} rad, residual q {_f(A['all options']['residual_q_last1s'])} m, q11 "
        f"oscillating at {_f(A['all options'].get('f_q11_Hz'), '{:.0f}')} Hz, applied u2 up to "
        f"{_f(A['all options']['max_u2_late'])} N m against its 6e4 limit (the lag smooths the saturated command);\n"
        f"* without the noise: {e2(A['no noise'])} -- the noise is irrelevant;\n"
        f"* without the torque limit: {A['no torque limit']['status']} -- the limit is what keeps the oscillation "
        "bounded (a limit cycle against the saturation, not a stable loop);\n"
        f"* K_qd = 0 / 30 / 100 instead of 300: {e2(A['K_qd = 0'])} / {e2(A['K_qd = 30'])} / {e2(A['K_qd = 100'])} -- "
        "the feedback makes it much worse (the implementer's guess is half right), but without it the first beam mode "
        f"still rings at ~{_f(A['K_qd = 0'].get('f_q11_Hz'), '{:.0f}')} Hz with "
        f"{_f(A['K_qd = 0']['residual_q_last1s'])} m and the tracking is an order of magnitude worse than the paper's, "
        "so a smaller K_qd does not restore it;\n"
        f"* a lag of 1 / 2 / 5 ms instead of 10 ms: {e2(A['lag 1 ms'])} / {e2(A['lag 2 ms'])} / {e2(A['lag 5 ms'])} (1 "
        f"ms with K_qd = 0: {e2(A['lag 1 ms, K_qd = 0'])}) -- a 1 ms actuator restores the paper's tracking with or "
        "without the feedback;\n"
        f"* no delay (still sampled at 1 ms): K_qd 300 {e2(nodelay['K_qd = 300'])}, K_qd 0 {e2(nodelay['K_qd = 0'])}; "
        f"a continuous controller: {e2(cont['K_qd = 300'])} / {e2(cont['K_qd = 0'])} -- with the 10 ms lag the loop "
        "tracks if the measurement is not delayed (K_qd = 300 then still costs some tracking and leaves the mode "
        "ringing at the sampled controller);\n"
        f"* an ideal actuator with the delayed sensors: {e2(ideal['K_qd = 300'])} / {e2(ideal['K_qd = 0'])}; all six "
        f"axes actuated with the lag and the sensors: {e2(allax['all actuated'])} -- each option alone is harmless.\n\n"
        "So the cause is the phase lag the joint torque has at the first beam mode (~73 Hz; the oscillation is at "
        "74-83 Hz): the 10 ms lag alone costs ~78 deg there (and attenuates 4.7x), the 1 ms sample-and-hold plus the "
        "one-sample delay ~1.5 ms = ~40 deg; each alone is tolerated, together the mode loses its stability and the "
        "loop limit-cycles against the torque limit. It is not a single phase threshold (2 ms lag + delay, ~82 deg "
        "with little attenuation, fails; 10 ms lag + hold without delay, ~91 deg but attenuated 4.7x, tracks with K_qd "
        "= 0), so the loop gain at the mode matters too. The deflection-rate feedback, which acts through the joints "
        "at the mode frequency and needs actuator bandwidth above it (docs/realism.md), adds exactly that gain and "
        "makes it worse. Reasonable settings that track: a fast (1 ms) actuator "
        'with the delayed sensors -- `realism.SETTINGS["realistic_1ms"]`, the last row of the first table, used by the '
        "sweep below -- or the 10 ms actuator with an undelayed measurement and K_qd = 0."
    )


def analysis_drift(dr: dict) -> str:
    k = list(dr)
    p1, s05_1, s5_1, pr1, dz1, p4, s05_4, s5_4, pr4, dz4, nod1, nod4, no1, no4 = (dr[x] for x in k)
    sl = lambda r: _f(r["slope_per_10s"], "{:.3g}")  # noqa: E731
    nf = lambda r: _f(r["theta_norm_final"], "{:.4g}")  # noqa: E731
    e2 = lambda r: _f(r["rms_e_theta2_late"], "{:.4g}")  # noqa: E731
    pct = lambda r: f"{100 * (r['rms_e_theta2_late'] / p4['rms_e_theta2_late'] - 1):+.0f} %"  # noqa: E731
    inc = lambda r: " / ".join(
        f"{y - x:.2g}" for x, y in zip(list(r["norm_at"].values())[:-1], list(r["norm_at"].values())[1:], strict=False)
    )  # noqa: E731
    return (
        "**Reading.** *With the paper's adaptation gain gamma = 1 the plain law does drift, steadily (linearly, with "
        "no sign of levelling off in 60 s), but the drift is harmless and no modification changes the closed loop.* "
        "||theta_k|| reaches ~21 during the "
        "reaching phase (the outermost rule of axis theta2 adapts while |s2| ~ 0.5) and then grows linearly at "
        f"{sl(p1)} per 10 s under wind + noise (to {nf(p1)} at {k and list(p1['norm_at'])[-1]} s), and at {sl(nod1)} "
        "per 10 s even without any disturbance (the paper's scenario). The cause is not the noise but the persistent "
        f"offset of s: median |s2| = {_f(p1['median_abs_s2_late'])} (the model error a_B = 0.7 leaves ~1e4 N m of "
        "gravity uncompensated, held by A s; the mean wind adds to it), and theta_dot = gamma s xi(s) integrates it. "
        f"At gamma = 1 the adaptive term is tiny: rms k2 = {_f(p1['k2_rms_late'])} N m against ~2e4 N m of A s, so it "
        "would take hours to cancel the offset. Hence the modifications bound theta -- sigma = 0.05 / 0.5: final norm "
        f"{nf(s05_1)} / {nf(s5_1)}; projection |theta| <= 10: max |theta| {_f(pr1['theta_abs_max'], '{:.3g}')}, norm "
        f"{nf(pr1)}; dead zone |s| < 1: adaptation frozen after the reaching phase, norm {nf(dz1)} (slope {sl(dz1)}) "
        f"-- at no tracking price: rms e_theta2 {e2(p1)} (plain) vs {e2(s05_1)}, {e2(s5_1)}, {e2(pr1)}, {e2(dz1)}.\n\n"
        "*With gamma = 1e4 the adaptive term does real work* (rms k2 "
        f"{_f(p4['k2_rms_late'])} N m; rms e_theta2 {e2(p4)} vs {e2(p1)} at gamma = 1; {e2(nod4)} vs {e2(nod1)} "
        f"without disturbance, where theta converges: slope {sl(nod4)} per 10 s). Under the persistent wind + noise "
        f"the plain law keeps growing, by {inc(p4)} per 10 s (from 10 s to 60 s): a decreasing rate, so 60 s do not "
        f"show whether it is bounded. The modifications and their price (rms e_theta2, plain {e2(p4)}): sigma = 0.05 "
        f"stops it (norm falls to {nf(s05_4)}, slope {sl(s05_4)}) for {e2(s05_4)} ({pct(s05_4)}); sigma = 0.5 holds it "
        f"at {nf(s5_4)} for {e2(s5_4)} ({pct(s5_4)}: the leakage undoes most of the adaptation); the projection "
        f"|theta| <= 5e4 caps every entry (max |theta| {_f(pr4['theta_abs_max'], '{:.3g}')}) for {e2(pr4)} "
        f"({pct(pr4)}), but the norm still grows as more entries fill up to the bound (slope {sl(pr4)}; bounded by 5e4 "
        f"sqrt(30) = 2.7e5); the dead zone |s| < 0.2 (~1.5 x the median |s2| of {_f(p4['median_abs_s2_late'])}) only "
        f"slows the drift (slope {sl(dz4)} vs {sl(p4)}: the gusts keep |s| above 0.2 much of the time) for {e2(dz4)} "
        f"({pct(dz4)}). The measurement noise alone (no wind) drives little: slope {sl(no1)} per 10 s at gamma = 1 (vs "
        f"{sl(nod1)} without it) and {sl(no4)} at gamma = 1e4 -- the drift comes from the persistent offset of s "
        "(model error, mean wind, gusts), not from the noise; the chattering (tv_u2) is set by the noise and barely "
        "depends on the law. The rate noise reaches u mainly through the equivalent control, D_hat zddot_r = -a_D D "
        "lam "
        "edot + ... (a_D D22 lam ~ 2.2e6 N m s/rad against A = 5e4), not through A s: the term-by-term Jacobians, and "
        "every controller (SMC-sign included) under the same noise and 1 kHz sampling, are in "
        "results/ablations/REPORT.md, section 2."
    )


def analysis_sweep(sw: dict) -> str:
    k = [x for x in sw if not x.startswith("_")]
    a, b = sw[k[0]], sw[k[1]]
    c = sw["_common"]
    wil = lambda v: (
        f"{v['failure_rate']:.3f} (Wilson 95 % [{v['failure_rate_wilson95'][0]:.3f}, "
        f"{v['failure_rate_wilson95'][1]:.3f}])"
    )  # noqa: E731
    if b["n_failed"] == 0:
        boundary = (
            "with joint-only actuation no sample fails anywhere in the box, up to a_B = "
            f"{_f(b['a_B']['max_a_B_ok'], '{:.3f}')}: there a_B scales only the rigid-body gravity model (the "
            "controller's model is evaluated at q = 0, so B_hat has no elastic term), there is no over-cancelled "
            "stiffness, and the idealised loop's a_B boundary does not exist"
        )
    else:
        boundary = (
            f"with joint-only actuation failures start at a_B = {_f(b['a_B']['min_a_B_failed'], '{:.3f}')} (largest "
            f"a_B that worked {_f(b['a_B']['max_a_B_ok'], '{:.3f}')}; first 0.02-bin with >= 50 % failures at "
            f"{_f(b['a_B']['first_bin_50pct_failed'], '{:.2f}')})"
        )
    return (
        f"**Reading.** Failure rate {wil(a)} in the idealised setting, {wil(b)} with joint-only actuation, 1 ms lag + "
        f"torque limits and delayed noisy sensors; on the same samples {c['fail_only_paper']} fail only in the "
        f"idealised setting and {c['fail_only_joints']} only in the realistic one. The idealised loop's failures are "
        "all physical and sit exactly above a_B = 1: the largest a_B that worked is "
        f"{_f(a['a_B']['max_a_B_ok'], '{:.4f}')}, the smallest that failed {_f(a['a_B']['min_a_B_failed'], '{:.4f}')}, "
        "matching the linearised prediction a_B > 1 + A lam / max_j k_j = 1.0045 (over-cancelled elastic forces on the "
        f"actuated deflection axes; docs/sweep.md); {boundary}. The price of the realistic setting is in the tracking, "
        f"not in stability: median rms e_theta1 / e_theta2 over t >= 3 s {_f(a['median_rms_e_theta1'])} / "
        f"{_f(a['median_rms_e_theta2'])} rad (idealised) vs {_f(b['median_rms_e_theta1'])} / "
        f"{_f(b['median_rms_e_theta2'])} rad (p95 of e_theta2 {_f(a['p95_rms_e_theta2'])} vs "
        f"{_f(b['p95_rms_e_theta2'])}), while the deflections stay small in both (median peak |q| "
        f"{_f(a['median_max_q'])} vs {_f(b['median_max_q'])} m over t >= 3 s). The short window (t_final 4 s, 1 s "
        "after the reaching phase) is what the budget of this experiment allows; the a_B boundary is a property of the "
        "linearised loop and shows within it."
    )


def _f(x, fmt="{:.3g}"):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else fmt.format(x)


def write_report(args, results, ablation, drift, sweeps, t_final, t_abl, t_drift, t_after, total):
    cols = [
        ("status", "{}"),
        ("rms_e_theta1_late", "{:.3g}"),
        ("rms_e_theta2_late", "{:.3g}"),
        ("peak_q", "{:.3g}"),
        ("peak_q_after", "{:.3g}"),
        ("residual_q_last1s", "{:.3g}"),
        ("max_platform_err", "{:.3g}"),
        ("tv_u2_per_s", "{:.3g}"),
        ("hf_frac_u2", "{:.3g}"),
        ("max_u1", "{:.3g}"),
    ]
    L = [
        "# Beyond the paper: joint-only actuation, actuators, sensors, parameter drift, robustness",
        "",
        f"Generated by `python experiments/realism.py{' --quick' if args.quick else ''}` ({total:.0f} s on this "
        "machine); dt = 1 ms, RK4, the paper's scenario (Section IV). Settings: `afsmc_jax.core.realism.SETTINGS` "
        "(config overrides); every resolved config is in `config.json`, all numbers in `results.json`, versions in "
        "`versions.json`. "
        "See docs/realism.md.",
        "",
        "## The cases",
        "",
        f"t_final = {t_final} s. Units: errors rad, deflections m, u N m; 'late' = t >= {t_after} s (after the "
        "reaching phase of the paper's case; the settle test of the sweeps says per sample whether s stayed in its "
        "layer over the last second); residual = peak |q| over the last 1 s; "
        "tv_u2 = total variation of u2 per second (chattering), hf_frac_u2 = fraction of the power of u2 above 20 Hz; "
        "peak_q is over the whole run, the scan's reductions (max_platform_err, tv_u2, hf_frac_u2, max_u1) over t >= "
        f"{t_after} s (`sim.transient`).",
        "",
        "| case | " + " | ".join(c for c, _ in cols) + f" | status at dt/{FINE} | rms_e_theta2_late at dt/{FINE} |",
        "|---|" + "---|" * (len(cols) + 2),
    ]
    for label, r in results.items():
        fine = r.get("fine")
        extra = f" | {fine['status']} | {fine['rms_e_theta2_late']:.3g}" if fine else " | - | -"
        L.append(f"| {label} | " + " | ".join(f.format(r[c]) for c, f in cols) + extra + " |")
    L += [
        "",
        fine_words(results),
        "",
        "![cases](cases.png)",
        "",
        "## Why the combined case fails: one option removed at a time",
        "",
        "Each block is one compiled batch of the combined setting (`realistic`) with the block's change; t_final = "
        f"{t_abl} s, metrics over t >= {t_after} s. 'lag 1 ms' stands in for no lag. sat u2 = fraction of the late "
        "time u2 sits on its "
        "limit; f_q11 = dominant frequency of q11 over the late window (the first mode of beam 1 is ~73 Hz).",
        "",
        "| setting | variant | status | rms e_theta1 | rms e_theta2 | peak q late | residual q | max u2 | sat u2 | "
        f"f_q11 [Hz] | status at dt/{FINE} | rms e_theta2 at dt/{FINE} |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for group, vs in ablation.items():
        for v, m in vs.items():
            fine = m.get("fine") or {"status": "-", "rms_e_theta2_late": None}
            L.append(
                f"| {group} | {v} | {m['status']} | {_f(m['rms_e_theta1_late'])} | {_f(m['rms_e_theta2_late'])} | "
                f"{_f(m['peak_q_late'])} | {_f(m['residual_q_last1s'])} | {_f(m['max_u2_late'])} | "
                f"{_f(m['sat_frac_u2'], '{:.2f}')} | {_f(m.get('f_q11_Hz'), '{:.0f}')} | {fine['status']} | "
                f"{_f(fine['rms_e_theta2_late'])} |"
            )
    L += [
        "",
        fine_words({f"{g}: {v}": m for g, vs in ablation.items() for v, m in vs.items()}),
        "",
        "ANALYSIS_ABLATION",
        "",
        "## Parameter drift of the adaptive law under persistent disturbance",
        "",
        f"Random wind at the platform (mean {DRIFT_BASE['disturbance']['force']} N, std "
        f"{DRIFT_BASE['disturbance']['wind_std']} N, {DRIFT_BASE['disturbance']['wind_cutoff']} Hz) and measurement "
        f"noise (noise_zdot 0.02 rad/s on the joints), all six axes actuated, t_final = {t_drift} s, one compiled "
        "batch (every modification on; its neutral values give the plain law). slope = least-squares slope of "
        f"||theta_k|| (Frobenius norm of the 6 x 5 consequents) over t >= {t_drift / 3:g} s; "
        f"tracking cost over t >= {t_after} s; k2 = the adaptive term of axis theta2 (N m).",
        "",
        "| adaptive law | "
        + " | ".join(f"norm at {k} s" for k in next(iter(drift.values()))["norm_at"])
        + " | slope per 10 s | max abs theta | median abs s2 | rms k2 | rms e_theta2 | rms platform err [m] | "
        "tv_u2 per s |",
        "|---|" + "---|" * (len(next(iter(drift.values()))["norm_at"]) + 7),
    ]
    for label, r in drift.items():
        L.append(
            f"| {label} | "
            + " | ".join(_f(v, "{:.4g}") for v in r["norm_at"].values())
            + f" | {_f(r['slope_per_10s'], '{:.3g}')} | {_f(r['theta_abs_max'], '{:.4g}')} | "
            f"{_f(r['median_abs_s2_late'])} | "
            f"{_f(r['k2_rms_late'])} | {_f(r['rms_e_theta2_late'], '{:.4g}')} | {_f(r['rms_platform_late'], '{:.4g}')} "
            f"| {_f(r['tv_u2_per_s'])} |"
        )
    L += [
        "",
        "![drift](drift.png)",
        "",
        "ANALYSIS_DRIFT",
        "",
        "## Robustness sweep over the widened model error, idealised vs joint-only realistic",
        "",
        "`sweep.run_sweep` over a_D ~ U[0.6, 1.2], a_C ~ U[0.4, 1.2], a_B ~ U[0.5, 1.1] (as "
        "configs/sweeps/paper_uncertainty.toml), the same samples in both (same seed and target names: common random "
        "numbers), float32, t_final 4 s, metrics over t >= 3 s (`sim.transient`). Configs: "
        + ", ".join(f"`{v['config']}`" for k, v in sweeps.items() if not k.startswith("_"))
        + "; outputs (samples.csv, summary.json, plots) in "
        + ", ".join(f"`{v['out']}/`" for k, v in sweeps.items() if not k.startswith("_"))
        + ".",
        "",
        "| setting | n | failed | failure rate (Wilson 95 %) | numerical / physical | largest a_B ok | smallest a_B "
        "failed | first a_B bin >= 50 % failed | median rms e_theta1 | median rms e_theta2 | p95 rms e_theta2 | median "
        "max q | p95 max q | "
        "median residual q | median rms platform err | median max u2 | wall [s] |",
        "|---|" + "---|" * 16,
    ]
    for label, v in sweeps.items():
        if label.startswith("_"):
            continue
        lo, hi = v["failure_rate_wilson95"]
        fk = v["failure_kinds"]
        L.append(
            f"| {label} | {v['n']} | {v['n_failed']} | {v['failure_rate']:.3f} [{lo:.3f}, {hi:.3f}] | "
            f"{fk.get('numerical', 0)} / {fk.get('physical', 0)} | {_f(v['a_B']['max_a_B_ok'], '{:.4f}')} | "
            f"{_f(v['a_B']['min_a_B_failed'], '{:.4f}')} | {_f(v['a_B']['first_bin_50pct_failed'], '{:.2f}')} | "
            f"{_f(v['median_rms_e_theta1'])} | {_f(v['median_rms_e_theta2'])} | {_f(v['p95_rms_e_theta2'])} | "
            f"{_f(v['median_max_q'])} | {_f(v['p95_max_q'])} | {_f(v['median_max_q_end'])} | "
            f"{_f(v['median_rms_platform'])} | {_f(v['median_max_u_theta2'])} | {v['wall_s']:.0f} |"
        )
    c = sweeps["_common"]
    L += [
        "",
        f"Same samples: ok in both {c['ok_both']}, failed in both {c['fail_both']}, failed only in the idealised "
        "setting "
        f"{c['fail_only_paper']}, failed only with joint-only actuation {c['fail_only_joints']}.",
        "",
        sweep_fine_words(sweeps),
        "",
        "ANALYSIS_SWEEP",
        "",
    ]
    text = "\n".join(L)
    for key, fn, arg in (
        ("ANALYSIS_ABLATION", analysis_ablation, ablation),
        ("ANALYSIS_DRIFT", analysis_drift, drift),
        ("ANALYSIS_SWEEP", analysis_sweep, sweeps),
    ):
        try:
            body = "" if args.quick else fn(arg)
        except (KeyError, IndexError, ValueError, TypeError):  # a label changed: leave the tables alone
            body = ""
        text = text.replace(key + "\n", body + ("\n" if body else ""))
    with open(os.path.join(args.out, "REPORT.md"), "w") as fh:
        fh.write(text)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
