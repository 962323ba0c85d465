"""The assumed-mode model with n pinned-pinned modes per beam: D(z) zddot + C(z, zdot) zdot + B(z) = u, any n.

Generalised coordinates::

    z = [theta1, theta2, q1_1 .. q1_n, q2_1 .. q2_n]     (N,) = (2 + 2n,)   [rad, rad, m ...]

q_ij is the amplitude of mode j of beam i, w_i(x) = sum_j q_ij sin(j pi x / l_i). n = 2 is the paper's truncation,
and :mod:`afsmc_jax.core.model` is its hand-written form (same coordinates, same order); this module is the
general one, for the question of how many modes are enough (``docs/model.md``, "More modes").

Every entry follows from the kinematics of ``docs/model.md`` with three integrals of the mode shapes
phi_j(x) = sin(j pi x / l), for j = 1..n::

    int_0^l phi_j phi_k dx = l / 2 delta_jk            -> the modal block M is diagonal, M_i = m_i / 2
    int_0^l x phi_j dx     = l^2 (-1)^(j+1) / (j pi)   -> a_ij = m_i l_i (-1)^(j+1) / (j pi)   (theta_i with q_ij)
    int_0^l phi_j dx       = l c_j,  c_j = (1 - (-1)^j) / (j pi)   (2 / (j pi) for odd j, 0 for even j)
                                                       -> beam 2's deflection against beam 1's rotation,
                                                          and gravity on the deflections

so D = [[G, H], [H^T, diag(M)]] with::

    G = [[g11, g12], [g12, g22]]
    g11 = (m1/3 + m2 + m) l1^2 (+ m1/2 sum_j q1j^2)            (full)
    g22 = (m2/3 + m) l2^2      (+ m2/2 sum_j q2j^2)            (full)
    g12 = (m2/2 + m) l1 l2 cos(phi)  (+ m2 l1 sin(phi) sum_j c_j q2j)   (full),   phi = theta1 - theta2
    H[0] = [a_11 .. a_1n, hc_1 .. hc_n],  hc_j = m2 l1 c_j cos(phi)
    H[1] = [0 .. 0,       a_21 .. a_2n]

strain energy sum_ij K_ij q_ij^2 / 2 with K_ij = EI_i (j pi / l_i)^4 l_i / 2, rigid-body gravity, and (full) gravity
on the deflections g cos(theta_i) m_i sum_j c_j q_ij. For n = 2 these are exactly the entries of
:mod:`afsmc_jax.core.model` (a_i2 = -a_i1 / 2, c_2 = 0, sum_j a_1j^2 = 1.25 a_11^2).

Two variants: ``"consistent"`` (D without its q-dependent terms and no gravity on the deflections, as the paper's
D and B, C from the Christoffel symbols) and ``"full"`` (the exact Lagrangian). The paper's printed C exists for
n = 2 only (:mod:`afsmc_jax.core.model`).

Like :mod:`afsmc_jax.core.model`, every function takes one sample, coordinates on the leading axis, so a batch with
samples on trailing axes (z of shape (N, B), parameter leaves (B,)) runs as vector arithmetic; per-mode quantities
are arrays of shape (n, ...) and sums over modes are sums over that axis. ``n`` is a static Python int.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.params import BoomParams

VARIANTS = ("consistent", "full")
MAX_MODES = 8
_PI = np.pi


def n_dof(n: int) -> int:
    """2 + 2n."""
    return 2 + 2 * n


def coords(n: int) -> tuple[str, ...]:
    """("theta1", "theta2", "q11", .., "q1n", "q21", .., "q2n"); n = 2 gives the 6-DOF model's names."""
    return ("theta1", "theta2", *(f"q1{j}" for j in range(1, n + 1)), *(f"q2{j}" for j in range(1, n + 1)))


def check(n: int, variant: str) -> None:
    """ValueError for a number of modes outside 1..MAX_MODES or an unknown variant."""
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_MODES:
        raise ValueError(f"the number of modes must be an integer in 1..{MAX_MODES}, got {n!r}")
    if variant not in VARIANTS:
        raise ValueError(f"the n-mode model's variant must be one of {VARIANTS}, got {variant!r}")


def _j(n: int) -> np.ndarray:
    return np.arange(1, n + 1, dtype=np.float64)


def rotation_coupling(n: int) -> np.ndarray:
    """(n,) (-1)^(j+1) / (j pi): a_ij = m_i l_i times this."""
    j = _j(n)
    return (-1.0) ** (j + 1) / (j * _PI)


def mean_shape(n: int) -> np.ndarray:
    """(n,) c_j = int_0^l phi_j dx / l = (1 - (-1)^j) / (j pi)."""
    j = _j(n)
    return (1.0 - (-1.0) ** j) / (j * _PI)


