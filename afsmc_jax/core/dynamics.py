"""The plant and controller models by number of modes: n = 2 is the hand-written 6-DOF model (:mod:`.model`, bit for
bit the paper's truncation), any other n the general assumed-mode model (:mod:`.nmode`).

The number of modes is read from the coordinate axis (N = 2 + 2n entries), so it is static under ``jit``: a Scenario
whose z0 has 10 rows is a 4-mode plant. Every function takes one sample, or a batch on trailing axes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import model, nmode
from afsmc_jax.core.params import BoomParams


def modes_of(v) -> int:
    """n of a coordinate vector (N, ...) with N = 2 + 2n."""
    N = v.shape[0]
    if N < 4 or N % 2:
        raise ValueError(f"a state has 2 + 2n coordinates (n modes per beam), got {N}")
    return (N - 2) // 2


def check_variant(variant: str, n: int, what: str) -> None:
    """The printed ("paper") model exists for n = 2 only; ValueError naming ``what`` otherwise."""
    if variant == "paper" and n != 2:
        raise ValueError(f"{what} = 'paper' is the printed 2-mode model; with {n} modes use 'consistent' or 'full'")
    if n == 2:
        if variant not in model.VARIANTS:
            raise ValueError(f"{what} must be one of {model.VARIANTS}, got {variant!r}")
    else:
        nmode.check(n, variant)


def acceleration(p: BoomParams, z, zdot, u, variant: str):
    """zddot of the plant with len(z) = 2 + 2n."""
    n = modes_of(z)
    if n == 2:
        return model.acceleration(p, z, zdot, u, variant)
    return nmode.acceleration(p, z, zdot, u, n, variant)


def inverse_dynamics(p: BoomParams, z, zdot, zdot_r, zddot_r, variant: str):
    """(D zddot_r, C(z, zdot) zdot_r, B(z)), each (N, ...): the terms of the equivalent control."""
    n = modes_of(z)
    if n == 2:
        D = model.mass_entries(p, z, variant)
        return (
            model.mass_times(D, zddot_r),
            model.coriolis_times(p, z, zdot, zdot_r, variant),
            model.potential_forces(p, z, variant),
        )
    blocks = nmode.mass_blocks(p, z, n, variant)
    return (
        nmode.mass_times(blocks, zddot_r, n),
        nmode.coriolis_times(p, z, zdot, zdot_r, n, variant),
        nmode.potential_forces(p, z, n, variant),
    )


def joint_coupling(p: BoomParams, z, qdot, variant: str):
    """(2, ...) H qdot: the inertial coupling of the deflection rates into the joint rows of D (at the given z)."""
    n = modes_of(z)
    if n == 2:
        D = model.mass_entries(p, z, variant)
        return jnp.stack([D.a1 * (qdot[0] - 0.5 * qdot[1]) + D.hc * qdot[2], D.a2 * (qdot[2] - 0.5 * qdot[3])])
    _, _, _, a1, a2, hc, _, _ = nmode.mass_blocks(p, z, n, variant)
    q1, q2 = qdot[:n], qdot[n:]
    return jnp.stack([jnp.sum(a1 * q1 + hc * q2, axis=0), jnp.sum(a2 * q2, axis=0)])


def modal_stiffness(p: BoomParams, n: int) -> jax.Array:
    """(2n,) modal stiffness [N/m]."""
    return model.modal_stiffness(p) if n == 2 else nmode.modal_stiffness(p, n)


def coords(n: int) -> tuple[str, ...]:
    """Coordinate names: theta1, theta2, q11 .. q1n, q21 .. q2n."""
    return nmode.coords(n)


def controller_index(n_plant: int, n_ctrl: int):
    """Indices of the controller's coordinates in the plant's state: the angles and the first n_ctrl modes of each
    beam (a controller designed on fewer modes than the plant has)."""
    if n_ctrl > n_plant:
        raise ValueError(f"controller.modes = {n_ctrl} exceeds plant.modes = {n_plant}")
    return np.concatenate([[0, 1], 2 + np.arange(n_ctrl), 2 + n_plant + np.arange(n_ctrl)])
