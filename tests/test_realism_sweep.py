"""Sweeps over the options beyond the paper (docs/realism.md, docs/sweep.md): sampled realism values reach the
simulation, the noise does not depend on the chunking, per-mode damping works in a batch, bad targets are named."""

from __future__ import annotations

import numpy as np
import pytest

from afsmc_jax.config import ConfigError
from afsmc_jax.core.solution import STATUS_OK
from afsmc_jax.studies import sampling, sweep

N = 6
U_LOW, U_HIGH = 4.0e4, 8.0e4  # below the unsaturated peak of u2 in 0.05 s, so the limit is active


def _data(chunk: int) -> dict:
    return {
        "plant": {"zeta": [0.01, 0.02, 0.03, 0.04]},
        "controller": {"actuated": "joints"},
        "sim": {"t_final": 0.05, "x64": False, "control_period": 2.0e-3},
        "sensor": {"noise_z": [1e-4, 1e-4, 0, 0, 0, 0], "seed": 3},
        "sweep": {"name": "realism_tiny", "n": N, "seed": 5, "chunk_size": chunk, "classify": "none"},
        "sample": {
            "estimate.a_B": {"dist": "uniform", "low": 0.6, "high": 1.0},
            "actuator.u_max[1]": {"dist": "uniform", "low": U_LOW, "high": U_HIGH},
            "sensor.noise_zdot[1]": {"dist": "uniform", "low": 1e-3, "high": 1e-2},
            "plant.zeta[2]": {"dist": "fixed", "value": 0.2},
        },
    }


def test_realism_sweep_chunk_independent_noise_and_sampled_limit(tmp_path):
    res2 = sweep.run_sweep(sampling.parse_sweep(_data(2)), str(tmp_path / "c2"), progress=None)
    res3 = sweep.run_sweep(sampling.parse_sweep(_data(3)), str(tmp_path / "c3"), progress=None)
    a, b = res2.table, res3.table
    assert np.all(a["status"] == STATUS_OK), a["status"]
    for k in a:  # every column, metrics included: the noise of sample i does not depend on its chunk
        if a[k].dtype.kind == "f":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert list(a[k]) == list(b[k]), k
    # the sampled torque limit is honoured (applied u2 never exceeds its sample's u_max) and reached
    assert np.all(a["max_u_theta2"] <= a["actuator.u_max[1]"] * (1 + 1e-6))
    assert np.any(a["max_u_theta2"] >= 0.999 * a["actuator.u_max[1]"])
    assert np.all(a["max_u_q11"] == 0)  # joint-only actuation
    # samples see different noise: identical inputs except the stream would give identical rms_e
    assert len(set(np.round(a["rms_e_theta2"], 12))) == N


