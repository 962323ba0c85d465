"""What each option beyond the paper does inside a run (docs/realism.md), not only that it runs or batches.

* the deflection-rate feedback damps the first mode of beam 1 by the ratio docs/realism.md states;
* the sensor noise has the configured standard deviation, separately on z and on zdot, axis by axis;
* the payload step and the platform disturbance switch on at their times, and push the arm the right way;
* sigma-leakage bounds theta by gamma sup|s| (1 - exp(-sigma t)) / sigma; the dead zone freezes theta while
  |s_i| < d_i; the projection bounds the value of theta and removes only the outward part of its rate;
* the step-size estimate judges the loop that runs: with an actuator lag, a run that blows up at a step the
  lag-free loop would allow is labelled "numerical" (``afsmc simulate``'s summary).

One compiled run serves the noise, switch-on and adaptive-law tests (every switch on, the arrays choose which acts).
"""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from afsmc_jax.core import disturbance, sensors
from afsmc_jax.core.controllers import ControllerOptions, ControllerSpec, modify_adaptation
from afsmc_jax.core.realism import Realism, RealismSpec, as_arrays
from afsmc_jax.core.reference import paper_reference
from afsmc_jax.core.simulate import SimSetup, simulate
from afsmc_jax.core.solution import STATUS_OK
from afsmc_jax.core.stability import closed_loop_jacobian, stable_dt_estimate

DT, N_STEPS = 2.5e-4, 400
ALL_ON = SimSetup(
    dt=DT,
    n_steps=N_STEPS,
    save_every=1,
    controller=ControllerSpec(adaptation=("sigma", "deadzone", "projection")),
    realism=RealismSpec(noise=True, payload=True, disturbance="step"),
)
NEUTRAL = Realism()


def run(**realism):
    sc = make_scenario()
    r = dataclasses.replace(NEUTRAL, **realism)
    sol = simulate(ALL_ON, sc._replace(realism=as_arrays(r, jnp.float64)))
    assert int(sol.status) == STATUS_OK
    return sol, sc


@pytest.fixture(scope="module")
def neutral_run():
    return run()


def true_s(sol, sc):
    """s of the recorded (true) state, without measurement noise."""
    zd, zdd, _ = (np.asarray(x) for x in paper_reference(jnp.asarray(sol.t)))
    lam = np.asarray(sc.gains.lam)
    return (np.asarray(sol.zdot) - zdd.T) + lam * (np.asarray(sol.z) - zd.T)


# ------------------------------------------------------------------------------------------------ sensor noise


def test_noise_std_separately_on_z_and_zdot():
    """The recorded s is the controller's, s_meas = s + sigma_zdot n_zdot + lam sigma_z n_z: with noise on one of
    z, zdot at a time, (s_meas - s) / (lam sigma_z) or / sigma_zdot is N(0, 1) on every axis (401 draws each)."""
    sig_z = np.array([1e-4, 2e-4, 1e-5, 2e-5, 3e-5, 4e-5])
    sig_zd = np.array([1e-3, 3e-3, 2e-4, 4e-4, 6e-4, 8e-4])
    for on_z in (True, False):
        sp = sensors.SensorParams(noise_z=sig_z if on_z else np.zeros(6), noise_zdot=np.zeros(6) if on_z else sig_zd)
        sol, sc = run(sensor=sp)
        scale = np.asarray(sc.gains.lam) * sig_z if on_z else sig_zd
        n = (np.asarray(sol.s) - true_s(sol, sc)) / scale
        std, mean = n.std(axis=0), n.mean(axis=0)
        print(f"noise on {'z' if on_z else 'zdot'}: std / sigma per axis {np.round(std, 3)}")
        assert np.all(np.abs(std - 1) < 0.15), std  # 401 draws: the std's sampling error is 3.5 %
        assert np.all(np.abs(mean) < 0.2), mean
        corr = np.corrcoef(n[:-1, 1], n[1:, 1])[0, 1]
        assert abs(corr) < 0.2  # a fresh draw each step


# ------------------------------------------------------------------------------------------------ switch-on times


T_ON = 0.05 + 0.3 * DT  # inside step 200: its later RK4 stages see the switched plant, state 201 is the first changed


