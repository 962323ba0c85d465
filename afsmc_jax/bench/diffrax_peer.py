"""The peer a JAX user would write first: ``vmap`` over diffrax's ``diffeqsolve`` on the project's own closed loop.

The right-hand side is :func:`afsmc_jax.core.simulate.closed_loop_rhs` (the continuous AFSMC closed loop of the
bench workload, every sample with its own estimate and gains), so the peers differ in the integrator and its
loop only. Two solvers, float32 and float64, on one device (so the ratio is per core):

* **fixed-step RK4 at dt = 1 ms** (classical RK4 as a diffrax Butcher tableau; diffrax ships none), the same
  scheme and step as the project: the final states agree with the project's run to rounding (checked);
* **Tsit5 with a PID step-size controller** at rtol 1e-6, atol 1e-9 (what a diffrax user reaches for); its rate
  is reported as equivalent sample-steps/s (samples x simulated time / 1 ms per wall second) beside the number of
  steps it took. The vmapped adaptive solve steps every sample until the slowest one is done.

Beside them, in the same call, the project on one device and one chunk of the same batch. The batch is the bench
workload with a_B clipped to 1 (no sample diverges). ``diffrax`` is in the
``bench`` extra (``pip install -e '.[bench]'``); without it :func:`bench_diffrax` returns None and the bench says so.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench.workload import DT, time_median, workload
from afsmc_jax.core.batch import simulate_batch
from afsmc_jax.core.simulate import SimSetup, closed_loop_rhs


def available() -> bool:
    try:
        import diffrax  # noqa: F401
    except ImportError:
        return False
    return True


def _rk4_solver():
    import diffrax  # deferred: an optional or heavy dependency, loaded on use

    class RK4(diffrax.AbstractERK):
        """Classical Runge-Kutta, order 4 (no error estimate: fixed steps only)."""

        tableau = diffrax.ButcherTableau(
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            c=np.array([0.5, 0.5, 1.0]),
        )
        interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    return RK4()


def _one_sample(setup, solver: str, n_steps: int, max_steps: int):
    """sample Scenario -> ((z, zdot) at t = n_steps dt, steps taken)."""
    import diffrax  # deferred: an optional or heavy dependency, loaded on use

    t1 = n_steps * DT

    def solve(sc):
        f, (z0, zd0, th0, ode0) = closed_loop_rhs(setup, sc)
        assert ode0 == (), "the bench workload has no option with a continuous state"
        # (diffrax's loop takes array leaves only: the options' empty state stays outside)
        term = diffrax.ODETerm(lambda t, y, args: f(t, (*y, ()))[0][:3])
        y0 = (z0, zd0, th0)
        if solver == "rk4":
            kw = dict(solver=_rk4_solver(), dt0=DT, stepsize_controller=diffrax.ConstantStepSize(), max_steps=n_steps)
        else:
            kw = dict(
                solver=diffrax.Tsit5(),
                dt0=DT,
                stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-9),
                max_steps=max_steps,
            )
        sol = diffrax.diffeqsolve(term, t0=0.0, t1=t1, y0=y0, saveat=diffrax.SaveAt(t1=True), throw=False, **kw)
        z, zdot = sol.ys[0][-1], sol.ys[1][-1]
        return (z, zdot), sol.stats["num_accepted_steps"] + sol.stats["num_rejected_steps"]

    return solve


def bench_diffrax(B: int, n_steps: int, dtype, repeats: int = 3, tsit5_steps: int | None = None) -> dict | None:
    """{"rk4": ..., "tsit5": ..., "project": ...} on one device; None without diffrax."""
    if not available():
        return None

    sc = workload(B, dtype)
    # a_B clipped to 1: no sample diverges (an adaptive solver would spend max_steps on one that does, and the
    # vmapped solve waits for it); the project and both solvers run this same batch
    est = sc.estimate
    sc = sc._replace(estimate=dataclasses.replace(est, a_B=jnp.minimum(est.a_B, jnp.asarray(1.0, est.a_B.dtype))))
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, transient=0.0)
    out = {"B": B, "dtype": jnp.dtype(dtype).name, "n_steps": n_steps}

    proj = lambda: simulate_batch(setup, sc, chunk_size=B)  # noqa: E731
    _, med, _ = time_median(proj, repeats)
    sol = proj()
    out["project"] = dict(median_s=med, sample_steps_per_s=B * n_steps / med)
    z_ref = np.asarray(sol.final[0])
    ok = np.asarray(sol.status) == 0

    n_t = tsit5_steps or n_steps
    for name, n in (("rk4", n_steps), ("tsit5", n_t)):
        fn = jax.jit(jax.vmap(_one_sample(setup, name, n, max_steps=50 * n)))
        first, med, _ = time_median(lambda fn=fn: fn(sc), repeats)
        (z, _), steps = fn(sc)
        steps = np.asarray(steps)
        r = dict(
            n_steps=n,
            compile_s=max(first - med, 0.0),
            median_s=med,
            sample_steps_per_s=B * n / med,
            steps_taken_median=float(np.median(steps)),
            steps_taken_max=int(steps.max()),
        )
        if name == "rk4":
            # the same scheme and step: the samples that held agree with the project's run to rounding
            z = np.asarray(z)
            scale = np.maximum(np.abs(z_ref[ok]).max(axis=0), 1e-12)
            r["max_rel_diff_vs_project"] = float(np.max(np.abs(z[ok] - z_ref[ok]) / scale)) if ok.any() else None
        out[name] = r
    return out


def text(res, q=None) -> str:
    """The diffrax rows of the bench report; the project / diffrax ratios go through ``q`` (a Quoted) if given."""
    d = res.get("diffrax")
    if d is None:
        return "diffrax: not installed (`pip install -e '.[bench]'`), so not measured."
    rows = []
    for r in d:
        p = r["project"]["sample_steps_per_s"]
        for name, label in (("rk4", "RK4, fixed dt = 1 ms"), ("tsit5", "Tsit5, PID, rtol 1e-6")):
            x = r[name]
            extra = (
                f"final state within {x['max_rel_diff_vs_project']:.1e} of the project's"
                if name == "rk4" and x.get("max_rel_diff_vs_project") is not None
                else f"{x['steps_taken_median']:.0f} steps median, {x['steps_taken_max']} max, for {x['n_steps']} ms"
            )
            ratio = p / x["sample_steps_per_s"]
            key = f"project_over_diffrax.{r['dtype']}.{name}"
            ratio_s = q(key, ratio, ".2g") if q else format(ratio, ".2g")
            rows.append(
                f"| {r['dtype']} | {label} | {x['sample_steps_per_s']:.3g} | {p:.3g} | {ratio_s}x "
                f"| {x['compile_s']:.1f} | {extra} |"
            )
    b = d[0]
    return (
        f"diffrax, `vmap` over `diffeqsolve` on the project's own right-hand side (`afsmc_jax/bench/diffrax_peer.py`), "
        f"one device against the project on one device (per core), B = {b['B']}, {b['n_steps']} steps, the workload "
        "with a_B clipped to 1 (no sample diverges):\n\n"
        "| dtype | diffrax solver | diffrax sample-steps/s | project, same run | project / diffrax | "
        "diffrax compile [s] | note |\n|---|---|---|---|---|---|---|\n" + "\n".join(rows)
    )
