"""The n-mode plant and controller in the one loop (plant.modes, controller.modes): the default is the 2-mode model
bit for bit, a controller of fewer modes leaves the others unmeasured and unactuated (spillover), the batch equals
the loop, and bad combinations are config errors naming the key."""

from __future__ import annotations

import dataclasses
import re

import jax
import numpy as np
import pytest

import afsmc_jax as af
from afsmc_jax.config import ConfigError
from afsmc_jax.core import integrators
from afsmc_jax.core import simulate as sim

SHORT = ["sim.t_final=0.1", "sim.dt=2.0e-4", "sim.save_every=1"]


def _run(sets):
    setup, sc = af.build_run(af.load_config(None, [*SHORT, *sets]))
    return setup, sc, jax.device_get(sim.run(setup, sc))


def test_two_modes_stated_is_the_default_bit_for_bit():
    _, _, a = _run([])
    _, _, b = _run(["plant.modes=2", "controller.modes=2"])
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_two_mode_controller_on_a_four_mode_plant_leaves_the_extra_modes_alone():
    setup, sc, sol = _run(["plant.modes=4"])  # controller.modes stays the paper's 2
    assert sc.z0.shape == (10,) and sc.gains.lam.shape == (6,)
    z, u, s, theta = sol.z, sol.u, sol.s, sol.theta_k
    assert z.shape[1] == 10 and u.shape[1] == 10 and s.shape[1] == 6 and theta.shape[1:] == (6, 5)
    unmodelled = [4, 5, 8, 9]  # q13, q14, q23, q24
    assert np.all(u[:, unmodelled] == 0.0)
    assert np.all(np.abs(u[:, [2, 3, 6, 7]]).max(axis=0) > 0)
    # the unmodelled modes still move: the joints' motion excites them through the inertial coupling
    assert np.abs(z[:, 8]).max() > 0
    assert sol.status == 0


def test_a_controller_of_all_the_modes_acts_on_every_axis():
    _, sc, sol = _run(["plant.modes=3", "controller.modes=3"])
    assert sc.gains.lam.shape == (8,) and sol.theta_k.shape[1:] == (8, 5)
    assert np.all(np.abs(sol.u).max(axis=0) > 0)


@pytest.mark.slow  # ~18 s; the n-mode loop in a batch runs by default in the tests beside it
def test_batch_equals_loop_with_three_modes():
    setup, sc = af.build_run(af.load_config(None, [*SHORT, "plant.modes=3"]))
    setup = dataclasses.replace(setup, save_every=0)
    aB = np.array([0.6, 0.9])
    batch = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (2, *np.shape(x))).copy(), sc)
    batch = batch._replace(estimate=dataclasses.replace(batch.estimate, a_B=aB))
    sb = jax.device_get(af.simulate_batch(setup, batch))
    for i in range(2):
        one = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=aB[i]))
        s1 = jax.device_get(sim.run(setup, one))
        np.testing.assert_allclose(sb.final[0][i], s1.final[0], rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize(
    "sets, key",
    [
        (["plant.modes=3", "controller.modes=4"], "controller.modes"),
        (["plant.modes=9"], "plant.modes"),
        (["plant.modes=0"], "plant.modes"),
        (['plant.model="paper"', "plant.modes=3"], "plant.model"),
        (["plant.modes=3", 'controller.model="paper"', "controller.modes=3"], "controller.model"),
        (["plant.modes=3", "initial.z0=[2.0, 0.5, 0.01, 0, 0, 0]"], "initial.z0"),
        (["plant.modes=3", "plant.zeta=[0.01, 0.02, 0.01, 0.02]"], "plant.zeta"),
        (["controller.modes=1", "controller.lam=[1, 2, 3, 4, 5, 6]"], "controller.lam"),
    ],
)
def test_bad_mode_combinations_name_the_key(sets, key):
    with pytest.raises(ConfigError) as ei:
        af.build_run(af.load_config(None, sets))
    assert ei.value.key == key, ei.value


def test_the_papers_start_from_rest_is_taken_for_any_number_of_modes():
    _, sc = af.build_run(af.load_config(None, ["plant.modes=4"]))
    _, sc2 = af.build_run(af.load_config(None, []))
    np.testing.assert_array_equal(np.asarray(sc.z0)[:2], np.asarray(sc2.z0)[:2])
    assert np.all(np.asarray(sc.z0)[2:] == 0) and sc.z0.shape == (10,)


@pytest.mark.parametrize("variant", ["consistent", "full"])
def test_float32_loop_with_three_modes_computes_in_float32(variant):
    """No float64 constant of the n-mode model (the per-mode numbers are NumPy float64) promotes a float32 run."""
    import jax.numpy as jnp

    from afsmc_jax.core.params import as_dtype

    setup, sc = af.build_run(
        af.load_config(None, [*SHORT, "plant.modes=3", "controller.modes=3", f'plant.model="{variant}"'])
    )
    sc = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, sc)
    sc = sc._replace(plant=as_dtype(sc.plant, jnp.float32), model=as_dtype(sc.model, jnp.float32))
    jaxpr = str(jax.make_jaxpr(lambda s: sim.run(setup, s))(sc))
    # (weakly typed Python scalars show as 0.0:f64[] and do not promote; no array of float64 may appear)
    assert re.search(r"f64\[\d", jaxpr) is None, re.findall(r".*f64\[\d.*", jaxpr)[:3]


