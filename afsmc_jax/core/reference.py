"""Desired trajectory z_d(t) of the paper's scenario (Section IV).

z_d = [2 pi / 3, pi t / 180, 0, 0, 0, 0]: beam 1 held at 120 deg, beam 2 rising at 1 deg/s, no deflection.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def reference_of(setup):
    """The desired trajectory of a run (a function t -> (z_d, zdot_d, zddot_d)): ``setup.reference``, or the
    paper's (``SimSetup.reference = None``)."""
    return paper_reference if setup.reference is None else setup.reference


def paper_reference(t: jax.Array):
    """(z_d, zdot_d, zddot_d), each (6,), at time t [s]."""
    one = jnp.ones_like(t)
    zero = jnp.zeros_like(t)
    rate = jnp.pi / 180
    zd = jnp.stack([2 * jnp.pi / 3 * one, rate * t, zero, zero, zero, zero])
    zdd = jnp.stack([zero, rate * one, zero, zero, zero, zero])
    return zd, zdd, jnp.zeros_like(zd)


def paper_initial_state(dtype=jnp.float64):
    """(z0, zdot0): theta = (2 pi / 3, 0.52) rad, everything else at rest (Section IV)."""
    z0 = jnp.array([2 * jnp.pi / 3, 0.52, 0.0, 0.0, 0.0, 0.0], dtype=dtype)
    return z0, jnp.zeros(6, dtype=dtype)
