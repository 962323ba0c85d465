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
import os
import sys
import time

import numpy as np

from afsmc_jax.runtime.report import checked_out, publishing, save_data, save_json, save_report, save_versions
from afsmc_jax.studies.modes.report import write_report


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
    out = checked_out(args.out, ap.error)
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
    from afsmc_jax.runtime.quoted import Quoted

    with publishing(out, "python experiments/modes.py " + " ".join(argv)) as tmp:
        data = save_data(tmp, "results.json", res)  # the report reads the data file, nothing else
        save_json(os.path.join(tmp, "config.json"), {"args": res["args"], "dt": dt})
        save_versions(tmp)
        quoted = Quoted()
        save_report(tmp, write_report(data, quoted), quoted)
    print(f"modes -> {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