def test_sampled_per_axis_targets_follow_the_numbers_of_modes():
    """gains.* and controller.* per axis: 2 + 2 controller.modes axes; initial.*, actuator.*: 2 + 2 plant.modes;
    plant.zeta[j]: 2 plant.modes. The sampled values land on those axes of the batch."""
    from afsmc_jax.studies import sampling
    from afsmc_jax.studies.sampling.spec import parse_sweep

    def sweep(extra):
        return {
            "plant": {"modes": 3},
            "controller": {"modes": 3},
            "actuator": {"kind": "lag", "tau": 0.001},
            "sweep": {"n": 3, "chunk_size": 3},
            "sample": {k: {"dist": "uniform", "low": lo, "high": hi} for k, (lo, hi) in extra.items()},
        }

    targets = {
        "gains.lam[7]": (80.0, 120.0),
        "plant.zeta[5]": (0.01, 0.03),
        "initial.z0[7]": (-1e-3, 1e-3),
        "actuator.tau[7]": (1e-3, 2e-3),
    }
    spec = parse_sweep(sweep(targets))
    values = sampling.draw(spec, np.arange(3))
    _, sc = sampling.scenario_batch(spec, values)
    np.testing.assert_allclose(np.asarray(sc.gains.lam)[:, 7], values["gains.lam[7]"])
    np.testing.assert_allclose(np.asarray(sc.plant.zeta)[:, 5], values["plant.zeta[5]"])
    np.testing.assert_allclose(np.asarray(sc.z0)[:, 7], values["initial.z0[7]"])
    np.testing.assert_allclose(np.asarray(sc.realism.actuator.tau)[:, 7], values["actuator.tau[7]"])
    for bad, axes in (("gains.lam[8]", "0..7"), ("plant.zeta[6]", "0..5"), ("initial.z0[8]", "0..7")):
        with pytest.raises(ConfigError, match=re.escape(bad)) as exc:
            parse_sweep(sweep({bad: (0.01, 0.02)}))
        assert axes in str(exc.value)


