"""Fixed-step explicit integrators over pytree states, for use inside ``lax.scan``.

Each method is ``step(f, t, x, dt) -> (x_next, aux)`` where ``f(t, x) -> (dx/dt, aux)`` and ``aux`` is
whatever the right-hand side computed at the start of the step (here: u, s, k). Returning it from the
first stage lets the simulator record and reduce the control signal without evaluating the controller again.
"""

from __future__ import annotations

import jax

_tm = jax.tree_util.tree_map


def _axpy(x, a, d):
    return _tm(lambda xi, di: xi + a * di, x, d)


def euler(f, t, x, dt):
    """Forward Euler, order 1."""
    k1, aux = f(t, x)
    return _axpy(x, dt, k1), aux


def heun(f, t, x, dt):
    """Heun's method (explicit trapezoid), order 2."""
    k1, aux = f(t, x)
    k2, _ = f(t + dt, _axpy(x, dt, k1))
    return _tm(lambda xi, a, b: xi + 0.5 * dt * (a + b), x, k1, k2), aux


def rk4(f, t, x, dt):
    """Classical Runge-Kutta, order 4."""
    k1, aux = f(t, x)
    k2, _ = f(t + 0.5 * dt, _axpy(x, 0.5 * dt, k1))
    k3, _ = f(t + 0.5 * dt, _axpy(x, 0.5 * dt, k2))
    k4, _ = f(t + dt, _axpy(x, dt, k3))
    return _tm(lambda xi, a, b, c, d: xi + dt / 6 * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4), aux


def strang(step, rot, lin):
    """Strang splitting x' = A x + (f(x) - A x): the linear part A exactly, the rest by ``step``, order 2.

    ``rot(x, h)`` is the exact flow of x' = A x over h and ``lin(x)`` is A x (both pytrees like x). The step is
    rot(h/2), then ``step`` on f - A x over h, then rot(h/2). The aux returned is f's at the rotated state.
    Used by ``"rk4_split"`` (simulate.py) with A the stiffness of the modes the controller does not model.
    """

    def split_step(f, t, x, dt):
        def f_rest(tt, y):
            d, aux = f(tt, y)
            return _tm(lambda di, li: di - li, d, lin(y)), aux

        x1, aux = step(f_rest, t, rot(x, 0.5 * dt), dt)
        return rot(x1, 0.5 * dt), aux

    return split_step


# the integrators of the config (sim.method)
METHODS = {"euler": euler, "heun": heun, "rk4": rk4}
# "rk4_split": RK4 inside a Strang splitting that integrates the stiffness of the modes the controller does not
# model exactly (simulate.modal_split). API only, for the measurement of experiments/modes.py: its step is not
# reliably larger than RK4's (resonance instabilities of the splitting once omega dt exceeds about pi, which the
# linearised estimate of stability.py does not see), so the config does not offer it (docs/model.md, section 9).
SPLIT = {"rk4_split": rk4}
ORDER = {"euler": 1, "heun": 2, "rk4": 4, "rk4_split": 2}


def stability_polynomial(method: str):
    """R(h lambda) of the method on y' = lambda y: the step multiplies y by R."""
    if method == "euler":
        return lambda w: 1 + w
    if method == "heun":
        return lambda w: 1 + w + w**2 / 2
    if method in ("rk4", "rk4_split"):  # rk4_split: RK4 on the part that is not split off (stability.py)
        return lambda w: 1 + w + w**2 / 2 + w**3 / 6 + w**4 / 24
    raise ValueError(f"sim.method must be one of {sorted(METHODS)}, got {method!r}")