def _first_change(a, b):
    diff = np.any(np.asarray(a) != np.asarray(b), axis=1)
    assert diff.any()
    return int(np.argmax(diff))


def test_payload_and_disturbance_switch_on_at_their_times(neutral_run):
    ref, _ = neutral_run
    heavy, _ = run(payload_step=400.0, payload_time=T_ON)
    push, _ = run(disturbance=disturbance.DisturbanceParams(force=np.array([0.0, -2.0e4]), t_on=T_ON))
    first = int(np.ceil(T_ON / DT))
    for sol in (heavy, push):
        assert _first_change(ref.z, sol.z) == first
        np.testing.assert_array_equal(np.asarray(sol.z)[:first], np.asarray(ref.z)[:first])
        # both pull the platform down: beam 2 falls behind the lighter, undisturbed arm
        assert np.asarray(sol.z)[-1, 1] < np.asarray(ref.z)[-1, 1] - 1e-6


# ------------------------------------------------------------------------------------------------ adaptive law


def test_leakage_bounds_theta(neutral_run):
    sigma = np.full(6, 200.0)
    sol, sc = run(control=ControllerOptions(sigma=sigma))
    t, th, s = np.asarray(sol.t), np.abs(np.asarray(sol.theta_k)), np.abs(true_s(sol, sc))
    gamma = np.asarray(sc.gains.gamma)
    sup_s = np.maximum.accumulate(s, axis=0)
    bound = gamma * sup_s * (1 - np.exp(-sigma * t[:, None])) / sigma  # |theta'| <= gamma |s| - sigma |theta|
    assert np.all(th.max(axis=2) <= bound * (1 + 1e-6) + 1e-12)
    assert th[-1, 1].max() > 0.5 * bound[-1, 1]  # the bound is nearly reached on the axis with large s
    free = np.abs(np.asarray(neutral_run[0].theta_k))
    assert free[-1, 1].max() > 5 * th[-1, 1].max()  # without leakage theta_2 grows far past it


def test_deadzone_freezes_theta_while_s_is_inside():
    d = np.array([0.5, 100.0, 0.1, 0.1, 0.1, 0.1])  # |s_2| ~ 40-52 < 100 throughout; |s_1| grows through 0.5
    sol, sc = run(control=ControllerOptions(deadzone=d))
    th, s = np.asarray(sol.theta_k), np.abs(np.asarray(sol.s))
    assert not np.any(th[:, 1])  # frozen for the whole run
    k1 = int(np.argmax(s[:, 0] >= d[0]))
    assert 10 < k1 < N_STEPS
    assert not np.any(th[: k1 - 1, 0])  # frozen while |s_1| < d_1 ...
    assert np.all(np.abs(th[-1, 0]).max() > 1e-3)  # ... and adapts after


def test_projection_rate_rule():
    """Outward rate removed on a face, inward rate and interior rates kept (the clip alone cannot do this)."""
    spec = ControllerSpec(adaptation=("projection",))
    opts = ControllerOptions(theta_max=np.full(6, 2.0))
    theta = jnp.array([[2.0, 2.0, -2.0, -2.0, 1.0]] * 6)
    for scale in (0.25, 1.0, 3.0):  # the rule is on the sign of the rate, whatever its size
        rate = scale * jnp.array([[1.0, -1.0, -1.0, 1.0, 1.0]] * 6)
        out = np.asarray(modify_adaptation(spec, opts, jnp.zeros(6), theta, rate))
        np.testing.assert_array_equal(out[0], scale * np.array([0.0, -1.0, 0.0, 1.0, 1.0]))


def test_projection_bounds_value_and_rate_in_the_run(neutral_run):
    free = np.abs(np.asarray(neutral_run[0].theta_k))
    tmax = 0.3 * free[-1].max()
    sol, sc = run(control=ControllerOptions(theta_max=np.full(6, tmax)))
    th = np.asarray(sol.theta_k)
    assert np.abs(th).max() <= tmax and np.isclose(np.abs(th).max(), tmax)
    # on the face, theta stays put (no outward rate), before it the run equals the free one
    dth = np.diff(th, axis=0)
    on_face = np.abs(th[:-1]) >= tmax
    assert on_face.any()
    np.testing.assert_array_equal(dth[on_face & (np.sign(dth) == np.sign(th[:-1]))], 0.0)
    hit = int(np.argmax(on_face.reshape(N_STEPS, -1).any(axis=1)))
    np.testing.assert_array_equal(th[:hit], np.asarray(neutral_run[0].theta_k)[:hit])


