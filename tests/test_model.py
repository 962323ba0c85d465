"""Physics of the plant model: properties of D, skew symmetry, B = grad P, structured solve, energy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

from afsmc_jax.core import integrators, model
from afsmc_jax.core.params import BoomParams, as_dtype

P = as_dtype(BoomParams(), jnp.float64)
P_ALT = as_dtype(BoomParams(m1=500.0, m2=700.0, m=80.0, l1=6.0, l2=9.0, g=9.81, EI1=3e8, EI2=2e8), jnp.float64)
VARIANTS = model.VARIANTS


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("p", [P, P_ALT], ids=["paper_params", "other_params"])
def test_mass_matrix_symmetric_positive_definite(variant, p):
    zs, _ = random_states(200, seed=1, q_scale=0.3)
    Ds = jax.jit(jax.vmap(lambda z: model.mass_matrix(p, z, variant)))(zs)
    np.testing.assert_allclose(Ds, np.swapaxes(Ds, 1, 2), rtol=0, atol=0)
    eig = np.linalg.eigvalsh(np.asarray(Ds))
    assert eig.min() > 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_structured_solve_matches_lu(variant):
    zs, zds = random_states(50, seed=2)
    u = np.random.default_rng(3).normal(scale=1e4, size=(50, 6))

    def both(z, zd, uu):
        D = model.mass_matrix(P, z, variant)
        rhs = uu - model.coriolis_times(P, z, zd, zd, variant) - model.potential_forces(P, z, variant)
        return model.acceleration(P, z, zd, uu, variant), jnp.linalg.solve(D, rhs)

    got, ref = jax.jit(jax.vmap(both))(zs, zds, u)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(ref))))


@pytest.mark.parametrize("variant", VARIANTS)
def test_coriolis_matrix_is_linear_map_of_coriolis_times(variant):
    zs, zds = random_states(20, seed=4)
    v = np.random.default_rng(5).normal(size=(20, 6))

    def both(z, zd, vv):
        C = model.coriolis_matrix(P, z, zd, variant)
        return C @ vv, model.coriolis_times(P, z, zd, vv, variant)

    a, b = jax.jit(jax.vmap(both))(zs, zds, v)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def _skew_residuals(p, zs, zdots, variant):
    """||sym(Ddot - 2C)|| / ||Ddot|| at each state (zero iff Ddot - 2C is skew symmetric)."""

    def one(z, zdot):
        _, Ddot = jax.jvp(lambda zz: model.mass_matrix(p, zz, variant), (z,), (zdot,))
        N = Ddot - 2 * model.coriolis_matrix(p, z, zdot, variant)
        return jnp.linalg.norm(0.5 * (N + N.T)) / jnp.linalg.norm(Ddot)

    return np.asarray(jax.jit(jax.vmap(one))(zs, zdots))


@pytest.mark.parametrize("variant", ["consistent", "full"])
def test_property2_skew_symmetry(variant):
    zs, zds = random_states(100, seed=6)
    assert _skew_residuals(P, zs, zds, variant).max() < 1e-13


def test_printed_coriolis_breaks_property2():
    zs, zds = random_states(100, seed=6)
    res = _skew_residuals(P, zs, zds, "paper")
    print(
        f"printed C: ||sym(Ddot - 2C)|| / ||Ddot|| over 100 random states: median {np.median(res):.3f}, "
        f"max {np.max(res):.3f}"
    )
    assert np.median(res) > 0.1


def test_printed_coriolis_is_the_papers_matrix_times_v():
    """The printed C(z, zdot) = [[U theta_dot, X], [V^T theta_dot, 0]] (below eq. 2) assembled as a 6x6 matrix from
    the paper's entries, applied to a v other than zdot: which argument is the velocity matters for the printed C
    (the Christoffel forms are symmetric in zdot and v)."""
    zs, zds = random_states(20, seed=11)
    vs, _ = random_states(20, seed=12)
    for z, zd, v in zip(zs, zds, vs, strict=True):
        s = np.sin(z[0] - z[1])
        C = np.zeros((6, 6))
        C[0, 1] = (P.m2 / 2 + P.m) * P.l1 * P.l2 * s * zd[1]  # U12 theta2'
        C[1, 0] = -0.5 * (P.m2 + P.m) * P.l1 * P.l2 * s * zd[0]  # U21 theta1', as printed
        C[0, 4] = 2 / np.pi * P.m2 * P.l1 * s * (zd[0] + zd[1])  # X15
        C[4, 0] = -2 * P.m2 * P.l1 * s / np.pi * zd[0]  # V51 theta1'
        got = np.asarray(model.coriolis_times(P, jnp.asarray(z), jnp.asarray(zd), jnp.asarray(v), "paper"))
        np.testing.assert_allclose(got, C @ np.asarray(v), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("variant", VARIANTS)
def test_potential_forces_are_gradient_of_potential(variant):
    zs, _ = random_states(30, seed=7)
    a = jax.vmap(lambda z: model.potential_forces(P_ALT, z, variant))(zs)
    b = jax.vmap(jax.grad(lambda z: model.potential_energy(P_ALT, z, variant)))(zs)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-6)


def test_platform_position_geometry():
    z = jnp.array([np.pi / 2, 0.0, 0.01, -0.02, 0.03, 0.04])
    np.testing.assert_allclose(model.platform_position(P, z), [8.5, 7.5], atol=1e-12)
    # generic angles (at pi/2 a wrong factor of sin or cos can hide): l1 = 7.5 m, l2 = 8.5 m by hand
    for th1, th2 in ((np.pi / 3, -np.pi / 6), (0.4, 2.3), (-0.7, 0.2)):
        z = jnp.array([th1, th2, 0.01, -0.02, 0.03, 0.04])
        expected = [7.5 * np.cos(th1) + 8.5 * np.cos(th2), 7.5 * np.sin(th1) + 8.5 * np.sin(th2)]
        np.testing.assert_allclose(model.platform_position(P, z), expected, atol=1e-12)


def _free_energy_drift(variant, dt, t_final=0.5):
    """Relative energy change of a free (u = 0) swing with flexible modes excited."""
    p = P
    z0 = jnp.array([2.0, 0.4, 0.01, -0.003, 0.02, 0.002])
    zd0 = jnp.array([0.5, -1.0, 0.2, 0.0, -0.1, 0.05])

    def f(t, x):
        z, zd = x
        return (zd, model.acceleration(p, z, zd, jnp.zeros(6), variant)), None

    def step(x, _):
        return integrators.rk4(f, 0.0, x, dt)[0], None

    x, _ = jax.lax.scan(step, (z0, zd0), None, length=int(round(t_final / dt)))
    e0 = model.energy(p, z0, zd0, variant)
    e1 = model.energy(p, x[0], x[1], variant)
    ke0 = model.kinetic_energy(p, z0, zd0, variant)
    return float(abs(e1 - e0) / ke0)


@pytest.mark.parametrize("variant", ["consistent", "full"])
def test_energy_conserved_without_input(variant):
    # The stiff bending modes (~2e3 rad/s) lose energy to RK4's damping, ~(omega dt)^6 / 72 a step, so the
    # drift of a consistent model falls like dt^5; the printed model's does not fall at all (next test).
    d1 = _free_energy_drift(variant, 5e-5)
    d2 = _free_energy_drift(variant, 2.5e-5)
    assert d1 < 1e-4
    assert d2 < d1 / 16


def test_printed_model_does_not_conserve_energy():
    drift = _free_energy_drift("paper", 2.5e-5)
    print(f"printed C, free swing 0.5 s: relative energy change {drift:.2e} (of the initial kinetic energy)")
    assert drift > 1e-4
