"""Dynamics of the flexible folding-boom arm: D(z) zddot + C(z, zdot) zdot + B(z) = u  (paper eq. 2).

Generalised coordinates (paper Section II)::

    z = [theta1, theta2, q11, q12, q21, q22]   (6,)  [rad, rad, m, m, m, m]

theta_i is the angle of beam i to the horizontal, q_in the amplitude of the pinned-pinned mode
sin(n pi x / l_i) of beam i. u (6,) are generalised forces [N m, N m, N, N, N, N].

Three model variants, chosen by a static name (see docs/model.md for the derivations):

* ``"paper"``      -- D, C, B exactly as printed below eq. (2), including the printed U, V, X.
* ``"consistent"`` -- the paper's D and B, C from the Christoffel symbols of D (D' - 2C skew symmetric).
* ``"full"``       -- the exact Lagrangian of the assumed-mode discretisation: D depends on q, gravity acts on
                      the deflections, C from the Christoffel symbols.

Every function takes one sample and is pure. Coordinates are on the leading axis and the code is written
entry by entry, so a batch may also be laid out with samples on trailing axes (z of shape (6, B), parameter
leaves of shape (B,)): that is how :func:`afsmc_jax.core.simulate.simulate_batch` runs the hot path as vector
arithmetic across samples.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from afsmc_jax.core.params import BoomParams

Variant = Literal["paper", "consistent", "full"]
VARIANTS = ("paper", "consistent", "full")

_PI = jnp.pi


def _rows(x: jax.Array) -> tuple[jax.Array, ...]:
    """The rows x[0], x[1], ... of x, split once. Reverse mode then gathers their cotangents with one stack
    instead of one zero-padded full-size array per indexing (the transpose of a slice), which is what made the
    gradient of the step several times its forward cost."""
    return tuple(jnp.unstack(x))


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"model variant must be one of {VARIANTS}, got {variant!r}")


def modal_stiffness(p: BoomParams) -> jax.Array:
    """(4,) modal stiffness of q11, q12, q21, q22 [N/m]: EI (n pi / l)^4 l / 2."""
    pi4 = _PI**4
    return jnp.stack(
        [
            p.EI1 * pi4 / (2 * p.l1**3),
            8 * p.EI1 * pi4 / p.l1**3,
            p.EI2 * pi4 / (2 * p.l2**3),
            8 * p.EI2 * pi4 / p.l2**3,
        ]
    )


def modal_mass(p: BoomParams) -> jax.Array:
    """(4,) the diagonal M of the deflection block [kg]: rho l / 2 = m_i / 2."""
    return jnp.stack([p.m1 / 2, p.m1 / 2, p.m2 / 2, p.m2 / 2])


class Mass(NamedTuple):
    """The non-zero entries of D = [[G, H], [H^T, diag(M1, M1, M2, M2)]], each shaped like z[0].

    G = [[g11, g12], [g12, g22]],  H = [[a1, -a1/2, hc, 0], [0, 0, a2, -a2/2]].
    M is diagonal in every variant (the sine modes are orthogonal); only g11, g12, g22 and hc depend on z.
    """

    g11: jax.Array
    g12: jax.Array
    g22: jax.Array
    a1: jax.Array
    a2: jax.Array
    hc: jax.Array
    M1: jax.Array
    M2: jax.Array


def mass_entries(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> Mass:
    """Entries of D(z) (see :class:`Mass`).

    Written entry by entry rather than as a 6x6 array: the same code then runs on one sample (z of shape
    (6,)) and, elementwise, on a batch laid out with the batch on the last axis (z of shape (6, B)), where
    every entry is a (B,) vector and the whole model vectorises across samples.
    """
    _check_variant(variant)
    zr = _rows(z)
    phi = zr[0] - zr[1]
    c, s = jnp.cos(phi), jnp.sin(phi)
    zero = jnp.zeros_like(c)
    g11 = (p.m1 / 3 + p.m2 + p.m) * p.l1**2 + zero
    g22 = (p.m2 / 3 + p.m) * p.l2**2 + zero
    g12 = (p.m2 / 2 + p.m) * p.l1 * p.l2 * c
    h = 2 * p.m2 * p.l1 / _PI
    if variant == "full":
        # Kinetic-energy terms the paper drops: rotation of the deflected beams (w^2 theta'^2) and the
        # coupling of beam 2's deflection with the rotation of beam 1 (w2 theta1' theta2' sin phi).
        g11 = g11 + p.m1 / 2 * (zr[2] ** 2 + zr[3] ** 2)
        g22 = g22 + p.m2 / 2 * (zr[4] ** 2 + zr[5] ** 2)
        g12 = g12 + h * s * zr[4]
    return Mass(
        g11=g11,
        g12=g12,
        g22=g22,
        a1=p.m1 * p.l1 / _PI + zero,
        a2=p.m2 * p.l2 / _PI + zero,
        hc=h * c,
        M1=p.m1 / 2 + zero,
        M2=p.m2 / 2 + zero,
    )


def mass_times(D: Mass, v: jax.Array) -> jax.Array:
    """D v, (6, ...)."""
    v = _rows(v)
    return jnp.stack(
        [
            D.g11 * v[0] + D.g12 * v[1] + D.a1 * (v[2] - 0.5 * v[3]) + D.hc * v[4],
            D.g12 * v[0] + D.g22 * v[1] + D.a2 * (v[4] - 0.5 * v[5]),
            D.a1 * v[0] + D.M1 * v[2],
            -0.5 * D.a1 * v[0] + D.M1 * v[3],
            D.hc * v[0] + D.a2 * v[1] + D.M2 * v[4],
            -0.5 * D.a2 * v[1] + D.M2 * v[5],
        ]
    )


def mass_matrix(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """D(z): (6, 6) symmetric positive-definite inertia matrix [kg m^2 / kg m / kg]."""
    D = mass_entries(p, z, variant)
    o = jnp.zeros_like(D.g11)
    return jnp.stack(
        [
            jnp.stack([D.g11, D.g12, D.a1, -0.5 * D.a1, D.hc, o]),
            jnp.stack([D.g12, D.g22, o, o, D.a2, -0.5 * D.a2]),
            jnp.stack([D.a1, o, D.M1, o, o, o]),
            jnp.stack([-0.5 * D.a1, o, o, D.M1, o, o]),
            jnp.stack([D.hc, D.a2, o, o, D.M2, o]),
            jnp.stack([o, -0.5 * D.a2, o, o, o, D.M2]),
        ]
    )


def solve_mass(D: Mass, r: jax.Array) -> jax.Array:
    """Solve D x = r by the Schur complement on the 2x2 rigid block.

    A generic LU on the 6x6 D costs ~ 6^3/3 flops plus pivoting and, batched, becomes a loop of tiny
    factorisations; with M diagonal the solve is one 2x2 inverse and a few dozen multiply-adds, all
    elementwise, so a batch with samples on the last axis runs as plain vector arithmetic.
    """
    iM1, iM2 = 1.0 / D.M1, 1.0 / D.M2
    r = _rows(r)
    # S = G - H M^-1 H^T (SPD because D is)
    s00 = D.g11 - 1.25 * D.a1**2 * iM1 - D.hc**2 * iM2
    s01 = D.g12 - D.hc * D.a2 * iM2
    s11 = D.g22 - 1.25 * D.a2**2 * iM2
    r0 = r[0] - D.a1 * iM1 * (r[2] - 0.5 * r[3]) - D.hc * iM2 * r[4]
    r1 = r[1] - D.a2 * iM2 * (r[4] - 0.5 * r[5])
    inv_det = 1.0 / (s00 * s11 - s01 * s01)
    x0 = (s11 * r0 - s01 * r1) * inv_det
    x1 = (s00 * r1 - s01 * r0) * inv_det
    return jnp.stack(
        [
            x0,
            x1,
            (r[2] - D.a1 * x0) * iM1,
            (r[3] + 0.5 * D.a1 * x0) * iM1,
            (r[4] - D.hc * x0 - D.a2 * x1) * iM2,
            (r[5] + 0.5 * D.a2 * x1) * iM2,
        ]
    )


def coriolis_times(
    p: BoomParams, z: jax.Array, zdot: jax.Array, v: jax.Array, variant: Variant = "consistent"
) -> jax.Array:
    """C(z, zdot) v, (6, ...), without forming C.

    For the Christoffel variants (C_kj = sum_i Gamma_kji zdot_i)::

        C v = 1/2 [ Ddot[zdot] v + Ddot[v] zdot - grad_z (zdot^T D(z) v) ]

    where Ddot[w] is the directional derivative of D along w. The paper's D depends on z only through
    phi = theta1 - theta2, so with n = e1 - e2 and D' = dD/dphi (non-zero only at (1,2), (1,5) and their
    transposes) this is 1/2 [D' v (n.zdot) + D' zdot (n.v) - n (zdot^T D' v)], a dozen multiply-adds.
    """
    _check_variant(variant)
    zr = _rows(z)
    s = jnp.sin(zr[0] - zr[1])
    o = jnp.zeros_like(s)
    if variant in ("paper", "consistent"):
        zdot, v = _rows(zdot), _rows(v)
    if variant == "paper":
        # The printed C = [[U Theta_dot, X], [V^T Theta_dot, 0]]; U21 as printed: -(1/2)(m2 + m), not -(m2/2 + m).
        u12 = (p.m2 / 2 + p.m) * p.l1 * p.l2 * s
        u21 = -0.5 * (p.m2 + p.m) * p.l1 * p.l2 * s
        x15 = 2 / _PI * p.m2 * p.l1 * s * (zdot[0] + zdot[1])
        v51 = -2 * p.m2 * p.l1 * s / _PI
        return jnp.stack([u12 * zdot[1] * v[1] + x15 * v[4], u21 * zdot[0] * v[0], o, o, v51 * zdot[0] * v[0], o])
    if variant == "consistent":
        dg = -(p.m2 / 2 + p.m) * p.l1 * p.l2 * s  # d g12 / d phi
        dh = -2 * p.m2 * p.l1 / _PI * s  # d hc / d phi
        nz = zdot[0] - zdot[1]
        nv = v[0] - v[1]
        quad = dg * (zdot[0] * v[1] + zdot[1] * v[0]) + dh * (zdot[0] * v[4] + zdot[4] * v[0])
        first = 0.5 * ((dg * v[1] + dh * v[4]) * nz + (dg * zdot[1] + dh * zdot[4]) * nv)
        return jnp.stack(
            [
                first - 0.5 * quad,
                0.5 * dg * (v[0] * nz + zdot[0] * nv) + 0.5 * quad,
                o,
                o,
                0.5 * dh * (v[0] * nz + zdot[0] * nv),
                o,
            ]
        )
    # full: D depends on q as well. Directional derivatives by forward mode; the gradient term is the
    # transpose of z -> D(z) v applied to zdot (reverse mode). Both act entrywise, so batches work too.
    Dv = lambda zz: mass_times(mass_entries(p, zz, "full"), v)  # noqa: E731
    Dzd = lambda zz: mass_times(mass_entries(p, zz, "full"), zdot)  # noqa: E731
    _, dD_zdot_v = jax.jvp(Dv, (z,), (zdot,))
    _, dD_v_zdot = jax.jvp(Dzd, (z,), (v,))
    _, vjp = jax.vjp(Dv, z)
    (grad_term,) = vjp(zdot)
    return 0.5 * (dD_zdot_v + dD_v_zdot - grad_term)


def coriolis_matrix(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """C(z, zdot): (6, 6), linear in zdot (one sample)."""
    _check_variant(variant)
    return jax.jacfwd(lambda v: coriolis_times(p, z, zdot, v, variant))(jnp.zeros_like(zdot))


def potential_energy(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """Gravity + strain energy [J] whose gradient is B(z) (eq. 2); zero at theta = 0, q = 0."""
    _check_variant(variant)
    th1, th2, q = z[0], z[1], z[2:]
    grav = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * jnp.sin(th1) + (p.m2 / 2 + p.m) * p.g * p.l2 * jnp.sin(th2)
    strain = 0.5 * jnp.sum(modal_stiffness(p) * q**2, axis=0)
    if variant == "full":
        # Gravity on the deflected beams: rho g int w dx cos(theta), int sin(pi x / l) dx = 2 l / pi.
        grav = grav + 2 / _PI * p.g * (p.m1 * q[0] * jnp.cos(th1) + p.m2 * q[2] * jnp.cos(th2))
    return grav + strain


def potential_forces(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """B(z): (6,) gravity and elastic generalised forces [N m, N m, N, N, N, N] (paper eq. 2)."""
    _check_variant(variant)
    rigid, q = jnp.split(z, [2])
    th1, th2 = _rows(rigid)
    c1, c2 = jnp.cos(th1), jnp.cos(th2)
    b1 = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * c1
    b2 = (p.m2 / 2 + p.m) * p.g * p.l2 * c2
    bq = modal_stiffness(p) * q
    if variant == "full":
        s1, s2 = jnp.sin(th1), jnp.sin(th2)
        qr = _rows(q)
        b1 = b1 - 2 / _PI * p.g * p.m1 * qr[0] * s1
        b2 = b2 - 2 / _PI * p.g * p.m2 * qr[2] * s2
        bq = bq + 2 / _PI * p.g * jnp.stack([p.m1 * c1, 0.0 * c1, p.m2 * c2, 0.0 * c2])
    return jnp.concatenate([jnp.stack([b1, b2]), bq])


def damping_forces(p: BoomParams, zdot: jax.Array) -> jax.Array:
    """(6,) structural damping of the deflections, zero on the joints [N m, N m, N, N, N, N].

    Per mode n: c_n qdot_n with c_n = 2 zeta_n omega_n M_n + alpha M_n + beta K_n, omega_n = sqrt(K_n / M_n)
    (modal damping plus Rayleigh damping alpha M + beta K of the deflection block; the modes are orthogonal,
    so both are diagonal and mode n decays with the ratio zeta_n + alpha / (2 omega_n) + beta omega_n / 2).
    zeta is a scalar or (4,) (one per mode); with a batch on the last axis a scalar zeta is (B,) and a per-mode
    one (4, B) -- ordinary broadcasting against (4, B) handles both. Rayleigh damping is applied to the
    elastic coordinates only: alpha D on the joints would add a viscous drag on the rigid rotation, which is
    joint friction, not structural damping. All zero in the paper.
    """
    M = modal_mass(p)
    K = modal_stiffness(p)
    omega = jnp.sqrt(K / M)
    c = 2 * p.zeta * omega * M + p.rayleigh_alpha * M + p.rayleigh_beta * K
    rigid, qdot = jnp.split(zdot, [2])
    return jnp.concatenate([jnp.zeros_like(rigid), c * qdot])


def kinetic_energy(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """1/2 zdot^T D(z) zdot [J]."""
    return 0.5 * jnp.sum(zdot * mass_times(mass_entries(p, z, variant), zdot), axis=0)


def energy(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """Total mechanical energy [J]; conserved with u = 0 and zeta = 0 for the Christoffel variants."""
    return kinetic_energy(p, z, zdot, variant) + potential_energy(p, z, variant)


def acceleration(
    p: BoomParams, z: jax.Array, zdot: jax.Array, u: jax.Array, variant: Variant = "consistent"
) -> jax.Array:
    """zddot = D^-1 (u - C zdot - B - damping): (6,), by the structured solve of :func:`solve_mass`."""
    with jax.named_scope("plant"):
        D = mass_entries(p, z, variant)
        rhs = u - coriolis_times(p, z, zdot, zdot, variant) - potential_forces(p, z, variant) - damping_forces(p, zdot)
        return solve_mass(D, rhs)


def platform_position(p: BoomParams, z: jax.Array) -> jax.Array:
    """(2,) work-platform (tip of beam 2) position (x, y) [m] from the base pivot.

    The pinned-pinned modes vanish at both beam ends, so the tip depends on the angles only.
    """
    th1, th2 = _rows(z)[:2]
    x = p.l1 * jnp.cos(th1) + p.l2 * jnp.cos(th2)
    y = p.l1 * jnp.sin(th1) + p.l2 * jnp.sin(th2)
    return jnp.stack([x, y])
