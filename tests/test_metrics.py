"""In-scan reductions checked against the same quantities computed afterwards from a saved trajectory."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
from conftest import make_scenario

from afsmc_jax.core.filters import highpass_coefficients
from afsmc_jax.core.metrics import metric_arrays, summarize
from afsmc_jax.core.params import Estimate
from afsmc_jax.core.simulate import SimSetup, simulate


@pytest.mark.parametrize("cutoff, dt", [(20.0, 1e-3), (5.0, 1e-4), (200.0, 1e-3)])
def test_highpass_is_scipy_butterworth(cutoff, dt):
    (b0, b1, b2), (a1, a2) = highpass_coefficients(cutoff, dt)
    b_ref, a_ref = scipy.signal.butter(2, cutoff, btype="highpass", fs=1.0 / dt)
    np.testing.assert_allclose([b0, b1, b2], b_ref, rtol=1e-12)
    np.testing.assert_allclose([1.0, a1, a2], a_ref, rtol=1e-12, atol=1e-15)
    # -3 dB at the cut-off, 2nd-order roll-off below it
    w, h = scipy.signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[cutoff, cutoff / 10], fs=1.0 / dt)
    assert abs(abs(h[0]) - 1 / math.sqrt(2)) < 1e-9
    if cutoff * dt <= 0.02:  # far below Nyquist the bilinear map barely warps: |H| ~ (f / fc)^2
        assert abs(h[1]) == pytest.approx(1e-2, rel=0.02)


def test_highpass_rejects_cutoff_beyond_nyquist():
    with pytest.raises(ValueError, match="cut-off"):
        highpass_coefficients(600.0, 1e-3)
    with pytest.raises(ValueError, match="sim.chatter_cutoff"):
        SimSetup(dt=1e-3, chatter_cutoff=500.0)


@pytest.fixture(scope="module")
def run():
    # smc_sat chatters a little and exercises every reduction; a short run with a transient window
    from afsmc_jax.core.controllers import ControllerSpec

    setup = SimSetup(
        controller=ControllerSpec("smc_sat"), dt=1e-3, n_steps=1500, save_every=1, transient=0.2, residual_window=0.3
    )
    sc = make_scenario(estimate=Estimate(0.9, 0.8, 0.7))
    return setup, simulate(setup, sc)


def test_new_reductions_match_trajectory(run):
    setup, sol = run
    t = np.asarray(sol.t)[:-1]  # states at step starts (the last record is the final state)
    z, u, s = (np.asarray(a)[:-1] for a in (sol.z, sol.u, sol.s))
    use = t >= setup.transient
    q = z[use, 2:]
    met = sol.metrics
    np.testing.assert_allclose(met.sum_q2, np.sum(q**2, axis=0), rtol=1e-12)
    end = use & (t >= setup.n_steps * setup.dt - setup.residual_window)
    np.testing.assert_allclose(met.max_q_end, np.max(np.abs(z[end, 2:]), axis=0), rtol=1e-12)
    # high-pass of u over the window, the memory started as if u had been constant before
    b, a = highpass_coefficients(setup.chatter_cutoff, setup.dt)
    uw = u[use]
    zi = scipy.signal.lfilter_zi(b, [1.0, *a])
    y = np.stack([scipy.signal.lfilter(b, [1.0, *a], uw[:, i], zi=zi * uw[0, i])[0] for i in range(6)], axis=1)
    np.testing.assert_allclose(met.sum_hp2, np.sum(y**2, axis=0), rtol=1e-8, atol=1e-20)
    # reaching time: end of the last step with |s| > reach_tol
    above = (np.abs(s) > setup.reach_tol) & use[:, None]
    expect = np.array([t[above[:, i]].max() + setup.dt if above[:, i].any() else 0.0 for i in range(6)])
    np.testing.assert_allclose(met.t_reach, expect, rtol=1e-12)
    np.testing.assert_allclose(met.m2_u, np.sum((uw - uw.mean(0)) ** 2, axis=0), rtol=1e-9)


def test_hf_fraction_of_a_known_signal():
    """u = a + b sin(2 pi 2 t) + c sin(2 pi 100 t): the fraction above 20 Hz is c^2/2 |H(100)|^2 / var(u)."""
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    setup = SimSetup(dt=1e-3, n_steps=4000, chatter_cutoff=20.0)
    a, b, c = 3.0, 2.0, 0.5
    ts = jnp.arange(setup.n_steps) * setup.dt
    z = jnp.array([2 * jnp.pi / 3, 0.0, 0, 0, 0, 0])

    def body(m, t):
        u = (a + b * jnp.sin(2 * jnp.pi * 2 * t) + c * jnp.sin(2 * jnp.pi * 100 * t)) * jnp.ones(6)
        return metrics.update(setup, m, True, m.n == 0, BoomParams(), t, z, u, jnp.zeros(6)), None

    met, _ = jax.lax.scan(body, metrics.init(jnp.float64), ts)
    frac = metric_arrays(met, setup.dt)["hf_frac_u"]
    (b0, b1, b2), (a1, a2) = highpass_coefficients(setup.chatter_cutoff, setup.dt)
    _, h = scipy.signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[100.0, 2.0], fs=1.0 / setup.dt)
    expect = (c**2 / 2 * abs(h[0]) ** 2 + b**2 / 2 * abs(h[1]) ** 2) / (b**2 / 2 + c**2 / 2)
    # the start-up transient of the filter (a few ms of a 4 s window) is the only difference
    np.testing.assert_allclose(frac, expect, rtol=2e-3)


def test_hf_fraction_is_a_fraction(run):
    setup, sol = run
    arr = metric_arrays(sol.metrics, setup.dt, setup.transient)
    assert np.all((arr["hf_frac_u"] >= 0) & (arr["hf_frac_u"] <= 1.0 + 1e-9))


def test_t_reach_inf_when_not_reached_and_platform_norm():
    setup = SimSetup(dt=1e-3, n_steps=300, save_every=0, reach_tol=1e-9)
    sol = simulate(setup, make_scenario())
    arr = metric_arrays(sol.metrics, setup.dt, setup.transient)
    assert np.all(np.isinf(arr["t_reach"][:2]))  # the angles' |s| never falls below 1e-9
    rms_norm = arr["rms_platform_norm"]
    assert rms_norm == pytest.approx(math.hypot(arr["rms_platform_x"], arr["rms_platform_y"]), rel=1e-12)
    summ = summarize(sol, setup.dt)
    assert summ["t_reach"]["theta1"] == math.inf and set(summ["max_q_end"]) == {"q11", "q12", "q21", "q22"}
    assert summ["status"] == "ok" and summ["t_fail"] is None  # JSON null for a run that did not fail
    q_final = np.abs(np.asarray(sol.final[0])[2:])  # residual_q: |q| of the final state's deflections
    np.testing.assert_allclose([summ["residual_q"][c] for c in ("q11", "q12", "q21", "q22")], q_final, rtol=1e-12)
    # transient's default is SimSetup's (0): the same arrays as with it given
    for key, val in metric_arrays(sol.metrics, setup.dt).items():
        np.testing.assert_array_equal(val, arr[key], err_msg=key)


def test_metric_arrays_from_the_saved_trajectory(run):
    """The per-second and reaching metrics of metric_arrays against the trajectory (the raw sums are checked by
    test_new_reductions_match_trajectory): total variation of u per second of the window, t_reach where reached."""
    setup, sol = run
    t = np.asarray(sol.t)[:-1]
    u, s = (np.asarray(a)[:-1] for a in (sol.u, sol.s))
    use = t >= setup.transient
    arr = metric_arrays(sol.metrics, setup.dt, setup.transient)
    duration = use.sum() * setup.dt
    np.testing.assert_allclose(arr["tv_u_per_s"], np.abs(np.diff(u[use], axis=0)).sum(0) / duration, rtol=1e-9)
    z = np.asarray(sol.z)[:-1]
    np.testing.assert_allclose(arr["rms_u"], np.sqrt(np.mean(u[use] ** 2, axis=0)), rtol=1e-9)
    np.testing.assert_allclose(arr["rms_q"], np.sqrt(np.mean(z[use, 2:] ** 2, axis=0)), rtol=1e-9)
    # the integral criteria: the reference is (2 pi / 3, pi t / 180) for the angles and 0 for the modes
    e = z - np.concatenate([np.stack([np.full_like(t, 2 * np.pi / 3), np.pi * t / 180], 1), np.zeros((len(t), 4))], 1)
    np.testing.assert_allclose(arr["ise"], np.sum(e[use] ** 2, axis=0) * setup.dt, rtol=1e-9)
    np.testing.assert_allclose(arr["iae"], np.sum(np.abs(e[use]), axis=0) * setup.dt, rtol=1e-9)
    np.testing.assert_allclose(arr["itae"], np.sum(t[use, None] * np.abs(e[use]), axis=0) * setup.dt, rtol=1e-9)
    # the platform's error from the reference's angles (2 pi / 3, pi t / 180) by hand, l1 = 7.5 m, l2 = 8.5 m
    th1, th2 = 2 * np.pi / 3, np.pi * t / 180
    ref = np.stack([7.5 * np.cos(th1) + 8.5 * np.cos(th2), 7.5 * np.sin(th1) + 8.5 * np.sin(th2)], axis=1)
    tip = np.stack([7.5 * np.cos(z[:, 0]) + 8.5 * np.cos(z[:, 1]), 7.5 * np.sin(z[:, 0]) + 8.5 * np.sin(z[:, 1])], 1)
    pe = (tip - ref)[use]
    np.testing.assert_allclose(arr["rms_platform_x"], np.sqrt(np.mean(pe[:, 0] ** 2)), rtol=1e-9)
    np.testing.assert_allclose(arr["rms_platform_y"], np.sqrt(np.mean(pe[:, 1] ** 2)), rtol=1e-9)
    np.testing.assert_allclose(arr["max_platform_norm"], np.max(np.hypot(pe[:, 0], pe[:, 1])), rtol=1e-9)
    np.testing.assert_allclose(arr["max_platform_x"], np.max(np.abs(pe[:, 0])), rtol=1e-9)
    np.testing.assert_allclose(arr["max_platform_y"], np.max(np.abs(pe[:, 1])), rtol=1e-9)
    above = (np.abs(s) > setup.reach_tol) & use[:, None]
    reached = ~above[-1]  # below reach_tol at the last step: reached for good at the end of the last step above
    assert reached.any()
    expect = np.array([t[above[:, i]].max() + setup.dt if above[:, i].any() else 0.0 for i in range(6)])
    np.testing.assert_allclose(arr["t_reach"][reached], expect[reached], rtol=1e-12)
    assert np.all(np.isinf(arr["t_reach"][~reached]))


def test_a_batch_reduces_each_sample_as_its_own_run_and_columns_name_the_axes():
    import jax

    from afsmc_jax.core.batch import simulate_batch
    from afsmc_jax.core.metrics import metric_columns

    setup = SimSetup(dt=1e-3, n_steps=200, save_every=0, transient=0.05)
    scs = [make_scenario(), make_scenario(estimate=Estimate(0.9, 0.8, 0.7))]
    batch = simulate_batch(setup, jax.tree.map(lambda *x: jnp.stack(x), *scs))
    cols = metric_columns(batch.metrics, setup.dt, setup.transient)
    for i, sc in enumerate(scs):
        one = metric_arrays(simulate(setup, sc).metrics, setup.dt, setup.transient)
        np.testing.assert_allclose(cols["rms_e_theta2"][i], one["rms_e"][1], rtol=1e-9)
        np.testing.assert_allclose(cols["max_q_q21"][i], one["max_q"][2], rtol=1e-9)
        np.testing.assert_allclose(cols["rms_platform_norm"][i], one["rms_platform_norm"], rtol=1e-9)
    assert all(c.shape == (2,) for c in cols.values())


def test_a_window_of_one_step_is_that_step():
    # the run's last step alone after the transient: each rms is the |value| of that step
    setup = SimSetup(dt=1e-3, n_steps=10, save_every=1, transient=9e-3)
    sol = simulate(setup, make_scenario())
    arr = metric_arrays(sol.metrics, setup.dt, setup.transient)
    assert float(sol.metrics.n) == 1
    z, u = np.asarray(sol.z)[-2], np.asarray(sol.u)[-2]  # the state and output at the start of step 9
    np.testing.assert_allclose(arr["rms_u"], np.abs(u), rtol=1e-9)
    np.testing.assert_allclose(arr["rms_q"], np.abs(z[2:]), rtol=1e-9)


def test_t_reach_of_a_surface_reached_at_the_last_step_is_finite():
    # axis 0 leaves the layer's outside at the last step, axis 1 never does, axis 2 is inside from the start
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    setup = SimSetup(dt=1e-3, n_steps=100, reach_tol=1e-3)
    z = jnp.array([2 * jnp.pi / 3, 0.0, 0, 0, 0, 0])

    def body(m, i):
        s = jnp.array([jnp.where(i < setup.n_steps - 1, 1.0, 0.0), 1.0, 0.0, 0.0, 0.0, 0.0])
        return metrics.update(setup, m, True, m.n == 0, BoomParams(), i * setup.dt, z, jnp.zeros(6), s), None

    met, _ = jax.lax.scan(body, metrics.init(jnp.float64), jnp.arange(setup.n_steps))
    t_reach = metric_arrays(met, setup.dt)["t_reach"]
    np.testing.assert_allclose(t_reach[[0, 2]], [(setup.n_steps - 1) * setup.dt, 0.0], rtol=1e-12)
    assert np.isinf(t_reach[1])


@pytest.mark.parametrize("n_steps, verdict", [(2000, True), (1999, False)])
def test_growth_fit_needs_a_run_of_twice_the_window(n_steps, verdict):
    # residual_window 1 s: a 2 s run is fitted over its last second, a shorter one gets no verdict (nan)
    setup = SimSetup(dt=1e-3, n_steps=n_steps, save_every=0, residual_window=1.0)
    sol = simulate(setup, make_scenario())
    assert np.isfinite(metric_arrays(sol.metrics, setup.dt)["growth_rate_q"]) == verdict


def test_float32_metrics_stay_float32():
    setup = SimSetup(dt=1e-3, n_steps=50, save_every=0)
    sol = simulate(setup, make_scenario(dtype=jnp.float32))
    assert all(getattr(sol.metrics, k).dtype == jnp.float32 for k in ("sum_hp2", "t_reach", "max_q_end", "hp"))


@pytest.mark.parametrize("freq", [0.0, 0.5, 2.0])
def test_hf_fraction_of_a_smooth_signal_is_about_zero(freq):
    """A constant or slow sinusoid (no content above the 20 Hz cutoff) gives ~0, as the filter's |H|^2 says:
    the chattering index of a smooth control is not inflated by leakage (no FFT window is involved)."""
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    setup = SimSetup(dt=1e-3, n_steps=4000, chatter_cutoff=20.0)
    ts = jnp.arange(setup.n_steps) * setup.dt
    z = jnp.array([2 * jnp.pi / 3, 0.0, 0, 0, 0, 0])

    def body(m, t):
        u = (5.0 + 2.0 * jnp.cos(2 * jnp.pi * freq * t) + 0.1 * t) * jnp.ones(6)
        return metrics.update(setup, m, True, m.n == 0, BoomParams(), t, z, u, jnp.zeros(6)), None

    met, _ = jax.lax.scan(body, metrics.init(jnp.float64), ts)
    frac = np.asarray(metric_arrays(met, setup.dt)["hf_frac_u"])
    (b0, b1, b2), (a1, a2) = highpass_coefficients(setup.chatter_cutoff, setup.dt)
    _, h = scipy.signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[max(freq, 0.25)], fs=1.0 / setup.dt)
    assert np.all(frac < max(10 * abs(h[0]) ** 2, 1e-6)) and np.all(frac < 1e-3), frac


def _growth_of(sigma, dtype, t_final=3.0):
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams, as_dtype

    setup = SimSetup(dt=1e-3, n_steps=int(round(t_final / 1e-3)), residual_window=1.0)
    ts = jnp.arange(setup.n_steps, dtype=dtype) * jnp.asarray(setup.dt, dtype)
    p = as_dtype(BoomParams(), dtype)

    def body(m, t):
        q = 1e-3 * jnp.exp(sigma * (t - 1.0)) * jnp.array([jnp.cos(40 * t), jnp.sin(40 * t), 0.0, 0.0], dtype)
        z = jnp.concatenate([jnp.array([2.0, 0.5], dtype), q])
        return metrics.update(setup, m, True, m.n == 0, p, t, z, jnp.zeros(6, dtype), jnp.zeros(6, dtype)), None

    met, _ = jax.lax.scan(body, metrics.init(dtype), ts)
    return float(metric_arrays(met, setup.dt)["growth_rate_q"])


def test_growth_rate_in_float32_late_in_a_long_run():
    # the fit is centred on the end of the run, so its sums stay small in float32 even 20 s in: measured error
    # 1.6e-5 at sigma = 0.05 and 3.5e-7 at 0.5 (a fit against t + t_end instead misses 0.5 by 2.6e-3)
    for sigma in (0.05, 0.5):
        g32, g64 = _growth_of(sigma, jnp.float32, 20.0), _growth_of(sigma, jnp.float64, 20.0)
        assert abs(g64 - sigma) < 1e-6 and abs(g32 - sigma) < 2e-4, (g32, g64)


@pytest.mark.parametrize("sigma", [-0.8, 0.0, 0.3, 1.2])
def test_growth_rate_of_an_exponential_deflection(sigma):
    """|q| = q0 exp(sigma t) (times an oscillation that does not change |q|): growth_rate_q = sigma over the last
    residual_window only, and a sample is growing exactly when sigma exceeds the threshold."""
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams
    from afsmc_jax.core.solution import GROWTH_THRESHOLD, STATUS_OK, is_growing

    setup = SimSetup(dt=1e-3, n_steps=3000, residual_window=1.0)
    ts = jnp.arange(setup.n_steps) * setup.dt

    def body(m, t):
        # the growth changes at t = 1 s: only the last second (t >= 2 s) may count
        rate = jnp.where(t < 1.0, -5.0, sigma)
        mag = 1e-3 * jnp.exp(rate * (t - 1.0))
        q = mag * jnp.array([jnp.cos(40 * t), jnp.sin(40 * t), 0.0, 0.0])
        z = jnp.concatenate([jnp.array([2.0, 0.5]), q])
        return metrics.update(setup, m, True, m.n == 0, BoomParams(), t, z, jnp.zeros(6), jnp.zeros(6)), None

    met, _ = jax.lax.scan(body, metrics.init(jnp.float64), ts)
    g = float(metric_arrays(met, setup.dt)["growth_rate_q"])
    np.testing.assert_allclose(g, sigma, atol=1e-6)
    assert bool(is_growing(STATUS_OK, g)) == (sigma > GROWTH_THRESHOLD)
    assert not bool(is_growing(1, g))  # a failed sample is failed, not growing
    # the amplitude floor: the same growth of a deflection below a micrometre is no verdict of instability
    q_end = metric_arrays(met, setup.dt)["max_q_end"]
    assert bool(is_growing(STATUS_OK, g, q_end)) == (sigma > GROWTH_THRESHOLD and float(np.max(q_end)) > 1e-6)
    assert not bool(is_growing(STATUS_OK, g, np.full(4, 1e-9)))


def _reduce(u_of_t, n_steps=4000, dt=1e-3):
    """The metrics of a synthetic u(t) (the same on every axis), reduced by metrics.update as the loop does."""
    import jax

    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    setup = SimSetup(dt=dt, n_steps=n_steps, chatter_cutoff=20.0)
    z = jnp.array([2 * jnp.pi / 3, 0.0, 0, 0, 0, 0])

    def body(m, x):
        t, u = x
        return metrics.update(setup, m, True, m.n == 0, BoomParams(), t, z, u * jnp.ones(6), jnp.zeros(6)), None

    ts = jnp.arange(n_steps) * dt
    met, _ = jax.lax.scan(body, metrics.init(jnp.float64), (ts, u_of_t(ts)))
    arr = metric_arrays(met, dt)
    return float(arr["rev_rate_u"][0]), float(arr["hf_frac_u"][0])


@pytest.mark.parametrize("freq", [5.0, 50.0])
def test_both_chattering_measures_of_a_sinusoid_below_and_above_the_cutoff(freq):
    # 2 turning points per period, whatever the cutoff; the high-pass fraction sees the cutoff (20 Hz)
    rate, frac = _reduce(lambda t: 1.0e4 + 300.0 * jnp.sin(2 * jnp.pi * freq * t + 0.3))
    assert rate == pytest.approx(2 * freq, abs=1 / 4.0)  # one turning point more or less in the 4 s window
    assert (frac < 0.02) if freq < 20 else (frac > 0.9)


def test_both_chattering_measures_of_a_square_wave():
    f = 10.0  # a 10 Hz square wave: two jumps per period, each reversing the last; its odd harmonics pass 20 Hz
    rate, frac = _reduce(lambda t: 500.0 * jnp.sign(jnp.sin(2 * jnp.pi * f * t + 0.1)))
    assert rate == pytest.approx(2 * f, abs=1 / 4.0)
    assert 0.05 < frac < 0.5


def test_both_chattering_measures_of_white_noise():
    rng = np.random.default_rng(0)
    noise = jnp.asarray(rng.normal(size=4000))
    rate, frac = _reduce(lambda t: 2.0e3 + 10.0 * noise)
    # the increments of white noise change sign with probability 1/2 + arcsin(1/2) / pi = 2/3
    n = 3998  # increment pairs
    assert rate * 1e-3 == pytest.approx(2 / 3, abs=4 * np.sqrt(2 / 9 / n))
    assert frac > 0.9  # all but 20/500 of a flat spectrum lies above the cutoff


def test_a_smooth_control_with_rounding_noise_has_no_reversals():
    # a ramp carrying noise of 1e-12 of it (far below the band of 1e-6 of the peak) never turns
    rng = np.random.default_rng(1)
    jitter = jnp.asarray(rng.normal(size=4000))
    rate, _ = _reduce(lambda t: 7.0e4 * (1.0 + 0.01 * t) * (1.0 + 1e-12 * jitter))
    assert rate == 0.0


def test_hf_fraction_of_a_control_held_at_its_limit_is_zero():
    # u at a limit of 3e5 but for a step of one ulp: its power about the mean is rounding, not a signal, so its
    # fraction above the cutoff is 0 (a ratio of roundings, up to 1e291, before)
    rate, frac = _reduce(lambda t: 3.0e5 + 3.0e5 * 2.0**-52 * (t > 0.002))
    assert frac == 0.0 and rate == 0.0
