"""What a run returns: the status codes, the in-scan reductions (:class:`Metrics`) and the :class:`Solution`.

Divergence is data: a run carries a status code and the time of its first failure, and a failed sample is
frozen at its last good state (the loop, :mod:`afsmc_jax.core.simulate`). A failed run is then classified by the
step-size limit of the linearised loop (:func:`afsmc_jax.core.stability.classify_failure`) as a numerical
blow-up or a physical instability; :data:`FAILURE_KINDS` names the codes the sweeps store.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_BOUND = 2
STATUS_NAMES = {STATUS_OK: "ok", STATUS_NONFINITE: "non-finite", STATUS_BOUND: "bound exceeded"}

# Failure kinds of a sweep's samples (column failure_kind): 0 none, then the classification of the failure.
FAILURE_KINDS = {0: "", 1: "numerical", 2: "physical", 3: "unclassified"}


# Growth test (beside the |q| bound): a sample that did not fail but whose deflection norm still grows faster than
# this over the last residual_window of the run [1/s] is "unstable (growing)": it is counted apart and kept out of
# every tracking statistic. Chosen from the zoomed sweep across the a_B boundary (experiments/boundary.py): stable
# samples fit below ~0.17 1/s there (a decaying slow mode beside a quasi-static deflection), samples past the
# boundary grow at the linearised rate (0.7 1/s at +5e-5 in a_B).
GROWTH_THRESHOLD = 0.25
# ... and only where the deflection is not negligible: its peak over the fit window exceeds this [m]. A stable loop
# with high modal gains holds quasi-static deflections of ~1e-9 m that follow the slowly moving reference and can
# "grow" at 0.3-0.5 1/s (the robust tuning's held-out samples at a_B < 1, far inside the boundary a_B* = 1.085); a
# micrometre is far above that and far below any deflection of interest (the paper's steady residual is ~3e-7 m).
GROWTH_Q_FLOOR = 1e-6


def is_growing(status, growth_rate, q_end=None, growth_ms=None) -> np.ndarray:
    """True where a run did not fail but its deflections still grow: growth_rate (the fit's, growth_rate_q) >
    GROWTH_THRESHOLD (nan: no); when ``q_end`` (the peak |q| over the fit window, max_q_end: (..., 4) or already
    reduced) is given, a deflection above GROWTH_Q_FLOOR; and when ``growth_ms`` (growth_rate_ms, the mean-square
    estimate) is given, that estimate above the threshold too (nan: no second estimate, the fit decides).

    Two estimates must agree because the fit's trend alone reads a stationary random deflection (sensor noise) as
    growth in some runs: its envelope wanders on the fit's time scale. The mean square over whole windows scatters
    about half as much, and false alarms of both at once are rarer still (experiments/boundary.py measures all three
    on the controller comparison's noisy loop, results/boundary/REPORT.md)."""
    g = np.asarray(growth_rate, np.float64)
    out = (np.asarray(status) == STATUS_OK) & np.isfinite(g) & (g > GROWTH_THRESHOLD)
    if q_end is not None:
        q = np.asarray(q_end, np.float64)
        q = q.max(axis=-1) if q.ndim > g.ndim else q
        out = out & (q > GROWTH_Q_FLOOR)
    if growth_ms is not None:
        gm = np.asarray(growth_ms, np.float64)
        out = out & ~(np.isfinite(gm) & (gm <= GROWTH_THRESHOLD))
    return out


def is_unsettled(status, t_reach, t_end: float, window: float) -> np.ndarray:
    """True where a run did not fail but has not settled: the sliding variable of some axis was outside the band
    |s_i| <= sim.reach_tol within the last ``window`` seconds of the run (``t_reach``, (..., n_axes): the end of the
    last step outside the band, inf if outside at the end; :func:`afsmc_jax.core.metrics.metric_arrays`).

    Bounded is not converged: a limit cycle, a persistent oscillation, or a reaching phase not over by the end all
    keep s out of the band the converged loop stays in (the tracking error of the sliding surface e' + lam e = s
    decays only where s does). Such samples are counted apart, like the growing ones, and kept out of the statistics
    of the samples that converged. The window is sim.residual_window, the growth test's."""
    tr = np.asarray(t_reach, np.float64)
    # inf (outside the band at the end) counts as late; 0 (never outside) never does, however long the window
    late = np.any(tr > max(t_end - window, 0.0), axis=-1)
    return (np.asarray(status) == STATUS_OK) & late


# Settled window: a run counts as settled over its metric window where the RMS tracking error of each boom angle
# changes by at most this fraction between the window's two halves (drift_e_theta*: (late - early) / max(early,
# late)), or is negligible over the window (rms_e_theta* at most SETTLE_E_FLOOR [rad]: a loop that converges to zero
# error keeps halving a microradian, which is settled for every purpose). A window whose error still drifts by more
# gives statistics that depend on where it starts: the robustness studies report the fraction of ok samples that
# meet this, and choose the window so that nearly all do.
SETTLE_DRIFT = 0.1
SETTLE_E_FLOOR = 1e-6


def is_settled(status, drift, rms) -> np.ndarray:
    """True where a run did not fail and its tracking error is settled over the metric window: for every boom angle,
    |drift| <= SETTLE_DRIFT or rms <= SETTLE_E_FLOOR (``drift``, ``rms``: (..., n_angles), the drift_e and rms_e
    of the angles; nan drift -- a half of the window empty -- is not settled)."""
    d, r = np.asarray(drift, np.float64), np.asarray(rms, np.float64)
    with np.errstate(invalid="ignore"):
        each = (np.abs(d) <= SETTLE_DRIFT) | (r <= SETTLE_E_FLOOR)
    return (np.asarray(status) == STATUS_OK) & np.all(each, axis=-1)


def column_settled(status, cols) -> np.ndarray | None:
    """:func:`is_settled` of runs from their per-sample columns (drift_e_theta1/2, rms_e_theta1/2); None where the
    columns are absent (a sweep written before drift_e existed)."""
    keys = ("theta1", "theta2")
    if not all(f"drift_e_{k}" in cols for k in keys):
        return None
    drift = np.stack([np.asarray(cols[f"drift_e_{k}"], np.float64) for k in keys], axis=-1)
    rms = np.stack([np.asarray(cols[f"rms_e_{k}"], np.float64) for k in keys], axis=-1)
    return is_settled(status, drift, rms)


def column_verdicts(status, cols, t_end: float, window: float) -> tuple[np.ndarray, np.ndarray]:
    """(growing, unsettled) of runs from their per-sample columns (``metric_columns``, samples.parquet, a DataFrame):
    the growth test on ``growth_rate_q`` and ``growth_rate_ms`` (where present) with the peak of the ``max_q_end_*``
    columns, and the settle test on the
    ``t_reach_*`` columns, unsettled excluding growing -- the verdicts a sweep counts. No ``t_reach_*`` column: none
    unsettled."""
    status = np.asarray(status)
    q_end = [np.asarray(cols[k], np.float64) for k in cols if k.startswith("max_q_end_")]
    ms = cols["growth_rate_ms"] if "growth_rate_ms" in cols else None
    growing = is_growing(status, cols["growth_rate_q"], np.max(q_end, axis=0) if q_end else None, ms)
    tr = [np.asarray(cols[k], np.float64) for k in cols if k.startswith("t_reach_")]
    if not tr:
        return growing, np.zeros_like(growing)
    return growing, is_unsettled(status, np.stack(tr, axis=-1), t_end, window) & ~growing


def is_successful(status) -> np.ndarray:
    """True where a run (or each sample of a batch) ended without failing."""
    return np.asarray(status) == STATUS_OK


class Metrics(NamedTuple):
    """Reductions over t >= transient of the steps before the first failure (see :mod:`afsmc_jax.core.metrics`).

    Shapes for one sample; a batch adds its axes (trailing inside the loop, leading in the returned Solution).
    """

    n: jax.Array  # () number of steps reduced
    sum_e2: jax.Array  # (6,) sum of squared tracking error
    sum_ae: jax.Array  # (6,) sum of |e| (IAE / dt)
    sum_tae: jax.Array  # (6,) sum of t |e| (ITAE / dt) [s]
    max_e: jax.Array  # (6,) max |e|
    sum_pe2: jax.Array  # (2,) platform position error (x, y), squared
    max_pe: jax.Array  # (2,) max |platform error|
    max_pe_norm: jax.Array  # () max Euclidean platform error [m]
    sum_u2: jax.Array  # (6,)
    max_u: jax.Array  # (6,)
    tv_u: jax.Array  # (6,) total variation of u
    u_prev: jax.Array  # (6,) u of the previous step (for tv_u)
    max_q: jax.Array  # (4,) peak |deflection|
    sum_q2: jax.Array  # (4,) sum of squared deflection
    max_q_end: jax.Array  # (4,) peak |deflection| over the last residual_window
    hp: jax.Array  # (4, 6) high-pass filter memory: u[n-1], u[n-2], y[n-1], y[n-2]
    sum_hp2: jax.Array  # (6,) sum of the squared high-passed u (power above chatter_cutoff)
    mean_u: jax.Array  # (6,) running mean of u (Welford; the variance below has no cancellation in float32)
    m2_u: jax.Array  # (6,) sum of (u - mean)^2: the power of u about its mean, the chattering index's total
    t_reach: jax.Array  # (6,) end of the last step with |s_i| > reach_tol (0 if none)
    # turning points of u beyond a hysteresis band (the second chattering measure, metrics.REVERSAL_BAND):
    rev_ext: jax.Array  # (6,) the extreme of u since the last turning point
    rev_dir: jax.Array  # (6,) +1 rising, -1 falling, 0 before the first swing beyond the band
    n_rev: jax.Array  # (6,) turning points counted
    # least-squares fit of y = log(|q|^2) against tau = t - t_end over the last residual_window (growth test):
    fit_n: jax.Array  # () steps in the fit
    fit_t: jax.Array  # () sum of tau [s]
    fit_tt: jax.Array  # () sum of tau^2 [s^2]
    fit_y: jax.Array  # () sum of y
    fit_ty: jax.Array  # () sum of tau y [s]
    # ... and the mean square of |q| over that window against the window before it (the second estimate of the growth
    # rate, which a stationary random deflection does not fool as the fit's trend can; growth_rate_ms):
    ms_n: jax.Array  # () steps in the window before the last
    ms_t: jax.Array  # () sum of tau over it [s]
    ms_prev: jax.Array  # () sum of |q|^2 over it [m^2]
    ms_last: jax.Array  # () sum of |q|^2 over the last window [m^2]
    # the steady window t >= SimSetup.steady_start (all zero while steady_start = 0): the tuning objective's
    # *_steady terms, and with them (sums - steady sums) its reaching-phase terms
    n_steady: jax.Array  # () steps reduced in the steady window
    sum_e2_steady: jax.Array  # (6,) sum of squared tracking error there
    sum_pe2_steady: jax.Array  # (2,) sum of squared platform error (x, y) there
    # the second half of the metric window, t >= (transient + t_end) / 2: the tracking error's drift between the
    # window's halves (drift_e), the per-sample test of whether the window is settled (is_settled)
    n_late: jax.Array  # () steps reduced there
    sum_e2_late: jax.Array  # (2,) sum of squared tracking error of the boom angles there


class Solution(NamedTuple):
    """One run: the recorded trajectory (None when only metrics were kept), status, final state and metrics."""

    t: jax.Array | None  # (n,)
    z: jax.Array | None  # (n, 6)
    zdot: jax.Array | None  # (n, 6)
    u: jax.Array | None  # (n, 6)
    s: jax.Array | None  # (n, 6)
    k: jax.Array | None  # (n, 6)
    theta_k: jax.Array | None  # (n, 6, 5)
    platform: jax.Array | None  # (n, 2)
    status: jax.Array  # () int32, see STATUS_NAMES
    t_fail: jax.Array  # () time of the first failure [s], inf if none
    final: tuple  # (z, zdot, theta_k) at the end (or frozen at the failure)
    metrics: Metrics
