"""The tuning objective: per-sample cost from the in-scan metrics, a divergence penalty, and a risk aggregate.

Per sample (all from :class:`~afsmc_jax.core.simulate.Metrics`, i.e. over t >= ``sim.transient`` and before any
failure; ``n`` the number of reduced steps, ``dt`` [s])::

    platform   = (sum_pe2_x + sum_pe2_y) / n               mean squared platform position error [m^2]
    angles     = (sum_e2_theta1 + sum_e2_theta2) / n        mean squared angle error [rad^2]
    effort     = 1/6 sum_i (sum_u2_i / n) / S_effort_i      mean squared u, per axis scale [N^2 m^2 | N^2]
    chattering = 1/6 sum_i (tv_u_i / (n dt)) / S_chat_i     total variation of u per second [N m/s | N/s]
    vibration  = sum_j k_j / 2 * sum_q2_j / n               mean strain energy of the 4 modes [J],
                                                            k_j = model.modal_stiffness(plant)

    J = w_platform platform / S_platform + w_angles angles / S_angles + w_effort effort
        + w_chattering chattering + w_vibration vibration / S_vibration
        + w_platform_steady platform_steady / S_platform_steady + w_angles_steady angles_steady / S_angles_steady

Reaching and steady phases, weighted separately: with ``sim.steady_start`` = T_s > 0 the run's window splits at
T_s. ``platform`` and ``angles`` then cover the reaching phase [transient, T_s) alone, and ``platform_steady`` and
``angles_steady`` the steady phase [T_s, t_final) (Metrics.*_steady; the reaching sums are the whole window's minus
the steady window's). Effort, chattering and vibration stay over the whole window. Without the split (T_s = 0)
the steady terms are zero and their weights must be 0.

The scales S are the term's mean over the surviving samples of a calibration batch at the starting gains
(``Scales``; per axis for effort and chattering, whose axes differ by orders of magnitude: N m on the
angles, N on the modes), so each normalised term is 1 at the start and J starts near sum(w).

A sample that diverged (status != 0) costs ``penalty * (1 + (t_final - t_fail) / t_final)`` instead: between
penalty and 2 penalty, larger the earlier it failed. It is constant in the gains (t_fail is piecewise constant),
so the gradient comes from the surviving samples; the penalty makes failures count in the loss, the validation
loss and early stopping. Both branches of the choice are made safe before ``jnp.where`` (metrics of failed
samples replaced by harmless values, t_fail of surviving ones by t_final), because ``where`` passes a zero
cotangent to the unselected branch and 0 * inf = NaN would otherwise leak into the gradient.

Aggregates over the B samples of a batch (losses L_i):

* ``mean``: (1/B) sum L_i;
* ``cvar``: conditional value at risk at confidence ``alpha``, the mean of the worst (1 - alpha) B losses
  (the boundary sample weighted fractionally, so it is exact for any B; alpha = 0 is the mean);
* ``smoothmax``: T log((1/B) sum exp(L_i / T)), between the mean (T -> inf) and the max (T -> 0), with
  temperature T in loss units.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from afsmc_jax.core import dynamics

TERMS = ("platform", "angles", "effort", "chattering", "vibration", "platform_steady", "angles_steady")
STEADY_TERMS = ("platform_steady", "angles_steady")
AGGREGATES = ("mean", "cvar", "smoothmax")


class Scales(NamedTuple):
    """Normalisation of the objective's terms (see module docstring)."""

    platform: jax.Array  # () [m^2]
    angles: jax.Array  # () [rad^2]
    effort: jax.Array  # (6,) [N^2 m^2 (angles), N^2 (modes)]
    chattering: jax.Array  # (6,) [N m/s (angles), N/s (modes)]
    vibration: jax.Array  # () [J]
    platform_steady: jax.Array  # () [m^2]
    angles_steady: jax.Array  # () [rad^2]


def unit_scales(dtype=jnp.float64, n_dof: int = 6) -> Scales:
    """Scales of 1 (effort and chattering per axis of the plant: n_dof = 2 + 2 plant.modes)."""
    one = jnp.ones((), dtype)
    six = jnp.ones(n_dof, dtype)
    return Scales(one, one, six, six, one, one, one)


@dataclasses.dataclass(frozen=True)
class Objective:
    """Static part of the loss (hashable: it is a static argument of the compiled gradient)."""

    w_platform: float = 1.0
    w_angles: float = 0.5
    w_effort: float = 0.1
    w_chattering: float = 0.1
    w_vibration: float = 0.1
    w_platform_steady: float = 0.0
    w_angles_steady: float = 0.0
    split: bool = False  # sim.steady_start > 0: platform / angles are the reaching phase's, see module docstring
    aggregate: str = "mean"
    alpha: float = 0.9  # cvar confidence level
    temperature: float = 1.0  # smoothmax temperature [loss units]
    penalty: float = 10.0  # cost of a diverged sample (times 1 + the fraction of t_final it missed)

    def __post_init__(self):
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if not self.split and (self.w_platform_steady or self.w_angles_steady):
            raise ValueError("the steady-phase weights need sim.steady_start > 0")


