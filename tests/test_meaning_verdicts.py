"""The sweep's verdicts (docs/sweep.md, "Failed, growing, stable") on synthetic trajectories whose verdict is known
by construction, fed through the in-scan metrics (core/metrics.update, the loop's own reductions) and the verdict
functions the sweep applies (core/solution.is_growing, is_unsettled). Independent of the plant: the deflections and
the sliding variable are written down as functions of t.

What the docs say, and what each case checks:

* growing: log |q|^2 is fitted over the **last** sim.residual_window of the run, and the mean square of |q| over it is
  set against the window before it; growing where both rates exceed GROWTH_THRESHOLD = 0.25 1/s, and only where the
  peak |q| over the last window exceeds GROWTH_Q_FLOOR = 1e-6 m; a stationary random deflection is not growing;
* unsettled: |s_i| outside sim.reach_tol within the last residual_window; a reaching phase over before it is fine;
* settled window: the RMS error of each boom angle changes by at most SETTLE_DRIFT between the halves of the metric
  window, or is below SETTLE_E_FLOOR.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.core import metrics
from afsmc_jax.core.batch import to_batch_first
from afsmc_jax.core.params import BoomParams
from afsmc_jax.core.reference import paper_reference
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.core.solution import (
    GROWTH_Q_FLOOR,
    GROWTH_THRESHOLD,
    SETTLE_DRIFT,
    SETTLE_E_FLOOR,
    column_settled,
    column_verdicts,
    is_growing,
    is_settled,
)

jax.config.update("jax_enable_x64", True)

DT, T_END, WIN = 0.01, 10.0, 1.0
SETUP = SimSetup(dt=DT, n_steps=int(round(T_END / DT)), residual_window=WIN)
P = BoomParams()


def _run(q_of_t, s_of_t):
    """Metrics columns of B synthetic runs: q_of_t(t) -> (4, B) deflections, s_of_t(t) -> (6, B) sliding variable;
    the angles follow the reference exactly, u = 0."""
    B = q_of_t(jnp.asarray(0.0)).shape[1]
    m0 = metrics.init(jnp.float64, batch=(B,))

    def body(carry, i):
        m, first = carry
        t = (i + 1) * DT
        zd = paper_reference(t)[0][:2]
        z = jnp.concatenate([jnp.broadcast_to(zd[:, None], (2, B)), q_of_t(t)])
        use = jnp.ones((B,), bool)
        m = metrics.update(SETUP, m, use, first, P, t, z, jnp.zeros((6, B)), s_of_t(t))
        return (m, jnp.asarray(False)), None

    (m, _), _ = jax.lax.scan(body, (m0, jnp.asarray(True)), jnp.arange(SETUP.n_steps))
    return metrics.metric_columns(to_batch_first(jax.device_get(m)), DT)


def _verdicts(cols):
    """(growing, unsettled): the sweep's own verdicts of its per-sample columns."""
    return column_verdicts(np.zeros(len(cols["growth_rate_q"]), int), cols, T_END, WIN)


def _mode(j: int, amp):
    """(4, B) with one mode j set to amp (B,), the others 0."""
    return lambda t: jnp.zeros((4, amp(t).shape[0])).at[j].set(amp(t))


def test_growth_in_any_one_mode_is_growing_at_its_rate():
    rates = jnp.array([0.5, 0.5, 0.5, 0.5, 0.1, -0.5])
    which = [0, 1, 2, 3, 3, 3]  # each mode of each beam alone; then slower than the threshold, and decaying

    def q(t):
        amp = 1e-4 * jnp.exp(rates * (t - T_END))
        return jnp.zeros((4, 6)).at[jnp.array(which), jnp.arange(6)].set(amp)

    cols = _run(q, lambda t: jnp.zeros((6, 6)))
    np.testing.assert_allclose(cols["growth_rate_q"], np.asarray(rates), atol=1e-6)
    # the mean-square ratio of the last two windows: the rate of an exponential, to the one step by which the last
    # window (which holds its start) is longer than the one before
    np.testing.assert_allclose(cols["growth_rate_ms"], np.asarray(rates), atol=1e-3)
    growing, unsettled = _verdicts(cols)
    assert growing.tolist() == [True, True, True, True, False, False]
    assert not unsettled.any()


def _switching(at: float):
    """Two deflections of mode q21 whose rate switches at t = at: growing at 1 1/s before and decaying after, and
    decaying at 1 1/s before and growing after."""

    def amp(t):
        early = jnp.where(t < at, 1e-4 * jnp.exp(1.0 * (t - at)), 1e-4 * jnp.exp(-1.0 * (t - at)))
        late = jnp.where(t < at, 1e-2 * jnp.exp(-1.0 * t), 1e-2 * jnp.exp(-at) * jnp.exp(1.0 * (t - at)))
        return jnp.stack([early, late])

    return _mode(2, amp)


