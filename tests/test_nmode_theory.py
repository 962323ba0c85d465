"""The n-mode model's linearised theory (core/nmode.py) against independent routes: the static sag against the
Euler-Bernoulli beam, the stiffness boundary and the RK4 limit against their definitions, and n = 2 against the
6-DOF model."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import afsmc_jax  # noqa: F401  (float64)
from afsmc_jax.core import model, nmode
from afsmc_jax.core.integrators import stability_polynomial
from afsmc_jax.core.params import BoomParams

P = BoomParams()


def test_coordinates_and_n2_constants_are_the_6dof_models():
    assert nmode.coords(2) == ("theta1", "theta2", "q11", "q12", "q21", "q22")
    assert nmode.n_dof(4) == 10 and len(nmode.coords(4)) == 10
    np.testing.assert_array_equal(nmode.modal_stiffness(P, 2), model.modal_stiffness(P))
    np.testing.assert_array_equal(nmode.modal_mass(P, 2), model.modal_mass(P))
    with pytest.raises(ValueError, match="1..8"):
        nmode.check(9, "full")
    with pytest.raises(ValueError, match="variant"):
        nmode.check(2, "paper")  # the printed model exists for n = 2 only (core/model.py)


@pytest.mark.parametrize("beam", [0, 1])
def test_static_sag_converges_to_the_euler_bernoulli_beam(beam):
    """A pinned-pinned beam under its own weight: midspan deflection 5 q l^4 / (384 EI), q = rho g cos(theta).
    The modal series is alternating in the odd modes, so the error after n modes is below the first term left out."""
    rho, length, EI = ((P.m1 / P.l1, P.l1, P.EI1), (P.m2 / P.l2, P.l2, P.EI2))[beam]
    theta = jnp.array([0.3, -0.4])
    exact = -5 * rho * P.g * np.cos(theta[beam]) * length**4 / (384 * EI)
    errors = []
    for n in range(1, 9):
        q = np.asarray(nmode.static_sag(P, theta, n))[beam * n : (beam + 1) * n]
        # the sag is an equilibrium of the full model: the modal rows of B vanish there
        z = np.concatenate([np.asarray(theta), np.zeros(2 * n)])
        z[2 + beam * n : 2 + (beam + 1) * n] = q
        other = 1 - beam
        z[2 + other * n : 2 + (other + 1) * n] = np.asarray(nmode.static_sag(P, theta, n))[other * n : (other + 1) * n]
        B = np.asarray(nmode.potential_forces(P, jnp.asarray(z), n, "full"))
        assert np.max(np.abs(B[2:])) <= 1e-9 * np.max(np.abs(nmode.modal_stiffness(P, n) * z[2:])), n
        mid = float(np.sum(q * np.sin(np.arange(1, n + 1) * np.pi / 2)))
        err = abs(mid / exact - 1)
        j_next = n + 1 if (n + 1) % 2 else n + 2  # the next odd mode
        bound = (4 / (j_next**5 * np.pi**5)) / (5 / 384)
        assert err <= bound * (1 + 1e-9), (n, err, bound)
        errors.append(err)
    assert errors[-1] < 2e-5 and errors[0] > 3e-3  # one mode: 0.4 % off; eight: 1e-5


def test_stiffness_boundary_is_where_the_stiffest_mode_loses_its_stiffness():
    A, lam = 5e4, 100.0
    for n in (1, 2, 3, 4, 8):
        aB = float(nmode.stiffness_boundary(P, A, lam, n))
        net = np.asarray(nmode.net_modal_stiffness(P, P, aB, A, lam, n))
        assert abs(net.min()) <= 1e-9 * np.asarray(nmode.modal_stiffness(P, n)).max()  # zero at the boundary
        assert net.argmin() in (n - 1, 2 * n - 1)  # the last mode of a beam: the stiffest
        assert np.all(np.asarray(nmode.net_modal_stiffness(P, P, aB * (1 - 1e-6), A, lam, n)) > 0)
    # n = 2: the paper's 1.0045; the margin falls as 1 / n^4 (k_max ~ n^4)
    m2 = float(nmode.stiffness_boundary(P, A, lam, 2)) - 1
    m4 = float(nmode.stiffness_boundary(P, A, lam, 4)) - 1
    assert m2 == pytest.approx(0.0045114, rel=1e-4)
    assert m2 / m4 == pytest.approx(16.0, rel=1e-12)


def test_rk4_modal_limit_is_the_edge_of_rk4s_stability_on_the_stiffest_mode():
    R = stability_polynomial("rk4")
    for n in (1, 2, 4, 8):
        w = float(jnp.max(nmode.modal_frequencies(P, n)))
        h = float(nmode.rk4_modal_step_limit(P, n))
        assert abs(R(1j * w * h * (1 - 1e-6))) <= 1.0
        assert abs(R(1j * w * h * 1.01)) > 1.0
    # omega grows as j^2: the n = 4 limit is a quarter of the n = 2 one
    assert float(nmode.rk4_modal_step_limit(P, 4)) == pytest.approx(float(nmode.rk4_modal_step_limit(P, 2)) / 4)
