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

Beyond the paper (all off by default; docs/realism.md), chosen statically in :class:`ControllerSpec` with their
array parameters in :class:`ControllerOptions`:

* ``actuated = "joints"`` -- only u1, u2 exist. The law is the same AFSMC on the rigid joint subsystem: the
  controller's model evaluated at q = qdot = 0 (the rigid-body 2x2 G, C, B with z_d's q = 0, so s_q = 0 and
  k_q = 0), u_q = 0. Optional deflection-rate feedback through the joints, u_theta += K_qd H_hat qdot with
  H_hat = a_D H the inertial coupling of the controller's model: the modes gain energy at the rate
  -(H qdot)^T theta_ddot, and the extra torque adds S^-1 K_qd H qdot to theta_ddot (S the joint inertia seen
  by a fast torque), so it drains them at K_qd (H qdot)^T S^-1 (H qdot) >= 0.
* adaptive-law modifications ``adaptation`` (a tuple of "sigma", "projection", "deadzone"), applied in that
  order to theta_dot = gamma s xi: sigma-modification - sigma theta (leakage); a dead zone (theta_dot = 0 on
  an axis where |s_i| < deadzone_i); projection onto the box |theta| <= theta_max (the outward component of
  theta_dot is removed on the face of the box; the simulator also clips theta after each step).
Shapes: z, zdot, s, k, u (6,); theta_k (6, 5) -- or (6, B), (6, 5, B) with a batch on the last axis
(see model.py: the code acts entrywise along the coordinate and rule axes).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import dynamics
from afsmc_jax.core.fuzzy import fuzzy_basis
from afsmc_jax.core.params import N_DOF, BoomParams, Estimate, Gains, pytree_dataclass

KINDS = ("afsmc", "smc", "smc_sat", "fsmc")
ACTUATED = ("all", "joints")
ADAPTATION_MODS = ("sigma", "projection", "deadzone")


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static choices of the controller: its kind and the model variant of D_hat, C_hat, B_hat."""

    kind: str = "afsmc"
    model: str = "consistent"
    actuated: str = "all"  # "all" (paper) or "joints" (u1, u2 only)
    adaptation: tuple = ()  # adaptive-law modifications, a subset of ADAPTATION_MODS
    modes: int = 2  # modes per beam in the controller's model (its gains, s, theta: 2 + 2 modes axes)

    def __post_init__(self):
        if self.actuated not in ACTUATED:
            raise ValueError(f"controller.actuated must be one of {ACTUATED}, got {self.actuated!r}")
        object.__setattr__(self, "adaptation", tuple(self.adaptation))
        for mod in self.adaptation:
            if mod not in ADAPTATION_MODS:
                raise ValueError(f"controller.adaptation entries must be in {ADAPTATION_MODS}, got {mod!r}")
        if self.kind not in KINDS:
            raise ValueError(f"controller.kind must be one of {KINDS}, got {self.kind!r}")
        dynamics.check_variant(self.model, self.modes, "controller.model")

    @property
    def adaptive(self) -> bool:
        return self.kind == "afsmc"


@pytree_dataclass
class ControllerOptions:
    """Array parameters of the options beyond the paper (each used only when its static switch is on).

    sigma (6,): leakage of the sigma-modification [1/s]; theta_max (6,): bound of |theta_k_i| [unit of k];
    deadzone (6,): no adaptation on axis i while |s_i| < deadzone_i [unit of s];
    qdot_gain (): deflection-rate feedback gain K_qd of joint-only actuation [1/s] (0: none).
    """

    sigma: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    theta_max: Any = dataclasses.field(default_factory=lambda: np.full(N_DOF, np.inf))
    deadzone: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    qdot_gain: Any = 0.0


class ControlOutput(NamedTuple):
    u: jax.Array  # (6,) generalised forces
    s: jax.Array  # (6,) sliding variable
    k: jax.Array  # (6,) switching / fuzzy gain term
    theta_dot: jax.Array  # (6, 5) adaptation rate of theta_k (zeros for non-adaptive kinds)


Reference = Callable[[jax.Array], tuple]


def equivalent_control(spec: ControllerSpec, mp: BoomParams, est: Estimate, z, zdot, zdot_r, zddot_r) -> jax.Array:
    """u_hat = a_D D zddot_r + a_C C(z, zdot) zdot_r + a_B B(z): (N,) of the controller's model (N = len(z))."""
    Dz, Cv, B = dynamics.inverse_dynamics(mp, z, zdot, zdot_r, zddot_r, spec.model)
    return est.a_D * Dz + est.a_C * Cv + est.a_B * B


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