def test_the_growth_is_fitted_over_the_last_window_only():
    """The fit reads the last window only: a switch at its start gives the rate after it (a fit over the whole run
    would give the opposite). The verdict wants the growth over the last two windows (the mean-square estimate sets
    the last against the one before): a switch two windows before the end is read as growing / not growing, a switch
    at the start of the last window is not growing yet."""
    cols = _run(_switching(T_END - WIN), lambda t: jnp.zeros((6, 2)))
    np.testing.assert_allclose(cols["growth_rate_q"], [-1.0, 1.0], atol=0.02)
    assert _verdicts(cols)[0].tolist() == [False, False]
    cols = _run(_switching(T_END - 2 * WIN), lambda t: jnp.zeros((6, 2)))
    np.testing.assert_allclose(cols["growth_rate_q"], [-1.0, 1.0], atol=0.02)
    np.testing.assert_allclose(cols["growth_rate_ms"], [-1.0, 1.0], atol=0.02)
    assert _verdicts(cols)[0].tolist() == [False, True]


def _narrowband(B: int, f0=20.0, band=5.0, k=40):
    """(t -> (4, B)) stationary Gaussian narrowband deflections, each mode k sinusoids of equal amplitude and random
    phase with frequencies spread over f0 +- band [Hz]: the envelope of |q| wanders on a time scale of about
    1 / band, like the sensor-driven deflections of the controller comparison's loop (experiments/boundary.py: there
    the fit's rate over a 1 s window scatters about twice as much as the mean-square ratio's, as it does here).
    RMS 1e-5 m per mode."""
    rng = np.random.default_rng(0)
    f = jnp.asarray(rng.uniform(f0 - band, f0 + band, (4, k, B)))
    ph = jnp.asarray(rng.uniform(0, 2 * np.pi, (4, k, B)))
    return lambda t: 1e-5 * jnp.sqrt(2.0 / k) * jnp.sum(jnp.cos(2 * np.pi * f * t + ph), axis=1)


def test_a_stationary_random_deflection_is_not_growing_though_its_fitted_trend_may_be():
    """The fit's trend over one window reads the wander of a random envelope as growth in some runs (that is why the
    verdict asks the mean-square ratio too); the verdict calls none of them growing, and the same deflections times
    exp(t) growing (the fit's scatter still misses a few: its power against a rate of four times the threshold)."""
    B = 200
    noise = _narrowband(B)
    cols = _run(noise, lambda t: jnp.zeros((6, B)))
    fit_says = np.asarray(cols["growth_rate_q"]) > GROWTH_THRESHOLD
    assert fit_says.mean() >= 0.05, fit_says.mean()  # the fit alone would flag these
    assert np.abs(np.median(cols["growth_rate_ms"])) < 0.05
    assert not _verdicts(cols)[0].any()
    grow = _run(lambda t: noise(t) * jnp.exp(1.0 * (t - T_END)), lambda t: jnp.zeros((6, B)))
    assert _verdicts(grow)[0].mean() >= 0.95


def test_the_amplitude_floor_is_read_over_the_fit_window():
    """Both grow at 1 1/s over the last window. One stays below the floor there, though it was large early in the
    run (a floor read over the whole run would call it growing); one crosses the floor inside the window."""
    g = GROWTH_THRESHOLD * 4

    def amp(t):
        big_early = jnp.where(t < 2.0, 1e-2, 0.1 * GROWTH_Q_FLOOR * jnp.exp(g * (t - T_END)))
        crossing = 2 * GROWTH_Q_FLOOR * jnp.exp(g * (t - T_END))
        return jnp.stack([big_early, crossing])

    cols = _run(_mode(0, amp), lambda t: jnp.zeros((6, 2)))
    assert cols["max_q_q11"][0] >= 1e-2 and cols["max_q_end_q11"][0] < GROWTH_Q_FLOOR
    np.testing.assert_allclose(cols["growth_rate_q"], [g, g], atol=1e-3)
    assert _verdicts(cols)[0].tolist() == [False, True]