def _modes(c, like) -> jax.Array:
    """The per-mode constants c (n,) shaped (n, 1, ..) to broadcast against a batch laid out like ``like``[0]."""
    return jnp.asarray(c, jnp.result_type(like)).reshape((-1,) + (1,) * (jnp.ndim(like) - 1))


def modal_stiffness(p: BoomParams, n: int) -> jax.Array:
    """(2n,) K_ij = EI_i (j pi / l_i)^4 l_i / 2 [N/m], beam 1's modes then beam 2's."""
    j4 = _j(n) ** 4 * _PI**4
    k1 = jnp.asarray(j4, jnp.result_type(p.EI1)).reshape((-1,) + (1,) * jnp.ndim(p.EI1)) * (p.EI1 / (2 * p.l1**3))
    k2 = jnp.asarray(j4, jnp.result_type(p.EI2)).reshape((-1,) + (1,) * jnp.ndim(p.EI2)) * (p.EI2 / (2 * p.l2**3))
    return jnp.concatenate([k1 + 0.0 * k2, k2 + 0.0 * k1])


def modal_mass(p: BoomParams, n: int) -> jax.Array:
    """(2n,) the diagonal of the modal block [kg]: m_i / 2."""
    one = jnp.ones((n,) + jnp.shape(p.m1 + p.m2), jnp.result_type(p.m1, p.m2))
    return jnp.concatenate([one * (p.m1 / 2), one * (p.m2 / 2)])


def modal_frequencies(p: BoomParams, n: int) -> jax.Array:
    """(2n,) omega_ij = sqrt(K_ij / M_i) [rad/s] of the clamped-joint modes; grows as j^2."""
    return jnp.sqrt(modal_stiffness(p, n) / modal_mass(p, n))


def _split(z, n):
    return z[0], z[1], z[2 : 2 + n], z[2 + n : 2 + 2 * n]


def mass_blocks(p: BoomParams, z: jax.Array, n: int, variant: str = "consistent"):
    """(g11, g12, g22, a1 (n,), a2 (n,), hc (n,), M1, M2): the non-zero entries of D (see the module doc)."""
    check(n, variant)
    th1, th2, q1, q2 = _split(z, n)
    phi = th1 - th2
    c, s = jnp.cos(phi), jnp.sin(phi)
    zero = jnp.zeros_like(c)
    g11 = (p.m1 / 3 + p.m2 + p.m) * p.l1**2 + zero
    g22 = (p.m2 / 3 + p.m) * p.l2**2 + zero
    g12 = (p.m2 / 2 + p.m) * p.l1 * p.l2 * c
    cj = _modes(mean_shape(n), z)
    rj = _modes(rotation_coupling(n), z)
    if variant == "full":
        g11 = g11 + p.m1 / 2 * jnp.sum(q1**2, axis=0)
        g22 = g22 + p.m2 / 2 * jnp.sum(q2**2, axis=0)
        g12 = g12 + p.m2 * p.l1 * s * jnp.sum(cj * q2, axis=0)
    a1 = rj * (p.m1 * p.l1) + 0.0 * q1
    a2 = rj * (p.m2 * p.l2) + 0.0 * q2
    hc = cj * (p.m2 * p.l1 * c)
    return g11, g12, g22, a1, a2, hc, p.m1 / 2 + zero, p.m2 / 2 + zero


def mass_times(blocks, v: jax.Array, n: int) -> jax.Array:
    """D v, (N, ...)."""
    g11, g12, g22, a1, a2, hc, M1, M2 = blocks
    v0, v1, v1q, v2q = _split(v, n)
    r0 = g11 * v0 + g12 * v1 + jnp.sum(a1 * v1q + hc * v2q, axis=0)
    r1 = g12 * v0 + g22 * v1 + jnp.sum(a2 * v2q, axis=0)
    rq1 = a1 * v0 + M1 * v1q
    rq2 = hc * v0 + a2 * v1 + M2 * v2q
    return jnp.concatenate([jnp.stack([r0, r1]), rq1, rq2])