def modify_adaptation(spec: ControllerSpec, opts: ControllerOptions, s, theta, theta_dot):
    """theta_dot of the plain law with the modifications listed in ``spec.adaptation`` (in a fixed order)."""
    if "sigma" in spec.adaptation:
        theta_dot = theta_dot - opts.sigma[:, None] * theta
    if "deadzone" in spec.adaptation:
        theta_dot = jnp.where((jnp.abs(s) < opts.deadzone)[:, None], 0.0, theta_dot)
    if "projection" in spec.adaptation:
        tmax = opts.theta_max[:, None]
        out = ((theta >= tmax) & (theta_dot > 0)) | ((theta <= -tmax) & (theta_dot < 0))
        theta_dot = jnp.where(out, 0.0, theta_dot)
    return theta_dot


def project_theta(spec: ControllerSpec, opts: ControllerOptions, theta):
    """theta clipped to the box of the projection (identity when "projection" is off)."""
    if "projection" in spec.adaptation:
        tmax = opts.theta_max[:, None]
        return jnp.clip(theta, -tmax, tmax)
    return theta


def _rigid(v):
    """v with the deflection entries set to zero (entrywise, so batches on trailing axes work)."""
    return jnp.concatenate([v[:2], jnp.zeros_like(v[2:])])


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
    opts: ControllerOptions | None = None,
) -> ControlOutput:
    """The control law at time t [s] for the measured state (z, zdot) and adaptive parameters theta (N_c, 5).

    ``opts`` holds the array parameters of the options beyond the paper (None: the paper's law; the static
    switches in ``spec`` must then be at their defaults).

    z, zdot are the plant's (2 + 2 n_plant coordinates); a controller designed on fewer modes
    (``spec.modes`` < n_plant) measures the angles and its own modes only, and its modal forces act on those
    modes: the unmodelled modes get no input of their own (u is zero there) and are seen by nobody.
    """
    n_plant = dynamics.modes_of(z)
    if spec.modes != n_plant:
        idx = dynamics.controller_index(n_plant, spec.modes)
        out = control(spec, gains, est, mp, reference, t, z[idx], zdot[idx], theta, opts)
        return out._replace(u=jnp.zeros_like(z).at[idx].set(out.u))
    if opts is None:
        if spec.actuated != "all" or spec.adaptation:
            raise ValueError("controller options (actuated, adaptation) need ControllerOptions")
        return _control(spec, gains, est, mp, reference, t, z, zdot, theta)
    if spec.actuated == "all":
        out = _control(spec, gains, est, mp, reference, t, z, zdot, theta)
    else:
        # The joint subsystem's law: the same AFSMC with the model at q = qdot = 0 (see module docstring).
        out = _control(spec, gains, est, mp, reference, t, _rigid(z), _rigid(zdot), theta)
        fb = opts.qdot_gain * est.a_D * dynamics.joint_coupling(mp, _rigid(z), zdot[2:], spec.model)
        u = jnp.concatenate([out.u[:2] + fb, jnp.zeros_like(out.u[2:])])
        out = out._replace(u=u)
    if spec.adaptation:
        out = out._replace(theta_dot=modify_adaptation(spec, opts, out.s, theta, out.theta_dot))
    return out


def _pad(r, N: int):
    """A reference of the angles and 2 modes per beam, (6,), on N = 2 + 2n coordinates: the desired deflection is
    zero in every mode (the paper's reference has q_d = 0)."""
    if r.shape[0] == N:
        return r
    return jnp.concatenate([r[:2], jnp.zeros((N - 2,) + r.shape[1:], r.dtype)])


def _control(spec, gains, est, mp, reference, t, z, zdot, theta) -> ControlOutput:
    with jax.named_scope(f"controller_{spec.kind}"):
        # the reference is common to a batch: give it trailing unit axes to broadcast against (6, *batch)
        zd, zdd, zddd = (_pad(r, z.shape[0]).reshape((z.shape[0],) + (1,) * (z.ndim - 1)) for r in reference(t))
        e = z - zd
        edot = zdot - zdd
        s = edot + gains.lam * e
        zdot_r = zdd - gains.lam * e
        zddot_r = zddd - gains.lam * edot
        u_hat = equivalent_control(spec, mp, est, z, zdot, zdot_r, zddot_r)
        k, theta_dot = switching_term(spec, gains, s, theta)
        u = u_hat - gains.A * s - k
        return ControlOutput(u=u, s=s, k=k, theta_dot=theta_dot)
