"""The estimators: SALib's Sobol' and Morris analyses of one output, on plain arrays.

* :func:`sobol_indices`: first-order S1, total-order ST (Saltelli et al. 2010, the estimators SALib uses) and,
  with the cross samples, second-order S2 (Saltelli 2002), from outputs ``y`` in the order of the Saltelli design
  (row by row: A, AB_1 .. AB_d, [BA_1 .. BA_d,] B -- :func:`afsmc_jax.studies.sampling.saltelli_units`).
* :func:`morris_indices`: mu (mean elementary effect), mu* (mean of its absolute value), sigma (its standard
  deviation) from the grid coordinates ``x`` of the trajectories and their outputs.

Intervals: SALib bootstraps the rows of the design (Sobol') or the elementary effects (Morris) ``num_resamples``
times and reports ``z * std`` of the resampled estimates (z = 1.96 for 95 %); the interval is estimate +- that
half-width (a normal approximation of the bootstrap distribution). Here the resampling is seeded, so an analysis
is reproducible; SALib treats seed 0 as "no seed", so the seed is shifted by one before it is passed on.

An output with no variance has no indices (every index is nan, ``constant`` is True): SALib would return zeros,
which would read as "no factor matters" rather than "nothing to apportion".
"""

from __future__ import annotations

import warnings
from statistics import NormalDist

import numpy as np


def _salib():
    try:
        from SALib.analyze import morris, sobol  # deferred: an optional dependency (the sensitivity extra)
    except ImportError:  # pragma: no cover - SALib is in the sensitivity and test extras
        raise ImportError('the sensitivity analysis needs SALib: pip install "afsmc_jax[sensitivity]"') from None
    return sobol, morris


def _problem(d: int) -> dict:
    return {"num_vars": d, "names": [f"x{k}" for k in range(d)], "bounds": [[0.0, 1.0]] * d}


def saltelli_step(d: int, second_order: bool) -> int:
    """Samples per row of the Saltelli design: d + 2, or 2 d + 2 with the cross samples of S2."""
    return 2 * d + 2 if second_order else d + 2


def sobol_indices(
    y,
    d: int,
    *,
    second_order: bool = False,
    num_resamples: int = 1000,
    conf_level: float = 0.95,
    seed: int = 0,
) -> dict[str, np.ndarray | bool]:
    """Sobol' indices of one output. ``y``: (N * step,) in design order, finite. Returns S1, S1_conf, ST, ST_conf
    (each (d,)), S2, S2_conf ((d, d), upper triangle, nan elsewhere) when ``second_order``, and ``constant``.
    ``*_conf`` is the half-width of the bootstrap interval at ``conf_level``."""
    y = np.asarray(y, np.float64).ravel()
    step = saltelli_step(d, second_order)
    if y.size == 0 or y.size % step:
        raise ValueError(f"y has {y.size} values, not a multiple of the {step} samples of a Saltelli row (d = {d})")
    if not np.all(np.isfinite(y)):
        raise ValueError("y must be finite (apply the failure policy first)")
    nan_d = np.full(d, np.nan)
    out: dict = {}
    if np.ptp(y) <= 0.0:
        out.update(S1=nan_d, S1_conf=nan_d, ST=nan_d.copy(), ST_conf=nan_d.copy(), constant=True)
        if second_order:
            out.update(S2=np.full((d, d), np.nan), S2_conf=np.full((d, d), np.nan))
        return out
    sobol, _ = _salib()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "constant values encountered" in a bootstrap resample of a rare indicator
        res = sobol.analyze(
            _problem(d),
            y,
            calc_second_order=second_order,
            num_resamples=num_resamples,
            conf_level=conf_level,
            seed=int(seed) + 1,
        )
    for k in ("S1", "S1_conf", "ST", "ST_conf"):
        out[k] = np.asarray(res[k], np.float64)
    if second_order:
        for k in ("S2", "S2_conf"):
            a = np.asarray(res[k], np.float64)
            out[k] = np.where(np.triu(np.ones((d, d), bool), 1), a, np.nan)
    out["constant"] = False
    return out


def morris_delta(levels: int) -> float:
    """The Morris step Delta = p / (2 (p - 1)) on the unit grid of p levels."""
    return levels / (2.0 * (levels - 1))


def morris_indices(
    x,
    y,
    levels: int,
    *,
    num_resamples: int = 1000,
    conf_level: float = 0.95,
    seed: int = 0,
) -> dict[str, np.ndarray | bool]:
    """Morris statistics of one output. ``x``: (r (d + 1), d) grid coordinates in [0, 1] (consecutive points of a
    trajectory differ in one factor by Delta); ``y``: (r (d + 1),) finite. Returns mu, mu_star, sigma,
    mu_star_conf (each (d,)) and ``constant``; the elementary effects are (y' - y) / Delta, in units of y per step
    Delta of the unit grid (per p / (2 (p - 1)) of a factor's probability range: for a uniform, of its width)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64).ravel()
    n, d = x.shape
    if y.size != n or n == 0 or n % (d + 1):
        raise ValueError(f"x and y must hold whole trajectories of d + 1 = {d + 1} points, got {n} and {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y must be finite (apply the failure policy first)")
    if np.ptp(y) <= 0.0:
        nan_d = np.full(d, np.nan)
        return dict(mu=nan_d, mu_star=nan_d.copy(), sigma=nan_d.copy(), mu_star_conf=nan_d.copy(), constant=True)
    _, morris = _salib()
    res = morris.analyze(
        _problem(d),
        x,
        y,
        num_resamples=num_resamples,
        conf_level=conf_level,
        num_levels=levels,
        seed=int(seed) + 1,
    )
    out = {k: np.asarray(res[k], np.float64) for k in ("mu", "mu_star", "sigma", "mu_star_conf")}
    if n // (d + 1) < 2:
        out["sigma"] = np.full(d, np.nan)  # one trajectory: one effect per factor, no spread
    out["constant"] = False
    return out


def z_value(conf_level: float) -> float:
    """The normal quantile of a two-sided interval at ``conf_level`` (1.96 for 0.95)."""
    if not 0 < conf_level < 1:
        raise ValueError(f"conf_level must be in (0, 1), got {conf_level}")
    return NormalDist().inv_cdf(0.5 + conf_level / 2)