def mass_matrix(p: BoomParams, z: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """D(z): (N, N) symmetric positive definite (one sample)."""
    blocks = mass_blocks(p, z, n, variant)
    return jax.vmap(lambda e: mass_times(blocks, e, n), out_axes=1)(jnp.eye(n_dof(n), dtype=z.dtype))


def solve_mass(blocks, r: jax.Array, n: int) -> jax.Array:
    """Solve D x = r by the Schur complement on the rigid 2x2 block (M is diagonal for every n)."""
    g11, g12, g22, a1, a2, hc, M1, M2 = blocks
    iM1, iM2 = 1.0 / M1, 1.0 / M2
    r0, r1, rq1, rq2 = _split(r, n)
    s00 = g11 - iM1 * jnp.sum(a1**2, axis=0) - iM2 * jnp.sum(hc**2, axis=0)
    s01 = g12 - iM2 * jnp.sum(hc * a2, axis=0)
    s11 = g22 - iM2 * jnp.sum(a2**2, axis=0)
    b0 = r0 - iM1 * jnp.sum(a1 * rq1, axis=0) - iM2 * jnp.sum(hc * rq2, axis=0)
    b1 = r1 - iM2 * jnp.sum(a2 * rq2, axis=0)
    inv_det = 1.0 / (s00 * s11 - s01 * s01)
    x0 = (s11 * b0 - s01 * b1) * inv_det
    x1 = (s00 * b1 - s01 * b0) * inv_det
    xq1 = (rq1 - a1 * x0) * iM1
    xq2 = (rq2 - hc * x0 - a2 * x1) * iM2
    return jnp.concatenate([jnp.stack([x0, x1]), xq1, xq2])


def coriolis_times(
    p: BoomParams, z: jax.Array, zdot: jax.Array, v: jax.Array, n: int, variant: str = "consistent"
) -> jax.Array:
    """C(z, zdot) v (Christoffel symbols of D), (N, ...), without forming C.

    consistent: D depends on z through phi = theta1 - theta2 only, D' = dD/dphi is non-zero at g12 and hc_j, and
    with e = e1 - e2, C v = 1/2 [D' v (e.zdot) + D' zdot (e.v) - e (zdot^T D' v)]. full: the general
    C v = 1/2 [Ddot[zdot] v + Ddot[v] zdot - grad_z (zdot^T D(z) v)] by forward and reverse mode."""
    check(n, variant)
    if variant == "consistent":
        s = jnp.sin(z[0] - z[1])
        dg = -(p.m2 / 2 + p.m) * p.l1 * p.l2 * s
        dh = _modes(mean_shape(n), z) * (-p.m2 * p.l1 * s)
        zd0, zd1, _, zd2q = _split(zdot, n)
        v0, v1, v1q, v2q = _split(v, n)
        nz, nv = zd0 - zd1, v0 - v1
        quad = dg * (zd0 * v1 + zd1 * v0) + jnp.sum(dh * (zd0 * v2q + zd2q * v0), axis=0)
        Dv0 = dg * v1 + jnp.sum(dh * v2q, axis=0)
        Dz0 = dg * zd1 + jnp.sum(dh * zd2q, axis=0)
        c0 = 0.5 * (Dv0 * nz + Dz0 * nv) - 0.5 * quad
        c1 = 0.5 * dg * (v0 * nz + zd0 * nv) + 0.5 * quad
        cq2 = 0.5 * dh * (v0 * nz + zd0 * nv)
        return jnp.concatenate([jnp.stack([c0, c1]), jnp.zeros_like(v1q), cq2])
    Dv = lambda zz: mass_times(mass_blocks(p, zz, n, "full"), v, n)  # noqa: E731
    Dzd = lambda zz: mass_times(mass_blocks(p, zz, n, "full"), zdot, n)  # noqa: E731
    _, dD_zdot_v = jax.jvp(Dv, (z,), (zdot,))
    _, dD_v_zdot = jax.jvp(Dzd, (z,), (v,))
    _, vjp = jax.vjp(Dv, z)
    (grad_term,) = vjp(zdot)
    return 0.5 * (dD_zdot_v + dD_v_zdot - grad_term)


def coriolis_matrix(p: BoomParams, z: jax.Array, zdot: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """C(z, zdot): (N, N), linear in zdot (one sample)."""
    return jax.jacfwd(lambda v: coriolis_times(p, z, zdot, v, n, variant))(jnp.zeros_like(zdot))


def potential_energy(p: BoomParams, z: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """Gravity + strain energy [J]; its gradient is B(z). Zero at theta = 0, q = 0."""
    check(n, variant)
    th1, th2, q1, q2 = _split(z, n)
    grav = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * jnp.sin(th1) + (p.m2 / 2 + p.m) * p.g * p.l2 * jnp.sin(th2)
    strain = 0.5 * jnp.sum(modal_stiffness(p, n) * z[2:] ** 2, axis=0)
    if variant == "full":
        cj = _modes(mean_shape(n), z)
        grav = grav + p.g * (
            p.m1 * jnp.cos(th1) * jnp.sum(cj * q1, axis=0) + p.m2 * jnp.cos(th2) * jnp.sum(cj * q2, axis=0)
        )
    return grav + strain


def potential_forces(p: BoomParams, z: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """B(z) = dP/dz: (N, ...) gravity and elastic generalised forces."""
    check(n, variant)
    th1, th2, q1, q2 = _split(z, n)
    c1, c2 = jnp.cos(th1), jnp.cos(th2)
    b1 = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * c1
    b2 = (p.m2 / 2 + p.m) * p.g * p.l2 * c2
    bq = modal_stiffness(p, n) * z[2:]
    if variant == "full":
        cj = _modes(mean_shape(n), z)
        b1 = b1 - p.g * p.m1 * jnp.sin(th1) * jnp.sum(cj * q1, axis=0)
        b2 = b2 - p.g * p.m2 * jnp.sin(th2) * jnp.sum(cj * q2, axis=0)
        bq = bq + jnp.concatenate([cj * (p.g * p.m1 * c1), cj * (p.g * p.m2 * c2)])
    return jnp.concatenate([jnp.stack([b1, b2]), bq])


def damping_forces(p: BoomParams, zdot: jax.Array, n: int) -> jax.Array:
    """(N, ...) structural damping of the deflections, zero on the joints: per mode c qdot with
    c = 2 zeta omega M + alpha M + beta K (as :func:`afsmc_jax.core.model.damping_forces`; zeta a scalar or (2n,))."""
    M = modal_mass(p, n)
    K = modal_stiffness(p, n)
    c = 2 * p.zeta * jnp.sqrt(K / M) * M + p.rayleigh_alpha * M + p.rayleigh_beta * K
    return jnp.concatenate([jnp.zeros_like(zdot[:2]), c * zdot[2:]])


def kinetic_energy(p: BoomParams, z: jax.Array, zdot: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """1/2 zdot^T D(z) zdot [J]."""
    return 0.5 * jnp.sum(zdot * mass_times(mass_blocks(p, z, n, variant), zdot, n), axis=0)


def energy(p: BoomParams, z: jax.Array, zdot: jax.Array, n: int, variant: str = "consistent") -> jax.Array:
    """Total mechanical energy [J]; conserved with u = 0 and no damping."""
    return kinetic_energy(p, z, zdot, n, variant) + potential_energy(p, z, n, variant)


def acceleration(
    p: BoomParams, z: jax.Array, zdot: jax.Array, u: jax.Array, n: int, variant: str = "consistent"
) -> jax.Array:
    """zddot = D^-1 (u - C zdot - B - damping): (N, ...), by the structured solve of :func:`solve_mass`."""
    with jax.named_scope("plant"):
        blocks = mass_blocks(p, z, n, variant)
        rhs = (
            u
            - coriolis_times(p, z, zdot, zdot, n, variant)
            - potential_forces(p, z, n, variant)
            - damping_forces(p, zdot, n)
        )
        return solve_mass(blocks, rhs, n)


# --------------------------------------------------------------------------------------------------
# linearised theory for n modes (the quantities the 2-mode sweeps report, generalised)


def static_sag(p: BoomParams, theta: jax.Array, n: int) -> jax.Array:
    """(2n,) the static deflections of the full model under the beams' own weight with the joints held at angles
    theta (2,): K_ij q_ij = -g m_i c_j cos(theta_i) (the q-rows of B = 0). Beam i's midspan deflection
    sum_j q_ij sin(j pi / 2) converges with n to the Euler-Bernoulli value -5 rho g cos(theta) l^4 / (384 EI)."""
    cj = jnp.asarray(mean_shape(n), jnp.result_type(theta))
    f = jnp.concatenate([-p.g * p.m1 * cj * jnp.cos(theta[0]), -p.g * p.m2 * cj * jnp.cos(theta[1])])
    return f / modal_stiffness(p, n)


def net_modal_stiffness(plant: BoomParams, model_p: BoomParams, a_B, A, lam, n: int) -> jax.Array:
    """(2n,) net stiffness [N/m] of each mode in the closed loop linearised about the reference, for a controller
    that models all n modes: k_plant - a_B k_model + A lam (it cancels a_B times its model's elastic force, and
    -A s = -A (qdot + lam q) adds A lam). A, lam: scalars or (2n,) per mode. Negative: that mode is unstable."""
    return modal_stiffness(plant, n) - a_B * modal_stiffness(model_p, n) + A * lam


def stiffness_boundary(p: BoomParams, A, lam, n: int) -> jax.Array:
    """The a_B above which the linearised loop is unstable, for a plant equal to the controller's model (a_B the
    only error): min over modes of 1 + A lam / k_ij, set by the stiffest mode kept, k_max ~ n^4."""
    return jnp.min(1.0 + A * lam / modal_stiffness(p, n), axis=0)


RK4_IMAGINARY_LIMIT = 2.0 * np.sqrt(2.0)  # |R(i y)| <= 1 for |y| <= 2 sqrt 2 (RK4 on the imaginary axis)


def rk4_modal_step_limit(p: BoomParams, n: int) -> jax.Array:
    """2 sqrt(2) / omega_max [s]: the largest RK4 step for the stiffest undamped mode on its own (joints clamped,
    no control). The closed loop's limit (core/stability.py) also counts the controller's stiffness and damping."""
    return RK4_IMAGINARY_LIMIT / jnp.max(modal_frequencies(p, n), axis=0)
