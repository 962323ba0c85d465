"""The closed-loop simulator: convergence order, jit/vmap equivalence, Lyapunov decrease, divergence handling."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from afsmc_jax.core import model
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.params import BoomParams, Estimate, Gains
from afsmc_jax.core.simulate import SimSetup, run, simulate
from afsmc_jax.core.solution import STATUS_OK
from afsmc_jax.core.stability import classify_failure, stable_dt_estimate


def _final(setup, sc):
    sol = simulate(setup, sc)
    z, zd, th = sol.final
    return np.concatenate([np.asarray(z), np.asarray(zd), np.asarray(th).ravel()])


# Heun's order on the plant alone is tests/test_convergence_order.py's (default tier); its closed loop here: slow
@pytest.mark.parametrize("method, order", [("rk4", 4), pytest.param("heun", 2, marks=pytest.mark.slow)])
def test_convergence_order_closed_loop(method, order):
    """Error against a fine run falls as dt^order on the paper's closed loop (AFSMC, smooth)."""
    sc = make_scenario()
    t_final = 0.064
    # The adaptation states theta_k integrate s xi(s), whose narrow sets (pi/24) s sweeps through in a few ms
    # after the start; their error reaches the asymptotic regime below ~0.25 ms.
    dts = [2.5e-4, 1.25e-4, 6.25e-5] if method == "rk4" else [1.25e-4, 6.25e-5, 3.125e-5]
    runs = [_final(SimSetup(method=method, dt=dt, n_steps=int(round(t_final / dt)), save_every=0), sc) for dt in dts]
    ref = _final(SimSetup(method="rk4", dt=dts[-1] / 8, n_steps=int(round(t_final / (dts[-1] / 8))), save_every=0), sc)
    scale = np.abs(ref) + 1e-3 * np.max(np.abs(ref))
    errs = [np.max(np.abs(r - ref) / scale) for r in runs]
    slopes = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"{method}: errors {errs}, observed orders {slopes}")
    assert np.all(slopes > order - 0.5), slopes


@pytest.mark.slow  # ~16 s: op by op without jit
def test_jit_equals_no_jit():
    sc = make_scenario()
    setup = SimSetup(n_steps=6, save_every=3)  # op by op without jit: ~3 s a step here
    a = simulate(setup, sc)
    with jax.disable_jit():
        b = simulate(setup, sc)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def _batch(scs):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scs)


def test_vmap_equals_loop_and_divergence_is_contained():
    setup = SimSetup(n_steps=300, save_every=50)
    scs = [
        make_scenario(estimate=Estimate(0.9, 0.8, 0.7)),
        make_scenario(gains=Gains.create(lam=50.0, A=2e4)),
        make_scenario(estimate=Estimate(0.2, 0.8, 6.0)),  # B_hat six times B: pushes the beams over the bound
        make_scenario(plant=BoomParams(m=300.0)),
    ]
    batched = jax.vmap(lambda sc: simulate(setup, sc))(_batch(scs))
    loop = [simulate(setup, sc) for sc in scs]
    for i, sol in enumerate(loop):
        for x, y in zip(jax.tree_util.tree_leaves(sol), jax.tree_util.tree_leaves(batched), strict=True):
            np.testing.assert_allclose(np.asarray(y)[i], x, rtol=1e-10, atol=1e-10)
    status = np.asarray(batched.status)
    assert status[2] != STATUS_OK and np.isfinite(batched.t_fail[2])
    assert np.all(status[[0, 1, 3]] == STATUS_OK)
    for leaf in jax.tree_util.tree_leaves(batched):
        assert np.all(np.isfinite(np.asarray(leaf)[np.isfinite(np.asarray(leaf))])) and not np.any(
            np.isnan(np.asarray(leaf))
        )


def test_no_recompile_when_values_change():
    setup = SimSetup(n_steps=20, save_every=5)
    simulate(setup, make_scenario())
    n = simulate._cache_size()
    simulate(setup, make_scenario(plant=BoomParams(m=10.0), gains=Gains.create(lam=3.0), estimate=Estimate(1, 1, 1)))
    assert simulate._cache_size() == n


