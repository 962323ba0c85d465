"""Options beyond the paper (docs/realism.md): neutral = paper exactly, physics of each option, batch == loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from afsmc_jax.config import ConfigError, build_run, load_config
from afsmc_jax.core import actuators, disturbance, model, sensors
from afsmc_jax.core.batch import simulate_batch
from afsmc_jax.core.controllers import ControllerOptions, ControllerSpec
from afsmc_jax.core.params import BoomParams, as_dtype
from afsmc_jax.core.realism import Realism, RealismSpec, as_arrays, overrides
from afsmc_jax.core.simulate import SimSetup, simulate
from afsmc_jax.core.solution import STATUS_OK

N = 60  # steps of the short closed-loop runs (compile time dominates: share setups, combine cases)
REF_SETUP = SimSetup(n_steps=N, save_every=10)


@pytest.fixture(scope="module")
def paper_ref():
    """The paper's run (no options) of make_scenario() with REF_SETUP, compiled once for the module."""
    return simulate(REF_SETUP, make_scenario())


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _leaves_close(a, b, rtol=1e-10):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        scale = float(np.max(np.abs(np.where(np.isfinite(x), x, 0.0)), initial=1.0))
        np.testing.assert_allclose(y, x, rtol=rtol, atol=rtol * scale)


# ------------------------------------------------------------------------------------------------ neutral values


def test_neutral_realism_is_the_paper_bit_for_bit(paper_ref):
    """A Scenario carrying a Realism (any leaf values) with every option off: every Solution leaf identical."""
    sc = make_scenario()
    setup, ref = REF_SETUP, paper_ref
    weird = Realism(actuator=actuators.ActuatorParams(u_max=np.full(6, 1.0)), payload_step=500.0)
    _leaves_equal(ref, simulate(setup, sc._replace(realism=as_arrays(weird, jnp.float64))))
    _leaves_equal(ref, simulate(setup, sc._replace(realism=as_arrays(Realism(), jnp.float64))))


def test_neutral_config_gives_the_papers_scenario():
    setup, sc = build_run(load_config(None, []))
    assert sc.realism is None and setup.realism == RealismSpec()
    assert setup.controller == ControllerSpec()


def test_options_on_with_neutral_values_match_the_paper(paper_ref):
    """Every option that has a neutral value switched on at once (saturation with u_max = inf, noise 0, a step
    disturbance of 0 N, payload step 0, sigma 0, dead zone 0, theta_max = inf; one compile): the run equals the
    paper's up to rounding (the extra no-op arithmetic changes XLA's fusion)."""
    sc = make_scenario()
    spec = RealismSpec(saturate=True, noise=True, payload=True, disturbance="step")
    ctrl = ControllerSpec(adaptation=("sigma", "deadzone", "projection"))
    got = simulate(
        dataclasses.replace(REF_SETUP, realism=spec, controller=ctrl),
        sc._replace(realism=as_arrays(Realism(), jnp.float64)),
    )
    _leaves_close(paper_ref, got, rtol=1e-10)


def test_damping_forces_neutral_and_rayleigh_zero_exact():
    p = as_dtype(BoomParams(zeta=0.03), jnp.float64)
    zd = jnp.array([0.1, -0.2, 0.3, -0.4, 0.5, 0.6])
    M, K = model.modal_mass(p), model.modal_stiffness(p)
    old = jnp.concatenate([jnp.zeros(2), 2 * p.zeta * jnp.sqrt(K / M) * M * zd[2:]])
    np.testing.assert_array_equal(model.damping_forces(p, zd), old)


# ------------------------------------------------------------------------------------------------ damping


def _free_mode_decrement(p, n, q0=1e-3, periods=6, steps_per_period=400):
    """Integrate M q'' + c q' + K q = 0 for mode n with c from model.damping_forces; mean log decrement."""
    M, K = float(model.modal_mass(p)[n]), float(model.modal_stiffness(p)[n])
    w = np.sqrt(K / M)
    h = 2 * np.pi / w / steps_per_period
    e = np.eye(6)[2 + n]
    c = float(model.damping_forces(p, jnp.asarray(e))[2 + n])  # damping coefficient of mode n (linear in qdot)

    def f(y):
        q, v = y
        return np.array([v, -(c * v + K * q) / M])

    y = np.array([q0, 0.0])
    qs = [q0]
    for _ in range(periods * steps_per_period):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        qs.append(y[0])
    qs = np.asarray(qs)
    peaks = [qs[i] for i in range(1, len(qs) - 1) if qs[i] > qs[i - 1] and qs[i] >= qs[i + 1]]
    return np.mean(np.log(np.asarray(peaks[:-1]) / np.asarray(peaks[1:]))), w


