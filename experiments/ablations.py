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

GAMMAS = (0.0, 1e-2, 1.0, 1e2, 1e4, 1e6)
LIMITS = (float("inf"), 1e6, 3e5, 1e5, 6e4)
KINDS = ("afsmc", "smc", "smc_sat", "fsmc")
NAMES = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (boundary layer)", "fsmc": "fixed fuzzy SMC"}
TERMS = ("D_hat zddot_r", "C_hat zdot_r", "B_hat", "-A s", "-k")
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


def _stack(scs):
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *scs)


def _run(setup, batch):
    import jax

    import afsmc_jax as af

    t0 = time.perf_counter()
    sol = jax.block_until_ready(af.simulate_batch(setup, batch))
    return sol, time.perf_counter() - t0


def _with(sc, **changes):
    """sc with leaves replaced, named with "__" for ".": gains__gamma=..., realism__sensor__seed=..."""
    import jax.numpy as jnp

    for path, v in changes.items():
        parts = path.split("__")
        objs = [sc]
        for p in parts[:-1]:
            objs.append(getattr(objs[-1], p))
        old = getattr(objs[-1], parts[-1])
        new = jnp.broadcast_to(jnp.asarray(v, jnp.asarray(old).dtype), jnp.shape(old))
        for obj, p in zip(reversed(objs), reversed(parts), strict=True):
            new = obj._replace(**{p: new}) if hasattr(obj, "_replace") else dataclasses.replace(obj, **{p: new})
        sc = new
    return sc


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
        batch = _stack([_with(sc, **v) for v in variants])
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


N_BOOT, LEVEL = 2000, 0.95  # the bootstrap's resamples and the level of every interval of this report


def median_ci(x: np.ndarray, q: float = 0.5, level: float = LEVEL) -> tuple[float, float, float]:
    """The q-quantile of x with a distribution-free order-statistic interval (binomial, normal approximation)."""
    x = np.sort(np.asarray(x, np.float64))
    n = x.size
    z = 1.959963984540054 if level == 0.95 else float(__import__("scipy.stats").stats.norm.ppf(0.5 + level / 2))
    half = z * np.sqrt(n * q * (1 - q))
    lo = int(np.clip(np.floor(n * q - half), 0, n - 1))
    hi = int(np.clip(np.ceil(n * q + half) - 1, 0, n - 1))
    return float(np.quantile(x, q)), float(x[lo]), float(x[hi])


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
            batch = _stack([_with(sc, realism__sensor__seed=sd) for sd in seeds] if noisy else [sc])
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
        batch = _stack([_with(sc, **v) for v in variants])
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