def test_step_beyond_stability_limit_is_reported_as_numerical():
    sc = make_scenario()
    dt_stable = stable_dt_estimate(SimSetup(), sc)
    assert 1e-3 < dt_stable < 3e-3  # the paper's loop: RK4 holds at 1 ms, not at 3 ms
    sol = simulate(SimSetup(dt=3e-3, n_steps=3334, save_every=10), sc)
    assert int(sol.status) != STATUS_OK
    assert classify_failure(int(sol.status), 3e-3, dt_stable) == "numerical"
    assert not np.any(np.isnan(np.asarray(sol.z)))
    ok = simulate(SimSetup(dt=2e-3, n_steps=5000, save_every=0), sc)
    assert int(ok.status) == STATUS_OK


def lyapunov(sol, sc, variant, gamma=1.0):
    """V = 1/2 s^T D s + 1/2 sum theta^2 / gamma (theta* = 0 when the estimates are exact)."""
    D = jax.vmap(lambda z: model.mass_matrix(sc.plant, z, variant))(sol.z)
    s = sol.s
    return 0.5 * jnp.einsum("ni,nij,nj->n", s, D, s) + 0.5 * jnp.sum(sol.theta_k**2, axis=(1, 2)) / gamma


@pytest.mark.slow
def test_lyapunov_non_increasing_with_exact_estimates():
    sc = make_scenario(estimate=Estimate(1.0, 1.0, 1.0))
    setup = SimSetup(
        plant_model="consistent",
        controller=ControllerSpec("afsmc", "consistent"),
        dt=2.5e-4,
        n_steps=8000,
        save_every=4,
    )
    sol = simulate(setup, sc)
    V = np.asarray(lyapunov(sol, sc, "consistent"))
    dV = np.diff(V)
    print(f"consistent C: V from {V[0]:.4g} to {V[-1]:.4g}, max relative increase {np.max(dV / V[:-1]):.2e}")
    assert np.all(dV <= 1e-9 * V[:-1])

    # With the printed C (plant and controller), Property 2 fails and V can rise: report by how much.
    setup_p = SimSetup(
        plant_model="paper", controller=ControllerSpec("afsmc", "paper"), dt=2.5e-4, n_steps=8000, save_every=4
    )
    sol_p = simulate(setup_p, sc)
    Vp = np.asarray(lyapunov(sol_p, sc, "paper"))
    rise = np.max(np.diff(Vp) / Vp[:-1])
    print(f"printed C: max relative one-sample increase of V {rise:.2e}")


def test_paper_scenario_tracks():
    """Section IV: after the reaching transient the errors are small (limited by the 0.7 B estimate)."""
    sc = make_scenario()
    sol = simulate(SimSetup(n_steps=10_000, save_every=10, transient=2.0), sc)
    assert int(sol.status) == STATUS_OK
    n = np.asarray(sol.metrics.n)
    rms = np.sqrt(np.asarray(sol.metrics.sum_e2) / n)
    assert rms[1] < 5e-3  # theta2 [rad]
    assert rms[0] < 5e-3  # theta1 [rad]
    assert np.max(np.asarray(sol.metrics.max_q)) < 2e-3  # deflections [m] after 2 s
    # the steady error is the uncompensated gravity over A lam: (1 - a_B) B_2 / (A lam)
    p = BoomParams()
    zd_end = np.array([2 * np.pi / 3, np.pi * 10 / 180])
    B2 = (p.m2 / 2 + p.m) * p.g * p.l2 * np.cos(zd_end[1])
    e2_pred = 0.3 * B2 / (5e4 * 100)
    e2 = float(sol.z[-1, 1] - zd_end[1])
    assert abs(abs(e2) - e2_pred) < 0.2 * e2_pred, (e2, e2_pred)


def test_float32_matches_float64():
    sc64 = make_scenario()
    sc32 = make_scenario(jnp.float32)
    setup = SimSetup(n_steps=2000, save_every=0, transient=1.0)
    a = simulate(setup, sc64)
    b = simulate(setup, sc32)
    assert b.final[0].dtype == jnp.float32
    rms64 = np.sqrt(np.asarray(a.metrics.sum_e2) / np.asarray(a.metrics.n))
    rms32 = np.sqrt(np.asarray(b.metrics.sum_e2) / np.asarray(b.metrics.n))
    np.testing.assert_allclose(rms32[:2], rms64[:2], rtol=1e-2)