@pytest.mark.parametrize("n", [0, 3])
def test_per_mode_damping_log_decrement(n):
    zeta = np.array([0.01, 0.02, 0.05, 0.1])
    p = BoomParams(zeta=zeta)
    delta, _ = _free_mode_decrement(p, n)
    z = zeta[n]
    np.testing.assert_allclose(delta, 2 * np.pi * z / np.sqrt(1 - z**2), rtol=2e-3)


def test_rayleigh_damping_ratio():
    p = BoomParams(rayleigh_alpha=2.0, rayleigh_beta=2.0e-5)
    w = np.sqrt(np.asarray(model.modal_stiffness(p)) / np.asarray(model.modal_mass(p)))
    for n in (0, 2):
        z = 2.0 / (2 * w[n]) + 2.0e-5 * w[n] / 2
        delta, _ = _free_mode_decrement(p, n)
        np.testing.assert_allclose(delta, 2 * np.pi * z / np.sqrt(1 - z**2), rtol=2e-3)


def test_damping_power_balance_in_the_full_plant():
    """u = 0, g = 0: dE/dt = -qdot^T C_d qdot for the Christoffel plant (the energy decays as the damping says)."""
    p = as_dtype(BoomParams(g=0.0, zeta=np.array([0.02, 0.04, 0.03, 0.05])), jnp.float64)
    z = jnp.array([0.7, 0.3, 1e-3, -5e-4, 8e-4, 2e-4])
    zd = jnp.array([0.05, -0.02, 0.1, 0.2, -0.1, 0.05])
    zdd = model.acceleration(p, z, zd, jnp.zeros(6), "consistent")
    dE = jax.jvp(lambda a, b: model.energy(p, a, b, "consistent"), (z, zd), (zd, zdd))[1]
    np.testing.assert_allclose(dE, -jnp.dot(zd, model.damping_forces(p, zd)), rtol=1e-9)
    assert dE < 0


# ------------------------------------------------------------------------------------------------ actuators


def test_saturation_never_exceeded_and_lag_state():
    sc = make_scenario()
    u_max = np.array([9.0e4, 5.0e4, 2.0e3, 2.0e3, 2.0e3, 2.0e3])
    r = as_arrays(
        Realism(actuator=actuators.ActuatorParams(u_max=u_max, tau=np.full(6, 5e-3), rate_max=np.full(6, 2e6))),
        jnp.float64,
    )
    for spec in (RealismSpec(saturate=True), RealismSpec(actuator="lag", saturate=True)):
        sol = simulate(SimSetup(n_steps=200, save_every=1, realism=spec), sc._replace(realism=r))
        assert int(sol.status) == STATUS_OK
        u = np.abs(np.asarray(sol.u))
        assert np.all(u <= u_max * (1 + 1e-15)), u.max(axis=0)
        assert np.any(u >= 0.999 * u_max)  # the limit is reached
        assert np.all(np.asarray(sol.metrics.max_u) <= u_max * (1 + 1e-15))
        if spec.actuator == "lag":
            du = np.abs(np.diff(np.asarray(sol.u), axis=0)) / 1e-3
            assert np.all(du <= 2e6 * (1 + 1e-9))  # the slew-rate limit holds on the applied forces


# ------------------------------------------------------------------------------------------------ sensors