def test_tune_scales_are_one_per_axis_of_the_plant():
    """tune.scales.effort / chattering lists have 2 + 2 plant.modes entries (u lives on every axis of the plant)."""
    from afsmc_jax.studies.tune.spec import parse_tune

    def data(effort):
        return {
            "plant": {"modes": 3},
            "controller": {"modes": 2},
            "sim": {"t_final": 0.05},
            "sample": {"estimate.a_B": {"dist": "uniform", "low": 0.6, "high": 0.8}},
            "tune": {
                "train": 2,
                "validation": 2,
                "heldout": 2,
                "iterations": 1,
                "scales": {"platform": 1.0, "angles": 1.0, "effort": effort, "chattering": 1.0, "vibration": 1.0},
            },
        }

    ts = parse_tune(data([1.0] * 8))
    assert ts.scales.effort.shape == (8,) and ts.scales.chattering.shape == (8,)
    assert ts.space.params[0].n_dof == 6  # the gains are the 2-mode controller's
    with pytest.raises(ConfigError, match=r"tune\.scales\.effort.*list of 8") as exc:
        parse_tune(data([1.0] * 6))
    assert exc.value.key == "tune.scales.effort"


def _split_run(method, dt, t_final=0.1, n=3):
    setup, sc = af.build_run(af.load_config(None, [f"plant.modes={n}", f"sim.dt={dt}", f"sim.t_final={t_final}"]))
    setup = dataclasses.replace(setup, save_every=0, method=method)
    return jax.device_get(sim.run(setup, sc))


def test_strang_step_is_exact_on_its_linear_part():
    """With f = A x the rest is zero, so the split step is the exact flow of the oscillator whatever the step."""
    import jax.numpy as jnp

    w = 3.0e3  # omega h = 30: far beyond any explicit method

    def rot(x, h):
        q, v = x
        return (q * jnp.cos(w * h) + v / w * jnp.sin(w * h), v * jnp.cos(w * h) - w * q * jnp.sin(w * h))

    lin = lambda x: (x[1], -(w**2) * x[0])  # noqa: E731
    step = integrators.strang(integrators.rk4, rot, lin)
    x = (jnp.asarray(1.0), jnp.asarray(0.0))
    for i in range(10):
        x, _ = step(lambda t, y: (lin(y), None), i * 1e-2, x, 1e-2)
    np.testing.assert_allclose([float(x[0]), float(x[1])], [np.cos(w * 0.1), -w * np.sin(w * 0.1)], atol=1e-9 * w)


@pytest.mark.slow  # ~23 s; the split step is exact on its linear part, fast
def test_rk4_split_is_second_order_and_holds_beyond_rk4s_step_at_three_modes():
    """rk4_split (the unmodelled modes' stiffness exact, the rest RK4) on a 3-mode plant under the 2-mode controller:
    error ratio ~4 per halving of dt (order 2); at dt = 1 ms, beyond RK4's stable step (0.67 ms), RK4 fails and the
    split step holds, within 2 % of the reference's platform error (results/modes has the full comparison)."""
    from afsmc_jax.core.metrics import metric_arrays

    ref = _split_run("rk4", 2.5e-5).final[0]
    e = [np.max(np.abs(_split_run("rk4_split", dt).final[0] - ref)) for dt in (4e-4, 2e-4)]
    assert 3.0 < e[0] / e[1] < 5.5, e
    assert 2 ** integrators.ORDER["rk4_split"] == 4  # the order the package states is the one observed
    long = dict(t_final=2.0)
    assert _split_run("rk4", 1e-3, **long).status != 0
    a, b = _split_run("rk4_split", 1e-3, **long), _split_run("rk4", 1e-4, **long)
    assert a.status == 0
    pa, pb = (metric_arrays(s.metrics, d)["rms_platform_norm"] for s, d in ((a, 1e-3), (b, 1e-4)))
    assert abs(float(pa) / float(pb) - 1) < 0.02


def test_rk4_split_needs_unmodelled_modes_and_is_not_a_config_option():
    with pytest.raises(ValueError, match="rk4_split"):
        _split_run("rk4_split", 1e-3, n=2)
    with pytest.raises(ConfigError, match="sim.method") as exc:
        af.load_config(None, ["plant.modes=3", 'sim.method="rk4_split"'])
    assert exc.value.key == "sim.method"
