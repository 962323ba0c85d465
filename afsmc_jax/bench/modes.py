"""Throughput against the number of assumed modes per beam, and the structured solve against a generic one.

For n = 1 .. 8 (``plant.modes = controller.modes = n``): the paper's closed loop (AFSMC at the paper's gains, RK4,
each sample with its own a_B in [0.9, 1.0], inside every n's stability boundary) on one device and one compiled
chunk of B, timed by :func:`~afsmc_jax.bench.workload.time_median`. The step of each n is the stable step
min(1 ms, dt_stable / 2) (core/stability.py), so two rates are reported: sample-steps/s (the cost of one step) and
simulated sample-seconds per wall second (what a sweep of a fixed horizon sees: the step also shrinks as n^-2).

And the mass solve alone, batch-last on B samples: the block Schur complement of :func:`nmode.solve_mass` against
``jnp.linalg.solve`` (batched LU) on the assembled (2 + 2n) x (2 + 2n) D, same D, same right-hand side.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import afsmc_jax as af
from afsmc_jax.bench.workload import stable_batch, time_median
from afsmc_jax.core import nmode
from afsmc_jax.core.batch import simulate_batch_last
from afsmc_jax.core.params import BoomParams, as_dtype
from afsmc_jax.core.stability import stable_dt_estimate
from afsmc_jax.runtime.quoted import Quoted

MODES = (1, 2, 3, 4, 6, 8)


def _scenario(n: int, B: int, n_steps: int, dtype, seed: int = 0):
    cfg = af.load_config(None, [f"plant.modes={n}", f"controller.modes={n}", "sim.t_final=0.01"])
    setup, sc = af.build_run(cfg)
    dt = min(1e-3, 0.5 * float(stable_dt_estimate(setup, sc)))
    # the XLA loop for every n (the fused step has n = 2 only), so that the rows compare the number of modes alone
    setup = dataclasses.replace(setup, dt=dt, n_steps=n_steps, save_every=0, transient=0.0, kernel="xla")
    return setup, stable_batch(sc, B, dtype, seed)


def bench_loop(n: int, B: int, n_steps: int, dtype=jnp.float32, repeats: int = 3) -> dict:
    """One n: the closed loop's rate on one device, one chunk of B, batch-last."""
    setup, sc = _scenario(n, B, n_steps, dtype)
    fn = jax.jit(simulate_batch_last, static_argnums=0)
    first, med, ts = time_median(lambda: fn(setup, sc).status, repeats)
    status = np.asarray(fn(setup, sc).status)
    return dict(
        n=n,
        dof=2 + 2 * n,
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        dt=setup.dt,
        compile_s=max(first - med, 0.0),
        median_s=med,
        sample_steps_per_s=B * n_steps / med,
        simulated_s_per_s=B * n_steps * setup.dt / med,
        failed=int(np.sum(status != 0)),
    )


def bench_solve(n: int, B: int, dtype=jnp.float32, repeats: int = 5, inner: int = 200) -> dict:
    """One n: ``inner`` mass solves of a batch of B (batch last), structured against batched LU."""
    N = 2 + 2 * n
    rng = np.random.default_rng(n)
    p = as_dtype(BoomParams(), dtype)
    z = jnp.asarray(np.concatenate([rng.uniform(0, np.pi, (2, B)), rng.uniform(-0.05, 0.05, (2 * n, B))]), dtype)
    r = jnp.asarray(rng.normal(size=(N, B)), dtype)

    def structured(z, r):
        def body(_, x):
            return nmode.solve_mass(nmode.mass_blocks(p, z + 1e-9 * x, n), r, n)

        return jax.lax.fori_loop(0, inner, body, r)

    def lu(z, r):
        def body(_, x):
            zz = z + 1e-9 * x
            D = jax.vmap(lambda zi: nmode.mass_matrix(p, zi, n), in_axes=1)(zz)  # (B, N, N)
            return jnp.linalg.solve(D, r.T[..., None])[..., 0].T

        return jax.lax.fori_loop(0, inner, body, r)

    out = dict(n=n, dof=N, B=B, dtype=jnp.dtype(dtype).name, solves=inner)
    xs = {}
    for name, f in (("structured", structured), ("lu", lu)):
        fj = jax.jit(f)
        _, med, _ = time_median(lambda fj=fj: fj(z, r), repeats)
        out[f"{name}_ns_per_sample"] = 1e9 * med / (inner * B)
        xs[name] = np.asarray(fj(z, r))
    out["lu_over_structured"] = out["lu_ns_per_sample"] / out["structured_ns_per_sample"]
    out["max_rel_diff"] = float(np.max(np.abs(xs["structured"] - xs["lu"])) / np.max(np.abs(xs["lu"])))
    return out


def bench_modes(B: int = 1024, n_steps: int = 300, modes=MODES, dtype=jnp.float32, repeats: int = 3) -> dict:
    """{"loop": [bench_loop per n], "solve": [bench_solve per n]}."""
    return dict(
        loop=[bench_loop(n, B, n_steps, dtype, repeats) for n in modes],
        solve=[bench_solve(n, B, dtype, repeats) for n in modes],
    )


def text(res, q=None) -> str:
    """The bench report's section (empty when not measured); ``q`` (a runtime.quoted.Quoted) records the ratios it
    derives."""
    q = q or Quoted()
    m = res.get("modes")
    if not m:
        return ""
    lp = m["loop"]
    base = next((r for r in lp if r["n"] == 2), lp[0])
    rows = "\n".join(
        f"| {r['n']} | {r['dof']} | {1e3 * r['dt']:.3g} | {r['sample_steps_per_s']:.3g} | "
        f"{q('modes_vs_n2.' + str(r['n']), r['sample_steps_per_s'] / base['sample_steps_per_s'], '.2f')} | "
        f"{r['simulated_s_per_s']:.3g} | "
        f"{r['compile_s']:.1f} | {r['failed']} |"
        for r in lp
    )
    srows = "\n".join(
        f"| {s['n']} | {s['dof']} | {s['structured_ns_per_sample']:.3g} | {s['lu_ns_per_sample']:.3g} | "
        f"{s['lu_over_structured']:.2g} | {s['max_rel_diff']:.1e} |"
        for s in m["solve"]
    )
    return f"""## Throughput against the number of modes (`afsmc_jax/bench/modes.py`)

The paper's closed loop with n assumed modes per beam in plant and controller, the XLA loop for every n \
(`sim.kernel = "xla"`; the fused step has n = 2 only), {lp[0]["dtype"]}, one device, one chunk of \
{lp[0]["B"]}, {lp[0]["n_steps"]} steps at each n's stable step min(1 ms, dt_stable / 2):

| n | DOF | dt [ms] | sample-steps/s | vs n = 2 | simulated s per s | compile [s] | diverged |
|---|---|---|---|---|---|---|---|
{rows}

The mass solve alone ({m["solve"][0]["B"]} samples batch-last, {m["solve"][0]["solves"]} solves, \
{m["solve"][0]["dtype"]}): the block Schur complement over the rigid 2x2 block (the modal block is diagonal for \
every n) against `jnp.linalg.solve` (batched LU) on the assembled D:

| n | DOF | Schur [ns/sample] | LU [ns/sample] | LU / Schur | largest difference / largest x |
|---|---|---|---|---|---|
{srows}
"""
