"""The metrics of a run: reduced inside the scan (:func:`init`, :func:`update`), then named (:func:`metric_arrays`,
:func:`metric_columns`, :func:`summarize`). The one place a metric is defined.

In the scan the reductions act on one sample or a batch on the trailing axes; afterwards every function works on
one sample or, elementwise, on a batch (leading axes of the Metrics leaves). Units: errors in rad / m, u in
N m / N, total variation of u per second of reduced time.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import model
from afsmc_jax.core.filters import highpass_coefficients
from afsmc_jax.core.nmode import coords
from afsmc_jax.core.params import BoomParams
from afsmc_jax.core.reference import reference_of
from afsmc_jax.core.solution import STATUS_NAMES, Metrics, Solution

COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")  # the paper's 2 modes per beam: coords(2)
# |q|^2 below this [m^2] counts as this in the growth fit (log of an exact zero; 1e-30 m^2 is far below any deflection
# of interest and representable in float32)
_LOG_FLOOR = 1e-30
# The second chattering measure, on another principle than the high-pass power fraction: the rate of turning points
# of u [1/s], counted by a Schmitt trigger whose band is this fraction of the peak |u| so far on that axis. A turning
# point counts once u has come back from its extreme by more than the band, so rounding noise on a smooth u (1e-16 of
# it) never counts, and any oscillation above a millionth of the peak does: a sinusoid of frequency f gives 2 f, a
# square wave 2 f, white noise 2/3 per step (the increments of white noise change sign with probability 2/3).
REVERSAL_BAND = 1e-6


def init(dtype, batch=(), modes: int = 2, ctrl_modes: int | None = None) -> Metrics:
    """Zero reductions of one sample, or of a batch on the trailing axes ``batch``: a plant of ``modes`` modes per
    beam (2 + 2 modes coordinates), a controller of ``ctrl_modes`` (its sliding variable; default: the plant's)."""
    N = 2 + 2 * modes
    z6 = jnp.zeros((N, *batch), dtype)
    zq = jnp.zeros((2 * modes, *batch), dtype)
    zs = jnp.zeros((2 + 2 * (modes if ctrl_modes is None else ctrl_modes), *batch), dtype)
    return Metrics(
        n=jnp.zeros(batch, dtype),
        sum_e2=z6,
        sum_ae=z6,
        sum_tae=z6,
        max_e=z6,
        sum_pe2=jnp.zeros((2, *batch), dtype),
        max_pe=jnp.zeros((2, *batch), dtype),
        max_pe_norm=jnp.zeros(batch, dtype),
        sum_u2=z6,
        max_u=z6,
        tv_u=z6,
        u_prev=z6,
        max_q=zq,
        sum_q2=zq,
        max_q_end=zq,
        hp=jnp.zeros((4, N, *batch), dtype),
        sum_hp2=z6,
        mean_u=z6,
        m2_u=z6,
        t_reach=zs,
        rev_ext=z6,
        rev_dir=z6,
        n_rev=z6,
        fit_n=jnp.zeros(batch, dtype),
        fit_t=jnp.zeros(batch, dtype),
        fit_tt=jnp.zeros(batch, dtype),
        fit_y=jnp.zeros(batch, dtype),
        fit_ty=jnp.zeros(batch, dtype),
        ms_n=jnp.zeros(batch, dtype),
        ms_t=jnp.zeros(batch, dtype),
        ms_prev=jnp.zeros(batch, dtype),
        ms_last=jnp.zeros(batch, dtype),
        n_steady=jnp.zeros(batch, dtype),
        sum_e2_steady=z6,
        sum_pe2_steady=jnp.zeros((2, *batch), dtype),
        n_late=jnp.zeros(batch, dtype),
        sum_e2_late=jnp.zeros((2, *batch), dtype),
    )


@jax.named_scope("metrics")
def update(setup, m: Metrics, use, first, p: BoomParams, t, z, u, s) -> Metrics:
    """The reductions after one step at time t [s] from state z with applied u and sliding variable s.

    use: the step counts (alive and t >= setup.transient); first: no step has been reduced yet."""
    zd, _, _ = reference_of(setup)(t)
    zd = jnp.concatenate([zd[:2], jnp.zeros((z.shape[0] - 2,), zd.dtype)])  # q_d = 0 in every mode
    zd = zd.reshape(zd.shape + (1,) * (z.ndim - 1))
    e = z - zd
    pe = model.platform_position(p, z) - model.platform_position(p, zd)
    w = jnp.asarray(use).astype(e.dtype)
    n_new = m.n + w
    delta = u - m.mean_u
    mean_u = m.mean_u + w * delta / jnp.maximum(n_new, 1.0)
    du = jnp.where(first, 0.0, jnp.abs(u - m.u_prev))
    mx = lambda old, new: jnp.where(use, jnp.maximum(old, new), old)  # noqa: E731
    t_end = setup.n_steps * setup.dt
    # High-pass of u (direct form I). At the first reduced step the memory is set as if u had been constant
    # before, so the start of the window is not counted as a jump.
    (b0, b1, b2), (a1, a2) = highpass_coefficients(setup.chatter_cutoff, setup.dt)
    x1 = jnp.where(first, u, m.hp[0])
    x2 = jnp.where(first, u, m.hp[1])
    y1 = jnp.where(first, 0.0, m.hp[2])
    y2 = jnp.where(first, 0.0, m.hp[3])
    y = b0 * u + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
    # Growth test: log |q|^2 over the last residual_window, fitted by least squares against t - t_end (centred, so
    # the sums stay small in float32); a positive slope is a deflection that still grows (docs/sweep.md). Beside the
    # fit, the mean square of |q| over that window and over the window before it: their log-ratio is a second estimate
    # of the rate, far less noisy on a stationary random deflection (sensor noise), whose envelope wanders on the
    # fit's time scale. Only a run at least twice the window, whose last window lies after the transient, gets a fit:
    # a shorter one would fit its own start, where |q| rises from rest (a static choice, so the fit is empty and the
    # verdict nan otherwise).
    win = setup.residual_window
    fits = t_end >= 2 * win and t_end - win >= setup.transient
    sums = ((m.fit_n, m.fit_t, m.fit_tt, m.fit_y, m.fit_ty), (m.ms_n, m.ms_t, m.ms_prev, m.ms_last))

    def _step_q2():
        """(1 where the step counts, |q|^2 floored) of this step: the terms both windows add."""
        return jnp.asarray(use).astype(e.dtype), jnp.sum(z[2:] ** 2, axis=0) + jnp.asarray(_LOG_FLOOR, e.dtype)

    def add_last(sums):
        (fn, ft, ftt, fy, fty), (mn, mt, mp, ml) = sums
        late, q2 = _step_q2()
        tau = t - t_end
        logq2 = jnp.log(q2)
        fit = (fn + late, ft + late * tau, ftt + late * tau**2, fy + late * logq2, fty + late * tau * logq2)
        return fit, (mn, mt, mp, ml + late * q2)

    def add_prev(sums):
        (mn, mt, mp, ml) = sums[1]
        late, q2 = _step_q2()
        return sums[0], (mn + late, mt + late * (t - t_end), mp + late * q2, ml)

    if fits:
        # t is common to the batch: a real branch, so the log is taken only on the windows' steps
        phase = jnp.where(t >= t_end - win, 2, jnp.where(t >= t_end - 2 * win, 1, 0))
        sums = jax.lax.switch(phase, (lambda x: x, add_prev, add_last), sums)
    fit_sums, ms_sums = sums
    rev = _reversals(m, u, first)
    steady = (m.n_steady, m.sum_e2_steady, m.sum_pe2_steady)
    if setup.steady_start > 0:  # static: the paper's loop carries the zeros through unchanged
        ws = w * (t >= setup.steady_start).astype(e.dtype)
        steady = (m.n_steady + ws, m.sum_e2_steady + ws * e**2, m.sum_pe2_steady + ws * pe**2)
    # the second half of the metric window (static start): the drift of the tracking error between the halves
    wl = w * (t >= 0.5 * (setup.transient + t_end)).astype(e.dtype)
    return Metrics(
        n=n_new,
        sum_e2=m.sum_e2 + w * e**2,
        sum_ae=m.sum_ae + w * jnp.abs(e),
        sum_tae=m.sum_tae + w * t * jnp.abs(e),
        max_e=mx(m.max_e, jnp.abs(e)),
        sum_pe2=m.sum_pe2 + w * pe**2,
        max_pe=mx(m.max_pe, jnp.abs(pe)),
        max_pe_norm=mx(m.max_pe_norm, jnp.sqrt(jnp.sum(pe**2, axis=0))),
        sum_u2=m.sum_u2 + w * u**2,
        max_u=mx(m.max_u, jnp.abs(u)),
        tv_u=m.tv_u + w * du,
        u_prev=jnp.where(use, u, m.u_prev),
        max_q=mx(m.max_q, jnp.abs(z[2:])),
        sum_q2=m.sum_q2 + w * z[2:] ** 2,
        max_q_end=jnp.where(
            use & (t >= t_end - setup.residual_window), jnp.maximum(m.max_q_end, jnp.abs(z[2:])), m.max_q_end
        ),
        hp=jnp.where(use, jnp.stack([u, x1, y, y1]), m.hp),
        sum_hp2=m.sum_hp2 + w * y**2,
        mean_u=mean_u,
        m2_u=m.m2_u + w * delta * (u - mean_u),
        t_reach=jnp.where(use & (jnp.abs(s) > setup.reach_tol), t + setup.dt, m.t_reach),
        rev_ext=jnp.where(use, rev[0], m.rev_ext),
        rev_dir=jnp.where(use, rev[1], m.rev_dir),
        n_rev=m.n_rev + w * rev[2],
        fit_n=fit_sums[0],
        fit_t=fit_sums[1],
        fit_tt=fit_sums[2],
        fit_y=fit_sums[3],
        fit_ty=fit_sums[4],
        ms_n=ms_sums[0],
        ms_t=ms_sums[1],
        ms_prev=ms_sums[2],
        ms_last=ms_sums[3],
        n_steady=steady[0],
        sum_e2_steady=steady[1],
        sum_pe2_steady=steady[2],
        n_late=m.n_late + wl,
        sum_e2_late=m.sum_e2_late + wl * e[:2] ** 2,
    )


def _reversals(m: Metrics, u, first):
    """(extreme, direction, 1 where a turning point is passed now) of the Schmitt trigger on u (REVERSAL_BAND)."""
    band = REVERSAL_BAND * jnp.maximum(m.max_u, jnp.abs(u))
    ext = jnp.where(first, u, m.rev_ext)
    d = jnp.where(first, 0.0, m.rev_dir)
    up, down = u - ext > band, ext - u > band
    turn = ((d > 0) & down) | ((d < 0) & up)
    new_dir = jnp.where((d >= 0) & down, -1.0, jnp.where((d <= 0) & up, 1.0, d))
    moved = new_dir != d
    ext = jnp.where(moved, u, jnp.where(d > 0, jnp.maximum(ext, u), jnp.where(d < 0, jnp.minimum(ext, u), ext)))
    return ext, new_dir, turn.astype(u.dtype)


def metric_arrays(met: Metrics, dt: float, transient: float = 0.0) -> dict[str, np.ndarray]:
    """Named metric arrays; per-coordinate ones get a trailing axis of 6 (or 4 for the deflections).

    dt, transient [s]: those of the SimSetup. A sample whose |s_i| still exceeded reach_tol at its last reduced
    step (the end of the run, or its failure) gets t_reach = inf: it never reached the layer for good.
    """
    n = np.maximum(np.asarray(met.n), 1.0)
    dur = n * dt
    first_step = math.ceil(transient / dt - 1e-9)
    t_end = (first_step + np.asarray(met.n)) * dt  # end of the last reduced step
    return {
        "rms_e": np.sqrt(np.asarray(met.sum_e2) / n[..., None]),
        # the integral criteria over the reduced window (rectangle rule at the step starts): ISE [rad^2 s | m^2 s],
        # IAE [rad s | m s], ITAE [rad s^2 | m s^2] (t from the start of the run)
        "ise": np.asarray(met.sum_e2) * dt,
        "iae": np.asarray(met.sum_ae) * dt,
        "itae": np.asarray(met.sum_tae) * dt,
        "max_e": np.asarray(met.max_e),
        "rms_platform_x": np.sqrt(np.asarray(met.sum_pe2)[..., 0] / n),
        "rms_platform_y": np.sqrt(np.asarray(met.sum_pe2)[..., 1] / n),
        "max_platform_x": np.asarray(met.max_pe)[..., 0],
        "max_platform_y": np.asarray(met.max_pe)[..., 1],
        "max_platform_norm": np.asarray(met.max_pe_norm),
        "rms_platform_norm": np.sqrt(np.sum(np.asarray(met.sum_pe2), axis=-1) / n),
        "rms_u": np.sqrt(np.asarray(met.sum_u2) / n[..., None]),
        "max_u": np.asarray(met.max_u),
        "tv_u_per_s": np.asarray(met.tv_u) / dur[..., None],
        "max_q": np.asarray(met.max_q),
        "rms_q": np.sqrt(np.asarray(met.sum_q2) / n[..., None]),
        "max_q_end": np.asarray(met.max_q_end),
        # fraction of the power of u - mean(u) above SimSetup.chatter_cutoff (as a periodogram of u - mean(u)); 0 where
        # u is constant to its rounding (e.g. held at a torque limit): no power to divide
        "hf_frac_u": _hf_fraction(met, n),
        # turning points of u per second beyond a band of REVERSAL_BAND of its peak (the second chattering measure)
        "rev_rate_u": np.asarray(met.n_rev) / dur[..., None],
        # t_reach == end of the reduced window: |s| was above reach_tol at the last step -> not reached (inf)
        "t_reach": np.where(np.asarray(met.t_reach) >= t_end[..., None] - 0.5 * dt, np.inf, np.asarray(met.t_reach)),
        # growth rate [1/s] of |q| over the last residual_window: half the fitted slope of log |q|^2 (nan if < 3 steps)
        "growth_rate_q": growth_rate(met),
        # ... and from the mean square of |q| over that window against the window before it (nan if either is empty)
        "growth_rate_ms": growth_rate_ms(met),
        # the RMS error's change from the first to the second half of the window, over the larger, per boom angle
        "drift_e": drift(met),
    }


def _hf_fraction(met: Metrics, n) -> np.ndarray:
    """sum_hp2 / m2_u, and 0 where the power of u about its mean is below the rounding of u (n steps of 64 ulp of its
    peak): a constant u, saturated or converged, would otherwise divide the filter's rounding by zero."""
    m2, hp2, peak = (np.asarray(x, np.float64) for x in (met.m2_u, met.sum_hp2, met.max_u))
    eps = np.finfo(np.asarray(met.m2_u).dtype).eps
    floor = np.asarray(n)[..., None] * (64 * eps * peak) ** 2
    with np.errstate(all="ignore"):
        return np.where(m2 > floor, hp2 / np.maximum(m2, np.finfo(np.float64).tiny), 0.0)


def growth_rate(met: Metrics) -> np.ndarray:
    """Growth rate [1/s] of the deflection norm |q| over the last residual_window of the run: half the least-squares
    slope of log |q|^2 against t (|q|^2 grows as exp(2 sigma t) when |q| does as exp(sigma t)). nan -- no verdict --
    with fewer than 3 steps in the fit, which is empty when the run is too short for the test (:func:`update`)."""
    n, st, stt, sy, sty = (np.asarray(x, np.float64) for x in (met.fit_n, met.fit_t, met.fit_tt, met.fit_y, met.fit_ty))
    with np.errstate(all="ignore"):
        slope = (n * sty - st * sy) / (n * stt - st**2)
    return np.where(n >= 3, 0.5 * slope, np.nan)


def growth_rate_ms(met: Metrics) -> np.ndarray:
    """Growth rate [1/s] of |q| from its mean square over the last residual_window against the window before it: half
    the log-ratio over the distance of the windows' mean times (exp(2 sigma t) has mean squares in that ratio over
    any two windows of equal length). Averaging over whole windows makes it insensitive to the dips of |q| and to a
    stationary envelope's wander that move the fit's trend. nan where a window is empty (too short a run, or the
    earlier window inside the transient)."""
    n0, t0, s0 = (np.asarray(x, np.float64) for x in (met.ms_n, met.ms_t, met.ms_prev))
    n1, t1, s1 = (np.asarray(x, np.float64) for x in (met.fit_n, met.fit_t, met.ms_last))
    with np.errstate(all="ignore"):
        rate = 0.5 * np.log((s1 / n1) / (s0 / n0)) / (t1 / n1 - t0 / n0)
    return np.where((n0 >= 1) & (n1 >= 1), rate, np.nan)


def drift(met: Metrics) -> np.ndarray:
    """(rms_late - rms_early) / max(rms_early, rms_late) of the tracking error of each boom angle, the RMS over the
    first and the second half of the metric window: 0 for a settled (stationary) error, -1 + exp(-r W / 2) for one
    that still decays at rate r over a window of W seconds, positive for one that grows; 0 where the error is exactly
    zero in both halves, nan where a half is empty (a run that failed before the second half, or too short)."""
    n, nl = (np.asarray(x, np.float64) for x in (met.n, met.n_late))
    s, sl = np.asarray(met.sum_e2, np.float64)[..., :2], np.asarray(met.sum_e2_late, np.float64)
    n0, n1 = (n - nl)[..., None], nl[..., None]
    with np.errstate(all="ignore"):
        early = np.sqrt(np.maximum(s - sl, 0.0) / n0)
        late = np.sqrt(sl / n1)
        ref = np.maximum(early, late)
        d = np.where(ref > 0, (late - early) / ref, 0.0)
    return np.where((n0 >= 1) & (n1 >= 1), d, np.nan)


def summarize(sol: Solution, dt: float, transient: float = 0.0) -> dict:
    """JSON-ready metrics of one run: per-coordinate metrics as {coord: value}."""
    arrs = metric_arrays(sol.metrics, dt, transient)
    out: dict = {}
    for key, val in arrs.items():
        val = np.asarray(val)
        if val.ndim == 1:
            out[key] = {c: float(v) for c, v in zip(coord_names(key, val.shape[0]), val, strict=True)}
        else:
            out[key] = float(val)
    z_final = np.asarray(sol.final[0])
    out["residual_q"] = {
        c: float(abs(v)) for c, v in zip(coord_names("max_q", z_final.shape[0] - 2), z_final[2:], strict=True)
    }
    out["status"] = STATUS_NAMES[int(sol.status)]
    t_fail = float(sol.t_fail)
    out["t_fail"] = None if not np.isfinite(t_fail) else t_fail
    return out


PER_MODE = ("max_q", "rms_q", "max_q_end")  # arrays over the 2n deflections; the other arrays are over 2 + 2n axes


def coord_names(key: str, m: int) -> tuple[str, ...]:
    """The names of the m entries of metric ``key``: q11 .. q2n for the per-mode metrics (m = 2n), theta1, theta2,
    q11 .. q2n for the per-axis ones (m = 2 + 2n); n = 2 gives COORDS."""
    if key in PER_MODE:
        return coords(m // 2)[2:]
    return coords((m - 2) // 2)


def metric_columns(met: Metrics, dt: float, transient: float = 0.0) -> dict[str, np.ndarray]:
    """Every array of :func:`metric_arrays` as (B,) columns; trailing axes become suffixes (rms_e_theta2).

    transient: the SimSetup's (``t_reach`` is an absolute time and is inf only if |s| > reach_tol at the end of
    the reduced window, which starts at the transient)."""
    with np.errstate(all="ignore"):
        arrs = metric_arrays(met, dt, transient)
    cols: dict[str, np.ndarray] = {}
    for key, a in arrs.items():
        a = np.asarray(a, np.float64)
        if a.ndim <= 1:
            cols[key] = a.reshape(-1)
            continue
        flat = a.reshape(a.shape[0], -1)
        for j, c in enumerate(coord_names(key, flat.shape[1])):
            cols[f"{key}_{c}"] = flat[:, j]
    return cols
