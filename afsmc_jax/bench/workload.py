"""What the benchmark times and how: the closed-loop workload at dt = 1 ms and the timing protocol.

Every figure of ``afsmc bench`` (and of :mod:`afsmc_jax.bench.grad_memory`) runs :func:`workload`: the paper's
closed loop, every sample with its own estimate factors and gains. :func:`time_median` is the protocol of the
throughput rows: one untimed call (compile plus first run), then the median of ``repeats`` timed calls.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.params import BoomParams, Estimate, Gains, as_dtype
from afsmc_jax.core.reference import paper_initial_state
from afsmc_jax.core.simulate import Scenario

DT = 1e-3


def workload(B: int, dtype, seed: int = 0) -> Scenario:
    """B samples with their own (a_D, a_C, a_B) and gains; a_B > ~1.005 leaves the bending modes with negative
    net stiffness ((1 - a_B) k_q + A lam < 0), so the a_B range [0.5, 1.03] makes some samples diverge."""
    rng = np.random.default_rng(seed)
    p = as_dtype(BoomParams(), dtype)
    z0, zd0 = paper_initial_state(dtype)
    lam = rng.uniform(60, 140, (B, 1)) * np.ones((1, 6))
    A = rng.uniform(2e4, 8e4, (B, 1)) * np.ones((1, 6))
    g = Gains.create()
    # every gain at its default, broadcast over the batch, but lam and A drawn per sample
    drawn = {"lam": jnp.asarray(lam, dtype), "A": jnp.asarray(A, dtype)}
    gains = Gains(
        **{
            f.name: drawn.get(
                f.name, jnp.broadcast_to(jnp.asarray(getattr(g, f.name), dtype), (B, *np.shape(getattr(g, f.name))))
            )
            for f in dataclasses.fields(Gains)
        }
    )
    est = Estimate(
        a_D=jnp.asarray(rng.uniform(0.6, 1.2, B), dtype),
        a_C=jnp.asarray(rng.uniform(0.5, 1.2, B), dtype),
        a_B=jnp.asarray(rng.uniform(0.5, 1.03, B), dtype),
    )
    bcast = lambda t: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B, *jnp.shape(x))), t)  # noqa: E731
    return Scenario(plant=bcast(p), model=bcast(p), gains=gains, estimate=est, z0=bcast(z0), zdot0=bcast(zd0))


def stable_batch(sc: Scenario, B: int, dtype, seed: int = 0) -> Scenario:
    """One run's scenario as B samples (batch last) in ``dtype``, each with its own a_B in [0.9, 1.0]: inside the
    stability boundary of every n and controller kind the bench compares (bench/modes.py, bench/kinds.py)."""
    rng = np.random.default_rng(seed)
    sc = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (B, *jnp.shape(x))), sc)
    sc = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=jnp.asarray(rng.uniform(0.9, 1.0, B), dtype)))
    sc = sc._replace(plant=as_dtype(sc.plant, dtype), model=as_dtype(sc.model, dtype), gains=as_dtype(sc.gains, dtype))
    return to_batch_last(sc)


def time_median(fn, repeats):
    """(compile plus first call [s], median of ``repeats`` further calls [s], their times), ``block_until_ready``."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return first, float(np.median(ts)), ts