# float32 against float64 at the default step is test_float32_matches_float64's (default tier); float32 here: slow
@pytest.mark.parametrize("dtype", [jnp.float64, pytest.param(jnp.float32, marks=pytest.mark.slow)])
def test_default_dt_agrees_with_a_tenth_of_it(dtype):
    """The accuracy the speed rests on: RK4 at the default dt = 1 ms against dt = 0.1 ms, paper scenario, 1-3 s.

    Stated tolerance (docs/performance.md): the reduced metrics (RMS and peak tracking error, peak deflection,
    RMS u) agree within 1 % (measured: 0.12 % in float64, 0.5 % in float32).
    """
    from afsmc_jax.bench.checks import reduced_metrics

    sc = make_scenario(dtype)
    coarse, fine = reduced_metrics(sc, 1e-3), reduced_metrics(sc, 1e-4)
    for key in coarse:
        np.testing.assert_allclose(coarse[key], fine[key], rtol=1e-2, err_msg=key)


def test_zero_order_hold_converges_to_continuous():
    sc = make_scenario()
    cont = simulate(SimSetup(dt=2.5e-4, n_steps=4000, save_every=0), sc)
    zoh = simulate(SimSetup(dt=2.5e-4, n_steps=4000, save_every=0, control_every=1), sc)
    zoh4 = simulate(SimSetup(dt=2.5e-4, n_steps=4000, save_every=0, control_every=4), sc)
    e1 = np.max(np.abs(np.asarray(zoh.final[0]) - np.asarray(cont.final[0])))
    e4 = np.max(np.abs(np.asarray(zoh4.final[0]) - np.asarray(cont.final[0])))
    assert int(zoh4.status) == STATUS_OK
    assert e1 < e4


def test_simulate_batch_matches_vmap_and_chunking():
    import dataclasses

    from afsmc_jax.bench.workload import workload
    from afsmc_jax.core.batch import simulate_batch

    sc = workload(10, jnp.float64, seed=3)
    sc = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B.at[2].set(1.03)))
    setup = SimSetup(n_steps=200, save_every=0)
    ref = jax.vmap(lambda s: simulate(setup, s))(sc)
    for chunk in (None, 4):
        got = simulate_batch(setup, sc, chunk_size=chunk)
        for x, y in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got), strict=True):
            # atol scaled per leaf: the high-pass memory of u is a small difference of ~1e5 N m terms
            scale = float(np.max(np.abs(np.where(np.isfinite(x), x, 0.0)), initial=1.0))
            np.testing.assert_allclose(y, x, rtol=1e-11, atol=1e-13 * scale)
    assert np.any(np.asarray(ref.status) != STATUS_OK)  # the workload contains diverging samples


@pytest.mark.slow  # ~34 s (two gradients); the checkpointed gradient is the fused adjoint test's default case
def test_every_step_rematerialised_gives_the_plain_gradient():
    """checkpoint >= n_steps (every step rematerialised, no blocks): the same run and, to rounding, the same gradient
    as the plain scan; a diverging sample in the batch keeps both finite and equal."""
    import dataclasses

    from afsmc_jax.bench.workload import workload
    from afsmc_jax.core.batch import to_batch_last

    sc = to_batch_last(workload(3, jnp.float64, seed=3))
    sc = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B.at[2].set(1.4)))
    base = SimSetup(n_steps=40, save_every=0)
    remat = dataclasses.replace(base, checkpoint=40)

    def loss(setup, lam):
        sol = run(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam)))
        return jnp.sum(jnp.where(sol.status == STATUS_OK, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0)), sol.status

    (v0, st0), g0 = jax.jit(jax.value_and_grad(lambda x: loss(base, x), has_aux=True))(sc.gains.lam)
    (v1, st1), g1 = jax.jit(jax.value_and_grad(lambda x: loss(remat, x), has_aux=True))(sc.gains.lam)
    assert int(st0[2]) != STATUS_OK and np.array_equal(st0, st1)
    np.testing.assert_allclose(v1, v0, rtol=1e-13)
    np.testing.assert_allclose(g1, g0, rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(g0))))
    assert np.all(np.isfinite(np.asarray(g1))) and float(jnp.max(jnp.abs(g1))) > 0


