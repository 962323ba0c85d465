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
import dataclasses
import json
import os
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import save_versions
from afsmc_jax.studies.realism import ABLATION, CASES, DRIFT, DRIFT_BASE, FINE, SWEEPS
from afsmc_jax.studies.realism.report import plot_cases, plot_drift, rewrite_report, write_report


def _merge(*overs):
    out: dict = {}
    for o in overs:
        for sec, table in o.items():
            out.setdefault(sec, {}).update(table)
    return out


def _sets(over: dict) -> list[str]:
    return [f"{sec}.{k}={json.dumps(v)}" for sec, table in over.items() for k, v in table.items()]


def _set_leaves(r, changes: dict):
    """Realism r with leaves replaced: {"section.field": value} (broadcast to the leaf's shape and dtype)."""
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


def fine_check(sets: list[str], t_final: float, dt0: float, t_after: float) -> dict:
    """Status, time of failure and late RMS errors of the case at dt / FINE (from its config with only sim.dt
    changed: the control period, the delay in samples and every other option as they were; metrics only): the
    integration error's part in the 1 ms result."""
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
        rewrite_report(args.out, args.quick)
        print(f"rewrote {args.out}/REPORT.md")
        return 0

    from afsmc_jax.core import realism
    from afsmc_jax.runtime.fileio import json_safe

    t_start = time.perf_counter()
    t_final, t_abl, t_drift, t_after = (0.5, 0.5, 0.5, 0.2) if args.quick else (10.0, 8.0, 60.0, 3.0)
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

    plot_cases(args.out, trajs)
    plot_drift(args.out, dtraj, drift)

    total = time.perf_counter() - t_start
    # strict JSON: an unlimited torque (u_max = inf, a leaf value of the ablation) is written as "inf"
    setting = dict(cases=CASES, settings=realism.SETTINGS, ablation=ABLATION, drift_base=DRIFT_BASE, drift=DRIFT)
    setting = json_safe({**setting, "sweeps": SWEEPS, "configs": configs}, "string")
    with open(os.path.join(args.out, "config.json"), "w") as fh:
        json.dump(setting, fh, indent=1, default=str, allow_nan=False)
    save_versions(args.out)
    times = {"t_final": t_final, "t_abl": t_abl, "t_drift": t_drift, "t_after": t_after}
    res = dict(cases=results, ablation=ablation, drift=drift, sweeps=sweeps, wall_s=wall, total_wall_s=total)
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump({**res, "times": times}, fh, indent=1, default=str)
    write_report(args.out, args.quick, results, ablation, drift, sweeps, times, total)
    print(f"wrote {args.out}/REPORT.md ({total:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