def bootstrap_ci(x, stat, n_boot: int = N_BOOT, seed: int = 0) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    x = np.asarray(x, np.float64)
    idx = rng.integers(0, x.size, (n_boot, x.size))
    bs = stat(x[idx], axis=1)
    tail = (1 - LEVEL) / 2
    return float(stat(x)), float(np.quantile(bs, tail)), float(np.quantile(bs, 1 - tail))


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
            batch = _stack(
                [
                    _with(sc, estimate__a_D=d["a_D"][i], estimate__a_C=d["a_C"][i], estimate__a_B=d["a_B"][i])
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


# ------------------------------------------------------------------------------------------------- report


def _finite(obj):
    """obj with every non-finite float as None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _f(x, spec="{:.3g}"):
    return "n/a" if x is None else spec.format(x)


def _ci(d, spec="{:.3g}"):
    if d is None:
        return "n/a"
    if d["lo"] is None:
        return _f(d["median"], spec)
    return f"{_f(d['median'], spec)} [{_f(d['lo'], spec)}, {_f(d['hi'], spec)}]"


def write_report(res: dict, q=None) -> str:
    """The report from results.json alone; the numbers it derives for its sentences go through ``q`` (a Quoted,
    written as quoted.json beside the report)."""
    fz, nz, lm, sd = res["fuzzy"], res["noise"], res["limit"], res["seeds"]
    from afsmc_jax.core.solution import STATUS_NAMES
    from afsmc_jax.runtime.quoted import Quoted

    q = Quoted() if q is None else q

    L = []
    L.append("# Ablations and controls\n")
    L.append(
        f"Rerun: `python experiments/ablations.py` (code: `experiments/ablations.py`; every number below is read from "
        f"`results.json` by the script that writes this report; configs in `config.json`, versions and commit in "
        f"`versions.json`). The paper's scenario (Section IV), RK4, dt = 1 ms, float64. Steady window: t >= "
        f"{fz['window']:g} s, after the reaching phase (the AFSMC's |s2| stays within its 0.5 layer from "
        f"{_f(_row(fz, 'afsmc', gamma=1.0)['t_reach_theta2'], '{:.2f}')} s). Every metric is an in-scan reduction "
        f"over every step of the window; shares of the fuzzy term from u and k recorded at every step. Total wall time "
        f"{res['wall_s']:.0f} s.\n"
    )
    # 1
    L.append("## 1. The fuzzy term's contribution\n")
    L.append(
        f"{fz['t_final']:g} s runs. gamma = 0 keeps theta_k = 0, hence k = 0: the AFSMC without its fuzzy term, i.e. "
        "the equivalent control plus -A s. share k2 = rms(k2) / rms(u2) over the phase named.\n"
    )
    L.append(
        "| controller | gamma | status | t_reach theta2 [s] | RMS e_theta2 [rad] | max e_theta2 [rad] | "
        "RMS platform err [m] | TV(u2) [N m/s] | u2 power > 20 Hz | share k2 reaching | share k2 steady |\n|"
        + "---|"
        * 11
    )
    for r in fz["rows"]:
        L.append(
            f"| {NAMES[r['controller']]} | {_f(r['gamma'], '{:g}') if r['gamma'] is not None else '-'} | "
            f"{STATUS_NAMES[r['status']]} | {r['t_reach_theta2']:.3f} | {r['rms_e_theta2']:.3g} | "
            f"{r['max_e_theta2']:.3g} | {r['rms_platform_norm']:.3g} | {r['tv_u2_per_s']:.3g} | "
            f"{r['hf_frac_u2']:.2g} | {r['share_k2_reaching']:.2g} | {r['share_k2_steady']:.2g} |"
        )
    p, z0, smcsat = _row(fz, "afsmc", gamma=1.0), _row(fz, "afsmc", gamma=0.0), _row(fz, "smc_sat")
    rel_fuzzy = (p["rms_e_theta2"] - z0["rms_e_theta2"]) / z0["rms_e_theta2"]
    L.append(
        f"\n**Reading.** At the paper's gamma = 1 the fuzzy term is {100 * p['share_k2_whole']:.2g} % of u2 over the "
        f"run ({100 * p['share_k2_reaching']:.2g} % in reaching, {100 * p['share_k2_steady']:.2g} % in the steady "
        f"window). Without it (gamma = 0) the steady RMS e_theta2 is {z0['rms_e_theta2']:.4g} rad against "
        f"{p['rms_e_theta2']:.4g} rad with it (a relative difference of "
        f"{q('fuzzy_rel_diff_rms_e_theta2_gamma1_vs_0', rel_fuzzy, '+.1e')}), "
        f"and the boundary-layer SMC reaches {smcsat['rms_e_theta2']:.3g} rad. So at the paper's gains the tracking "
        "and the absence of chattering are the work of the equivalent control and -A s; the fuzzy term starts to "
        "matter only when gamma is raised by decades (table), as the adaptive gain then integrates the steady "
        "offset of s that the gravity error a_B = 0.7 leaves.\n"
    )
    # 2
    L.append("## 2. Chattering under sensor noise and a 1 kHz digital implementation\n")
    L.append(
        f"{nz['t_final']:g} s runs, window t >= {nz['window']:g} s. Noise (the `sensors` setting of "
        f"docs/realism.md): {', '.join(nz['noise'])}. Noisy cases: medians over the noise seeds that stayed ok, "
        f"with {q('interval_level_pct', 100 * LEVEL, 'g')} % order-statistic intervals in brackets. std(u2) is the "
        "standard deviation of u2 over the window "
        "(running variance in the scan).\n"
    )
    L.append(
        "| controller | condition | seeds ok | RMS e_theta2 [rad] | TV(u2) [N m/s] | u2 power > 20 Hz | "
        "std(u2) [N m] |\n|" + "---|" * 7
    )
    for r in nz["rows"]:
        L.append(
            f"| {NAMES[r['controller']]} | {r['condition']} | {r['n_ok']}/{r['n_seeds']} | {_ci(r['rms_e_theta2'])} | "
            f"{_ci(r['tv_u2_per_s'])} | {_ci(r['hf_frac_u2'], '{:.2g}')} | {_ci(r['std_u2'])} |"
        )
    L.append(
        "\n**The noise's path through the control law.** The Jacobian of each term of u2 with respect to the "
        "measured (z, zdot), at the state the noiseless run reaches at "
        f"{next(iter(nz['paths'].values()))['state_time']:g} s, times the noise's standard deviation (the terms sum to "
        "the library's control law to the relative error given):\n"
    )
    L.append(
        "| controller | "
        + " | ".join(f"std via {t} [N m]" for t in TERMS)
        + " | linear total | measured rise | closure |"
    )
    L.append("|" + "---|" * (len(TERMS) + 4))
    for kind, pth in nz["paths"].items():
        vals = " | ".join(f"{pth['std_u2_per_term'][t]:.3g}" for t in TERMS)
        lin = f"{pth['std_u2_linear_total']:.3g}" if pth["linearisable"] else "(sign: not linearisable)"
        L.append(
            f"| {NAMES[kind]} | {vals} | {lin} | {_f(pth.get('std_u2_measured_rise'))} | {pth['closure_rel']:.1e} |"
        )
    pa = nz["paths"]["afsmc"]["std_u2_per_term_by_input"]
    L.append(
        f"\n**Reading.** For the AFSMC the rate noise enters mainly through D_hat zddot_r = -a_D D lam edot + ...: "
        f"{pa['D_hat zddot_r']['via zdot']:.3g} N m (a_D D22 lam sigma_zdot) against "
        f"{pa['-A s']['via zdot']:.3g} N m through -A s (A sigma_zdot; the angle noise adds "
        f"{pa['-A s']['via z']:.3g} N m there, A lam sigma_z) and "
        f"{nz['paths']['afsmc']['std_u2_per_term']['-k']:.3g} N m through the fuzzy term (the table's -k column), "
        "so the noise-driven chattering is "
        "the equivalent control's, not the switching term's. Every smooth controller shares that path; the SMC-sat "
        "adds K / phi times the noise in s while inside its layer, and the SMC-sign switches on the noise. "
        "The measured rise of std(u2) with the noise is the closed loop's, not just the direct feed-through, so it "
        "need not equal the linear total; it is of the same size where the table shows it.\n"
    )
    # 3
    L.append("## 3. The reaching torque under a torque limit\n")
    peak_over_gravity = _row(lm, "afsmc", limit_u2=None)["peak_u2"] / lm["gravity_torque_u2_at_start"]
    L.append(
        f"{lm['t_final']:g} s runs. The paper's u2 peaks at {_row(lm, 'afsmc', limit_u2=None)['peak_u2']:.3g} N m at "
        f"the start; the gravity torque on axis 2 there is {lm['gravity_torque_u2_at_start']:.3g} N m "
        f"({q('peak_u2_over_gravity', peak_over_gravity, '.0f')}x). "
        "Ideal actuators "
        "saturated at |u2| <= L, |u1| <= 2 L (the modal forces unlimited). peak |q| is over the whole run (in-scan); "
        "sat time = time u2 sits on its limit.\n"
    )
    L.append(
        "| controller | L [N m] | status | t_reach theta2 [s] | sat time [s] | peak \\|q\\| [m] | RMS e_theta2 [rad] | "
        "max e_theta2 [rad] | TV(u2) [N m/s] | u2 power > 20 Hz |\n|" + "---|" * 10
    )
    for r in lm["rows"]:
        L.append(
            f"| {NAMES[r['controller']]} | {_f(r['limit_u2'], '{:.3g}') if r['limit_u2'] else 'none'} | "
            f"{STATUS_NAMES[r['status']]} | {r['t_reach_theta2']:.3f} | {r['sat_time_s']:.3f} | "
            f"{r['peak_q_whole']:.3g} | "
            f"{r['rms_e_theta2']:.3g} | {r['max_e_theta2']:.3g} | {r['tv_u2_per_s']:.3g} | {r['hf_frac_u2']:.2g} |"
        )
    a_inf, a_low = _row(lm, "afsmc", limit_u2=None), _row(lm, "afsmc", limit_u2=LIMITS[-1])
    L.append(
        f"\n**Reading.** With |u2| <= {LIMITS[-1]:.3g} N m the AFSMC's reaching phase lasts "
        f"{a_low['t_reach_theta2']:.2f} s instead of {a_inf['t_reach_theta2']:.2f} s and the peak deflection is "
        f"{a_low['peak_q_whole']:.3g} m instead of {a_inf['peak_q_whole']:.3g} m (u2 sits on its limit for "
        f"{a_low['sat_time_s']:.2f} s). Over the steady window the RMS e_theta2 is {a_low['rms_e_theta2']:.3g} rad "
        f"against {a_inf['rms_e_theta2']:.3g} rad without a limit, and the chattering index "
        f"{a_low['hf_frac_u2']:.2g} against {a_inf['hf_frac_u2']:.2g}. The paper's "
        f"{q('peak_u2_over_gravity', peak_over_gravity, '.0f')}x-gravity reaching "
        "torque is not needed for its "
        f"tracking: a limit of {LIMITS[-1] / lm['gravity_torque_u2_at_start']:.2g}x the gravity torque costs little "
        "once the loop has reached the surface. "
        + (
            "Every run in the table stays ok."
            if all(r["status"] == 0 for r in lm["rows"])
            else "Not every run stays ok: see the status column."
        )
        + "\n"
    )
    # 4
    L.append("## 4. Several seeds: intervals on medians and quantiles\n")
    L.append(
        f"{sd['n_per_seed']} samples per seed, seeds {sd['seeds']}, box {json.dumps(sd['box'])} (uniform), "
        f"{sd['t_final']:g} s runs, window t >= {fz['window']:g} s; statistics over the samples that stayed ok, each "
        f"with a {q('interval_level_pct', 100 * LEVEL, 'g')} % bootstrap interval "
        f"({q('bootstrap_resamples', N_BOOT, 'g')} "
        "resamples).\n"
    )
    keys = ("max_e_theta2", "rms_platform_norm", "tv_u2_per_s", "residual_q")
    L.append(
        "| controller | seed | ok | "
        + " | ".join(f"median {k}" for k in keys)
        + " | "
        + " | ".join(f"q90 {k}" for k in keys)
        + " |\n|"
        + "---|" * (3 + 2 * len(keys))
    )
    for r in sd["rows"]:
        cells = [f"{r[k]['median'][0]:.3g} [{r[k]['median'][1]:.3g}, {r[k]['median'][2]:.3g}]" for k in keys]
        cells += [f"{r[k]['q90'][0]:.3g} [{r[k]['q90'][1]:.3g}, {r[k]['q90'][2]:.3g}]" for k in keys]
        L.append(f"| {NAMES[r['controller']]} | {r['seed']} | {r['n_ok']}/{r['n']} | " + " | ".join(cells) + " |")
    bad = [k for k, v in sd["all_intervals_overlap"].items() if not v]
    L.append(
        "\n**Reading.** "
        + (
            "Every seed's interval overlaps every other's for every metric and statistic: the conclusions do not hang "
            "on a seed at this sample size."
            if not bad
            else f"The seeds' intervals do not all overlap for: {', '.join(bad)} (the rest do)."
        )
        + "\n"
    )
    return "\n".join(L) + "\n"


def _row(study, kind, **match):
    for r in study["rows"]:
        if r["controller"] == kind and all(r.get(k) == v for k, v in match.items()):
            return r
    raise KeyError((kind, match))


def _plots(tmp, res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fz = res["fuzzy"]
    rows = [r for r in fz["rows"] if r["controller"] == "afsmc"]
    g = np.array([max(r["gamma"], 1e-4) for r in rows])
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].semilogx(g, [r["rms_e_theta2"] for r in rows], "o-", label="AFSMC")
    ax[0].axhline(_row(fz, "smc_sat")["rms_e_theta2"], color="C1", ls="--", label="SMC (boundary layer)")
    ax[0].set(xlabel="gamma (gamma = 0 drawn at 1e-4)", ylabel="steady RMS e_theta2 [rad]")
    ax[0].legend(fontsize=8)
    ax[1].loglog(g, [max(r["share_k2_steady"], 1e-12) for r in rows], "o-", label="steady window")
    ax[1].loglog(g, [max(r["share_k2_reaching"], 1e-12) for r in rows], "s-", label="reaching phase")
    ax[1].set(xlabel="gamma (gamma = 0 drawn at 1e-4)", ylabel="rms(k2) / rms(u2) [-]")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(tmp, "fuzzy_gamma.png"), dpi=120)
    plt.close(fig)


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
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions
    from afsmc_jax.runtime.quoted import Quoted

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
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
    with staging_dir(out) as tmp:
        with open(os.path.join(tmp, "results.json"), "w") as fh:
            json.dump(_finite(res), fh, indent=1, allow_nan=False)
        with open(os.path.join(tmp, "results.json")) as fh:  # the report reads the data file, nothing else
            data = json.load(fh)
        _plots(tmp, data)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump(cfg, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        quoted = Quoted()
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(write_report(data, quoted))
        quoted.write(tmp)
        publish_dir(
            tmp, out, last="REPORT.md", command="python experiments/ablations.py " + " ".join(argv or sys.argv[1:])
        )
    print(f"ablations -> {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
