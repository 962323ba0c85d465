"""The baselines beyond the paper (core/controllers.py) do what their theory says on the nominal plant.

With exact estimates (a_D = a_C = a_B = 1, the controller's model the plant's) each inverse-dynamics law turns the
arm into the reduced dynamics its theory is written for, so each test checks a prediction of that theory on the full
6-DOF flexible loop, not the law's formula:

* computed torque: s = e' + lam e decays as s(0) exp(-lam t) on every axis (and not with a_D = 0.9);
* super-twisting: finite-time reaching within the Lyapunov bound (Moreno and Osorio), the reaching time scales as
  sqrt(s(0)) (the algorithm's homogeneity), and the residual |s| is second order in the step (Levant's accuracy);
* non-singular terminal SMC: |s| never grows, and on s = 0 the error reaches zero in the time of
  e' = -(beta |e|)^(1/r) sgn e (Feng, Yu and Man 2002);
* PD with gravity compensation: the loop linearised about a held reference has the designed eigenvalues.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.config import load_config
from afsmc_jax.config.build import build_run
from afsmc_jax.core import dynamics
from afsmc_jax.core.controllers import BUILTIN, Model
from afsmc_jax.core.params import BoomParams, Estimate, Gains
from afsmc_jax.core.simulate import simulate

EXACT = "controller.estimate=[1.0,1.0,1.0]"


def _run(kind, *sets):
    cfg = load_config(None, [f"controller.kind={kind}", EXACT, "sim.kernel=xla", "sim.save_every=1", *sets])
    setup, sc = build_run(cfg)[:2]
    return simulate(setup, sc), sc


def _with_lam(sc, lam):
    g = sc.gains
    return sc._replace(gains=type(g)(**{**g.__dict__, "lam": jnp.full_like(g.lam, lam)}))


def test_computed_torque_decays_at_the_designed_rate():
    lam = 20.0
    sol, _ = _run("ctc", "sim.t_final=0.2", f"controller.lam={lam}")
    s, t = np.asarray(sol.s), np.asarray(sol.t)
    assert abs(s[0, 1]) > 10  # beam 2 starts 0.52 rad off its reference
    np.testing.assert_allclose(s, s[0] * np.exp(-lam * t)[:, None], rtol=0, atol=1e-7 * abs(s[0, 1]))
    # the prediction is sharp: a 10 % error in the inertia estimate breaks it
    wrong, _ = _run("ctc", "sim.t_final=0.2", f"controller.lam={lam}", "controller.estimate=[0.9,1.0,1.0]")
    assert np.abs(np.asarray(wrong.s) - s[0] * np.exp(-lam * t)[:, None]).max() > 1e-2 * abs(s[0, 1])


def _reach_time(t, s, tol):
    """The first time after which |s| <= tol holds to the end."""
    out = np.nonzero(np.abs(s) > tol)[0]
    return t[out[-1] + 1]


def _sta_bound(k1, k2, s0):
    """2 V(0)^(1/2) / gamma: V = zeta^T P zeta with zeta = (|s|^(1/2) sgn s, v) has dV/dt = -zeta^T Q zeta / |zeta_1|
    <= -gamma V^(1/2), gamma = lambda_min(Q) / lambda_max(P)^(1/2) (Moreno and Osorio's P and Q)."""
    P = 0.5 * np.array([[4 * k2 + k1**2, -k1], [-k1, 2.0]])
    Q = 0.5 * k1 * np.array([[2 * k2 + k1**2, -k1], [-k1, 1.0]])
    zeta = np.array([np.sqrt(abs(s0)), 0.0])
    gamma = np.linalg.eigvalsh(Q).min() / np.sqrt(np.linalg.eigvalsh(P).max())
    return 2 * np.sqrt(zeta @ P @ zeta) / gamma


def test_super_twisting_reaches_in_finite_time_as_its_theory_says():
    # s' = -k1 |s|^(1/2) sgn s + v, v' = -k2 sgn s on every axis; lam changes s(0) and nothing else
    runs = {}
    for dt in (2e-4, 1e-4):
        sets = ["controller.kind=sta", EXACT, "sim.kernel=xla", "sim.save_every=1", f"sim.dt={dt}", "sim.t_final=1.4"]
        setup, sc = build_run(load_config(None, sets))[:2]
        for lam in (25.0, 100.0) if dt == 1e-4 else (25.0,):
            sol = simulate(setup, _with_lam(sc, lam))
            runs[dt, lam] = (np.asarray(sol.t), np.asarray(sol.s)[:, 1])
    k1, k2 = float(sc.gains.k1[1]), float(sc.gains.k2[1])
    t, s = runs[1e-4, 25.0]
    T = _reach_time(t, s, 1e-3 * abs(s[0]))
    assert 0 < T < _sta_bound(k1, k2, s[0])
    # homogeneity: (s, v, t) -> (c^2 s, c v, c t) maps solutions onto solutions, so T grows as sqrt(s(0))
    t4, s4 = runs[1e-4, 100.0]
    T4 = _reach_time(t4, s4, 1e-3 * abs(s4[0]))
    assert T4 / T == pytest.approx(np.sqrt(s4[0] / s[0]), rel=2e-3)
    # second-order sliding: the residual |s| after reaching is O(dt^2)
    res = {dt: np.abs(runs[dt, 25.0][1][runs[dt, 25.0][0] > 1.0]).max() for dt in (2e-4, 1e-4)}
    assert 3.0 < res[2e-4] / res[1e-4] < 5.0, res


def test_terminal_sliding_mode_reaches_zero_in_the_predicted_time():
    sol, sc = _run("ntsm", "sim.t_final=2.0", "sim.dt=1e-4")
    r, beta = float(sc.gains.power[1]), float(sc.gains.beta[1])
    t, s = np.asarray(sol.t), np.asarray(sol.s)[:, 1]
    e = np.asarray(sol.z)[:, 1] - np.pi / 180 * t  # beam 2's reference rises at 1 deg/s
    i_r = np.argmax(np.abs(s) < 1e-4 * abs(s[0]))
    assert i_r > 0 and np.all(np.diff(np.abs(s[: i_r + 1])) <= 1e-15)  # the reaching phase: |s| never grows
    i_e = np.argmax(np.abs(e) < 1e-4 * abs(e[0]))
    e_r, e_tol = abs(e[i_r]), abs(e[i_e])
    predicted = r / (r - 1) * beta ** (-1 / r) * (e_r ** (1 - 1 / r) - e_tol ** (1 - 1 / r))
    assert t[i_e] - t[i_r] == pytest.approx(predicted, rel=0.02)


def _linearised_pd(estimate):
    p = BoomParams()
    wn = jnp.array([3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    gains = Gains.create(wn=wn, zeta_d=0.7)
    z_star = jnp.array([2 * jnp.pi / 3, 0.4, 0.0, 0.0, 0.0, 0.0])
    ref = (z_star, jnp.zeros(6), jnp.zeros(6))
    law, model = BUILTIN["pd"], Model(p, estimate, "consistent")

    def f(x):
        z, zdot = x[:6], x[6:]
        u = law.control(gains, model, 0.0, z, zdot, ref, ()).u
        return jnp.concatenate([zdot, dynamics.acceleration(p, z, zdot, u, "consistent")])

    # the equilibrium is the reference itself only where the gravity estimate is exact
    J = jax.jacfwd(f)(jnp.concatenate([z_star, jnp.zeros(6)]))
    designed = np.concatenate([np.roots([1.0, 2 * 0.7 * w, w**2]) for w in np.asarray(wn)])
    return np.sort_complex(np.linalg.eigvals(np.asarray(J))), np.sort_complex(designed)


def test_pd_design_places_the_eigenvalues_of_the_linearised_loop():
    got, designed = _linearised_pd(Estimate(1.0, 1.0, 1.0))
    np.testing.assert_allclose(got, designed, rtol=1e-9)
    got, designed = _linearised_pd(Estimate(0.8, 1.0, 1.0))  # an inertia estimate 20 % low moves them
    assert np.abs(got - designed).max() > 0.1
