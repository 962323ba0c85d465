"""External force at the work platform (the tip of beam 2), as generalised forces on the arm.

A force F = (F_x, F_y) [N] at the platform does virtual work F . d(platform_position) = (J^T F) . dz with
J = d platform_position / dz (2, 6), so it enters the equations of motion as Q = J^T F (6,) [N m, N m, N, N, N, N].
The pinned-pinned modes vanish at the tip, so J has zeros in the deflection columns: a tip force excites the
beams only through the inertial coupling (like joint-only actuation does).

Kinds (static, ``RealismSpec.disturbance``)::

    "none"      F = 0                               (the paper)
    "constant"  F = force                           for all t
    "step"      F = force for t >= t_on, else 0
    "wind"      F = force + w(t) for t >= t_on      w: band-limited random wind, per axis
                w[k+1] = a w[k] + sqrt(1 - a^2) wind_std n[k],  a = exp(-2 pi wind_cutoff dt)

The wind is a first-order low-pass of white noise (cutoff wind_cutoff [Hz]) discretised exactly at the
integration step, so w is stationary with standard deviation wind_std [N]; w(0) is drawn from the stationary
law; w is held over each step. Its noise comes from the sample's seed (``sensors.standard_normals``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.params import BoomParams, pytree_dataclass

DISTURBANCES = ("none", "constant", "step", "wind")


@pytree_dataclass
class DisturbanceParams:
    """force (2,) [N] (constant value, step height or mean wind); t_on () [s]; wind_std (2,) [N];
    wind_cutoff () [Hz]."""

    force: Any = dataclasses.field(default_factory=lambda: np.zeros(2))
    t_on: Any = 0.0
    wind_std: Any = dataclasses.field(default_factory=lambda: np.zeros(2))
    wind_cutoff: Any = 1.0


def platform_jacobian_T(p: BoomParams, z: jax.Array, F: jax.Array) -> jax.Array:
    """J(z)^T F: (6,) generalised forces of a platform force F (2,) [N] (J = d platform_position / dz)."""
    s1, c1, s2, c2 = jnp.sin(z[0]), jnp.cos(z[0]), jnp.sin(z[1]), jnp.cos(z[1])
    q1 = p.l1 * (-s1 * F[0] + c1 * F[1])
    q2 = p.l2 * (-s2 * F[0] + c2 * F[1])
    zero = jnp.zeros_like(z[2:])
    return jnp.concatenate([jnp.stack([q1, q2]), zero])


def platform_force(kind: str, dp: DisturbanceParams, t, wind: jax.Array) -> jax.Array:
    """F(t) (2,) of the chosen kind; ``wind`` (2,) is the current state of the wind filter
    (used by "wind" only)."""
    on = t >= dp.t_on
    if kind == "constant":
        return dp.force
    if kind == "step":
        return jnp.where(on, dp.force, 0.0)
    if kind == "wind":
        return jnp.where(on, dp.force + wind, 0.0)
    raise ValueError(f"disturbance.kind must be one of {DISTURBANCES}, got {kind!r}")


def wind_update(dp: DisturbanceParams, wind: jax.Array, n: jax.Array, dt) -> jax.Array:
    """One exact step of the wind filter with standard normals n (2,)."""
    a = jnp.exp(-2 * jnp.pi * dp.wind_cutoff * dt)
    return a * wind + jnp.sqrt(1 - a * a) * dp.wind_std * n
