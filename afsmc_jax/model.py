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

Every function takes one sample and is pure; batching happens with ``vmap`` at the edge.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

from .params import BoomParams

Variant = Literal["paper", "consistent", "full"]
VARIANTS = ("paper", "consistent", "full")

_PI = jnp.pi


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


def mass_blocks(p: BoomParams, z: jax.Array, variant: Variant = "consistent"):
    """Blocks of D = [[G, H], [H^T, diag(M)]]: G (2, 2), H (2, 4), M (4,).

    M is diagonal in every variant (the sine modes are orthogonal), which is what makes the 2x2 Schur
    solve in :func:`solve_mass` possible.
    """
    _check_variant(variant)
    th1, th2 = z[0], z[1]
    phi = th1 - th2
    c, s = jnp.cos(phi), jnp.sin(phi)
    g11 = (p.m1 / 3 + p.m2 + p.m) * p.l1**2
    g22 = (p.m2 / 3 + p.m) * p.l2**2
    g12 = (p.m2 / 2 + p.m) * p.l1 * p.l2 * c
    h = 2 * p.m2 * p.l1 / _PI
    if variant == "full":
        q = z[2:]
        # Kinetic-energy terms the paper drops: rotation of the deflected beams (w^2 theta'^2) and the
        # coupling of beam 2's deflection with the rotation of beam 1 (w2 theta1' theta2' sin phi).
        g11 = g11 + p.m1 / 2 * (q[0] ** 2 + q[1] ** 2)
        g22 = g22 + p.m2 / 2 * (q[2] ** 2 + q[3] ** 2)
        g12 = g12 + h * s * q[2]
    zero = jnp.zeros_like(c)
    G = jnp.stack([jnp.stack([g11 + zero, g12]), jnp.stack([g12, g22 + zero])])
    a1 = p.m1 * p.l1 / _PI
    a2 = p.m2 * p.l2 / _PI
    H = jnp.stack(
        [
            jnp.stack([a1 + zero, -a1 / 2 + zero, h * c, zero]),
            jnp.stack([zero, zero, a2 + zero, -a2 / 2 + zero]),
        ]
    )
    return G, H, modal_mass(p) + zero


