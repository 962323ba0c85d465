"""Every distribution of a sweep (docs/sweep.md, studies/sampling) against its analytic law from scipy.stats, an
independent implementation: a Kolmogorov-Smirnov test at a fixed seed, and the support at its edges.

Threshold: each KS test at a fixed seed must give p > 1e-3 (a correct sampler fails one such test in a thousand
seeds; the seeds are fixed, so the outcome is deterministic). Measured against wrong laws at this n: truncation by
clipping a normal onto [low, high] in place of conditioning gives p = 2e-221; a log-normal's sigma 10 % off, or its
median 2 % off, gives p = 7e-4 and 4e-4. No simulation: these are fast."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from afsmc_jax.studies import sampling

N = 4000
P_MIN = 1e-3


def draw(dist: dict, target: str, n: int = N, **sweep) -> np.ndarray:
    spec = sampling.parse_sweep(
        {"sim": {"t_final": 0.1}, "sweep": {"n": n, "seed": 3, **sweep}, "sample": {target: dist}}
    )
    return sampling.draw(spec, np.arange(spec.n))[target]


def _truncnorm(mean, sigma, low=-np.inf, high=np.inf):
    return stats.truncnorm((low - mean) / sigma, (high - mean) / sigma, loc=mean, scale=sigma)


CASES = [
    ("uniform", {"dist": "uniform", "low": 50.0, "high": 150.0}, "gains.lam", stats.uniform(50.0, 100.0)),
    ("log-uniform", {"dist": "log-uniform", "low": 1e4, "high": 1e6}, "gains.A", stats.loguniform(1e4, 1e6)),
    ("normal", {"dist": "normal", "mean": 0.3, "sigma": 0.05}, "initial.z0[1]", stats.norm(0.3, 0.05)),
    (
        "normal truncated above only",
        {"dist": "normal", "mean": 0.3, "sigma": 0.05, "high": 0.32},
        "initial.z0[1]",
        _truncnorm(0.3, 0.05, high=0.32),
    ),
    ("log-normal", {"dist": "log-normal", "median": 150.0, "sigma": 0.2}, "plant.m", stats.lognorm(0.2, scale=150.0)),
    (
        "normal truncated both sides",
        {"dist": "normal", "mean": 100.0, "sigma": 30.0, "low": 80.0, "high": 200.0},
        "gains.lam",
        _truncnorm(100.0, 30.0, 80.0, 200.0),
    ),
    (
        "normal truncated below",
        {"dist": "normal", "mean": 0.9, "sigma": 0.2, "low": 0.8},
        "estimate.a_B",
        _truncnorm(0.9, 0.2, low=0.8),
    ),
    (
        "normal truncated to its lower tail",
        {"dist": "normal", "mean": 0.9, "sigma": 0.1, "low": 0.3, "high": 0.75},
        "estimate.a_B",
        _truncnorm(0.9, 0.1, 0.3, 0.75),
    ),
]


@pytest.mark.parametrize(("name", "dist", "target", "law"), CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("design", ["random", "lhs"])
def test_the_samples_follow_the_documented_law(name, dist, target, law, design):
    x = draw(dist, target, design=design)
    p = stats.kstest(x, law.cdf).pvalue
    assert p > P_MIN, (name, design, p)
    lo, hi = law.support()
    assert np.all(x >= lo) and np.all(x <= hi)


def test_truncated_log_normal_is_the_log_normal_conditioned_on_its_range():
    x = draw({"dist": "log-normal", "median": 150.0, "sigma": 0.3, "low": 120.0, "high": 260.0}, "plant.m")
    lx = np.log(x)
    law = _truncnorm(math.log(150.0), 0.3, math.log(120.0), math.log(260.0))
    assert stats.kstest(lx, law.cdf).pvalue > P_MIN
    assert x.min() >= 120.0 and x.max() <= 260.0
    # the edges carry no mass of their own (truncation by the inverse CDF, not by clipping onto the bounds)
    assert np.mean(x == 120.0) == 0.0 and np.mean(x == 260.0) == 0.0


def test_a_truncated_normal_puts_its_documented_fraction_near_each_edge():
    """P(X < low + eps) of the conditioned law, from scipy, against the samples: a clipped normal would pile
    P(N < low) = 16 % on the bound itself."""
    x = draw({"dist": "normal", "mean": 1.0, "sigma": 0.1, "low": 0.9, "high": 1.2}, "estimate.a_D")
    law = _truncnorm(1.0, 0.1, 0.9, 1.2)
    for edge in (0.905, 1.19):
        p = law.cdf(edge)
        got = np.mean(x < edge)
        assert abs(got - p) <= 4 * math.sqrt(p * (1 - p) / N), (edge, got, p)


def test_choice_frequencies_by_a_chi_square_test():
    x = draw({"dist": "choice", "values": [1.0, 2.0, 3.0], "weights": [1.0, 1.0, 2.0]}, "gains.lam")
    counts = np.array([np.sum(x == v) for v in (1.0, 2.0, 3.0)])
    assert counts.sum() == N
    assert stats.chisquare(counts, N * np.array([0.25, 0.25, 0.5])).pvalue > P_MIN


def test_a_log_grid_is_geometric_and_a_linear_grid_arithmetic():
    lin = np.unique(draw({"dist": "grid", "low": 0.5, "high": 1.0, "num": 6}, "estimate.a_B", n=12))
    assert np.allclose(lin, np.linspace(0.5, 1.0, 6), rtol=0, atol=1e-15)
    geo = np.unique(draw({"dist": "grid", "low": 1e4, "high": 1e6, "num": 5, "log": True}, "gains.A", n=10))
    assert np.allclose(geo, np.geomspace(1e4, 1e6, 5), rtol=1e-14)


def test_two_factors_are_independent():
    spec = sampling.parse_sweep(
        {
            "sim": {"t_final": 0.1},
            "sweep": {"n": N, "seed": 5},
            "sample": {
                "estimate.a_D": {"dist": "uniform", "low": 0.7, "high": 1.1},
                "estimate.a_B": {"dist": "uniform", "low": 0.4, "high": 1.0},
            },
        }
    )
    v = sampling.draw(spec, np.arange(N))
    r = stats.spearmanr(v["estimate.a_D"], v["estimate.a_B"])
    assert r.pvalue > P_MIN, r
