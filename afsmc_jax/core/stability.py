"""Step-size limit of the explicit integrators, from the linearised closed loop.

The closed loop of the paper is stiff: the gains (A = 5e4, lam = 100) and the beam stiffness put
eigenvalues of the linearisation at |lambda| ~ 1e3 1/s, so RK4 at a few ms is outside its stability region
and the "trajectory" it produces is numerical blow-up. This module finds, for the linearisation at the
initial state, the largest dt for which R(dt lambda) of the integrator stays in the unit disc for every
mode that decays physically (Re lambda < 0); a run that fails with dt beyond it is labelled "numerical".
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from afsmc_jax.core.integrators import SPLIT, stability_polynomial
from afsmc_jax.core.simulate import Scenario, SimSetup, closed_loop_rhs, modal_split
from afsmc_jax.core.solution import STATUS_OK


@functools.partial(jax.jit, static_argnums=0)
def _jacobian(setup: SimSetup, sc: Scenario, t):
    dtype = sc.z0.dtype
    f, x0 = closed_loop_rhs(setup, sc)
    flat, unravel = ravel_pytree(x0)
    if setup.method in SPLIT:
        # the split-off linear part is integrated exactly: the explicit step's limit is that of the rest
        _, lin = modal_split(sc, setup.controller.modes)
    else:
        lin = None

    def g(v):
        x = unravel(v)
        dx, _ = f(t.astype(dtype), x)
        if lin is not None:
            dx = jax.tree_util.tree_map(lambda a, b: a - b, dx, lin(x))
        return ravel_pytree(dx)[0]

    return jax.jacfwd(g)(flat)


def closed_loop_jacobian(setup: SimSetup, sc: Scenario, t: float = 0.0) -> np.ndarray:
    """Jacobian of the continuous closed loop at the initial state: (42, 42) in (z, zdot, theta_k), plus the
    options' continuous states (the actuator lag's output u_a: 48) -- the same right-hand side the loop integrates,
    with every option of the run (sensor noise: the measurement of step 0)."""
    return np.asarray(_jacobian(setup, sc, jnp.asarray(t)), dtype=np.float64)


def max_stable_step(eigvals: np.ndarray, method: str, h_max: float = 1.0) -> float:
    """Largest h with |R(h lambda)| <= 1 for every eigenvalue with Re lambda < 0 (bisection per eigenvalue)."""
    R = stability_polynomial(method)
    lam = np.asarray(eigvals, dtype=complex)
    lam = lam[lam.real < -1e-9 * max(1.0, np.max(np.abs(lam), initial=0.0))]
    if lam.size == 0:
        return float("inf")
    lo = np.zeros(lam.shape)
    hi = np.full(lam.shape, h_max)
    ok_hi = np.abs(R(hi * lam)) <= 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = np.abs(R(mid * lam)) <= 1.0
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    h = np.where(ok_hi, h_max, lo)
    return float(np.min(h))


def stable_dt_estimate(setup: SimSetup, sc: Scenario) -> float:
    """Largest stable dt [s] of ``setup.method`` for the closed loop linearised at the initial state.

    The sign switching of SMC has zero derivative away from s = 0, so for ``smc`` this is the limit of the
    smooth part only; a zero-order-hold controller (control_every > 0) is estimated as if continuous.
    """
    J = closed_loop_jacobian(setup, sc)
    return max_stable_step(np.linalg.eigvals(J), setup.method)


def classify_failure(status: int, dt: float, dt_stable: float) -> str | None:
    """None for a healthy run; "numerical" if dt is beyond the linearised limit, else "physical"."""
    if int(status) == STATUS_OK:
        return None
    return "numerical" if dt > dt_stable else "physical"