def test_noise_reproducible_from_seed_and_different_across_samples():
    a = sensors.standard_normals(jnp.int32(3), jnp.int32(0), 0, 17, (2, 6), jnp.float64)
    b = sensors.standard_normals(jnp.int32(3), jnp.int32(0), 0, 17, (2, 6), jnp.float64)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, sensors.standard_normals(jnp.int32(3), jnp.int32(0), 0, 18, (2, 6), jnp.float64))
    # batch on the last axis: column j is sample j's own stream
    seeds, streams = jnp.array([3, 3, 4], jnp.int32), jnp.array([0, 1, 0], jnp.int32)
    batch = sensors.standard_normals(seeds, streams, 0, 17, (2, 6), jnp.float64)
    assert batch.shape == (2, 6, 3)
    np.testing.assert_array_equal(batch[..., 0], a)
    assert not np.allclose(batch[..., 0], batch[..., 1]) and not np.allclose(batch[..., 0], batch[..., 2])

    sc = make_scenario()
    setup = SimSetup(n_steps=N, save_every=0, control_every=2, realism=RealismSpec(noise=True, delay=2))
    noisy = lambda seed: sc._replace(
        realism=as_arrays(
            Realism(sensor=sensors.SensorParams(noise_z=np.full(6, 1e-4), noise_zdot=np.full(6, 1e-3), seed=seed)),
            jnp.float64,
        )
    )  # noqa: E731
    s1, s1b, s2 = simulate(setup, noisy(1)), simulate(setup, noisy(1)), simulate(setup, noisy(2))
    _leaves_equal(s1, s1b)
    assert not np.array_equal(np.asarray(s1.final[0]), np.asarray(s2.final[0]))