def test_scenario_batch_realism_leaves_and_streams():
    spec = sampling.parse_sweep(_data(2))
    values = sampling.draw(spec, np.array([4, 1, 5]))
    setup, sc = sampling.scenario_batch(spec, values)
    assert setup.realism.saturate and setup.realism.noise  # switched on by the sampled u_max / the nominal noise
    np.testing.assert_array_equal(np.asarray(sc.realism.sensor.stream), [4, 1, 5])
    assert np.asarray(sc.realism.sensor.seed).tolist() == [3, 3, 3]
    u = np.asarray(sc.realism.actuator.u_max)
    assert u.shape == (3, 6) and np.all(np.isinf(u[:, [0, 2, 3, 4, 5]]))
    np.testing.assert_allclose(u[:, 1], values["actuator.u_max[1]"], rtol=1e-6)
    zeta = np.asarray(sc.plant.zeta)
    np.testing.assert_allclose(zeta, np.tile([0.01, 0.02, 0.2, 0.04], (3, 1)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(sc.model.zeta), np.tile([0.01, 0.02, 0.03, 0.04], (3, 1)), rtol=1e-6)
    # a sweep without options keeps Scenario.realism = None (the paper's code path)
    plain = sampling.parse_sweep({"sweep": {"n": 2}, "sample": {"estimate.a_B": {"dist": "fixed", "value": 0.7}}})
    assert sampling.scenario_batch(plain, sampling.draw(plain, np.arange(2)))[1].realism is None


def test_sampled_realism_targets_reach_their_leaves():
    data = {
        "controller": {"actuated": "joints", "adaptation": ["sigma", "projection", "deadzone"], "theta_max": 50.0},
        "actuator": {"kind": "lag", "tau": 0.01},
        "disturbance": {"kind": "wind"},
        "sweep": {"n": 2},
        "sample": {
            "actuator.tau": {"dist": "fixed", "value": 0.004},
            "actuator.rate_max[0]": {"dist": "fixed", "value": 1e6},
            "disturbance.force[1]": {"dist": "fixed", "value": -500.0},
            "disturbance.wind_std": {"dist": "fixed", "value": 30.0},
            "disturbance.wind_cutoff": {"dist": "fixed", "value": 3.0},
            "disturbance.t_on": {"dist": "fixed", "value": 0.5},
            "controller.sigma": {"dist": "fixed", "value": 0.2},
            "controller.theta_max[2]": {"dist": "fixed", "value": 7.0},
            "controller.deadzone": {"dist": "fixed", "value": 0.03},
            "controller.qdot_feedback": {"dist": "fixed", "value": 120.0},
            "plant.payload_step": {"dist": "fixed", "value": 40.0},
            "plant.payload_time": {"dist": "fixed", "value": 1.5},
        },
    }
    spec = sampling.parse_sweep(data)
    setup, sc = sampling.scenario_batch(spec, sampling.draw(spec, np.arange(2)))
    r = sc.realism
    assert setup.realism.payload and setup.realism.actuator == "lag"
    np.testing.assert_array_equal(np.asarray(r.actuator.tau), np.full((2, 6), 0.004))
    assert np.asarray(r.actuator.rate_max)[0, 0] == 1e6 and np.isinf(np.asarray(r.actuator.rate_max)[0, 1])
    np.testing.assert_array_equal(np.asarray(r.disturbance.force), [[0.0, -500.0]] * 2)
    np.testing.assert_array_equal(np.asarray(r.disturbance.wind_std), [[30.0, 30.0]] * 2)
    assert np.asarray(r.disturbance.wind_cutoff).tolist() == [3.0, 3.0]
    assert np.asarray(r.disturbance.t_on).tolist() == [0.5, 0.5]
    np.testing.assert_array_equal(np.asarray(r.control.sigma), np.full((2, 6), 0.2))
    np.testing.assert_array_equal(np.asarray(r.control.theta_max)[0], [50, 50, 7, 50, 50, 50])
    np.testing.assert_array_equal(np.asarray(r.control.deadzone), np.full((2, 6), 0.03))
    assert np.asarray(r.control.qdot_gain).tolist() == [120.0, 120.0]
    assert np.asarray(r.payload_step).tolist() == [40.0, 40.0] and np.asarray(r.payload_time).tolist() == [1.5, 1.5]


U = {"dist": "uniform", "low": 0.1, "high": 1.0}
BAD = [
    ({"actuator.umax": U}, "unknown sample target"),
    ({"sensor.noise": U}, "unknown sample target"),
    ({"actuator.u_max[6]": U}, "index must be 0..5"),
    ({"disturbance.force[2]": U}, "index must be 0..1"),
    ({"controller.qdot_feedback[0]": U}, "takes no [index]"),
    ({"plant.zeta[4]": U}, "j = 0..3"),
    ({"actuator.u_max": {"dist": "uniform", "low": 0.0, "high": 1.0}}, "must be > 0"),
    ({"sensor.noise_z": {"dist": "normal", "mean": 1e-4, "sigma": 1e-4}}, "must be >= 0"),
    ({"disturbance.wind_cutoff": {"dist": "uniform", "low": 0.0, "high": 1.0}}, "must be > 0"),
    ({"plant.payload_step": {"dist": "uniform", "low": -200.0, "high": 0.0}}, "positive tip mass"),
    ({"actuator.tau": U}, 'needs actuator.kind = "lag"'),
    ({"disturbance.force[0]": U}, "needs a disturbance.kind"),
    ({"controller.sigma": U}, '"sigma" in controller.adaptation'),
    ({"controller.qdot_feedback": U}, 'controller.actuated = "joints"'),
    ({"sensor.noise_z": {**U, "feed": "both"}}, "feed applies"),
]


@pytest.mark.parametrize("sample, msg", BAD)
def test_bad_realism_targets_name_the_key(sample, msg):
    name = next(iter(sample))
    with pytest.raises(ConfigError) as info:
        sampling.parse_sweep({"sweep": {"n": 2}, "sample": sample})
    assert str(info.value).startswith(f'sample."{name}"'), str(info.value)
    assert msg in str(info.value), str(info.value)


def test_lag_tau_below_dt_is_rejected():
    with pytest.raises(ConfigError, match=r'^sample\."actuator.tau": actuator.tau must be >= sim.dt'):
        sampling.parse_sweep(
            {
                "actuator": {"kind": "lag", "tau": 0.01},
                "sweep": {"n": 2},
                "sample": {"actuator.tau": {"dist": "uniform", "low": 1e-4, "high": 1e-2}},
            }
        )