def test_limit_cycle_slow_settling_and_a_settled_loop():
    """s2 = 2 sin(5 t) to the end: a limit cycle (unsettled); s1 outside the band until 9.5 s, inside the last
    window: settling slowly (unsettled); outside until 8.5 s: settled before the window (ok); never outside (ok)."""

    def s(t):
        out = jnp.zeros((6, 4))
        out = out.at[1, 0].set(2.0 * jnp.sin(5.0 * t))
        out = out.at[0, 1].set(jnp.where(t < T_END - 0.5 * WIN, 1.0, 0.0))
        out = out.at[0, 2].set(jnp.where(t < T_END - 1.5 * WIN, 1.0, 0.0))
        return out

    cols = _run(lambda t: jnp.full((4, 4), 1e-7), s)
    growing, unsettled = _verdicts(cols)
    assert not growing.any()
    assert unsettled.tolist() == [True, True, False, False]


def test_the_floor_takes_the_largest_mode_whether_or_not_the_caller_reduced_q_end():
    """is_growing accepts q_end per mode (..., 4) or already reduced over the modes: the same verdicts."""
    rate = np.array([0.5, 0.5, 0.5, 0.1])
    q_end = np.array([[2e-6, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 5e-7], [0.0, 3e-6, 1e-7, 0.0], [1.0, 1.0, 1.0, 1.0]])
    status = np.zeros(4, int)
    per_mode = is_growing(status, rate, q_end)
    assert per_mode.tolist() == is_growing(status, rate, q_end.max(axis=-1)).tolist() == [True, False, True, False]


def _run_angles(e_of_t):
    """Metrics columns of B synthetic runs whose boom angles are off the reference by e_of_t(t) -> (2, B) [rad]; no
    deflection, u = 0, s = 0."""
    B = e_of_t(jnp.asarray(0.0)).shape[1]
    m0 = metrics.init(jnp.float64, batch=(B,))

    def body(carry, i):
        m, first = carry
        t = (i + 1) * DT
        zd = paper_reference(t)[0][:2]
        z = jnp.concatenate([zd[:, None] + e_of_t(t), jnp.zeros((4, B))])
        m = metrics.update(SETUP, m, jnp.ones((B,), bool), first, P, t, z, jnp.zeros((6, B)), jnp.zeros((6, B)))
        return (m, jnp.asarray(False)), None

    (m, _), _ = jax.lax.scan(body, (m0, jnp.asarray(True)), jnp.arange(SETUP.n_steps))
    return metrics.metric_columns(to_batch_first(jax.device_get(m)), DT)


def test_the_settle_test_reads_the_drift_of_the_error_between_the_windows_halves():
    """drift_e = (rms of the second half - rms of the first) / the larger, over the metric window [0, 10 s]: for
    e0 exp(r t) the RMS over a half of H = 5 s is exp(r H) times the other's, so drift = exp(-|r| H) - 1 decaying
    and 1 - exp(-r H) growing; a constant offset with a stationary oscillation on it has none; an error below the
    microradian floor is settled however it decays; settled needs both angles."""
    r = 0.05

    def e(t):
        th2 = jnp.stack(
            [
                1e-3 + 1e-4 * jnp.sin(2 * jnp.pi * 3.3 * t),  # offset + stationary ripple: settled
                1e-3 * jnp.exp(-r * t),  # still decaying: not settled
                1e-4 * jnp.exp(r * t),  # growing: not settled
                1e-7 * jnp.exp(-t),  # negligible: settled
                1e-3 * jnp.sin(2 * jnp.pi * 3.3 * t),  # a stationary oscillation: the drift test passes it
                0.0 * t,  # theta2 exact, theta1 decaying (below): not settled
            ]
        )
        th1 = jnp.zeros(6).at[5].set(1e-3 * jnp.exp(-r * t))
        return jnp.stack([th1, th2])

    cols = _run_angles(e)
    H = 5.0
    d = cols["drift_e_theta2"]
    assert abs(d[0]) < 0.01 and abs(d[4]) < 0.01
    np.testing.assert_allclose(d[1], np.exp(-r * H) - 1, rtol=0.02)
    np.testing.assert_allclose(d[2], 1 - np.exp(-r * H), rtol=0.02)
    assert d[3] < -0.99 and d[5] == 0.0 and cols["drift_e_theta1"][5] == pytest.approx(np.exp(-r * H) - 1, rel=0.02)
    status = np.zeros(6, int)
    assert column_settled(status, cols).tolist() == [True, False, False, True, True, False]
    # a failed run is never settled; a half window with no step (nan drift) is not settled
    assert not column_settled(np.ones(6, int), cols).any()
    assert not is_settled([0], [[np.nan, 0.0]], [[1e-3, 0.0]])[0]
    assert SETTLE_DRIFT == 0.1 and SETTLE_E_FLOOR == 1e-6  # the values docs/sweep.md states
