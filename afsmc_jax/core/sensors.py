"""Measurement of (z, zdot) by the controller: additive Gaussian noise and a delay of whole samples.

Noise: z_meas = z + noise_z * n_z, zdot_meas = zdot + noise_zdot * n_zd with n ~ N(0, 1) drawn from
``fold_in(fold_in(fold_in(PRNGKey(seed), stream), PURPOSE), step)`` -- one key per (sample, integration step),
so a run is reproducible from its seed, independent of the batch it sits in and of the chunking, and two
samples with different (seed, stream) see different noise. ``stream`` lets a sweep give each sample its own
stream under one seed (set it to the sample index). With a batch on the last axis the per-sample generator is
vmapped over that axis. The delay itself is a ring buffer in the scan carry (see simulate.py).

Units: noise_z (6,) [rad, rad, m, m, m, m] standard deviations, noise_zdot (6,) [rad/s, m/s]; seed, stream ()
integers (stored as any numeric dtype; cast to uint32 here).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.params import N_DOF, pytree_dataclass

PURPOSE_SENSOR = 0
PURPOSE_WIND = 1
PURPOSE_WIND_INIT = 2


@pytree_dataclass
class SensorParams:
    """noise_z (6,), noise_zdot (6,): noise standard deviations; seed, stream (): random stream of the sample."""

    noise_z: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    noise_zdot: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    seed: Any = dataclasses.field(default_factory=lambda: np.int32(0))
    stream: Any = dataclasses.field(default_factory=lambda: np.int32(0))


def standard_normals(seed, stream, purpose: int, step, shape: tuple, dtype) -> jax.Array:
    """N(0, 1) draws of ``shape + batch`` where batch = seed.shape (samples on the trailing axes)."""
    seed = jnp.asarray(seed)
    stream = jnp.broadcast_to(jnp.asarray(stream), seed.shape)

    def one(sd, st):
        key = jax.random.PRNGKey(sd.astype(jnp.uint32))
        key = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, st.astype(jnp.uint32)), purpose), step)
        return jax.random.normal(key, shape, dtype)

    if seed.ndim == 0:
        return one(seed, stream)
    out = jax.vmap(one, out_axes=-1)(seed.reshape(-1), stream.reshape(-1))
    return out.reshape(shape + seed.shape)


def measure(sp: SensorParams, step, z: jax.Array, zdot: jax.Array):
    """(z_meas, zdot_meas) at integration step ``step`` (one noise draw per step)."""
    n = standard_normals(sp.seed, sp.stream, PURPOSE_SENSOR, step, (2, z.shape[0]), z.dtype)
    return z + sp.noise_z * n[0], zdot + sp.noise_zdot * n[1]
