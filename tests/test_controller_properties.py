"""Every controller kind and every model variant simulated, each with a property of its own.

* ``afsmc`` with the consistent and the printed C: the Lyapunov identity and its breaking
  (tests/test_lyapunov.py, which also simulates the ``paper`` variant);
* ``smc`` (sign): the reaching condition d/dt (s^T D s / 2) = -s^T A s - sum K_i |s_i| and finite-time reaching;
* ``smc_sat``: the same balance with K sat(s / phi) through the whole run, the linear law inside the boundary
  layer, and |s| inside the layer once reached;
* ``fsmc``: the fixed fuzzy gain is an odd, monotone, bounded (|k_i| <= K_i) function of s_i and theta_k never moves;
* the ``full`` plant: gravity on the deflections makes the first modes sag by the static amount
  -G_sag / ((1 - a_B) K_n + A lam) that the controller's q-axis feedback lets through.

The SMC runs start off the sliding surface on every axis (s0 below), with exact estimates so that the balances
hold exactly (Delta f = 0) and with a switching gain per axis that reaches the surface within the 0.1 s horizon.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario
from helpers import loop_setup

from afsmc_jax.core import model
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.params import Estimate, Gains
from afsmc_jax.core.simulate import SimSetup, simulate
from afsmc_jax.core.solution import STATUS_OK

DT, N_STEPS = 2.5e-4, 400
S0 = np.array([0.3, -0.3, 0.2, -0.2, 0.2, -0.2])  # s(0) [rad/s, m/s], outside the boundary layer pi/24
K = np.array([2.5e5, 2.5e5, 2.5e3, 2.5e3, 2.5e3, 2.5e3])  # K / D ~ 10 rad/s^2 on the joints, 8 m/s^2 on the beams
PHI = np.pi / 24


def _smc_run(kind):
    z0 = np.array([2 * np.pi / 3, 0.0, 0.0, 0.0, 0.0, 0.0])  # on the reference: e(0) = 0, so s(0) = edot(0)
    zdot0 = np.array([0.0, np.pi / 180, 0.0, 0.0, 0.0, 0.0]) + S0
    sc = make_scenario(estimate=Estimate(1.0, 1.0, 1.0), gains=Gains.create(K=K), z0=z0)._replace(
        zdot0=jnp.asarray(zdot0)
    )
    sol = simulate(SimSetup(controller=ControllerSpec(kind), dt=DT, n_steps=N_STEPS, save_every=1), sc)
    assert int(sol.status) == STATUS_OK
    s, k = np.asarray(sol.s), np.asarray(sol.k)
    D = np.asarray(jax.vmap(lambda z: model.mass_matrix(sc.plant, z, "consistent"))(sol.z))
    Vs = 0.5 * np.einsum("ni,nij,nj->n", s, D, s)
    # d Vs / dt = -s^T A s - s^T k (exact estimates, Christoffel C), by the trapezoid rule between recorded steps
    rate = np.sum(np.asarray(sc.gains.A) * s**2 + s * k, axis=1)
    predicted = -0.5 * (rate[1:] + rate[:-1]) * DT
    return sol, s, k, np.diff(Vs), predicted


def test_sign_smc_reaching_condition_and_finite_time_reaching():
    sol, s, k, dV, predicted = _smc_run("smc")
    # reaching phase of the joints (the beam axes reach their surfaces in a few steps and chatter there, with
    # K_q |s_q| below 1e-4 of the joints' terms): no switching on the joints inside a step, the balance with K |s_i|
    reach = np.all(np.abs(s[:, :2]) > 5e-3, axis=1)
    n = int(np.argmin(reach))  # first recorded step with a joint near its surface
    assert n > 40
    np.testing.assert_allclose(dV[: n - 1], predicted[: n - 1], rtol=1e-2)
    np.testing.assert_array_equal(np.abs(k[1:n, :2]), np.broadcast_to(K[:2], k[1:n, :2].shape))
    # the reaching term alone: V_s falls at least by int sum K_i |s_i| dt (the reaching condition)
    reaching = -0.5 * DT * (np.sum(K * np.abs(s[1:n]), axis=1) + np.sum(K * np.abs(s[: n - 1]), axis=1))
    assert np.all(dV[: n - 1] <= 0.99 * reaching)
    # finite-time reaching: the surface is reached and held to the chattering band, far inside the boundary layer
    assert np.max(np.abs(s[-40:])) < 1e-2


def test_boundary_layer_smc_balance_linear_law_and_bound_on_s():
    sol, s, k, dV, predicted = _smc_run("smc_sat")
    # k = K sat(s / phi) is Lipschitz: the balance holds through the whole run, reaching and layer alike
    np.testing.assert_allclose(dV, predicted, rtol=2e-2, atol=1e-4 * np.max(np.abs(dV)))
    inside = np.abs(s) < PHI
    assert inside[-1].all() and (~inside[0]).all()
    np.testing.assert_allclose(k[inside], np.broadcast_to(K / PHI, s.shape)[inside] * s[inside], rtol=1e-12)
    np.testing.assert_allclose(np.abs(k[~inside]), np.broadcast_to(K, s.shape)[~inside], rtol=1e-12)
    # once in the layer, s stays there: |s_i| <= phi over the second half of the run on every axis
    assert np.max(np.abs(s[N_STEPS // 2 :])) <= PHI
    # and it is a layer, not a sliding mode: |s| at the end is far above the sign law's chattering band
    assert np.max(np.abs(s[-40:])) > 1e-2


def test_fixed_fuzzy_smc_gain_is_odd_monotone_bounded_and_not_adapted():
    sol, s, k, dV, predicted = _smc_run("fsmc")
    np.testing.assert_allclose(dV, predicted, rtol=2e-2, atol=1e-4 * np.max(np.abs(dV)))
    assert np.all(np.abs(k) <= K * (1 + 1e-12))
    assert np.all(k * s >= 0)  # a restoring gain on every axis, at every step
    for i in range(6):  # k_i is a monotone function of s_i along the run
        order = np.argsort(s[:, i])
        assert np.all(np.diff(k[order, i]) >= -1e-9 * K[i])
    assert np.max(np.abs(k[:, 0])) > 0.4 * K[0]  # the gain is used
    assert not np.any(np.asarray(sol.final[2]))  # theta_k stays zero: nothing adapts
    assert not np.any(np.asarray(sol.theta_k))


def test_full_plant_gravity_sag_of_the_first_modes():
    """The full plant puts gravity on the deflections, G_sag = 2 g m_i cos(theta_i) / pi on q_i1 (docs/model.md,
    Section 4); the controller (consistent model, a_B = 0.7) does not know it, and its q-axis feedback holds the
    first modes at Delta q = -G_sag / ((1 - a_B) K_i1 + A lam) off the consistent plant's deflections."""
    sc = make_scenario()
    p = sc.plant
    cons = simulate(loop_setup("consistent"), sc)  # same compiled run as the Lyapunov test (afsmc, consistent)
    full = simulate(
        SimSetup(
            plant_model="full", controller=ControllerSpec("afsmc", "consistent"), dt=DT, n_steps=N_STEPS, save_every=1
        ),
        sc,
    )
    assert int(cons.status) == STATUS_OK and int(full.status) == STATUS_OK
    half = slice(N_STEPS // 2, None)
    dq = np.mean(np.asarray(full.z)[half] - np.asarray(cons.z)[half], axis=0)
    th = np.mean(np.asarray(full.z)[half, :2], axis=0)
    Kn = np.asarray(model.modal_stiffness(p))
    lam, A, aB = float(sc.gains.lam[2]), float(sc.gains.A[2]), float(sc.estimate.a_B)
    for j, (mass, th_i, kn) in enumerate([(p.m1, th[0], Kn[0]), (p.m2, th[1], Kn[2])]):
        sag = -2 * float(p.g) * float(mass) * np.cos(th_i) / np.pi / ((1 - aB) * kn + A * lam)
        got = dq[2 + 2 * j]
        print(f"q{j + 1}1: sag {got:.3e} m, static prediction {sag:.3e} m")
        assert abs(got - sag) < 0.2 * abs(sag), (got, sag)


def test_modal_stiffness_gives_the_textbook_pinned_pinned_frequencies():
    """Independent of model.modal_stiffness's formula: a pinned-pinned Euler-Bernoulli beam of mass m, length l and
    stiffness EI has omega_n = (n pi / l)^2 sqrt(EI l / m); the modal mass of sin(n pi x / l) is m / 2."""
    p = make_scenario().plant
    omega = np.sqrt(np.asarray(model.modal_stiffness(p)) / np.asarray(model.modal_mass(p)))
    for j, (EI, m, length, n) in enumerate(
        [(p.EI1, p.m1, p.l1, 1), (p.EI1, p.m1, p.l1, 2), (p.EI2, p.m2, p.l2, 1), (p.EI2, p.m2, p.l2, 2)]
    ):
        textbook = (n * np.pi / float(length)) ** 2 * np.sqrt(float(EI) * float(length) / float(m))
        np.testing.assert_allclose(omega[j], textbook, rtol=1e-12)


def test_every_switching_law_is_zero_on_its_surface_and_odd():
    # s_i = 0 exactly (a state on the surface, or a start there): no switching; and k(-s) = -k(s) off it
    from afsmc_jax.core.controllers import switching_term

    gains = Gains.create()
    s = jnp.array([0.0, -0.3, 0.0, 2.0e-3, 0.0, -5.0])
    theta = jnp.asarray(np.random.default_rng(0).normal(size=(6, 5)))
    for kind in ("smc", "smc_sat", "fsmc"):
        k, _ = switching_term(ControllerSpec(kind=kind), gains, s, theta)
        k_neg, _ = switching_term(ControllerSpec(kind=kind), gains, -s, theta)
        assert np.all(np.isfinite(k)), kind
        np.testing.assert_allclose(np.asarray(k)[np.asarray(s) == 0], 0.0, atol=1e-12, err_msg=kind)
        np.testing.assert_allclose(k_neg, -np.asarray(k), rtol=1e-12, atol=1e-12, err_msg=kind)


def test_options_beyond_the_paper_without_their_arrays_are_refused():
    # either switch alone (rate feedback on the joints, or a modified adaptive law) needs ControllerOptions
    from afsmc_jax.core.controllers import control
    from afsmc_jax.core.reference import paper_initial_state, paper_reference

    z, zdot = paper_initial_state()
    theta = jnp.zeros((6, 5))
    args = (Gains.create(), Estimate(), model.BoomParams(), paper_reference, jnp.asarray(0.0), z, zdot, theta)
    for spec in (ControllerSpec(actuated="joints"), ControllerSpec(adaptation=("sigma",))):
        with pytest.raises(ValueError, match="need ControllerOptions"):
            control(spec, *args)
    assert np.all(np.isfinite(np.asarray(control(ControllerSpec(), *args).u)))  # the paper's law needs none


def test_only_the_afsmc_adapts():
    from afsmc_jax.core.controllers import control
    from afsmc_jax.core.reference import paper_reference

    # theta_k moves under afsmc only: the other kinds of the paper's family return theta_dot = 0
    z = jnp.array([2.0, 0.6, 0.01, 0.0, -0.01, 0.0])
    zdot = jnp.zeros(6)
    theta = jnp.zeros((6, 5))
    args = (Gains.create(), Estimate(), model.BoomParams(), paper_reference, jnp.asarray(0.0), z, zdot, theta)
    assert np.abs(np.asarray(control(ControllerSpec(kind="afsmc"), *args).state_dot)).max() > 0
    for k in ("smc", "smc_sat", "fsmc"):
        assert not np.any(np.asarray(control(ControllerSpec(kind=k), *args).state_dot))
    with pytest.raises(ValueError, match="adaptation"):  # the adaptive-law modifications need an adaptive law
        ControllerSpec(kind="smc_sat", adaptation=("sigma",))


def test_a_spec_names_the_field_it_refuses():
    for kwargs, field in (
        ({"adaptation": ("sigma", "bogus")}, "controller.adaptation"),
        ({"actuated": "beams"}, "controller.actuated"),
        ({"kind": "pid"}, "controller.kind"),
    ):
        with pytest.raises(ValueError, match=field):
            ControllerSpec(**kwargs)


def test_rate_feedback_is_off_by_default():
    # ControllerOptions() is the paper's joint law (K_qd = 0); a gain acts on the deflection rates
    from afsmc_jax.core.controllers import ControllerOptions, control
    from afsmc_jax.core.reference import paper_initial_state, paper_reference

    z, _ = paper_initial_state()
    zdot = jnp.array([0.0, 0.0, 0.3, -0.2, 0.1, 0.4])
    args = (
        Gains.create(),
        Estimate(),
        model.BoomParams(),
        paper_reference,
        jnp.asarray(0.0),
        z,
        zdot,
        jnp.zeros((6, 5)),
    )
    spec = ControllerSpec(actuated="joints")
    u = lambda opts: np.asarray(control(spec, *args, opts).u)  # noqa: E731
    np.testing.assert_array_equal(u(ControllerOptions()), u(ControllerOptions(qdot_gain=0.0)))
    assert not np.allclose(u(ControllerOptions()), u(ControllerOptions(qdot_gain=300.0)))
