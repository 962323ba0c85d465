"""The run's machine and what the speed must not cost: bit-identity over devices, dt and float32 accuracy.

:func:`reduced_metrics` names the metrics through :func:`afsmc_jax.core.metrics.metric_arrays`, the one place
a metric is defined.
"""

from __future__ import annotations

import os
import platform

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.core.batch import simulate_batch, simulate_batch_last, to_batch_first, to_batch_last
from afsmc_jax.core.metrics import metric_arrays
from afsmc_jax.core.params import BoomParams, Estimate, Gains, as_dtype
from afsmc_jax.core.reference import paper_initial_state
from afsmc_jax.core.simulate import Scenario, SimSetup, simulate
from afsmc_jax.runtime.provenance import versions


def machine():
    flags = set()
    model_name = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
                if line.startswith("model name"):
                    model_name = line.split(":", 1)[1].strip()
    except OSError:
        pass

    return dict(
        cpu=model_name,
        cores=os.cpu_count(),
        simd=sorted(f for f in flags if f in {"sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16"}),
        **versions(),
    )


def _identical(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    )


def check_sharding_bit_identical(B=512, n_steps=100):
    """{dtype: {"chunks_over_devices": bool, "spmd_named_sharding": bool}} against one device, same chunk size.

    The first is what :func:`simulate_batch` does with ``devices``; the second splits one chunk's batch axis
    with a NamedSharding (the SPMD partitioner compiles its own program) and is measured for comparison.
    """
    devs = jax.devices()
    if len(devs) < 2:
        return None
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        sc = workload(B, dtype)
        setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0)
        ch = B // len(devs)
        one = simulate_batch(setup, sc, chunk_size=ch, devices=None)
        spread = simulate_batch(setup, sc, chunk_size=ch, devices=devs)
        mesh = Mesh(np.array(devs), ("batch",))
        last = jax.tree_util.tree_map(
            lambda x, mesh=mesh: jax.device_put(
                x, NamedSharding(mesh, PartitionSpec(*([None] * (x.ndim - 1)), "batch"))
            ),
            to_batch_last(sc),
        )
        spmd = to_batch_first(simulate_batch_last(setup, last))
        full = simulate_batch(setup, sc, chunk_size=B, devices=None)
        out[jnp.dtype(dtype).name] = dict(
            chunks_over_devices=_identical(one, spread), spmd_named_sharding=_identical(full, spmd)
        )
    return out


def reduced_metrics(sc: Scenario, dt: float, t_final: float = 3.0, transient: float = 1.0) -> dict:
    """RMS and peak tracking error, peak deflection and RMS u of one run (metrics over t >= transient)."""
    m = simulate(SimSetup(dt=dt, n_steps=int(round(t_final / dt)), save_every=0, transient=transient), sc).metrics
    arrs = metric_arrays(m, dt, transient)
    return {k: arrs[k] for k in ("rms_e", "max_e", "max_q", "rms_u")}


def check_dt_accuracy() -> dict:
    """{dtype: largest relative difference of :func:`reduced_metrics` between dt = 1 ms and dt / 10} (paper run)."""
    out = {}
    for dtype in (jnp.float64, jnp.float32):
        p = as_dtype(BoomParams(), dtype)
        z0, zd0 = paper_initial_state(dtype)
        sc = Scenario(
            plant=p,
            model=p,
            gains=as_dtype(Gains.create(), dtype),
            estimate=as_dtype(Estimate(), dtype),
            z0=z0,
            zdot0=zd0,
        )
        coarse, fine = reduced_metrics(sc, DT), reduced_metrics(sc, DT / 10)
        out[jnp.dtype(dtype).name] = max(float(np.max(np.abs(coarse[k] / fine[k] - 1))) for k in coarse)
    return out


def check_f32_vs_f64(B=256, n_steps=1000):
    setup = SimSetup(dt=DT, n_steps=n_steps, save_every=0, transient=0.5)
    a = simulate_batch(setup, workload(B, jnp.float64))
    b = simulate_batch(setup, workload(B, jnp.float32))
    ok = (np.asarray(a.status) == 0) & (np.asarray(b.status) == 0)

    def rms(s):  # samples that failed before the transient reduced no step (n = 0): nan, excluded below by ok
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(np.asarray(s.metrics.sum_e2)[:, :2] / np.asarray(s.metrics.n)[:, None])

    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(rms(b) - rms(a)) / rms(a)
    return dict(
        samples=B,
        both_ok=int(ok.sum()),
        status_agree=int(np.sum(np.asarray(a.status) == np.asarray(b.status))),
        max_rel_diff_rms_e_theta=float(rel[ok].max()) if ok.any() else None,
    )
