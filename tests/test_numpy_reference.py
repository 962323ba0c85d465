"""The NumPy / SciPy reference implementations against the JAX simulator (the benchmark baselines).

* ``simulate_numpy`` (batched RK4, float64) against ``vmap(simulate)`` with the same setup: status, t_fail,
  final state and every Metrics field to ~1e-9 relative over 0.5 s, on a batch that mixes plant/model
  mismatch, damping, per-axis gains, a sample that diverges after the transient and one that diverges before;
* the input conventions (batch first / last, shared leaves, sub-batches) give the same results; float32 stays
  float32 and tracks float64;
* ``simulate_scipy`` (RK45, rtol 1e-6) against the JAX RK4 at dt = 1e-4 over 0.2 s to ~1e-5 relative.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
import pytest

import afsmc_jax  # noqa: F401  (enables float64 before any jax array is built)
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.params import PAPER_CENTERS, BoomParams, Estimate, Gains
from afsmc_jax.core.reference import paper_initial_state
from afsmc_jax.core.simulate import Scenario, SimSetup, simulate
from afsmc_jax.core.solution import STATUS_BOUND, STATUS_OK
from afsmc_jax.twins.numpy_reference import METRIC_KEYS, simulate_numpy, simulate_scipy

DT = 1.0e-3
N_STEPS = 500  # 0.5 s
TRANSIENT = 0.05
AFSMC = ControllerSpec("afsmc", "consistent")


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v, dtype=np.float64) for v in x]), *trees)


def _samples():
    z0, zd0 = (np.asarray(a) for a in paper_initial_state())
    z0_b = z0.copy()
    z0_b[1] = 0.6
    zd0_c = zd0.copy()
    zd0_c[0] = 0.01
    nominal = BoomParams()
    return [
        # paper scenario
        (BoomParams(), nominal, Gains.create(), Estimate(0.9, 0.8, 0.7), z0, zd0),
        # heavier load than the model assumes, exact estimate factors, other scalar gains and theta2(0)
        (BoomParams(m=200.0), nominal, Gains.create(lam=80.0, A=3.0e4, gamma=2.0), Estimate(1.0, 1.0, 1.0), z0_b, zd0),
        # damped plant with a shorter beam 2, per-axis gains, wider and shifted fuzzy sets, initial rate
        (
            BoomParams(zeta=0.02, l2=8.0),
            nominal,
            Gains.create(
                lam=[100.0, 90.0, 120.0, 110.0, 100.0, 95.0],
                A=[5.0e4, 4.0e4, 6.0e4, 5.0e4, 5.0e4, 4.5e4],
                gamma=[1.0, 0.5, 2.0, 1.0, 1.0, 3.0],
                centers=1.2 * np.asarray(PAPER_CENTERS),
                widths=math.pi / 20,
            ),
            Estimate(1.1, 0.5, 0.9),
            z0,
            zd0_c,
        ),
        # a_B > 1 over-cancels the modal stiffness: the deflections diverge after the transient (t ~ 0.1 s)
        (BoomParams(), nominal, Gains.create(), Estimate(0.9, 0.8, 1.01), z0, zd0),
        # ... and much faster for a_B = 3 (t ~ 5 ms, before the transient: no step is ever reduced)
        (BoomParams(), nominal, Gains.create(), Estimate(0.9, 0.8, 3.0), z0, zd0),
    ]


@pytest.fixture(scope="module")
def scenario():
    plant, model_p, gains, est, z0, zd0 = zip(*_samples(), strict=True)
    return Scenario(
        plant=_stack(plant),
        model=_stack(model_p),
        gains=_stack(gains),
        estimate=_stack(est),
        z0=np.stack(z0),
        zdot0=np.stack(zd0),
    )


@pytest.fixture(scope="module")
def jax_result(scenario):
    setup = SimSetup(
        plant_model="consistent", controller=AFSMC, dt=DT, n_steps=N_STEPS, save_every=0, transient=TRANSIENT
    )
    sol = jax.vmap(lambda sc: simulate(setup, sc))(scenario)
    return jax.tree_util.tree_map(np.asarray, sol)


def _run_numpy(sc: Scenario, **kw):
    return simulate_numpy(
        sc.plant, sc.model, sc.gains, sc.estimate, sc.z0, sc.zdot0, dt=DT, n_steps=N_STEPS, transient=TRANSIENT, **kw
    )


@pytest.fixture(scope="module")
def numpy_result(scenario):
    return _run_numpy(scenario)


def _close(actual, desired, rtol, what):
    """Elementwise |a - d| <= rtol (|d| + max |d| of the sample): relative, with a per-sample scale for zeros."""
    actual, desired = np.asarray(actual, np.float64), np.asarray(desired, np.float64)
    assert actual.shape == desired.shape, what
    axes = tuple(range(1, desired.ndim))
    scale = np.max(np.abs(desired), axis=axes, keepdims=True) if axes else np.abs(desired)
    err = np.abs(actual - desired)
    bound = rtol * (np.abs(desired) + scale) + 1e-300
    assert np.all(err <= bound), f"{what}: max relative error {np.max(err / bound) * rtol:.3e} > {rtol}"


def test_batch_covers_the_cases(jax_result):
    status, t_fail = jax_result.status, jax_result.t_fail
    assert list(status) == [STATUS_OK, STATUS_OK, STATUS_OK, STATUS_BOUND, STATUS_BOUND]
    assert TRANSIENT < t_fail[3] < N_STEPS * DT
    assert t_fail[4] < TRANSIENT
    assert jax_result.metrics.n[4] == 0


def test_status_and_t_fail_match_jax(jax_result, numpy_result):
    np.testing.assert_array_equal(numpy_result["status"], jax_result.status)
    assert numpy_result["status"].dtype == np.int32
    np.testing.assert_allclose(numpy_result["t_fail"], jax_result.t_fail, rtol=1e-12)


def test_final_state_matches_jax(jax_result, numpy_result):
    z, zdot, theta = jax_result.final
    _close(numpy_result["z_final"], z, 1e-9, "z_final")
    _close(numpy_result["zdot_final"], zdot, 1e-9, "zdot_final")
    _close(numpy_result["theta_final"], theta, 1e-9, "theta_final")


def test_metrics_match_jax(jax_result, numpy_result):
    assert METRIC_KEYS == jax_result.metrics._fields and set(METRIC_KEYS) <= set(numpy_result)  # every field filled
    for key in METRIC_KEYS:
        _close(numpy_result[key], getattr(jax_result.metrics, key), 1e-9, f"metrics.{key}")


def test_input_conventions_agree(scenario, numpy_result):
    sc = scenario
    # batch on the last axis
    last = simulate_numpy(
        sc.plant,
        sc.model,
        jax.tree_util.tree_map(lambda x: np.moveaxis(x, 0, -1), sc.gains),
        sc.estimate,
        sc.z0.T,
        sc.zdot0.T,
        dt=DT,
        n_steps=N_STEPS,
        transient=TRANSIENT,
        batch_axis="last",
    )
    # shared (unbatched) model parameters broadcast over the batch
    shared = simulate_numpy(
        sc.plant, BoomParams(), sc.gains, sc.estimate, sc.z0, sc.zdot0, dt=DT, n_steps=N_STEPS, transient=TRANSIENT
    )
    for out in (last, shared):
        assert out.keys() == numpy_result.keys()
        for key, val in numpy_result.items():
            np.testing.assert_array_equal(out[key], val, err_msg=key)
    # sub-batches (chunk) are independent runs: the same numbers
    chunked = _run_numpy(sc, chunk=2)
    for key, val in numpy_result.items():
        np.testing.assert_allclose(chunked[key], val, rtol=1e-13, atol=0, err_msg=key)


def test_float32_stays_float32_and_tracks_float64(scenario, numpy_result):
    out = _run_numpy(scenario, dtype=np.float32)
    for key in ("z_final", "zdot_final", "theta_final", "t_fail", *METRIC_KEYS):
        assert out[key].dtype == np.float32, key
    np.testing.assert_array_equal(out["status"], numpy_result["status"])
    ok = numpy_result["status"] == STATUS_OK
    np.testing.assert_allclose(out["z_final"][ok][:, :2], numpy_result["z_final"][ok][:, :2], rtol=1e-5)
    _close(out["max_e"][ok], numpy_result["max_e"][ok], 1e-2, "float32 max_e")


def test_input_validation(scenario):
    sc = scenario
    with pytest.raises(ValueError, match="batch sizes"):
        simulate_numpy(sc.plant, sc.model, sc.gains, sc.estimate, sc.z0[:2], sc.zdot0, dt=DT, n_steps=1)
    with pytest.raises(ValueError, match="gains.lam"):
        bad = dataclasses.replace(sc.gains, lam=np.ones((5, 3)))
        simulate_numpy(sc.plant, sc.model, bad, sc.estimate, sc.z0, sc.zdot0, dt=DT, n_steps=1)
    with pytest.raises(ValueError, match="one sample"):
        simulate_scipy(sc.plant, sc.model, Gains.create(), Estimate(), sc.z0[0], sc.zdot0[0], t_final=0.01)


def test_scipy_rk45_matches_jax_rk4_fine_step():
    t_final, dt = 0.2, 1.0e-4
    z0, zd0 = (np.asarray(a) for a in paper_initial_state())
    plant, model_p = BoomParams(m=180.0, zeta=0.01), BoomParams()
    gains, est = Gains.create(), Estimate(0.9, 0.8, 0.7)
    ref = simulate_scipy(plant, model_p, gains, est, z0, zd0, t_final=t_final)
    assert ref["success"] and ref["t"] == pytest.approx(t_final)
    assert ref["nfev"] > 0 and ref["n_steps"] > 0

    setup = SimSetup(plant_model="consistent", controller=AFSMC, dt=dt, n_steps=round(t_final / dt), save_every=0)
    sol = simulate(setup, Scenario(plant, model_p, gains, est, z0, zd0))
    assert int(sol.status) == STATUS_OK
    z, zdot, theta = (np.asarray(a)[None] for a in sol.final)
    _close(ref["z_final"][None], z, 1e-5, "scipy z_final")
    _close(ref["zdot_final"][None], zdot, 1e-5, "scipy zdot_final")
    _close(ref["theta_final"][None], theta, 1e-5, "scipy theta_final")
