"""Sliding-mode controllers of the folding-boom arm (paper Section III), one sample per call.

Sign conventions (the paper's are inconsistent between e = z_d - z and zdot_r = zdot - s; these are used
throughout the package)::

    e = z - z_d,  edot = zdot - zdot_d,  s = edot + lam e,
    zdot_r = zdot_d - lam e,  zddot_r = zddot_d - lam edot      (so zdot = zdot_r + s)

All four kinds share u = D_hat zddot_r + C_hat zdot_r + B_hat - A s - k  (eqs. 4 and 5) and differ in k:

* ``afsmc``   -- k_i = theta_k_i^T xi(s_i), d theta_k_i / dt = gamma_i s_i xi(s_i), theta_k(0) = 0 (eqs. 7, 9);
* ``smc``     -- k = K sgn(s) (eq. 4);
* ``smc_sat`` -- k = K sat(s / phi), a boundary layer of width phi;
* ``fsmc``    -- the same fuzzy basis with fixed consequents theta_k_i = K_i alpha / max|alpha|
                 (for the paper's centres K [-1, -1/2, 0, 1/2, 1]): a smooth fuzzy approximation of K sat.

D_hat = a_D D, C_hat = a_C C, B_hat = a_B B of the controller's model variant, evaluated at the measured state.
Shapes: z, zdot, s, k, u (6,); theta_k (6, 5) -- or (6, B), (6, 5, B) with a batch on the last axis
(see model.py: the code acts entrywise along the coordinate and rule axes).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from . import model
from .fuzzy import fuzzy_basis
from .params import BoomParams, Estimate, Gains

KINDS = ("afsmc", "smc", "smc_sat", "fsmc")


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static choices of the controller: its kind and the model variant of D_hat, C_hat, B_hat."""

    kind: str = "afsmc"
    model: str = "consistent"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"controller.kind must be one of {KINDS}, got {self.kind!r}")
        if self.model not in model.VARIANTS:
            raise ValueError(f"controller.model must be one of {model.VARIANTS}, got {self.model!r}")

    @property
    def adaptive(self) -> bool:
        return self.kind == "afsmc"


class ControlOutput(NamedTuple):
    u: jax.Array  # (6,) generalised forces
    s: jax.Array  # (6,) sliding variable
    k: jax.Array  # (6,) switching / fuzzy gain term
    theta_dot: jax.Array  # (6, 5) adaptation rate of theta_k (zeros for non-adaptive kinds)


Reference = Callable[[jax.Array], tuple]


def equivalent_control(
    spec: ControllerSpec, mp: BoomParams, est: Estimate, z, zdot, zdot_r, zddot_r
) -> jax.Array:
    """u_hat = a_D D zddot_r + a_C C(z, zdot) zdot_r + a_B B(z): (6,)."""
    D = model.mass_entries(mp, z, spec.model)
    Cv = model.coriolis_times(mp, z, zdot, zdot_r, spec.model)
    B = model.potential_forces(mp, z, spec.model)
    return est.a_D * model.mass_times(D, zddot_r) + est.a_C * Cv + est.a_B * B


def switching_term(spec: ControllerSpec, gains: Gains, s: jax.Array, theta: jax.Array):
    """(k, theta_dot) of the chosen kind."""
    if spec.kind == "smc":
        return gains.K * jnp.sign(s), jnp.zeros_like(theta)
    if spec.kind == "smc_sat":
        return gains.K * jnp.clip(s / gains.phi, -1.0, 1.0), jnp.zeros_like(theta)
    xi = fuzzy_basis(s, gains.centers, gains.widths)
    if spec.kind == "fsmc":
        scale = jnp.max(jnp.abs(gains.centers), axis=1, keepdims=True)
        theta_fixed = gains.K[:, None] * gains.centers / scale
        return jnp.sum(theta_fixed * xi, axis=1), jnp.zeros_like(theta)
    k = jnp.sum(theta * xi, axis=1)
    return k, gains.gamma[:, None] * s[:, None] * xi


def control(
    spec: ControllerSpec,
    gains: Gains,
    est: Estimate,
    mp: BoomParams,
    reference: Reference,
    t: jax.Array,
    z: jax.Array,
    zdot: jax.Array,
    theta: jax.Array,
) -> ControlOutput:
    """The control law at time t [s] for the measured state (z, zdot) and adaptive parameters theta (6, 5)."""
    with jax.named_scope(f"controller_{spec.kind}"):
        # the reference is common to a batch: give it trailing unit axes to broadcast against (6, *batch)
        zd, zdd, zddd = (r.reshape(r.shape + (1,) * (z.ndim - 1)) for r in reference(t))
        e = z - zd
        edot = zdot - zdd
        s = edot + gains.lam * e
        zdot_r = zdd - gains.lam * e
        zddot_r = zddd - gains.lam * edot
        u_hat = equivalent_control(spec, mp, est, z, zdot, zdot_r, zddot_r)
        k, theta_dot = switching_term(spec, gains, s, theta)
        u = u_hat - gains.A * s - k
        return ControlOutput(u=u, s=s, k=k, theta_dot=theta_dot)
