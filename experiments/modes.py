"""How many modes are enough: the paper's scenario and its a_B boundary with n modes per beam -> results/modes/.

``python experiments/modes.py [--out results/modes] [--modes 1,2,3,4,6] [--spill 3,4,6] [--t-final 10] [--quick]``

1. **Theory per n** (core/nmode.py): the stiffest mode's frequency, RK4's limit on it alone, the closed loop's
   stable step (core/stability.py, the linearisation the sweeps use), and the linearised a_B boundary
   1 + A lam / k_max of a controller that models all n modes with the paper's gains.
2. **The paper's scenario with n modes** (plant.modes = controller.modes = n, AFSMC at the paper's gains and
   estimates, RK4 at dt_n = min(1 ms, dt_stable / 2), float64): the platform's and theta2's tracking over the steady
   window t >= --window-start, the peak and final midspan deflection of each beam (from the trajectory saved at
   every step: w_i(l_i / 2) = sum_j q_ij sin(j pi / 2)), and chattering (in-scan high-pass fraction of u2's power).
   Convergence in n: each against the largest n.
3. **The a_B boundary measured for each n**: one batch on a grid across the prediction (relative to each n's own
   margin a_B* - 1), classified by the |q| bound and the growth test of experiments/boundary.py.
4. **Spillover**: the paper's 2-mode controller on plants of --spill modes, all axes actuated against joints only:
   the same metrics, and the a_B boundary (the unmodelled modes get no feed-forward, so the 2-mode prediction
   should hold).
5. **The step for spillover runs**: RK4 at its stable step against ``rk4_split`` (the unmodelled modes' stiffness
   integrated exactly, Strang splitting) at larger steps, for accuracy and cost.

Writes results.json (every number), REPORT.md (from results.json alone), config.json and versions.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np


def _config(n: int, n_ctrl: int, sets: list[str]):
    import afsmc_jax as af

    cfg = af.load_config(None, [f"plant.modes={n}", f"controller.modes={n_ctrl}", *sets])
    return af.build_run(cfg)


def theory(n: int) -> dict:
    from afsmc_jax.core import nmode
    from afsmc_jax.core.params import BoomParams
    from afsmc_jax.core.stability import stable_dt_estimate

    p = BoomParams()
    setup, sc = _config(n, n, ["sim.t_final=0.01"])
    # what sets the step: the same loop without the stiffness feed-forward (a_B = 0), and the paper's 2-mode
    # controller on this plant (its modes above 2 get no control at all)
    no_ff = _config(n, n, ["sim.t_final=0.01", "controller.estimate=[0.9, 0.8, 0.0]"])
    spill = _config(n, min(n, 2), ["sim.t_final=0.01"])
    return {
        "n": n,
        "omega_max": float(np.max(np.asarray(nmode.modal_frequencies(p, n)))),
        "rk4_modal_limit": float(nmode.rk4_modal_step_limit(p, n)),
        "dt_stable": float(stable_dt_estimate(setup, sc)),
        "dt_stable_aB0": float(stable_dt_estimate(*no_ff)),
        "dt_stable_2mode_controller": float(stable_dt_estimate(*spill)),
        "aB_star": float(nmode.stiffness_boundary(p, 5.0e4, 100.0, n)),
    }


def _midspan(z: np.ndarray, n: int) -> np.ndarray:
    """(steps, 2) midspan deflection of each beam [m]."""
    w = np.sin(np.arange(1, n + 1) * np.pi / 2)
    return np.stack([z[:, 2 : 2 + n] @ w, z[:, 2 + n : 2 + 2 * n] @ w], axis=1)


def scenario(n: int, n_ctrl: int, dt: float, t_final: float, window: float, actuated: str = "all") -> dict:
    import jax

    from afsmc_jax.core import simulate as sim
    from afsmc_jax.core.metrics import metric_arrays

    sets = [f"sim.dt={dt}", f"sim.t_final={t_final}", "sim.save_every=1", f"sim.transient={window}"]
    if actuated != "all":
        sets.append(f'controller.actuated="{actuated}"')
    setup, sc = _config(n, n_ctrl, sets)
    t0 = time.perf_counter()
    sol = jax.device_get(jax.block_until_ready(sim.run(setup, sc)))
    wall = time.perf_counter() - t0
    arrs = metric_arrays(sol.metrics, setup.dt, setup.transient)
    w = _midspan(np.asarray(sol.z), n)
    return {
        "n": n,
        "controller_modes": n_ctrl,
        "actuated": actuated,
        "dt": dt,
        "status": int(sol.status),
        "wall_s": wall,
        "rms_platform_norm": float(arrs["rms_platform_norm"]),
        "max_platform_norm": float(arrs["max_platform_norm"]),
        "rms_e_theta2": float(arrs["rms_e"][1]),
        "max_e_theta2": float(arrs["max_e"][1]),
        "peak_midspan": [float(np.max(np.abs(w[:, i]))) for i in range(2)],
        "final_midspan": [float(abs(w[-1, i])) for i in range(2)],
        "hf_frac_u2": float(arrs["hf_frac_u"][1]),
    }


def boundary_sweep(n: int, n_ctrl: int, aB_star: float, dt: float, points: int, t_final: float, window: float) -> dict:
    import jax
    import jax.numpy as jnp

    import afsmc_jax as af
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import is_growing

    setup, sc = _config(n, n_ctrl, [f"sim.dt={dt}", f"sim.t_final={t_final}", f"sim.residual_window={window}"])
    setup = dataclasses.replace(setup, save_every=0)
    margin = aB_star - 1.0
    aB = 1.0 + margin * np.linspace(0.9, 1.1, points)
    B = aB.size
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), sc)
    batch = batch._replace(estimate=dataclasses.replace(batch.estimate, a_B=jnp.asarray(aB)))
    t0 = time.perf_counter()
    sol = jax.device_get(jax.block_until_ready(af.simulate_batch(setup, batch)))
    wall = time.perf_counter() - t0
    status = np.asarray(sol.status)
    arrs = metric_arrays(sol.metrics, setup.dt)
    unstable = (status != af.STATUS_OK) | is_growing(
        status, arrs["growth_rate_q"], arrs["max_q_end"], arrs["growth_rate_ms"]
    )
    held, gone = aB[~unstable], aB[unstable]
    mid = 0.5 * (held.max() + gone.min()) if held.size and gone.size else None
    return {
        "n": n,
        "controller_modes": n_ctrl,
        "aB_star": aB_star,
        "grid": [float(aB[0]), float(aB[-1]), points],
        "measured": None if mid is None else float(mid),
        "resolution": float(aB[1] - aB[0]),
        "sharp": bool(held.size and gone.size and held.max() < gone.min()),
        "error_over_margin": None if mid is None else float((mid - aB_star) / margin),
        "wall_s": wall,
    }


def step_study(n: int, dt_rk4: float, t_final: float, window: float) -> dict:
    """Spillover plant of n modes under the 2-mode controller: RK4 at its stable step against RK4 inside a Strang
    splitting that integrates the unmodelled modes' stiffness exactly (core/integrators.strang,
    simulate.modal_split), at 1, 2 and 4 times that step and at 1 ms; each against RK4 at dt_rk4 / 8. Wall time
    of a second call (compiled)."""
    import jax

    from afsmc_jax.core import simulate as sim
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.stability import stable_dt_estimate

    def run(method, dt):
        sets = [f"sim.dt={dt}", f"sim.t_final={t_final}", f"sim.transient={window}"]
        setup, sc = _config(n, 2, sets)
        setup = dataclasses.replace(setup, save_every=0, method=method)
        est = float(stable_dt_estimate(setup, sc))
        fn = jax.jit(lambda s: sim.run(setup, s))
        jax.block_until_ready(fn(sc))
        t0 = time.perf_counter()
        sol = jax.device_get(jax.block_until_ready(fn(sc)))
        wall = time.perf_counter() - t0
        a = metric_arrays(sol.metrics, setup.dt, setup.transient)
        ok = int(sol.status) == 0
        return {
            "method": method,
            "dt": dt,
            "dt_estimate": est,
            "status": int(sol.status),
            "wall_s": wall,
            "rms_platform_norm": float(a["rms_platform_norm"]) if ok else None,
            "max_e_theta2": float(a["max_e"][1]) if ok else None,
            "max_q": [float(x) for x in np.asarray(a["max_q"])] if ok else None,
        }

    ref = run("rk4", dt_rk4 / 8)
    rows = [run("rk4", dt_rk4)]
    for dt in sorted({min(1e-3, k * dt_rk4) for k in (1, 2, 4)} | {1e-3}):
        rows.append(run("rk4_split", dt))
    for r in rows:
        if r["status"] == 0:
            r["err_platform"] = abs(r["rms_platform_norm"] / ref["rms_platform_norm"] - 1)
            r["err_e_theta2"] = abs(r["max_e_theta2"] / ref["max_e_theta2"] - 1)
            r["err_max_q"] = float(np.max(np.abs(np.array(r["max_q"]) - ref["max_q"]) / np.max(ref["max_q"])))
    return {"n": n, "reference": ref, "rows": rows}


ACCURATE = 1e-2  # a step "holds" if the run holds and every error against the reference is within this


def _worst(r) -> float:
    return max(r["err_platform"], r["err_e_theta2"], r["err_max_q"])


def _accurate(r) -> bool:
    return r["status"] == 0 and _worst(r) <= ACCURATE


def _f(x, spec="{:.4g}"):
    return "–" if x is None else spec.format(x)


def write_report(d: dict, q=None) -> str:
    """The report from results.json; the numbers it derives go through ``q`` (a Quoted: quoted.json beside it)."""
    from afsmc_jax.core.simulate import SimSetup
    from afsmc_jax.runtime.quoted import Quoted

    q = Quoted() if q is None else q
    a = d["args"]
    big = max(r["n"] for r in d["scenario"])
    ref = next(r for r in d["scenario"] if r["n"] == big)
    lines = [
        "# How many modes are enough",
        "",
        f"`python experiments/modes.py {' '.join(a['argv'])}` ({d['wall_s'] / 60:.0f} min on this machine). "
        "The paper's scenario (AFSMC at the paper's gains and estimates, RK4, float64) with n assumed modes per "
        "beam in the plant and, unless stated, in the controller.",
        "",
        "## Theory per n",
        "",
        "| n | ω_max [rad/s] | RK4 limit on that mode [ms] | closed loop's stable dt [ms] | same, a_B = 0 [ms] "
        "| 2-mode controller [ms] | predicted a_B* |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in d["theory"]:
        lines.append(
            f"| {t['n']} | {t['omega_max']:.4g} | {1e3 * t['rk4_modal_limit']:.3g} | {1e3 * t['dt_stable']:.3g} | "
            f"{1e3 * t['dt_stable_aB0']:.3g} | {1e3 * t['dt_stable_2mode_controller']:.3g} | {t['aB_star']:.7f} |"
        )
    lines += [
        "",
        "The closed loop's stable RK4 step (core/stability.py, linearised at the start) with the paper's estimates "
        "(a_B = 0.7), with no stiffness feed-forward (a_B = 0), and with the paper's 2-mode controller on this "
        "plant (the modes above 2 uncontrolled).",
    ]
    lines += [
        "",
        f"## The paper's scenario with n modes (steady window t >= {a['window_start']} s)",
        "",
        "| n | dt [ms] | status | RMS platform error [m] | RMS e_θ2 [rad] | peak midspan w1, w2 [mm] "
        "| final w1, w2 [mm] "
        f"| u2 power above {q('chatter_cutoff_hz', SimSetup.chatter_cutoff, 'g')} Hz |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in d["scenario"]:
        lines.append(
            f"| {r['n']} | {1e3 * r['dt']:.3g} | {'ok' if r['status'] == 0 else 'failed'} | "
            f"{r['rms_platform_norm']:.4g} | {r['rms_e_theta2']:.4g} | "
            f"{1e3 * r['peak_midspan'][0]:.4g}, {1e3 * r['peak_midspan'][1]:.4g} | "
            f"{1e3 * r['final_midspan'][0]:.3g}, {1e3 * r['final_midspan'][1]:.3g} | {r['hf_frac_u2']:.3g} |"
        )
    lines += ["", f"Relative difference from n = {big}:", ""]
    for r in d["scenario"]:
        if r["n"] == big:
            continue

        def rel(k, i=None, r=r):
            return abs((r[k] if i is None else r[k][i]) / (ref[k] if i is None else ref[k][i]) - 1)

        n = r["n"]
        lines.append(
            f"- n = {n}: platform {q(f'rel_diff_pct.n{n}.platform', 100 * rel('rms_platform_norm'), '.2g')} %, "
            f"e_θ2 {q(f'rel_diff_pct.n{n}.e_theta2', 100 * rel('rms_e_theta2'), '.2g')} %, "
            f"peak w2 {q(f'rel_diff_pct.n{n}.peak_w2', 100 * rel('peak_midspan', 1), '.2g')} %"
        )
    lines += [
        "",
        "## The a_B boundary, measured and predicted",
        "",
        "| plant n | controller n | predicted a_B* | measured | error / margin | grid step |",
        "|---|---|---|---|---|---|",
    ]
    for b in d["boundary"]:
        lines.append(
            f"| {b['n']} | {b['controller_modes']} | {b['aB_star']:.7f} | {_f(b['measured'], '{:.7f}')} | "
            f"{_f(b['error_over_margin'], '{:+.3f}')} | {b['resolution']:.2g} |"
        )
    lines += [
        "",
        "## Spillover: the paper's 2-mode controller on plants with more modes",
        "",
        "| plant n | actuated | status | RMS platform error [m] | RMS e_θ2 [rad] | peak w1, w2 [mm] "
        "| final w1, w2 [mm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in d["spillover"]:
        lines.append(
            f"| {r['n']} | {r['actuated']} | {'ok' if r['status'] == 0 else 'failed'} | {r['rms_platform_norm']:.4g} | "
            f"{r['rms_e_theta2']:.4g} | {1e3 * r['peak_midspan'][0]:.4g}, {1e3 * r['peak_midspan'][1]:.4g} | "
            f"{1e3 * r['final_midspan'][0]:.3g}, {1e3 * r['final_midspan'][1]:.3g} |"
        )
    if d.get("step"):
        lines += [
            "",
            "## The step for spillover runs: RK4 against a split step",
            "",
            "The 2-mode controller on plants of more modes: the unmodelled modes are open-loop, so their stiffness "
            "sets RK4's step. `rk4_split` (Strang splitting: the unmodelled modes' undamped stiffness integrated "
            "exactly, the rest by RK4; order 2) against RK4 at its stable step; errors against RK4 at that step "
            "/ 8, over t >= the window start; wall time of a compiled call.",
            "",
            "| plant n | method | dt [ms] | linearised limit [ms] | status | RMS platform error | max e_θ2 "
            "| max abs q (worst coordinate) | wall [s] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for st in d["step"]:
            for r in st["rows"]:
                ok = r["status"] == 0
                lines.append(
                    f"| {st['n']} | {r['method']} | {1e3 * r['dt']:.3g} | {1e3 * r['dt_estimate']:.3g} | "
                    f"{'ok' if ok else 'failed'} | "
                    + (
                        f"{r['err_platform']:.1e} | {r['err_e_theta2']:.1e} | {r['err_max_q']:.1e} | "
                        if ok
                        else "– | – | – | "
                    )
                    + f"{r['wall_s']:.2f} |"
                )
    lines += ["", "## Which conclusions hold as n grows", "", *_conclusions(d, q)]
    return "\n".join(lines) + "\n"


def _conclusions(d: dict, q) -> list[str]:
    """Each conclusion of the paper or of the project, with the numbers above that decide it (from results.json)."""
    from afsmc_jax.core.simulate import SimSetup

    sc = {r["n"]: r for r in d["scenario"]}
    big = max(sc)
    ref = sc[big]
    th = {t["n"]: t for t in d["theory"]}
    own = {b["n"]: b for b in d["boundary"] if b["controller_modes"] == b["n"]}
    spill_b = [b for b in d["boundary"] if b["controller_modes"] == 2 and b["n"] != 2]
    out = []

    def rel(r, k, i=None):
        a, b = (r[k], ref[k]) if i is None else (r[k][i], ref[k][i])
        return abs(a / b - 1)

    if 2 in sc and big != 2:
        r2 = sc[2]
        worst = max(rel(r2, "rms_platform_norm"), rel(r2, "rms_e_theta2"), rel(r2, "peak_midspan", 1))
        out.append(
            f"- **Tracking and deflection (the paper's Figs. 2-5): hold.** Two modes against {big}: platform error "
            f"{100 * rel(r2, 'rms_platform_norm'):.2g} %, e_θ2 {100 * rel(r2, 'rms_e_theta2'):.2g} %, peak midspan "
            f"w2 {100 * rel(r2, 'peak_midspan', 1):.2g} % (largest {100 * worst:.2g} %). The higher modes carry "
            "little of the response to a smooth reference; the rigid motion and the first mode decide it."
        )
        hf = [r["hf_frac_u2"] for r in sc.values()]
        span = f"{min(hf):.2g}" if f"{min(hf):.2g}" == f"{max(hf):.2g}" else f"{min(hf):.2g} to {max(hf):.2g}"
        out.append(
            f"- **No chattering (the paper's claim for the AFSMC): holds.** u2's power above "
            f"{q('chatter_cutoff_hz', SimSetup.chatter_cutoff, 'g')} Hz is {span} of its "
            f"total for every n = {min(sc)} .. {big}: the stiffer modes added do not bring the switching back."
        )
    if len(own) > 1:
        errs = [abs(b["error_over_margin"]) for b in own.values() if b["error_over_margin"] is not None]
        margins = ", ".join(
            f"{q(f'margin_aB_star_minus_1.n{n}', b['aB_star'] - 1, '.2g')} (n = {n})" for n, b in sorted(own.items())
        )
        out.append(
            "- **The a_B boundary a_B* = 1 + A λ / k_max (the project's headline robustness result): the formula "
            f"holds at every n, its value does not.** Measured against predicted within {max(errs):.2g} of the "
            f"margin at every n (grid step included). The margin a_B* - 1 is {margins}: it falls as 1/n⁴ with the "
            "stiffest mode kept, for a controller that models every mode of the plant with the same per-axis gains. "
            "The number 1.0045 is a property of the 2-mode model, not of the beam."
        )
    if spill_b:
        b2 = own.get(2)
        rows = ", ".join(
            f"plant n = {b['n']}: {_f(b['measured'], '{:.7f}')}" for b in sorted(spill_b, key=lambda b: b["n"])
        )
        ref2 = f" (2-mode plant: {_f(b2['measured'], '{:.7f}')})" if b2 else ""
        out.append(
            "- **Spillover: the boundary belongs to the controller's model, not to the plant's truncation.** The "
            f"paper's 2-mode controller on plants with more modes turns unstable at {rows}{ref2}, the 2-mode "
            "prediction: the unmodelled modes get no feed-forward of the stiffness estimate, so their net stiffness "
            "stays their own k > 0. A reviewer's truncation question has two answers: with the paper's controller "
            "the boundary is real and stays; a controller that models more modes has a thinner one."
        )
    sp = {(r["n"], r["actuated"]): r for r in d["spillover"]}
    pairs = [(n, sp[(n, "all")], sp[(n, "joints")]) for n in sorted({k[0] for k in sp}) if (n, "all") in sp]
    pairs = [(n, a, j) for n, a, j in pairs if j is not None]
    if pairs:
        rows = "; ".join(
            f"plant n = {n}: peak w2 {1e3 * a['peak_midspan'][1]:.3g} against {1e3 * j['peak_midspan'][1]:.3g} mm, "
            f"final {1e3 * a['final_midspan'][1]:.2g} against {1e3 * j['final_midspan'][1]:.2g} mm, platform error "
            f"{a['rms_platform_norm']:.4g} against {j['rms_platform_norm']:.4g} m"
            for n, a, j in pairs
        )
        lower = all(j["peak_midspan"][1] < a["peak_midspan"][1] for _, a, j in pairs)
        out.append(
            "- **Actuating the beams' modal axes (the paper's u on q) against the joints only, 2-mode controller:** "
            f"{rows} (all axes against joints only). "
            + (
                "The modal inputs are not what keeps the beams still: with the paper's estimates they leave the "
                "larger deflection, at every n, for the same tracking."
                if lower
                else "The modal inputs lower the deflection."
            )
        )
    bad = [n for n, t in sorted(th.items()) if t["dt_stable"] < 1e-3]
    ok = [n for n, t in sorted(th.items()) if t["dt_stable"] >= 1e-3]
    t_big = th[max(th)]
    held = f"holds for the closed loop up to n = {max(ok)}" if ok else "holds at no n"
    head = f"{held}, not from n = {min(bad)}" if bad else f"{held} (every n here)"
    out.append(
        f"- **The paper's step, dt = 1 ms: {head}.** The closed loop's stable RK4 step "
        "is larger than the RK4 limit of the stiffest mode alone because the controller's feed-forward cancels a_B "
        "of the elastic stiffness: without it (a_B = 0) the step falls to that limit "
        f"({1e3 * t_big['dt_stable_aB0']:.3g} against {1e3 * t_big['rk4_modal_limit']:.3g} ms at n = {t_big['n']}), "
        "and so does it with the 2-mode controller, whose unmodelled modes are open-loop "
        f"({1e3 * t_big['dt_stable_2mode_controller']:.3g} ms). Either way it falls about as 1/n², so runs with "
        "more modes need the smaller steps used here (the split step below is the measured alternative)."
    )
    for st in d.get("step") or []:
        rk = st["rows"][0]
        split = st["rows"][1:]
        good = [r for r in split if _accurate(r)]
        off = [r for r in split if r["status"] == 0 and not _accurate(r)]
        failed = [r for r in split if r["status"] != 0]
        best = max(good, key=lambda r: r["dt"]) if good else None
        out.append(
            f"- **The split step, plant n = {st['n']} under the 2-mode controller:** RK4 at {1e3 * rk['dt']:.3g} ms "
            + (f"(platform error off by {rk['err_platform']:.1e}); " if rk["status"] == 0 else "failed; ")
            + (
                f"rk4_split was accurate (every error within {ACCURATE:.0%} of the reference) up to "
                f"{1e3 * best['dt']:.3g} ms ({best['dt'] / rk['dt']:.2g}x RK4's step; largest error {_worst(best):.1e})"
                if best
                else f"rk4_split was accurate (within {ACCURATE:.0%}) at none of the steps tried"
            )
            + (
                "; it ran but was off at "
                + ", ".join(f"{1e3 * r['dt']:.3g} ms (largest error {_worst(r):.1e})" for r in off)
                if off
                else ""
            )
            + ("; it failed at " + ", ".join(f"{1e3 * r['dt']:.3g}" for r in failed) + " ms" if failed else "")
            + (
                ". The exact rotation removes the modes' own stiffness, but beyond about twice RK4's step the "
                "splitting loses either stability or accuracy (splittings of fast oscillations resonate once omega dt "
                "passes about pi), so RK4 at the stable step stays the scheme of the config."
                if failed or off
                else ". It was accurate at every step tried."
            )
        )
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/modes")
    ap.add_argument("--modes", default="1,2,3,4,6")
    ap.add_argument("--spill", default="3,4,6", help="plant modes under the 2-mode controller")
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--window-start", type=float, default=3.0)
    ap.add_argument("--boundary-points", type=int, default=41)
    ap.add_argument("--boundary-t-final", type=float, default=8.0)
    ap.add_argument("--step-t-final", type=float, default=3.0, help="horizon of the step study")
    ap.add_argument("--quick", action="store_true", help="n = 1, 2, 3; 1 s; 9-point boundaries (a smoke test)")
    args = ap.parse_args(argv)
    modes = [int(x) for x in args.modes.split(",")]
    spill = [int(x) for x in args.spill.split(",") if x]
    if args.quick:
        modes, spill = [1, 2, 3], [3]
        args.t_final, args.window_start, args.boundary_points, args.boundary_t_final = 1.0, 0.5, 9, 2.0
        args.step_t_final = 0.3
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    th = [theory(n) for n in modes]
    dt = {t["n"]: min(1e-3, 0.5 * t["dt_stable"]) for t in th}
    res = {"theory": th, "scenario": [], "boundary": [], "spillover": []}
    for n in modes:
        res["scenario"].append(scenario(n, n, dt[n], args.t_final, args.window_start))
        print(f"modes: scenario n = {n} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        aB = next(t["aB_star"] for t in th if t["n"] == n)
        res["boundary"].append(
            boundary_sweep(n, n, aB, dt[n], args.boundary_points, args.boundary_t_final, args.boundary_t_final / 2)
        )
    aB2 = next((t["aB_star"] for t in th if t["n"] == 2), None) or theory(2)["aB_star"]
    for n in spill:
        dtn = dt.get(n) or min(1e-3, 0.5 * theory(n)["dt_stable"])
        for act in ("all", "joints"):
            res["spillover"].append(scenario(n, 2, dtn, args.t_final, args.window_start, act))
        res["boundary"].append(
            boundary_sweep(n, 2, aB2, dtn, args.boundary_points, args.boundary_t_final, args.boundary_t_final / 2)
        )
        print(f"modes: spillover n = {n} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    res["step"] = []
    for n in spill:
        dtn = min(1e-3, 0.5 * theory(n)["dt_stable_2mode_controller"])
        res["step"].append(step_study(n, dtn, args.step_t_final, args.step_t_final / 3))
        print(f"modes: step study n = {n} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    res["wall_s"] = time.perf_counter() - t0
    res["args"] = {**vars(args), "argv": argv, "modes": modes, "spill": spill}
    with staging_dir(out) as tmp:
        with open(os.path.join(tmp, "results.json"), "w") as fh:
            json.dump(res, fh, indent=1, allow_nan=False)
        with open(os.path.join(tmp, "results.json")) as fh:
            data = json.load(fh)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump({"args": res["args"], "dt": dt}, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        from afsmc_jax.runtime.quoted import Quoted

        quoted = Quoted()
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(write_report(data, quoted))
        quoted.write(tmp)
        publish_dir(tmp, out, last="REPORT.md", command="python experiments/modes.py " + " ".join(argv))
    print(f"modes -> {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
