"""What a worst-case search maximises: a weighted sum of named in-scan metrics, and the cost of a failure.

Per point, from the metrics reduced inside the scan (over t >= ``sim.transient``, before any failure)::

    J = sum_k w_k m_k / S_k     m_k: a metric column of core/metrics.py (max_e_theta2, max_q_q21, tv_u_per_s_theta2,
                                rms_platform_norm, ...); S_k: its scale, by default its value at the nominal
                                point (so J = sum w there, whatever the units)

A point whose run failed (status != 0) costs ``penalty * (1 + (t_final - t_fail) / t_final)`` instead, as in
tuning (:func:`afsmc_jax.studies.objective.failure_cost`): finite, between penalty and 2 penalty, larger the earlier
it failed, constant in the parameters. Failed points rank first among the worst whatever their J.

The metrics are recomputed here in jnp from :class:`~afsmc_jax.core.solution.Metrics` because
:func:`afsmc_jax.core.metrics.metric_arrays` is NumPy; the formulas are the same (tested against it). Only the
columns with a gradient are allowed: ``t_reach_*`` is piecewise constant in the parameters and ``growth_rate_q`` a
stability verdict. A max over time (``max_e_*``, ``max_q_*``, ...) has the gradient of its active step, defined
almost everywhere; ``surrogate = "rms"`` ascends the rms over the same window instead (smooth everywhere, a lower
bound of the max), while the true J is still what is reported.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from afsmc_jax.config.checks import ConfigError, did_you_mean
from afsmc_jax.studies import objective as tuneobj

COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")
PER_AXIS = ("rms_e", "max_e", "rms_u", "max_u", "tv_u_per_s", "hf_frac_u")  # suffix: one of the 6 coordinates
PER_MODE = ("max_q_end", "max_q", "rms_q")  # suffix: q11 .. q22 (max_q_end before max_q: the longer prefix first)
SCALARS = (
    "rms_platform_x",
    "rms_platform_y",
    "max_platform_x",
    "max_platform_y",
    "max_platform_norm",
    "rms_platform_norm",
)
NOT_DIFFERENTIABLE = {
    "t_reach": "is piecewise constant in the parameters (its gradient is zero)",
    "growth_rate_q": "is a stability verdict, not a cost (a failure already counts as the worst outcome)",
}
# surrogate = "rms": the smooth metric ascended in place of a max over time
RMS_OF = {
    "max_e": "rms_e",
    "max_u": "rms_u",
    "max_q": "rms_q",
    "max_platform_x": "rms_platform_x",
    "max_platform_y": "rms_platform_y",
    "max_platform_norm": "rms_platform_norm",
}
SURROGATES = ("none", "rms")


def columns() -> list[str]:
    """Every allowed metric column name."""
    return (
        [f"{a}_{c}" for a in PER_AXIS for c in COORDS]
        + [f"{a}_{c}" for a in PER_MODE for c in COORDS[2:]]
        + list(SCALARS)
    )


def parse_column(key: str, name: str) -> tuple[str, int | None]:
    """(array, index) of a metric column name, e.g. ("max_e", 1) for max_e_theta2; ConfigError naming ``key``."""
    if name in SCALARS:
        return name, None
    for arr in (*PER_AXIS, *PER_MODE):
        if name.startswith(arr + "_"):
            coords = COORDS if arr in PER_AXIS else COORDS[2:]
            c = name[len(arr) + 1 :]
            if c in coords:
                return arr, coords.index(c)
    for bad, why in NOT_DIFFERENTIABLE.items():
        if name.startswith(bad):
            raise ConfigError(key, f"{key}: {name} {why}; choose a metric with a gradient, e.g. max_e_theta2")
    raise ConfigError(
        key,
        f"{key}: unknown metric column {name!r}; allowed: the in-scan metrics of docs/sweep.md with a gradient "
        f"(max_e_<coord>, rms_e_, rms_u_, max_u_, tv_u_per_s_, hf_frac_u_ (coords {', '.join(COORDS)}); "
        f"max_q_, rms_q_, max_q_end_ (q11 .. q22); {', '.join(SCALARS)}){did_you_mean(name, columns())}",
    )


def _sqrt(x):
    # sqrt with a finite gradient at 0 (a coordinate whose error is exactly 0 would otherwise give inf * 0 = nan)
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def metric(met, arr: str, index: int | None, dt: float, use):
    """(B,) the metric ``arr``[index] of batch-last Metrics (leaves (..., B)), as core/metrics.metric_arrays defines
    it. ``use`` (B,) bool: where False (failed, or no step reduced) the sums are swapped for harmless values *before*
    the arithmetic, so the result and its gradient stay finite (the caller discards them)."""
    safe = lambda v: jnp.where(use, v, jnp.ones_like(v))  # noqa: E731
    n = safe(met.n)
    pick = lambda a: a if index is None else a[index]  # noqa: E731
    if arr == "rms_e":
        return _sqrt(safe(pick(met.sum_e2)) / n)
    if arr == "max_e":
        return safe(pick(met.max_e))
    if arr == "rms_u":
        return _sqrt(safe(pick(met.sum_u2)) / n)
    if arr == "max_u":
        return safe(pick(met.max_u))
    if arr == "tv_u_per_s":
        return safe(pick(met.tv_u)) / (n * dt)
    if arr == "hf_frac_u":
        return safe(pick(met.sum_hp2)) / jnp.maximum(safe(pick(met.m2_u)), jnp.finfo(met.m2_u.dtype).tiny)
    if arr == "max_q":
        return safe(pick(met.max_q))
    if arr == "rms_q":
        return _sqrt(safe(pick(met.sum_q2)) / n)
    if arr == "max_q_end":
        return safe(pick(met.max_q_end))
    if arr in ("rms_platform_x", "rms_platform_y"):
        return _sqrt(safe(met.sum_pe2[0 if arr.endswith("x") else 1]) / n)
    if arr in ("max_platform_x", "max_platform_y"):
        return safe(met.max_pe[0 if arr.endswith("x") else 1])
    if arr == "max_platform_norm":
        return safe(met.max_pe_norm)
    if arr == "rms_platform_norm":
        return _sqrt(safe(met.sum_pe2[0] + met.sum_pe2[1]) / n)
    raise AssertionError(arr)  # pragma: no cover - parse_column checked it


@dataclasses.dataclass(frozen=True)
class WorstObjective:
    """The static part of J (hashable). ``terms``: metric column names; ``weights`` > 0 each; ``scales``: S_k
    (filled by :func:`with_scales`; all 1 until then); ``penalty``: the failure cost; ``surrogate``: "none" | "rms"."""

    terms: tuple[str, ...]
    weights: tuple[float, ...]
    scales: tuple[float, ...] | None = None
    penalty: float = 10.0
    surrogate: str = "none"

    def __post_init__(self):
        if len(self.terms) != len(self.weights) or not self.terms:
            raise ValueError("terms and weights must be non-empty and of the same length")
        if self.surrogate not in SURROGATES:
            raise ValueError(f"surrogate must be one of {SURROGATES}, got {self.surrogate!r}")
        for t in self.terms:
            parse_column("objective", t)

    def parsed(self, surrogate: bool) -> list[tuple[str, int | None]]:
        out = []
        for t in self.terms:
            arr, idx = parse_column("objective", t)
            if surrogate and self.surrogate == "rms":
                arr = RMS_OF.get(arr, arr)
            out.append((arr, idx))
        return out


def with_scales(obj: WorstObjective, scales) -> WorstObjective:
    return dataclasses.replace(obj, scales=tuple(float(s) for s in scales))


def evaluate(obj: WorstObjective, sol, dt: float, t_final: float) -> dict:
    """Every point of a batch-last Solution: {"J": the ascended J (the surrogate's, if any), "J_true": the true
    metric's J, "values": (k, B) the true terms, "ok": (B,), "t_fail": (B,) [s]}, each (B,) unless said. A failed
    point's J and J_true are its failure cost."""
    met = sol.metrics
    ok = sol.status == 0
    use = ok & (met.n > 0)
    scales = obj.scales or (1.0,) * len(obj.terms)
    true_vals = jnp.stack([metric(met, a, i, dt, use) for a, i in obj.parsed(surrogate=False)])
    asc_vals = (
        true_vals if obj.surrogate == "none" else jnp.stack([metric(met, a, i, dt, use) for a, i in obj.parsed(True)])
    )
    w = jnp.asarray([wk / sk for wk, sk in zip(obj.weights, scales, strict=True)], true_vals.dtype)
    cost = tuneobj.failure_cost(tuneobj.Objective(penalty=obj.penalty), sol.t_fail, ok, t_final)
    J_true = jnp.where(ok, w @ true_vals, cost)
    J = J_true if obj.surrogate == "none" else jnp.where(ok, w @ asc_vals, cost)
    return {"J": J, "J_true": J_true, "values": true_vals, "ok": ok, "t_fail": sol.t_fail}
