"""The ablations and controls of ``experiments/ablations.py`` (the fuzzy term's share, chattering under noise and
sampling, the torque limit, several seeds): what its runs and its report share.

* this module -- the torque limits, the controllers' names, the terms of the control law, and the intervals of
  every statistic (their level, the bootstrap's resamples, :func:`median_ci`, :func:`bootstrap_ci`);
* :mod:`~afsmc_jax.studies.ablations.batch` -- scenarios with leaves replaced, stacked into a batch;
* :mod:`~afsmc_jax.studies.ablations.report` -- REPORT.md from results.json alone, and the figure.
"""

from __future__ import annotations

import numpy as np

LIMITS = (float("inf"), 1e6, 3e5, 1e5, 6e4)  # |u2| <= L, |u1| <= 2 L of the torque-limit study [N m]
NAMES = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (boundary layer)", "fsmc": "fixed fuzzy SMC"}
TERMS = ("D_hat zddot_r", "C_hat zdot_r", "B_hat", "-A s", "-k")  # u = their sum (the noise's paths)
N_BOOT, LEVEL = 2000, 0.95  # the bootstrap's resamples and the level of every interval of the report


def median_ci(x: np.ndarray, q: float = 0.5, level: float = LEVEL) -> tuple[float, float, float]:
    """The q-quantile of x with a distribution-free order-statistic interval (binomial, normal approximation)."""
    x = np.sort(np.asarray(x, np.float64))
    n = x.size
    z = 1.959963984540054 if level == 0.95 else float(__import__("scipy.stats").stats.norm.ppf(0.5 + level / 2))
    half = z * np.sqrt(n * q * (1 - q))
    lo = int(np.clip(np.floor(n * q - half), 0, n - 1))
    hi = int(np.clip(np.ceil(n * q + half) - 1, 0, n - 1))
    return float(np.quantile(x, q)), float(x[lo]), float(x[hi])


def bootstrap_ci(x, stat, n_boot: int = N_BOOT, seed: int = 0) -> tuple[float, float, float]:
    """``stat(x)`` with the percentile interval at :data:`LEVEL` of ``n_boot`` seeded bootstrap resamples."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x, np.float64)
    idx = rng.integers(0, x.size, (n_boot, x.size))
    bs = stat(x[idx], axis=1)
    tail = (1 - LEVEL) / 2
    return float(stat(x)), float(np.quantile(bs, tail)), float(np.quantile(bs, 1 - tail))