def test_delay_ring_buffer_shifts_the_measurement():
    """With a delay of d samples the controller at step k sees the state of step k - d (z0 before the start):
    s_k = (zdot[k-d] - zdot_d(t_k)) + lam (z[k-d] - z_d(t_k)) exactly."""
    from afsmc_jax.core.reference import paper_reference

    sc = make_scenario()
    d, n = 3, 12
    sol = simulate(
        SimSetup(n_steps=n, save_every=1, control_every=1, realism=RealismSpec(delay=d)),
        sc._replace(realism=as_arrays(Realism(), jnp.float64)),
    )
    z, zd, s = np.asarray(sol.z), np.asarray(sol.zdot), np.asarray(sol.s)
    lam = np.asarray(sc.gains.lam)
    for k in range(n):
        zr, zdr, _ = (np.asarray(x) for x in paper_reference(jnp.asarray(k * 1e-3)))
        j = max(k - d, 0)
        np.testing.assert_allclose(s[k], (zd[j] - zdr) + lam * (z[j] - zr), rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------------------------ disturbance


def test_platform_force_is_jacobian_transpose():
    p = BoomParams()
    z = jnp.array([2.0, 0.4, 1e-3, 0.0, -2e-3, 0.0])
    F = jnp.array([300.0, -1200.0])
    J = jax.jacfwd(lambda zz: model.platform_position(p, zz))(z)
    np.testing.assert_allclose(disturbance.platform_jacobian_T(p, z, F), J.T @ F, rtol=1e-12, atol=1e-9)


def test_wind_is_stationary_with_its_std():
    dp = disturbance.DisturbanceParams(wind_std=np.array([100.0, 50.0]), wind_cutoff=5.0)
    w = jnp.zeros(2)
    ns = jax.random.normal(jax.random.PRNGKey(0), (20000, 2))
    step = jax.jit(lambda w, n: disturbance.wind_update(dp, w, n, 1e-3))
    w, traj = jax.lax.scan(lambda w, n: (step(w, n), w), w, ns)
    std = np.std(np.asarray(traj)[2000:], axis=0)
    np.testing.assert_allclose(std, [100.0, 50.0], rtol=0.15)


# ------------------------------------------------------------------------------------------------ adaptive law


def test_projection_keeps_theta_in_its_bound(paper_ref):
    sc = make_scenario()
    free = np.abs(np.asarray(paper_ref.final[2])).max()  # the plain law's largest |theta| after N steps
    tmax = 0.5 * free  # so that without the projection theta leaves the box
    r = as_arrays(Realism(control=ControllerOptions(theta_max=np.full(6, tmax))), jnp.float64)
    ctrl = ControllerSpec(adaptation=("projection",))
    sol = simulate(SimSetup(n_steps=N, save_every=1, controller=ctrl), sc._replace(realism=r))
    th = np.abs(np.asarray(sol.theta_k))
    assert free > tmax > 0
    assert th.max() <= tmax
    assert np.isclose(th.max(), tmax)


def test_sigma_and_deadzone_rates():
    from afsmc_jax.core.controllers import modify_adaptation

    theta = jnp.full((6, 5), 2.0)
    td = jnp.ones((6, 5))
    s = jnp.array([0.01, 0.5, 0.0, 0.0, 0.0, -0.3])
    opts = ControllerOptions(sigma=np.full(6, 0.1), deadzone=np.full(6, 0.05))
    out = modify_adaptation(ControllerSpec(adaptation=("sigma",)), opts, s, theta, td)
    np.testing.assert_allclose(out, 1 - 0.2)
    out = modify_adaptation(ControllerSpec(adaptation=("deadzone",)), opts, s, theta, td)
    np.testing.assert_array_equal(np.asarray(out)[:, 0], [0, 1, 0, 0, 0, 1])


# ---------------------------------------------------------------------------------------- joints, batch (one test)


def test_simulate_batch_equals_loop_with_options():
    """One option set (joint actuation + feedback, lag + saturation, noise, delay, wind, payload, sigma) on a
    batch of 3 with different leaves: simulate_batch (batch-last) == a loop of simulate."""
    ctrl = ControllerSpec(actuated="joints", adaptation=("sigma", "projection"))
    spec = RealismSpec(actuator="lag", saturate=True, noise=True, delay=1, disturbance="wind", payload=True)
    setup = SimSetup(n_steps=40, save_every=0, control_every=2, controller=ctrl, realism=spec)
    scs = []
    for j in range(3):
        r = Realism(
            actuator=actuators.ActuatorParams(
                u_max=np.full(6, 9e4 - 1e4 * j), tau=np.full(6, 3e-3 + 1e-3 * j), rate_max=np.full(6, 5e6)
            ),
            sensor=sensors.SensorParams(noise_z=np.full(6, 1e-4), noise_zdot=np.full(6, 1e-3), seed=7, stream=j),
            disturbance=disturbance.DisturbanceParams(
                force=np.array([0.0, -1e3 * j]), wind_std=np.array([500.0, 500.0]), wind_cutoff=2.0
            ),
            control=ControllerOptions(sigma=np.full(6, 0.1 * j), theta_max=np.full(6, 300.0), qdot_gain=100.0 * j),
            payload_step=50.0 * j,
            payload_time=0.01,
        )
        scs.append(make_scenario(plant=BoomParams(m=150.0 + 10 * j))._replace(realism=as_arrays(r, jnp.float64)))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scs)
    got = simulate_batch(setup, batch)
    # joint-only actuation: no generalised force on the deflections, no adaptation on their axes
    assert np.all(np.asarray(got.status) == STATUS_OK)
    assert np.all(np.asarray(got.metrics.max_u)[:, 2:] == 0) and np.all(np.asarray(got.metrics.max_u)[:, :2] > 0)
    assert np.all(np.asarray(got.final[2])[:, 2:] == 0)
    for j, sc in enumerate(scs):
        ref = simulate(setup, sc)
        _leaves_close(ref, jax.tree_util.tree_map(lambda x, j=j: x[j], got), rtol=1e-11)
    # a nominal (unbatched) Realism beside batched leaves is broadcast, each sample on its own noise stream
    nominal = batch._replace(realism=scs[0].realism)
    sol = simulate_batch(setup, nominal)
    assert np.asarray(sol.final[0]).shape == (3, 6)


# ------------------------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    "item, key",
    [
        ('controller.actuated="both"', "controller.actuated"),
        ('controller.adaptation=["leak"]', "controller.adaptation"),
        ("controller.sigma=-1", "controller.sigma"),
        ('controller.adaptation=["projection"]', "controller.theta_max"),
        ("controller.qdot_feedback=10", "controller.qdot_feedback"),
        ('actuator.kind="motor"', "actuator.kind"),
        ("actuator.u_max=[1,2]", "actuator.u_max"),
        ("sensor.noise_z=-1e-3", "sensor.noise_z"),
        ("sensor.delay=1", "sensor.delay"),
        ("sensor.seed=-1", "sensor.seed"),
        ('disturbance.kind="gust"', "disturbance.kind"),
        ("disturbance.wind_cutoff=0", "disturbance.wind_cutoff"),
        ("plant.zeta=[0.1,0.2,0.3]", "plant.zeta"),
        ("plant.rayleigh_alpha=-1", "plant.rayleigh_alpha"),
        ("plant.payload_step=-150", "plant.payload_step"),
    ],
)
def test_bad_realism_keys_name_the_key(item, key):
    with pytest.raises(ConfigError) as info:
        load_config(None, [item])
    assert str(info.value).startswith(key) and info.value.key == key


