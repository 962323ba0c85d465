"""The sweep's verdicts (docs/sweep.md, "Failed, growing, stable") on synthetic trajectories whose verdict is known
by construction, fed through the in-scan metrics (core/metrics.update, the loop's own reductions) and the verdict
functions the sweep applies (core/solution.is_growing, is_unsettled). Independent of the plant: the deflections and
the sliding variable are written down as functions of t.

What the docs say, and what each case checks:

* growing: log |q|^2 is fitted over the **last** sim.residual_window of the run; faster than GROWTH_THRESHOLD =
  0.25 1/s is growing, but only where the peak |q| over that same window exceeds GROWTH_Q_FLOOR = 1e-6 m;
* unsettled: |s_i| outside sim.reach_tol within the last residual_window; a reaching phase over before it is fine.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import metrics
from afsmc_jax.core.batch import to_batch_first
from afsmc_jax.core.params import BoomParams
from afsmc_jax.core.reference import paper_reference
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.core.solution import GROWTH_Q_FLOOR, GROWTH_THRESHOLD, is_growing, is_unsettled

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
    status = np.zeros(len(cols["growth_rate_q"]), int)
    q_end = np.max([cols[f"max_q_end_q{j}"] for j in ("11", "12", "21", "22")], axis=0)
    growing = is_growing(status, cols["growth_rate_q"], q_end)
    t_reach = np.stack([cols[k] for k in cols if k.startswith("t_reach_")], axis=-1)
    return growing, is_unsettled(status, t_reach, T_END, WIN) & ~growing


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
    growing, unsettled = _verdicts(cols)
    assert growing.tolist() == [True, True, True, True, False, False]
    assert not unsettled.any()


def test_the_growth_is_fitted_over_the_last_window_only():
    """Growing early and decaying over the last window: not growing; decaying until the last window, then growing:
    growing (a fit over the whole run would give the opposite)."""

    def amp(t):
        early = jnp.where(
            t < T_END - WIN, 1e-4 * jnp.exp(1.0 * (t - (T_END - WIN))), 1e-4 * jnp.exp(-1.0 * (t - (T_END - WIN)))
        )
        late = jnp.where(
            t < T_END - WIN,
            1e-2 * jnp.exp(-1.0 * t),
            1e-2 * jnp.exp(-(T_END - WIN)) * jnp.exp(1.0 * (t - (T_END - WIN))),
        )
        return jnp.stack([early, late])

    cols = _run(_mode(2, amp), lambda t: jnp.zeros((6, 2)))
    np.testing.assert_allclose(cols["growth_rate_q"], [-1.0, 1.0], atol=0.02)
    assert _verdicts(cols)[0].tolist() == [False, True]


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
