"""The Lyapunov identity of the AFSMC closed loop (paper Section III), asserted, not just printed.

With exact estimates (a_D = a_C = a_B = 1, so Delta f = 0 and theta* = 0) and the same model variant in plant and
controller, u = D zddot_r + C zdot_r + B - A s - k gives D sdot = -(C + A) s - k. For

    V = 1/2 s^T D s + 1/2 sum_i theta_i^T theta_i / gamma_i,     theta_i' = gamma_i s_i xi(s_i),  k_i = theta_i^T xi

the derivation gives dV/dt = s^T (Ddot/2 - C) s - s^T A s - s^T k + s^T k, so with Property 2 (the Christoffel C)

    dV/dt = -s^T A s                                              (exactly, at every state)

and with the printed C the defect s^T (Ddot/2 - C) s = -1/2 sin(phi) theta1' s1 (m l1 l2 s2 + 2 b s5),
b = 2 m2 l1 / pi (docs/model.md, Section 4) remains. The tests check the identity at random states (every term of
the equivalent control, the adaptive law's sign and the Christoffel C must be right) and along a short simulated
run, V(t) - V(0) = -int s^T A s dt to integration accuracy (the integrator and the loop's theta update too).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario, random_states
from helpers import LYAPUNOV_DT, LYAPUNOV_N_STEPS, loop_setup
from scipy.integrate import cumulative_simpson

from afsmc_jax.core import model
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.params import Estimate
from afsmc_jax.core.reference import paper_reference
from afsmc_jax.core.simulate import SimSetup, closed_loop_rhs, simulate
from afsmc_jax.core.solution import STATUS_OK

EXACT = Estimate(1.0, 1.0, 1.0)
DT, N_STEPS = LYAPUNOV_DT, LYAPUNOV_N_STEPS  # 0.1 s: the reaching phase (tests/helpers.py)
# theta1' != 0 at the start, so that the printed C's defect (proportional to theta1' s1) shows from t = 0
ZDOT0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])


def exact_scenario():
    return make_scenario(estimate=EXACT)._replace(zdot0=jnp.asarray(ZDOT0))


def lyapunov_V(p, gains, variant, t, z, zdot, theta):
    zd, zdd, _ = paper_reference(t)
    s = zdot - zdd + gains.lam * (z - zd)
    D = model.mass_matrix(p, z, variant)
    return 0.5 * s @ D @ s + 0.5 * jnp.sum(theta**2 / gains.gamma[:, None])


def printed_defect(p, z, zdot, s):
    """s^T (Ddot/2 - C_printed) s in closed form (docs/model.md, Section 4)."""
    b = 2 * p.m2 * p.l1 / np.pi
    return (
        -0.5
        * np.sin(z[..., 0] - z[..., 1])
        * zdot[..., 0]
        * s[..., 0]
        * (p.m * p.l1 * p.l2 * s[..., 1] + 2 * b * s[..., 4])
    )


def _pointwise(variant, estimate=EXACT, delta_f=False):
    """(dV/dt along the closed-loop vector field, -s^T A s, s^T k, s, z, zdot) at random (t, z, zdot, theta); with
    ``delta_f`` the third entry is s^T Delta f instead of s^T k."""
    sc = make_scenario(estimate=estimate)
    setup = SimSetup(plant_model=variant, controller=ControllerSpec("afsmc", variant), n_steps=1, save_every=0)

    def one(t, z, zdot, theta):
        f, _ = closed_loop_rhs(setup, sc._replace(z0=z, zdot0=zdot))
        (dz, dzd, dth, _), out = f(t, (z, zdot, theta, ()))
        V = lambda *a: lyapunov_V(sc.plant, sc.gains, variant, *a)  # noqa: E731
        _, dV = jax.jvp(V, (t, z, zdot, theta), (jnp.ones_like(t), dz, dzd, dth))
        if not delta_f:
            return dV, -jnp.sum(sc.gains.A * out.s**2), jnp.sum(out.s * out.k), out.s
        # Delta f = (a_D - 1) D zddot_r + (a_C - 1) C zdot_r + (a_B - 1) B, from the 6x6 matrices
        zd, zdd, zddd = paper_reference(t)
        lam, est, p = sc.gains.lam, sc.estimate, sc.plant
        zdot_r, zddot_r = zdd - lam * (z - zd), zddd - lam * (zdot - zdd)
        df = (
            (est.a_D - 1) * model.mass_matrix(p, z, variant) @ zddot_r
            + (est.a_C - 1) * model.coriolis_matrix(p, z, zdot, variant) @ zdot_r
            + (est.a_B - 1) * model.potential_forces(p, z, variant)
        )
        return dV, -jnp.sum(sc.gains.A * out.s**2), jnp.sum(out.s * df), out.s

    zs, zds = random_states(16, seed=11)
    rng = np.random.default_rng(12)
    theta = rng.normal(scale=300.0, size=(16, 6, 5))  # k of the order of 1e3: the adaptive terms must cancel
    t = rng.uniform(0.0, 10.0, 16)
    out = jax.jit(jax.vmap(one))(t, zs, zds, theta)
    return (*(np.asarray(x) for x in out), zs, zds)


@pytest.mark.parametrize("variant", ["consistent", "full"])
def test_identity_dV_equals_minus_sAs_at_random_states(variant):
    dV, pred, sk, s, _, _ = _pointwise(variant)
    assert np.all(np.abs(sk) > 1e-9 * np.abs(pred))  # the adaptive terms: 100 times the tolerance below
    np.testing.assert_allclose(dV, pred, rtol=1e-11, atol=0)


def test_identity_with_model_error_adds_s_dot_delta_f():
    """With the paper's estimates (a = 0.9, 0.8, 0.7): D sdot = -(C + A) s - k + Delta f, so
    dV/dt = -s^T A s + s^T Delta f (eq. 6) -- every estimate factor of the equivalent control is checked."""
    dV, pred, s_df, _, _, _ = _pointwise("consistent", Estimate(0.9, 0.8, 0.7), delta_f=True)
    assert np.all(np.abs(s_df) > 1e-4 * np.abs(pred))
    np.testing.assert_allclose(dV, pred + s_df, rtol=1e-10, atol=0)


def test_printed_C_breaks_the_identity_by_its_closed_form_defect():
    dV, pred, _, s, zs, zds = _pointwise("paper")
    p = make_scenario().plant
    defect = printed_defect(p, zs, zds, s)
    rel = np.abs(dV - pred) / np.abs(pred)
    print(f"printed C: |dV/dt + s^T A s| / s^T A s at 16 random states: median {np.median(rel):.3g}")
    assert np.median(rel) > 1e-3  # 9 orders of magnitude above the Christoffel variants' residual
    np.testing.assert_allclose(dV - pred, defect, rtol=1e-7, atol=1e-9 * np.max(np.abs(pred)))


def _along_run(variant):
    sc = exact_scenario()
    sol = simulate(loop_setup(variant), sc)
    assert int(sol.status) == STATUS_OK
    t, z, zd, th, s = (np.asarray(x) for x in (sol.t, sol.z, sol.zdot, sol.theta_k, sol.s))
    V = np.asarray(
        jax.vmap(lambda *a: lyapunov_V(sc.plant, sc.gains, variant, *a))(sol.t, sol.z, sol.zdot, sol.theta_k)
    )
    sAs = np.sum(np.asarray(sc.gains.A) * s**2, axis=1)
    return t, z, zd, s, V, sAs, sc


def test_identity_along_the_closed_loop_and_the_printed_C_breaks_it():
    """V(t) - V(0) = -int_0^t s^T A s dt along a 0.1 s run (RK4, dt = 0.25 ms, Simpson on the recorded steps);
    with the printed C in plant and controller the run misses it by int s^T (Ddot/2 - C) s dt, far above that."""
    t, z, zd, s, V, sAs, _ = _along_run("consistent")
    rhs = -cumulative_simpson(sAs, x=t, initial=0.0)
    err = np.max(np.abs((V - V[0]) - rhs)) / (V[0] - V[-1])
    print(f"consistent C: V {V[0]:.4g} -> {V[-1]:.4g}, identity residual {err:.2e} of the decrease")
    assert V[-1] < 0.8 * V[0]
    assert err < 1e-6

    t, z, zd, s, Vp, sAsp, sc = _along_run("paper")
    rhs_p = -cumulative_simpson(sAsp, x=t, initial=0.0)
    gap = (Vp - Vp[0]) - rhs_p
    defect = cumulative_simpson(printed_defect(sc.plant, z, zd, s), x=t, initial=0.0)
    rel = np.max(np.abs(gap)) / (Vp[0] - Vp[-1])
    print(f"printed C: identity residual {rel:.2e} of the decrease")
    assert rel > 1e3 * max(err, 1e-9)
    np.testing.assert_allclose(gap, defect, rtol=0, atol=1e-3 * np.max(np.abs(gap)))