def test_config_reaches_every_option():
    sets = [
        'controller.actuated="joints"',
        "controller.qdot_feedback=200",
        'controller.adaptation=["sigma","deadzone"]',
        "controller.sigma=0.3",
        "controller.deadzone=0.01",
        'actuator.kind="lag"',
        "actuator.u_max=1e5",
        "actuator.tau=0.01",
        "sim.control_period=0.002",
        "sensor.noise_z=1e-4",
        "sensor.delay=2",
        "sensor.seed=5",
        'disturbance.kind="wind"',
        "disturbance.wind_std=[10,20]",
        "plant.zeta=[0.01,0.02,0.03,0.04]",
        "plant.payload_step=100",
        "plant.rayleigh_beta=1e-5",
    ]
    setup, sc = build_run(load_config(None, sets))
    assert setup.controller == ControllerSpec(actuated="joints", adaptation=("sigma", "deadzone"))
    assert setup.realism == RealismSpec(
        actuator="lag", saturate=True, noise=True, delay=2, disturbance="wind", payload=True
    )
    assert setup.control_every == 2
    r = sc.realism
    assert float(r.control.qdot_gain) == 200 and np.all(np.asarray(r.actuator.u_max) == 1e5)
    assert np.all(np.isinf(np.asarray(r.actuator.rate_max)))  # 0 in the config = no limit
    assert int(r.sensor.seed) == 5 and np.asarray(sc.plant.zeta).shape == (4,)
    assert float(sc.plant.rayleigh_beta) == 1e-5 and float(r.payload_step) == 100
    assert overrides("joints") == {"controller": {"actuated": "joints"}}


def test_bounded_is_not_converged_the_realistic_loop_is_unsettled_and_the_papers_settles():
    """The settle test (core.solution.is_unsettled) against a run that stays bounded without converging: the
    "realistic" setting (joints + deflection-rate feedback, 10 ms lag and torque limits, sampled 1 ms with noise and
    delay) keeps both joints' s out of |s| <= sim.reach_tol to the end (t_reach = inf: a limit cycle), while the
    paper's loop enters the band at ~2 s and stays. Both 8 s runs are ok by status and by the growth test."""
    from afsmc_jax.config import build_run, load_config
    from afsmc_jax.core import realism as rz
    from afsmc_jax.core.metrics import metric_columns
    from afsmc_jax.core.solution import STATUS_OK, is_growing, is_unsettled

    verdict = {}
    for name in ("paper", "realistic"):
        setup, sc = build_run(load_config(None, [*rz.as_sets(name), "sim.t_final=8.0", "sim.save_every=100"]))
        sol = simulate(setup, sc)
        met = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], sol.metrics)
        cols = metric_columns(met, setup.dt, setup.transient)
        t_reach = np.stack([cols[k] for k in cols if k.startswith("t_reach_")], axis=-1)
        status = np.asarray(sol.status)[None]
        q_end = np.max([cols[k] for k in cols if k.startswith("max_q_end_")], axis=0)
        assert (
            status[0] == STATUS_OK and not is_growing(status, cols["growth_rate_q"], q_end, cols["growth_rate_ms"])[0]
        ), name
        # independent of t_reach: |s| of the joints over the last second of the recorded trajectory
        late = np.asarray(sol.t) > 7.0
        peak_s = np.max(np.abs(np.asarray(sol.s)[late, :2]))
        verdict[name] = (
            bool(is_unsettled(status, t_reach, setup.n_steps * setup.dt, setup.residual_window)[0]),
            peak_s,
        )
    assert verdict["paper"][0] is False and verdict["paper"][1] < 0.5
    assert verdict["realistic"][0] is True and verdict["realistic"][1] > 0.5