# ------------------------------------------------------------------------------------------------ rate feedback

JOINTS = SimSetup(controller=ControllerSpec(actuated="joints"), dt=DT, n_steps=800, save_every=1)
ON_REFERENCE = np.array([2 * np.pi / 3, 0.0, 1.0e-3, 0.0, 0.0, 0.0])  # z_d(0) with beam 1 bent by 1 mm


def _joints(kqd):
    return make_scenario(z0=ON_REFERENCE)._replace(
        realism=as_arrays(Realism(control=ControllerOptions(qdot_gain=kqd)), jnp.float64)
    )


def _q11_mode(kqd):
    """(omega, zeta) of the closed-loop mode in which q11 moves most (linearised at ON_REFERENCE)."""
    ev, vec = np.linalg.eig(closed_loop_jacobian(JOINTS, _joints(kqd)))
    osc = np.flatnonzero(ev.imag > 100)
    j = osc[np.argmax(np.abs(vec[2, osc]) / np.max(np.abs(vec[:6, osc]), axis=0))]
    return abs(ev[j]), -ev[j].real / abs(ev[j])


def test_rate_feedback_damps_the_first_mode_of_beam_1_as_documented():
    """docs/realism.md: at K_qd = 300 1/s the q11 mode has zeta = 7.9 % (2.8 % without feedback), on the closed
    loop linearised on the reference; a free decay from a 1 mm deflection rings with that ratio."""
    w0, z0 = _q11_mode(0.0)
    w, z = _q11_mode(300.0)
    print(f"q11 mode: {w0:.0f} rad/s zeta {z0:.4f} without, {w:.0f} rad/s zeta {z:.4f} at K_qd = 300")
    assert z0 == pytest.approx(0.028, abs=0.003)
    assert z == pytest.approx(0.079, abs=0.005)
    sol = simulate(JOINTS, _joints(300.0))
    q = np.asarray(sol.z)[:, 2]
    peaks = np.array([i for i in range(1, len(q) - 1) if q[i] > q[i - 1] and q[i] >= q[i + 1]])[:10]
    period = np.mean(np.diff(peaks)) * DT
    delta = np.mean(np.log(q[peaks[:-1]] / q[peaks[1:]]))
    zeta_sim = delta / np.sqrt(4 * np.pi**2 + delta**2)
    print(f"free decay: period {period * 1e3:.2f} ms, zeta {zeta_sim:.4f}")
    assert period == pytest.approx(2 * np.pi / w, rel=0.05)
    assert zeta_sim == pytest.approx(z, rel=0.15)


# ------------------------------------------------------------------------------------------------ failure kind


def test_lagged_run_beyond_its_own_step_limit_is_labelled_numerical(tmp_path, capsys):
    """A 2 ms actuator lag halves RK4's step limit (2.84 ms -> 1.55 ms): at dt = 2 ms the lagged run blows up, and
    ``afsmc simulate`` labels it "numerical" from the lagged loop's limit (the lag-free loop's would say physical)."""
    from afsmc_jax.app import cli

    sc = make_scenario()
    assert stable_dt_estimate(SimSetup(), sc) > 2.5e-3
    out = tmp_path / "lag"
    sets = ['actuator.kind="lag"', "actuator.tau=0.002", "sim.dt=0.002", "sim.t_final=0.1"]
    assert cli.main(["simulate", *[a for s in sets for a in ("--set", s)], "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] != "ok" and summary["t_fail"] < 0.1
    assert 1.4e-3 < summary["dt_stable_estimate"] < 1.7e-3
    assert summary["failure_kind"] == "numerical"
    # divergence is data: the failed run is frozen at its last good state, finite, from t_fail on
    traj = np.load(out / "trajectory.npz")
    after = np.asarray(traj["t"]) >= summary["t_fail"]
    z = np.asarray(traj["z"])
    assert after.sum() > 2 and np.all(np.isfinite(z))
    np.testing.assert_array_equal(z[after], np.broadcast_to(z[after][0], z[after].shape))
    assert "exceeds the estimated stability limit" in capsys.readouterr().err