class SampleTerms(NamedTuple):
    """Unnormalised per-sample terms, each (B,) (per-axis ones (6, B))."""

    platform: jax.Array  # (B,) [m^2]
    angles: jax.Array  # (B,) [rad^2]
    effort: jax.Array  # (6, B) [N^2 m^2 | N^2]
    chattering: jax.Array  # (6, B) [N m/s | N/s]
    vibration: jax.Array  # (B,) [J]
    platform_steady: jax.Array  # (B,) [m^2]
    angles_steady: jax.Array  # (B,) [rad^2]


def sample_terms(met, plant, dt: float, ok: jax.Array, split: bool = False) -> SampleTerms:
    """Terms of every sample from metrics with the batch on the last axis; finite for failed samples too.

    ``ok``: (B,) bool. Where a sample failed (or reduced no step) its metrics are swapped for zeros and n for 1
    *before* any arithmetic, so neither branch of the later ``where`` can hold a NaN or inf (see module doc).
    """
    use = ok & (met.n > 0)
    safe = lambda x: jnp.where(use, x, jnp.zeros_like(x))  # noqa: E731
    n = jnp.where(use, met.n, jnp.ones_like(met.n))
    k = dynamics.modal_stiffness(plant, met.sum_q2.shape[0] // 2)  # (2n, B)
    pe2, e2 = jnp.sum(met.sum_pe2, axis=0), met.sum_e2[0] + met.sum_e2[1]
    if split:  # reaching = whole window - steady window; a phase with no reduced step counts as zero
        pe2_s, e2_s = jnp.sum(met.sum_pe2_steady, axis=0), met.sum_e2_steady[0] + met.sum_e2_steady[1]
        n_s = safe(met.n_steady)
        n_r = jnp.maximum(n - n_s, 1.0)
        n_s1 = jnp.maximum(n_s, 1.0)
        return SampleTerms(
            platform=safe(pe2 - pe2_s) / n_r,
            angles=safe(e2 - e2_s) / n_r,
            effort=safe(met.sum_u2) / n,
            chattering=safe(met.tv_u) / (n * dt),
            vibration=jnp.sum(0.5 * k * safe(met.sum_q2), axis=0) / n,
            platform_steady=safe(pe2_s) / n_s1,
            angles_steady=safe(e2_s) / n_s1,
        )
    zero = jnp.zeros_like(n)
    return SampleTerms(
        platform=safe(pe2) / n,
        angles=safe(e2) / n,
        effort=safe(met.sum_u2) / n,
        chattering=safe(met.tv_u) / (n * dt),
        vibration=jnp.sum(0.5 * k * safe(met.sum_q2), axis=0) / n,
        platform_steady=zero,
        angles_steady=zero,
    )


def combine(obj: Objective, terms: SampleTerms, scales: Scales) -> jax.Array:
    """J (B,) of the surviving samples (meaningless, but finite, for failed ones)."""
    return (
        obj.w_platform * terms.platform / scales.platform
        + obj.w_angles * terms.angles / scales.angles
        + obj.w_effort * jnp.mean(terms.effort / scales.effort[:, None], axis=0)
        + obj.w_chattering * jnp.mean(terms.chattering / scales.chattering[:, None], axis=0)
        + obj.w_vibration * terms.vibration / scales.vibration
        + obj.w_platform_steady * terms.platform_steady / scales.platform_steady
        + obj.w_angles_steady * terms.angles_steady / scales.angles_steady
    )


def failure_cost(obj: Objective, t_fail: jax.Array, ok: jax.Array, t_final: float) -> jax.Array:
    """penalty (1 + (t_final - t_fail) / t_final): (B,), with t_fail made finite where ok (it is inf there)."""
    tf = jnp.where(ok, t_final, t_fail)
    return obj.penalty * (1.0 + (t_final - tf) / t_final)


def per_sample_loss(obj: Objective, sol, plant, dt: float, t_final: float, scales: Scales):
    """(L (B,), SampleTerms, ok (B,)): J where the sample survived, the failure cost where it did not."""
    ok = sol.status == 0
    terms = sample_terms(sol.metrics, plant, dt, ok, obj.split)
    J = combine(obj, terms, scales)
    return jnp.where(ok, J, failure_cost(obj, sol.t_fail, ok, t_final)), terms, ok


def cvar(losses: jax.Array, alpha: float) -> jax.Array:
    """Mean of the worst (1 - alpha) fraction of ``losses`` (B,), exact for any B (fractional boundary weight)."""
    B = losses.shape[0]
    m = max((1.0 - alpha) * B, 1e-12)
    worst_first = -jnp.sort(-losses)
    w = jnp.clip(m - jnp.arange(B, dtype=losses.dtype), 0.0, 1.0)
    return jnp.sum(w * worst_first) / m


def smoothmax(losses: jax.Array, temperature: float) -> jax.Array:
    """T log((1/B) sum exp(L / T)): in [mean, max], -> max as T -> 0."""
    B = losses.shape[0]
    return temperature * (jax.nn.logsumexp(losses / temperature) - jnp.log(B))


def aggregate(obj: Objective, losses: jax.Array) -> jax.Array:
    if obj.aggregate == "mean":
        return jnp.mean(losses)
    if obj.aggregate == "cvar":
        return cvar(losses, obj.alpha)
    return smoothmax(losses, obj.temperature)