def mass_matrix(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """D(z): (6, 6) symmetric positive-definite inertia matrix [kg m^2 / kg m / kg]."""
    G, H, M = mass_blocks(p, z, variant)
    return jnp.block([[G, H], [H.T, jnp.diag(M)]])


def solve_mass(G: jax.Array, H: jax.Array, M: jax.Array, r: jax.Array) -> jax.Array:
    """Solve D x = r for D = [[G, H], [H^T, diag(M)]] by the Schur complement on the 2x2 rigid block.

    A generic LU on the 6x6 D costs ~ 6^3/3 flops plus pivoting and does not vectorise across a batch;
    with M diagonal the solve is one 2x2 inverse and a handful of multiply-adds, all elementwise.
    """
    Minv = 1.0 / M
    HM = H * Minv  # (2, 4)
    S = G - HM @ H.T  # (2, 2) Schur complement, SPD because D is
    r1 = r[:2] - HM @ r[2:]
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    x1 = jnp.stack([S[1, 1] * r1[0] - S[0, 1] * r1[1], S[0, 0] * r1[1] - S[1, 0] * r1[0]]) / det
    x2 = Minv * (r[2:] - H.T @ x1)
    return jnp.concatenate([x1, x2])


def _coriolis_paper(p: BoomParams, z: jax.Array, zdot: jax.Array) -> jax.Array:
    """The C(z, zdot) printed below eq. (2): [[U Theta_dot, X], [V^T Theta_dot, 0]]."""
    s = jnp.sin(z[0] - z[1])
    w1, w2 = zdot[0], zdot[1]
    u12 = (p.m2 / 2 + p.m) * p.l1 * p.l2 * s
    u21 = -0.5 * (p.m2 + p.m) * p.l1 * p.l2 * s  # as printed: -(1/2)(m2 + m), not -(m2/2 + m)
    x13 = 2 / _PI * p.m2 * p.l1 * s * (w1 + w2)
    v31 = -2 * p.m2 * p.l1 * s / _PI
    C = jnp.zeros((6, 6), dtype=jnp.result_type(z, s))
    C = C.at[0, 1].set(u12 * w2).at[1, 0].set(u21 * w1)
    C = C.at[0, 4].set(x13)
    C = C.at[4, 0].set(v31 * w1)
    return C


def _dD_dphi(p: BoomParams, z: jax.Array) -> jax.Array:
    """dD/dphi (6, 6) for the paper's D, which depends on z only through phi = theta1 - theta2."""
    s = jnp.sin(z[0] - z[1])
    dg12 = -(p.m2 / 2 + p.m) * p.l1 * p.l2 * s
    dh = -2 * p.m2 * p.l1 / _PI * s
    dD = jnp.zeros((6, 6), dtype=jnp.result_type(z, s))
    return dD.at[0, 1].set(dg12).at[1, 0].set(dg12).at[0, 4].set(dh).at[4, 0].set(dh)


def coriolis_times(
    p: BoomParams, z: jax.Array, zdot: jax.Array, v: jax.Array, variant: Variant = "consistent"
) -> jax.Array:
    """C(z, zdot) v, (6,), without forming C where the variant allows it.

    For the Christoffel variants (C_kj = sum_i Gamma_kji zdot_i)::

        C v = 1/2 [ Ddot[zdot] v + Ddot[v] zdot - grad_z (zdot^T D(z) v) ]

    where Ddot[w] is the directional derivative of D along w. The paper's D depends only on
    phi = theta1 - theta2, so with n = e1 - e2 and D' = dD/dphi this is
    1/2 [D' v (n.zdot) + D' zdot (n.v) - n (zdot^T D' v)]: three mat-vecs of a matrix with four non-zeros.
    """
    _check_variant(variant)
    if variant == "paper":
        return _coriolis_paper(p, z, zdot) @ v
    if variant == "consistent":
        dD = _dD_dphi(p, z)
        nz = zdot[0] - zdot[1]
        nv = v[0] - v[1]
        quad = zdot @ dD @ v
        n = jnp.zeros_like(v).at[0].set(1.0).at[1].set(-1.0)
        return 0.5 * (dD @ v * nz + dD @ zdot * nv - n * quad)
    # full: D depends on q as well; directional derivatives by forward mode, the gradient by reverse mode.
    D = lambda zz: mass_matrix(p, zz, "full")  # noqa: E731
    _, dD_zdot = jax.jvp(D, (z,), (zdot,))
    _, dD_v = jax.jvp(D, (z,), (v,))
    grad_term = jax.grad(lambda zz: zdot @ D(zz) @ v)(z)
    return 0.5 * (dD_zdot @ v + dD_v @ zdot - grad_term)


def coriolis_matrix(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """C(z, zdot): (6, 6), linear in zdot."""
    _check_variant(variant)
    if variant == "paper":
        return _coriolis_paper(p, z, zdot)
    return jax.jacfwd(lambda v: coriolis_times(p, z, zdot, v, variant))(jnp.zeros_like(zdot))


def potential_energy(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """Gravity + strain energy [J] whose gradient is B(z) (eq. 2); zero at theta = 0, q = 0."""
    _check_variant(variant)
    th1, th2, q = z[0], z[1], z[2:]
    grav = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * jnp.sin(th1) + (p.m2 / 2 + p.m) * p.g * p.l2 * jnp.sin(th2)
    strain = 0.5 * jnp.sum(modal_stiffness(p) * q**2)
    if variant == "full":
        # Gravity on the deflected beams: rho g int w dx cos(theta), int sin(pi x / l) dx = 2 l / pi.
        grav = grav + 2 / _PI * p.g * (p.m1 * q[0] * jnp.cos(th1) + p.m2 * q[2] * jnp.cos(th2))
    return grav + strain


def potential_forces(p: BoomParams, z: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """B(z): (6,) gravity and elastic generalised forces [N m, N m, N, N, N, N] (paper eq. 2)."""
    _check_variant(variant)
    th1, th2, q = z[0], z[1], z[2:]
    c1, c2 = jnp.cos(th1), jnp.cos(th2)
    b1 = (p.m1 / 2 + p.m2 + p.m) * p.g * p.l1 * c1
    b2 = (p.m2 / 2 + p.m) * p.g * p.l2 * c2
    bq = modal_stiffness(p) * q
    if variant == "full":
        s1, s2 = jnp.sin(th1), jnp.sin(th2)
        b1 = b1 - 2 / _PI * p.g * p.m1 * q[0] * s1
        b2 = b2 - 2 / _PI * p.g * p.m2 * q[2] * s2
        bq = bq + 2 / _PI * p.g * jnp.stack([p.m1 * c1, 0.0 * c1, p.m2 * c2, 0.0 * c2])
    return jnp.concatenate([jnp.stack([b1, b2]), bq])


def damping_forces(p: BoomParams, zdot: jax.Array) -> jax.Array:
    """(6,) modal damping 2 zeta omega_n M qdot on the deflections (zero for the paper's zeta = 0)."""
    M = modal_mass(p)
    omega = jnp.sqrt(modal_stiffness(p) / M)
    return jnp.concatenate([jnp.zeros_like(zdot[:2]), 2 * p.zeta * omega * M * zdot[2:]])


def kinetic_energy(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """1/2 zdot^T D(z) zdot [J]."""
    return 0.5 * zdot @ mass_matrix(p, z, variant) @ zdot


def energy(p: BoomParams, z: jax.Array, zdot: jax.Array, variant: Variant = "consistent") -> jax.Array:
    """Total mechanical energy [J]; conserved with u = 0 and zeta = 0 for the Christoffel variants."""
    return kinetic_energy(p, z, zdot, variant) + potential_energy(p, z, variant)


def acceleration(
    p: BoomParams, z: jax.Array, zdot: jax.Array, u: jax.Array, variant: Variant = "consistent"
) -> jax.Array:
    """zddot = D^-1 (u - C zdot - B - damping): (6,), by the structured solve of :func:`solve_mass`."""
    with jax.named_scope("plant"):
        G, H, M = mass_blocks(p, z, variant)
        rhs = u - coriolis_times(p, z, zdot, zdot, variant) - potential_forces(p, z, variant) - damping_forces(p, zdot)
        return solve_mass(G, H, M, rhs)


def platform_position(p: BoomParams, z: jax.Array) -> jax.Array:
    """(2,) work-platform (tip of beam 2) position (x, y) [m] from the base pivot.

    The pinned-pinned modes vanish at both beam ends, so the tip depends on the angles only.
    """
    x = p.l1 * jnp.cos(z[0]) + p.l2 * jnp.cos(z[1])
    y = p.l1 * jnp.sin(z[0]) + p.l2 * jnp.sin(z[1])
    return jnp.stack([x, y])
