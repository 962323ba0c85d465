"""Convergence order of the integrators on the paper's closed loop, against an independent reference.

The reference is scipy's DOP853 (an 8th-order embedded pair, adaptive steps, rtol 1e-13, atol 1e-15) on the same
right-hand side (``closed_loop_rhs``: plant, AFSMC controller and adaptive law). The fixed-step runs use the
package's integrators at step sizes in their asymptotic range, so the observed orders sit at the nominal ones
(RK4: 4.03-4.06, Heun: 2.02, Euler: 1.01), and a method one order short fails the bar (an RK4 with a wrong stage
measures ~3).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

from afsmc_jax.core import integrators
from afsmc_jax.core.simulate import SimSetup, closed_loop_rhs

T_FINAL = 0.032
SETUP = SimSetup(n_steps=1, save_every=0)


def _rhs_and_x0():
    sc = make_scenario()
    f, x0 = closed_loop_rhs(SETUP, sc)
    return f, x0


@functools.lru_cache(maxsize=1)
def reference_final() -> np.ndarray:
    f, x0 = _rhs_and_x0()
    flat0, unravel = ravel_pytree(x0)
    g = jax.jit(lambda t, y: ravel_pytree(f(t, unravel(y))[0])[0])
    sol = solve_ivp(
        lambda t, y: np.asarray(g(jnp.asarray(t), jnp.asarray(y))),
        (0.0, T_FINAL),
        np.asarray(flat0),
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    )
    assert sol.success
    return sol.y[:, -1]


@functools.partial(jax.jit, static_argnums=0)
def _fixed_step(method, dt, n):
    """n steps of the package's integrator ``method`` at step dt over the same right-hand side (dt, n traced)."""
    f, x0 = _rhs_and_x0()
    step = integrators.METHODS[method]

    def body(i, x):
        return step(f, i * dt, x, dt)[0]

    return ravel_pytree(jax.lax.fori_loop(0, n, body, x0))[0]


def fixed_step_final(method, dt):
    n = int(round(T_FINAL / dt))
    return np.asarray(_fixed_step(method, jnp.asarray(dt), n))


def _errors(method, dts):
    ref = reference_final()
    scale = np.abs(ref) + 1e-3 * np.max(np.abs(ref))  # per-component relative error, floor for the zero ones
    return np.array([np.max(np.abs(fixed_step_final(method, dt) - ref) / scale) for dt in dts])


@pytest.mark.parametrize(
    "method, dts, bar",
    [
        # the finest step's error (1.6e-9) stays 15 times above the reference's (1e-10 at most)
        ("rk4", [5.0e-5, 2.5e-5, 1.25e-5], (3.7, 4.3)),
        ("heun", [1.0e-4, 5.0e-5, 2.5e-5], (1.8, 2.2)),
        ("euler", [2.0e-6, 1.0e-6, 5.0e-7], (0.9, 1.1)),
    ],
)
def test_observed_order_against_dop853(method, dts, bar):
    errs = _errors(method, dts)
    orders = np.log2(errs[:-1] / errs[1:])
    print(f"{method}: errors {errs}, observed orders {orders}")
    assert np.all((orders > bar[0]) & (orders < bar[1])), orders
    assert bar[0] < integrators.ORDER[method] < bar[1]  # the order the package states is the one observed


@pytest.mark.parametrize("method", sorted(integrators.METHODS))
def test_stability_polynomial_is_the_step_on_the_linear_test_equation(method):
    # y' = lambda y: one step multiplies y by R(h lambda); R from the integrator itself, at real and complex h lambda
    w = np.array([-2.7, -1.0, -0.3, 0.4, -0.5 + 2.0j, -1.5 - 0.8j, 2.5j])
    for wi in w:
        y1, _ = integrators.METHODS[method](lambda t, y, wi=wi: (wi * y, None), 0.0, jnp.asarray(1.0 + 0.0j), 1.0)
        np.testing.assert_allclose(complex(y1), integrators.stability_polynomial(method)(wi), rtol=1e-13)


@pytest.mark.parametrize(
    "method, n_steps, bar",
    [
        ("rk4", (10, 20, 40), (3.8, 4.2)),
        ("heun", (50, 100, 200), (1.9, 2.1)),
        ("euler", (500, 1000, 2000), (0.95, 1.05)),
    ],
)
def test_observed_order_on_a_time_dependent_equation(method, n_steps, bar):
    # y' = cos(t) y, y(0) = 1, exact y(1) = exp(sin 1): the stages' times matter here (the paper's loop tracks a
    # constant set point, so its right-hand side hardly depends on t)
    step = integrators.METHODS[method]

    @functools.partial(jax.jit, static_argnums=0)
    def final(n):
        dt = 1.0 / n
        return jax.lax.fori_loop(0, n, lambda i, y: step(lambda t, y: (jnp.cos(t) * y, None), i * dt, y, dt)[0], 1.0)

    errs = np.array([abs(float(final(n)) - np.exp(np.sin(1.0))) for n in n_steps])
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > bar[0]) & (orders < bar[1])), orders