@pytest.mark.slow  # ~100 s of compilation; the tuner's reverse-mode FD test covers the gradient by default
def test_checkpointed_scan_same_forward_and_gradient_matches_finite_differences():
    import dataclasses

    sc = make_scenario()
    base = SimSetup(n_steps=120, save_every=0)
    ck = dataclasses.replace(base, checkpoint=11)

    def loss(setup, lam):
        sol = simulate(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam)))
        return jnp.sum(sol.metrics.sum_e2[:2]) + 1e-12 * jnp.sum(sol.metrics.sum_u2)

    lam = jnp.asarray(sc.gains.lam)
    np.testing.assert_allclose(loss(ck, lam), loss(base, lam), rtol=1e-13)
    g = jax.grad(lambda lam_: loss(ck, lam_))(lam)
    h = 1e-3
    for i in (0, 1, 4):
        e = jnp.zeros(6).at[i].set(h)
        fd = (loss(base, lam + e) - loss(base, lam - e)) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-4, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(g)))


def test_chunks_spread_over_host_devices_are_bit_identical_to_one_device():
    """Two host devices (a fresh process: the device count is fixed when the backend starts)."""
    import os
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        """
        import afsmc_jax, jax, jax.numpy as jnp, numpy as np
        from afsmc_jax.bench.workload import workload
        from afsmc_jax.core.simulate import SimSetup
        from afsmc_jax.core.batch import simulate_batch
        assert len(jax.devices()) == 2, jax.devices()
        sc = workload(10, jnp.float64, seed=5)
        setup = SimSetup(n_steps=60, save_every=0)
        one = simulate_batch(setup, sc, chunk_size=4)
        two = simulate_batch(setup, sc, chunk_size=4, devices=jax.devices())
        la, lb = jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(two)
        assert len(la) == len(lb)
        same = lambda x, y: np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)  # noqa: E731
        bad = [i for i, (x, y) in enumerate(zip(la, lb)) if not same(x, y)]
        print("BAD", bad)
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "BAD []" in out.stdout, out.stdout


@pytest.mark.parametrize("control_every", [0, 5])
def test_recorded_outputs_are_the_controllers_at_the_recorded_states(control_every):
    # u, s, k saved every 5 steps, recomputed here by the control law itself at the saved (t, z, zdot, theta_k);
    # a controller sampled every 5 steps computes its output exactly there
    from afsmc_jax.core.controllers import control
    from afsmc_jax.core.reference import paper_reference

    setup = SimSetup(dt=1e-3, n_steps=60, save_every=5, control_every=control_every)
    sc = make_scenario(estimate=Estimate(0.9, 0.8, 0.7))
    sol = simulate(setup, sc)
    for j in (0, 3, 7, len(sol.t) - 1):
        out = control(
            setup.controller,
            sc.gains,
            sc.estimate,
            sc.model,
            paper_reference,
            sol.t[j],
            sol.z[j],
            sol.zdot[j],
            sol.theta_k[j],
        )
        for name in ("u", "s", "k"):
            np.testing.assert_allclose(getattr(sol, name)[j], getattr(out, name), rtol=1e-9, atol=1e-9, err_msg=name)
        if control_every and j + 1 < len(sol.t):  # the sampled adaptive law: Euler over the sample period
            step = control_every * setup.dt * np.asarray(out.state_dot)
            np.testing.assert_allclose(sol.theta_k[j + 1], np.asarray(sol.theta_k[j]) + step, rtol=1e-9, atol=1e-12)


def test_chatter_cutoff_is_checked_against_zero_and_nyquist():
    SimSetup(dt=1e-3, chatter_cutoff=0.5)  # any positive frequency below Nyquist (500 Hz) is a cut-off
    for bad in (0.0, -1.0, 500.0):
        with pytest.raises(ValueError, match="sim.chatter_cutoff"):
            SimSetup(dt=1e-3, chatter_cutoff=bad)


def test_reverse_mode_memory_plan_and_its_words():
    from afsmc_jax.core.simulate import STEP_STORE_BUDGET, checkpoint_for, remat_text, step_state_bytes

    setup = SimSetup(dt=1e-3, n_steps=2000, save_every=0)
    sc = make_scenario()
    # one sample's 2000 steps of state (z, zdot, theta_k: 6 + 6 + 30 float64) fit the default budget of 1 GiB
    assert step_state_bytes(setup, sc) == (6 + 6 + 30) * 8 and STEP_STORE_BUDGET == 2**30
    assert checkpoint_for(setup, sc) == 2000 and checkpoint_for(setup, sc, samples=10**5) == 45
    texts = [remat_text(SimSetup(n_steps=100, checkpoint=c)) for c in (100, 10, 0)]
    assert texts[0].startswith("every step") and "blocks of 10" in texts[1] and texts[2].startswith("no check")


@pytest.mark.parametrize("kernel", ["xla", "fused"])
def test_every_deflection_counts_towards_the_bound(kernel):
    # beam 1's first mode alone beyond max_deflection fails the run at its first step, in either loop
    for j in range(2, 6):
        z0 = np.array([2 * np.pi / 3, 0.52, 0.0, 0.0, 0.0, 0.0])
        z0[j] = 1e-3
        setup = SimSetup(dt=1e-3, n_steps=20, save_every=0, max_deflection=5e-4, kernel=kernel)
        sol = simulate(setup, make_scenario(z0=z0))
        assert int(sol.status) != STATUS_OK and float(sol.t_fail) <= 1e-3 + 1e-12, (j, float(sol.t_fail))


def test_the_loops_defaults_are_the_configs():
    # SimSetup built in Python and a config that sets nothing run the same loop: every [sim] key that is a field of a
    # part of SimSetup has one default, and the two in seconds are the parts' step counts times dt
    import dataclasses

    from afsmc_jax.config.schema import DEFAULTS
    from afsmc_jax.core.setup import PARTS

    setup = SimSetup()
    fields = {f.name: getattr(setup, f.name) for cls in PARTS.values() for f in dataclasses.fields(cls)}
    shared = sorted(set(fields) & set(DEFAULTS["sim"]))
    assert {"dt", "max_deflection", "max_rate", "method", "kernel", "residual_window", "transient"} <= set(shared)
    for k in shared:
        assert fields[k] == DEFAULTS["sim"][k], k
    assert DEFAULTS["sim"]["t_final"] == pytest.approx(setup.n_steps * setup.dt)
    assert DEFAULTS["sim"]["control_period"] == setup.control_every * setup.dt


# 70 steps in blocks of 7 or 10 leave no tail, 23 steps a tail of 2 or 3; by default the case with a tail (two
# compilations, ~13 s), the rest slow
@pytest.mark.parametrize(
    "checkpoint, n_steps",
    [(7, 23), *(pytest.param(c, n, marks=pytest.mark.slow) for c, n in ((7, 70), (10, 70), (10, 23)))],
)
def test_nested_checkpointing_runs_every_step_with_or_without_a_tail(checkpoint, n_steps):
    # the same run as without checkpoints
    setup = SimSetup(dt=1e-3, n_steps=n_steps, save_every=0, kernel="xla")
    plain = simulate(setup, make_scenario())
    nested = simulate(dataclasses.replace(setup, checkpoint=checkpoint), make_scenario())
    assert float(nested.metrics.n) == n_steps
    np.testing.assert_allclose(nested.final[0], plain.final[0], rtol=1e-12, atol=1e-15)


_LOOP_SETUPS = [
    SimSetup(n_steps=40, save_every=0, kernel="xla"),
    SimSetup(n_steps=40, save_every=0, control_every=3, controller=ControllerSpec(kind="smc_sat")),
    SimSetup(n_steps=40, save_every=0),  # the fused kernel, where it is built
]


def _assert_same_solution(ref, mine, rtol=0.0):
    got = dict(jax.tree_util.tree_leaves_with_path(mine))
    for path, a in jax.tree_util.tree_leaves_with_path(ref):
        a, b = np.asarray(a), np.asarray(got[path])
        if rtol == 0.0:
            assert np.array_equal(a, b, equal_nan=True), jax.tree_util.keystr(path)
        else:
            np.testing.assert_allclose(b, a, rtol=rtol, atol=0, err_msg=jax.tree_util.keystr(path))


@pytest.mark.parametrize(
    "setup",
    [_LOOP_SETUPS[0], pytest.param(_LOOP_SETUPS[1], marks=pytest.mark.slow), _LOOP_SETUPS[2]],  # sampled: ~8 s
    ids=["xla", "sampled_smc_sat", "auto"],
)
def test_a_loop_of_the_public_step_is_run(setup):
    """A loop written by hand over the public ``init`` / ``step`` is ``run``: the state is named, the step is the
    loop's own (not a copy of it), and ``solution`` of the last state is run's Solution.

    A user's own ``lax.scan`` of ``step`` gives run's numbers bit for bit. A Python loop of the jitted step does too
    for the continuous controller; with the sampled controller XLA fuses the scan's body and the lone step
    differently, and the metrics' sums differ in the last bit (measured: <= 1e-14 relative), so there it is held
    to 1e-13."""
    from afsmc_jax.core.simulate import LoopState, init, solution, step

    sc = make_scenario(estimate=Estimate(0.2, 0.8, 6.0)) if "smc" in setup.controller.kind else make_scenario()
    ref = jax.jit(run, static_argnums=0)(setup, sc)

    def my_scan(sc):
        st = jax.lax.scan(lambda s, _: (step(setup, sc, s), None), init(setup, sc), None, length=setup.n_steps)[0]
        return solution(st)

    _assert_same_solution(ref, jax.jit(my_scan)(sc))

    st = init(setup, sc)
    assert isinstance(st, LoopState) and int(st.i) == 0 and int(st.status) == STATUS_OK
    one = jax.jit(step, static_argnums=0)
    for _ in range(setup.n_steps):
        st = one(setup, sc, st)
    assert int(st.i) == setup.n_steps
    _assert_same_solution(ref, solution(st), rtol=1e-13 if setup.control_every else 0.0)


def test_auto_falling_back_warns_once_naming_why_and_provenance_records_it(monkeypatch):
    """sim.kernel = "auto" on a configuration the fused step cannot run: one KernelFallbackWarning naming the setting
    (not one per trace), the reason in versions()["kernel_fallbacks"]; "xla" chosen by hand warns nothing."""
    import warnings

    from afsmc_jax.core import backends
    from afsmc_jax.runtime import provenance

    monkeypatch.setattr(backends, "_FALLBACKS", {})
    sc = make_scenario()
    setup = SimSetup(n_steps=3, save_every=0, controller=ControllerSpec(kind="smc_sat"))
    with pytest.warns(backends.KernelFallbackWarning, match='controller.kind = "smc_sat"'):
        jax.eval_shape(lambda: run(setup, sc))  # the choice is made when the loop is traced
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jax.eval_shape(lambda: run(dataclasses.replace(setup, n_steps=4), sc))  # the same reason: no second warning
        jax.eval_shape(lambda: run(dataclasses.replace(setup, kernel="xla", controller=ControllerSpec(kind="smc")), sc))
    assert backends.fallbacks() == [f"the fused step cannot run {backends.unsupported(setup, sc, backends.FUSED)}"]
    assert provenance.records()["kernel_fallbacks"] == backends.fallbacks()  # versions() holds records()


def test_provenance_describes_a_backend_no_run_loaded_without_importing_it(monkeypatch):
    """versions() of a process whose runs never loaded the generated kernel says so, and does not import it for
    the record (the paper's warm ``afsmc simulate`` runs the fused step); a loaded backend gives its own
    description, an unknown name says it is not installed."""
    from afsmc_jax.core import backends
    from afsmc_jax.runtime import provenance

    monkeypatch.setattr(backends, "_LOADED", set())
    load = backends.native

    def native(name=backends.FUSED):
        assert name != backends.GENERATED, "the generated backend was loaded for the record"
        return load(name)

    monkeypatch.setattr(backends, "native", native)
    assert provenance.records()["generated_kernel"] == ("not loaded: no run of this process used the generated backend")
    assert backends._description("no-such-backend") == backends._not_installed("no-such-backend")
    b = backends.native(backends.FUSED)  # cached by _load: loaded before this test, so recorded again by hand
    backends._LOADED.add(backends.FUSED)
    assert provenance.records()["fused_kernel"] == b.description()
