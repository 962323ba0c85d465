"""The ablations and controls a referee asks for -> results/ablations/.

``python experiments/ablations.py [--out results/ablations] [--seeds 32] [--mc 256] [--quick]``

Four studies of the paper's scenario (Section IV; RK4, dt = 1 ms, float64; metrics are the scan's reductions over
every step of the steady window t >= --window-start, after the reaching phase):

1. **The fuzzy term's contribution.** The AFSMC with gamma = 0 (theta_k stays 0, so k = 0: the same law without the
   fuzzy term) and gamma swept over decades, beside SMC-sat and SMC-sign. The share of the fuzzy term is
   rms(k2) / rms(u2), from u and k recorded at every step.
2. **Chattering of every controller under sensor noise and a 1 kHz digital implementation**: continuous; sampled
   at 1 kHz (zero-order hold); 1 kHz + the noise of ``realism.SETTINGS["sensors"]``; the same with a one-sample
   delay. Noisy cases run --seeds noise seeds in one batch; medians with 95 % order-statistic intervals. The
   noise's path through the control law: the Jacobian of each term of u2 (D_hat zddot_r, C_hat zdot_r, B_hat,
   -A s, -k) with respect to the measured (z, zdot) at the steady state, times the noise's standard deviation,
   against the measured rise of std(u2).
3. **The reaching torque under a torque limit**: the paper's u2 peaks at ~2.5e6 N m (A s2(0) with s2(0) = 52),
   many times the gravity torque (the report gives the ratio). Ideal actuators saturated at |u2| <= L,
   |u1| <= 2 L for L from 1e6 down to 6e4 N m (the modal forces unlimited).
4. **Several seeds.** A Monte-Carlo of the paper's model error (a_D, a_C, a_B uniform as in
   configs/sweeps/paper_uncertainty.toml, at a_B <= 1, the stable side) with --mc samples for each of 4 seeds,
   AFSMC and SMC-sat: median and 90 % quantile of each metric per seed with 95 % bootstrap intervals, and whether
   the seeds' intervals overlap.

Writes ``results.json`` (every number), ``REPORT.md`` (written from results.json alone, read back from the file),
``config.json``, ``versions.json`` and figures. About 4 min on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import checked_out, publishing, save_data, save_json, save_report, save_versions
from afsmc_jax.studies.ablations import LIMITS, TERMS, bootstrap_ci, median_ci
from afsmc_jax.studies.ablations.batch import stack, with_leaves
from afsmc_jax.studies.ablations.report import plot_fuzzy, write_report

GAMMAS = (0.0, 1e-2, 1.0, 1e2, 1e4, 1e6)
KINDS = ("afsmc", "smc", "smc_sat", "fsmc")
MC_SEEDS = (1, 2, 3, 4)
MC_BOX = {"a_D": (0.6, 1.2), "a_C": (0.4, 1.2), "a_B": (0.5, 1.0)}


# ------------------------------------------------------------------------------------------------ running


def _config(sets):
    import afsmc_jax as af

    metrics_only = "sim.save_every=0" in sets  # no trajectory (the config asks for >= 1; the setup allows 0)
    cfg = af.load_config(None, [x for x in sets if x != "sim.save_every=0"])
    setup, sc = af.build_run(cfg)
    if metrics_only:
        setup = dataclasses.replace(setup, save_every=0)
    return cfg, setup, sc


def _run(setup, batch):
    import jax

    import afsmc_jax as af

    t0 = time.perf_counter()
    sol = jax.block_until_ready(af.simulate_batch(setup, batch))
    return sol, time.perf_counter() - t0


def _steady(setup, sol) -> dict[str, np.ndarray]:
    """Per-sample steady-window metrics (the scan's reductions), plus std(u) from its running variance."""
    from afsmc_jax.core.metrics import metric_arrays

    m = metric_arrays(sol.metrics, setup.dt, setup.transient)
    n = np.maximum(np.asarray(sol.metrics.n), 1.0)
    out = {
        "status": np.asarray(sol.status),
        "rms_e_theta2": m["rms_e"][:, 1],
        "max_e_theta2": m["max_e"][:, 1],
        "rms_platform_norm": m["rms_platform_norm"],
        "max_platform_norm": m["max_platform_norm"],
        "tv_u2_per_s": m["tv_u_per_s"][:, 1],
        "hf_frac_u2": m["hf_frac_u"][:, 1],
        "rms_u2": m["rms_u"][:, 1],
        "std_u2": np.sqrt(np.asarray(sol.metrics.m2_u)[:, 1] / n),
        "max_q_steady": np.max(m["max_q"], axis=1),
        "residual_q": np.max(m["max_q_end"], axis=1),
    }
    return out


def _reach_time(t, s, tol):
    """Last time |s| > tol (every step recorded), per sample: the end of the reaching phase."""
    above = np.abs(s) > tol
    idx = np.where(above.any(axis=1), above.shape[1] - 1 - np.argmax(above[:, ::-1], axis=1), -1)
    return np.where(idx >= 0, t[0, np.clip(idx, 0, None)] + (t[0, 1] - t[0, 0]), 0.0)


def fuzzy_study(quick: bool, window: float) -> dict:
    t_final = 4.0 if quick else 8.0
    rows = []
    for kind, variants in (("afsmc", [dict(gains__gamma=g) for g in GAMMAS]), ("smc_sat", [{}]), ("smc", [{}])):
        cfg, setup, sc = _config(
            [f"controller.kind={kind}", f"sim.t_final={t_final}", f"sim.transient={window}", "sim.save_every=1"]
        )
        batch = stack([with_leaves(sc, **v) for v in variants])
        sol, wall = _run(setup, batch)
        st = _steady(setup, sol)
        t, u, k, s = (np.asarray(x) for x in (sol.t, sol.u, sol.k, sol.s))
        late = t[0] >= window
        t_reach = _reach_time(t, s[:, :, 1], setup.reach_tol)
        for j, v in enumerate(variants):
            rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
            rows.append(
                dict(
                    controller=kind,
                    gamma=float(v["gains__gamma"]) if "gains__gamma" in v else None,
                    K=float(cfg["controller"]["K"]) if kind != "afsmc" else None,
                    status=int(st["status"][j]),
                    t_reach_theta2=float(t_reach[j]),
                    **{key: float(val[j]) for key, val in st.items() if key != "status"},
                    rms_k2_steady=rms(k[j, late, 1]),
                    rms_k2_whole=rms(k[j, :, 1]),
                    share_k2_steady=rms(k[j, late, 1]) / max(rms(u[j, late, 1]), 1e-300),
                    share_k2_whole=rms(k[j, :, 1]) / max(rms(u[j, :, 1]), 1e-300),
                    share_k2_reaching=rms(k[j, ~late, 1]) / max(rms(u[j, ~late, 1]), 1e-300),
                    wall_s=wall,
                )
            )
    return dict(t_final=t_final, window=window, rows=rows)


# --------------------------------------------------------------------------------- noise and 1 kHz sampling

CONDITIONS = {
    "continuous": [],
    "1 kHz": ["sim.control_period=0.001"],
    "1 kHz + noise": ["sim.control_period=0.001", "NOISE"],
    "1 kHz + noise + delay 1": ["sim.control_period=0.001", "NOISE", "sensor.delay=1"],
}


def _noise_sets():
    from afsmc_jax.core.realism import SETTINGS

    sen = SETTINGS["sensors"]["sensor"]
    return [f"sensor.noise_z={json.dumps(sen['noise_z'])}", f"sensor.noise_zdot={json.dumps(sen['noise_zdot'])}"]


def terms_u(sc, setup, t, z, zdot, theta, kind):
    """The five terms of u (6 each) at time t for the measured (z, zdot): they sum to controllers.control's u."""
    import jax.numpy as jnp

    from afsmc_jax.core import model
    from afsmc_jax.core.controllers import switching_term
    from afsmc_jax.core.reference import paper_reference

    spec = setup.controller
    g, est, mp = sc.gains, sc.estimate, sc.plant
    zd, zdd, zddd = paper_reference(t)
    e, edot = z - zd, zdot - zdd
    s = edot + g.lam * e
    zdot_r, zddot_r = zdd - g.lam * e, zddd - g.lam * edot
    D = model.mass_entries(mp, z, spec.model)
    tD = est.a_D * model.mass_times(D, zddot_r)
    tC = est.a_C * model.coriolis_times(mp, z, zdot, zdot_r, spec.model)
    tB = est.a_B * model.potential_forces(mp, z, spec.model)
    k, _ = switching_term(dataclasses.replace(spec, kind=kind), g, s, theta)
    return jnp.stack([tD, tC, tB, -g.A * s, -k])


def noise_paths(kind: str, t_final: float, window: float) -> dict:
    """Jacobian of each term of u2 w.r.t. the measured (z, zdot) at the clean run's final state, times the noise std."""
    import jax
    import jax.numpy as jnp

    from afsmc_jax.core.controllers import control
    from afsmc_jax.core.reference import paper_reference
    from afsmc_jax.core.simulate import simulate

    cfg, setup, sc = _config([f"controller.kind={kind}", f"sim.t_final={t_final}", "sim.save_every=0"])
    sol = simulate(setup, sc)
    z, zdot, theta = (jnp.asarray(x) for x in sol.final)
    t = jnp.asarray(t_final)
    T = terms_u(sc, setup, t, z, zdot, theta, kind)
    u_ref = control(setup.controller, sc.gains, sc.estimate, sc.plant, paper_reference, t, z, zdot, theta).u
    closure = float(jnp.max(jnp.abs(T.sum(0) - u_ref)) / jnp.max(jnp.abs(u_ref)))
    from afsmc_jax.core.realism import SETTINGS

    sen = SETTINGS["sensors"]["sensor"]
    sig = np.concatenate([np.asarray(sen["noise_z"], float), np.asarray(sen["noise_zdot"], float)])

    def f(x):
        return terms_u(sc, setup, t, x[:6], x[6:], theta, kind)[:, 1]  # u2's five terms

    J = np.asarray(jax.jacfwd(f)(jnp.concatenate([z, zdot])))  # (5 terms, 12 inputs)
    per_term = np.sqrt(np.sum((J * sig) ** 2, axis=1))
    total = float(np.sqrt(np.sum((J.sum(0) * sig) ** 2)))
    via = {
        name: {
            "via z": float(np.sqrt(np.sum((J[i, :6] * sig[:6]) ** 2))),
            "via zdot": float(np.sqrt(np.sum((J[i, 6:] * sig[6:]) ** 2))),
        }
        for i, name in enumerate(TERMS)
    }
    return dict(
        state_time=t_final,
        closure_rel=closure,
        std_u2_per_term=dict(zip(TERMS, (float(x) for x in per_term), strict=True)),
        std_u2_per_term_by_input=via,
        std_u2_linear_total=total,
        linearisable=kind != "smc",
    )


def noise_study(quick: bool, window: float, n_seeds: int) -> dict:
    t_final = 4.0 if quick else 6.0
    rows, paths = [], {}
    for kind in KINDS:
        paths[kind] = noise_paths(kind, window + 1.0, window)
        for cond, extra in CONDITIONS.items():
            sets = [f"controller.kind={kind}", f"sim.t_final={t_final}", f"sim.transient={window}", "sim.save_every=0"]
            for e in extra:
                sets += _noise_sets() if e == "NOISE" else [e]
            cfg, setup, sc = _config(sets)
            noisy = "NOISE" in extra
            seeds = range(n_seeds) if noisy else range(1)
            batch = stack([with_leaves(sc, realism__sensor__seed=sd) for sd in seeds] if noisy else [sc])
            sol, wall = _run(setup, batch)
            st = _steady(setup, sol)
            row = dict(controller=kind, condition=cond, n_seeds=len(seeds), wall_s=wall)
            row["n_ok"] = int(np.sum(st["status"] == 0))
            for key in ("rms_e_theta2", "max_e_theta2", "rms_platform_norm", "tv_u2_per_s", "hf_frac_u2", "std_u2"):
                ok = st[key][st["status"] == 0]
                if ok.size == 0:
                    row[key] = None
                elif ok.size == 1:
                    row[key] = dict(median=float(ok[0]), lo=None, hi=None)
                else:
                    med, lo, hi = median_ci(ok)
                    row[key] = dict(median=med, lo=lo, hi=hi)
            rows.append(row)
    # measured noise-driven std(u2): the rise from "1 kHz" to "1 kHz + noise", in quadrature
    for kind in KINDS:
        base = next(r for r in rows if r["controller"] == kind and r["condition"] == "1 kHz")
        noisy = next(r for r in rows if r["controller"] == kind and r["condition"] == "1 kHz + noise")
        if base["std_u2"] and noisy["std_u2"]:
            a, b = base["std_u2"]["median"], noisy["std_u2"]["median"]
            paths[kind]["std_u2_measured_rise"] = float(np.sqrt(max(b * b - a * a, 0.0)))
    return dict(t_final=t_final, window=window, rows=rows, paths=paths, noise=_noise_sets())


# ------------------------------------------------------------------------------------------- torque limit


def limit_study(quick: bool, window: float) -> dict:
    t_final = 5.0 if quick else 10.0
    rows = []
    for kind in ("afsmc", "smc_sat", "smc"):
        base = [
            f"controller.kind={kind}",
            f"sim.t_final={t_final}",
            f"sim.transient={window}",
            "sim.save_every=1",
            "actuator.u_max=[2e6, 1e6, 0, 0, 0, 0]",
        ]
        cfg, setup, sc = _config(base)
        um0 = np.asarray(sc.realism.actuator.u_max, float)
        variants = []
        for L in LIMITS:
            um = um0.copy()
            um[0], um[1] = 2 * L, L
            variants.append(dict(realism__actuator__u_max=um))
        batch = stack([with_leaves(sc, **v) for v in variants])
        sol, wall = _run(setup, batch)
        st = _steady(setup, sol)
        whole, _ = _run(dataclasses.replace(setup, save_every=0, transient=0.0), batch)
        stw = _steady(dataclasses.replace(setup, save_every=0, transient=0.0), whole)
        t, u, s = np.asarray(sol.t), np.asarray(sol.u), np.asarray(sol.s)
        t_reach = _reach_time(t, s[:, :, 1], setup.reach_tol)
        for j, L in enumerate(LIMITS):
            sat = np.abs(u[j, :, 1]) >= 0.999 * L if np.isfinite(L) else np.zeros(u.shape[1], bool)
            rows.append(
                dict(
                    controller=kind,
                    limit_u2=None if not np.isfinite(L) else float(L),
                    status=int(st["status"][j]),
                    t_reach_theta2=float(t_reach[j]),
                    peak_u2=float(np.max(np.abs(u[j, :, 1]))),
                    peak_q_whole=float(stw["max_q_steady"][j]),
                    sat_time_s=float(sat.sum() * setup.dt),
                    **{key: float(val[j]) for key, val in st.items() if key != "status"},
                    wall_s=wall,
                )
            )
    _, setup, sc = _config([])
    import jax.numpy as jnp

    from afsmc_jax.core import model

    B0 = np.asarray(model.potential_forces(sc.plant, jnp.asarray(sc.z0), setup.controller.model))
    return dict(t_final=t_final, window=window, rows=rows, gravity_torque_u2_at_start=float(abs(B0[1])))


# ------------------------------------------------------------------------------------------ several seeds


def _draw(seed: int, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: rng.uniform(lo, hi, n) for k, (lo, hi) in MC_BOX.items()}


def seeds_study(quick: bool, window: float, n_mc: int) -> dict:
    t_final = 4.0 if quick else 5.0
    out = {"box": MC_BOX, "n_per_seed": n_mc, "seeds": list(MC_SEEDS), "t_final": t_final, "rows": []}
    keys = ("max_e_theta2", "rms_platform_norm", "tv_u2_per_s", "residual_q")
    for kind in ("afsmc", "smc_sat"):
        cfg, setup, sc = _config(
            [f"controller.kind={kind}", f"sim.t_final={t_final}", f"sim.transient={window}", "sim.save_every=0"]
        )
        for seed in MC_SEEDS:
            d = _draw(seed, n_mc)
            batch = stack(
                [
                    with_leaves(sc, estimate__a_D=d["a_D"][i], estimate__a_C=d["a_C"][i], estimate__a_B=d["a_B"][i])
                    for i in range(n_mc)
                ]
            )
            sol, wall = _run(setup, batch)
            st = _steady(setup, sol)
            ok = st["status"] == 0
            row = dict(controller=kind, seed=seed, n=n_mc, n_ok=int(ok.sum()), wall_s=wall)
            for key in keys:
                x = st[key][ok]
                row[key] = dict(
                    median=bootstrap_ci(x, np.median, seed=seed),
                    q90=bootstrap_ci(x, lambda a, axis=None: np.quantile(a, 0.9, axis=axis), seed=seed),
                )
            out["rows"].append(row)
    # do the seeds agree? every pair of seeds' 95 % intervals overlap, per metric and statistic
    agree = {}
    for kind in ("afsmc", "smc_sat"):
        rs = [r for r in out["rows"] if r["controller"] == kind]
        for key in keys:
            for stat in ("median", "q90"):
                ivs = [r[key][stat][1:] for r in rs]
                agree[f"{kind}:{key}:{stat}"] = bool(max(lo for lo, _ in ivs) <= min(hi for _, hi in ivs))
    out["all_intervals_overlap"] = agree
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/ablations")
    ap.add_argument("--seeds", type=int, default=32, help="noise seeds per noisy case")
    ap.add_argument("--mc", type=int, default=256, help="Monte-Carlo samples per seed in study 4")
    ap.add_argument("--window-start", type=float, default=3.0, help="start of the steady window [s]")
    ap.add_argument("--quick", action="store_true", help="short runs and small batches (a smoke test)")
    args = ap.parse_args(argv)
    if args.seeds < 2 or args.mc < 8:
        ap.error("need --seeds >= 2 and --mc >= 8")
    if args.quick:
        args.seeds, args.mc = min(args.seeds, 4), min(args.mc, 16)
    from afsmc_jax.runtime.quoted import Quoted

    out = checked_out(args.out, ap.error)
    t0 = time.perf_counter()
    w = args.window_start if not args.quick else 2.5
    res = {}
    for name, fn in (
        ("fuzzy", lambda: fuzzy_study(args.quick, w)),
        ("noise", lambda: noise_study(args.quick, w, args.seeds)),
        ("limit", lambda: limit_study(args.quick, w)),
        ("seeds", lambda: seeds_study(args.quick, w, args.mc)),
    ):
        t1 = time.perf_counter()
        res[name] = fn()
        print(f"ablations: {name} done in {time.perf_counter() - t1:.0f} s", file=sys.stderr)
    res["wall_s"] = time.perf_counter() - t0
    res["args"] = vars(args)
    cfg = {"base": _config([])[0], "note": "each study's overrides are listed in the code (experiments/ablations.py)"}
    command = "python experiments/ablations.py " + " ".join(argv or sys.argv[1:])
    with publishing(out, command) as tmp:
        data = save_data(tmp, "results.json", res)  # the report reads the data file, nothing else
        plot_fuzzy(os.path.join(tmp, "fuzzy_gamma.png"), data)
        save_json(os.path.join(tmp, "config.json"), cfg)
        save_versions(tmp)
        quoted = Quoted()
        save_report(tmp, write_report(data, quoted), quoted)
    print(f"ablations -> {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
