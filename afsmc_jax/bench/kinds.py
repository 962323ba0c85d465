"""Throughput of every built-in controller kind on the paper's closed loop, and the backend each one runs on.

Each kind at its default gains (``controller.kind = <kind>``, everything else the paper's), one device, one compiled
chunk of B samples with their own a_B in [0.9, 1.0] (inside the stability boundary), batch-last, timed by
:func:`~afsmc_jax.bench.workload.time_median`; ``sim.kernel = "auto"`` as a user runs it, so the row says which
backend ran (the fused step covers AFSMC only; the others fall back to the XLA loop, core/backends.py) and the AFSMC
is also timed on the XLA loop, the baseline of the same run.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import afsmc_jax as af
from afsmc_jax.bench.workload import stable_batch, time_median
from afsmc_jax.core import backends
from afsmc_jax.core.batch import simulate_batch_last
from afsmc_jax.core.controllers import KINDS


def _scenario(kind: str, kernel: str, B: int, n_steps: int, dtype, seed: int = 0):
    x64 = "true" if jnp.dtype(dtype) == jnp.float64 else "false"
    cfg = af.load_config(None, [f'controller.kind="{kind}"', f'sim.kernel="{kernel}"', f"sim.x64={x64}"])
    setup, sc = af.build_run(cfg)
    setup = dataclasses.replace(setup, n_steps=n_steps, save_every=0, transient=0.0)
    return setup, stable_batch(sc, B, dtype, seed)


def bench_kind(kind: str, B: int, n_steps: int, dtype=jnp.float32, repeats: int = 3, kernel: str = "auto") -> dict:
    """One kind: its rate and the backend it ran on."""
    setup, sc = _scenario(kind, kernel, B, n_steps, dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", backends.KernelFallbackWarning)  # the row says it: "backend"
        native = backends.choose(setup, sc)
        fn = jax.jit(simulate_batch_last, static_argnums=0)
        first, med, _ = time_median(lambda: fn(setup, sc).status, repeats)
        status = np.asarray(fn(setup, sc).status)
    return dict(
        kind=kind,
        kernel=kernel,
        backend="xla" if native is None else native.name,
        B=B,
        n_steps=n_steps,
        dtype=jnp.dtype(dtype).name,
        compile_s=max(first - med, 0.0),
        median_s=med,
        sample_steps_per_s=B * n_steps / med,
        failed=int(np.sum(status != 0)),
    )


def bench_kinds(B: int, n_steps: int, dtype=jnp.float32, repeats: int = 3, kinds=KINDS) -> list[dict]:
    """Every kind with ``sim.kernel = "auto"``, then the AFSMC on the XLA loop (the baseline); each row's rate
    against it in ``vs_afsmc_xla``."""
    rows = [bench_kind(k, B, n_steps, dtype, repeats) for k in kinds]
    base = bench_kind("afsmc", B, n_steps, dtype, repeats, kernel="xla")
    rows.append(base)
    for r in rows:  # in the data, so that the report quotes it (tools/report_numbers.py)
        r["vs_afsmc_xla"] = r["sample_steps_per_s"] / base["sample_steps_per_s"]
    return rows


__all__ = ["bench_kind", "bench_kinds"]
