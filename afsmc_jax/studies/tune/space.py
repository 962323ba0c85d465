"""The parameter space of ``afsmc tune``: which gains are tuned, how each is shared over the axes, and the
bounded transforms between the unconstrained optimiser coordinates and the gains.

Parameters (:class:`ParamSpace`): lam, A, widths, and optionally gamma, centers, K, each shared by the six
axes, per group (angles theta1, theta2 | modes q11..q22), per axis, or (widths) per set. Each is optimised in
an unconstrained coordinate u: a positive parameter is x = exp(log lo + (log hi - log lo) sigmoid(u)), so it
stays inside its bounds [lo, hi] with a relative (log-space) step; the centres are the first centre plus
cumulative sums of such positive spacings, so NB < NS < ZE < PS < PB always holds.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.core.controllers import replace_gains
from afsmc_jax.core.nmode import coords
from afsmc_jax.core.params import N_DOF, N_RULES, Gains

GROUP = np.array([0, 0, 1, 1, 1, 1])  # angles | modes (the paper's 2 modes per beam; group_of(n_dof) in general)
GROUP_NAMES = ("angles", "modes")
COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")


def group_of(n_dof: int) -> np.ndarray:
    """(n_dof,) 0 for the two angles, 1 for every mode."""
    return np.array([0, 0] + [1] * (n_dof - 2))


def coords_of(n_dof: int) -> tuple[str, ...]:
    return coords((n_dof - 2) // 2)


SETS = ("NB", "NS", "ZE", "PS", "PB")


@dataclasses.dataclass(frozen=True)
class Tunable:
    """One tuned gain: name (a Gains field), how it is shared over axes, bounds [low, high]."""

    name: str
    share: str
    low: float
    high: float
    n_dof: int = N_DOF  # the controller's axes, 2 + 2 controller.modes


@dataclasses.dataclass(frozen=True)
class ParamSpace:
    """The tuned gains in declaration order (hashable: a static argument of the compiled functions)."""

    params: tuple[Tunable, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)


def to_bounded(u, lo: float, hi: float):
    a, b = math.log(lo), math.log(hi)
    return jnp.exp(a + (b - a) * jax.nn.sigmoid(u))


def from_bounded(x, lo: float, hi: float) -> np.ndarray:
    a, b = math.log(lo), math.log(hi)
    f = (np.log(np.asarray(x, np.float64)) - a) / (b - a)
    return np.log(f) - np.log1p(-f)


def physical(space: ParamSpace, raw: dict) -> dict:
    """{name: value in the raw (compact) shape, physical units}; centres are positions, ordered."""
    out = {}
    for p in space.params:
        u = raw[p.name]
        if p.name == "centers":
            first = u[..., :1]
            spacing = to_bounded(u[..., 1:], p.low, p.high)
            out[p.name] = jnp.concatenate([first, first + jnp.cumsum(spacing, axis=-1)], axis=-1)
        else:
            out[p.name] = to_bounded(u, p.low, p.high)
    return out


def expand_param(p: Tunable, v):
    """Compact value -> per-axis gain: (N,) for vectors, (N, 5) for widths and centres (N = p.n_dof)."""
    N, group = p.n_dof, group_of(p.n_dof)
    if p.name == "centers":
        v = v[None, :] if p.share == "shared" else v
        return jnp.broadcast_to(v, (N, N_RULES)) if p.share == "shared" else (v[group] if p.share == "group" else v)
    if p.share == "full":
        return v
    full = jnp.broadcast_to(v, (N,)) if p.share == "shared" else (v[group] if p.share == "group" else v)
    return jnp.broadcast_to(full[:, None], (N, N_RULES)) if p.name == "widths" else full


def expanded(space: ParamSpace, raw: dict) -> dict:
    """{name: per-axis gain array} of the raw parameters."""
    phys = physical(space, raw)
    return {p.name: expand_param(p, phys[p.name]) for p in space.params}


def apply_params(space: ParamSpace, raw: dict, gains: Gains) -> Gains:
    """``gains`` (batch on the last axis) with the tuned fields replaced, broadcast over the batch."""
    new = {}
    for name, v in expanded(space, raw).items():
        old = getattr(gains, name)
        new[name] = jnp.broadcast_to(v.reshape(v.shape + (1,) * (old.ndim - v.ndim)).astype(old.dtype), old.shape)
    return replace_gains(gains, **new)


def _reduce_init(p: Tunable, full: np.ndarray) -> np.ndarray:
    """Starting compact value from the config's per-axis gain (geometric mean over what is shared)."""
    group = group_of(p.n_dof)
    if p.name == "centers":
        if p.share == "shared":
            return full.mean(axis=0)
        if p.share == "group":
            return np.stack([full[group == g].mean(axis=0) for g in range(2)])
        return full
    if p.name == "widths" and p.share != "full":
        full = np.exp(np.log(full).mean(axis=1))
    if p.share == "shared":
        return np.exp(np.log(full).mean()).reshape(1) if full.ndim == 1 else full
    if p.share == "group":
        return np.stack([np.exp(np.log(full[group == g]).mean()) for g in range(2)])
    return full


def init_raw(space: ParamSpace, gains: Gains) -> dict:
    """Unconstrained coordinates of the starting gains (one sample's Gains, (6,) / (6, 5) leaves)."""
    raw = {}
    for p in space.params:
        v = _reduce_init(p, np.asarray(getattr(gains, p.name), np.float64))
        key = f"tune.params.{p.name}"
        if p.name == "centers":
            spacing = np.diff(v, axis=-1)
            if np.any(spacing <= p.low) or np.any(spacing >= p.high):
                raise ConfigError(
                    f"{key}.low",
                    f"{key}: the spacing of the starting centres "
                    f"({spacing.min():g} .. {spacing.max():g}) must lie strictly inside [low, high] = "
                    f"[{p.low:g}, {p.high:g}]",
                )
            raw[p.name] = np.concatenate([v[..., :1], from_bounded(spacing, p.low, p.high)], axis=-1)
        else:
            if np.any(v <= p.low) or np.any(v >= p.high):
                raise ConfigError(
                    f"{key}.low",
                    f"{key}: the starting value ({v.min():g} .. {v.max():g}, from "
                    f"[controller]) must lie strictly inside [low, high] = [{p.low:g}, {p.high:g}]",
                )
            raw[p.name] = from_bounded(v, p.low, p.high)
    return {k: jnp.asarray(v, jnp.float64) for k, v in raw.items()}


def columns(space: ParamSpace, raw: dict) -> dict[str, float]:
    """Flat {column name: value} of the tuned gains in their compact shape (lam, lam_angles, widths_q11_NB...)."""
    out = {}
    phys = physical(space, raw)
    for p in space.params:
        v = np.asarray(phys[p.name], np.float64)
        names = coords_of(p.n_dof)
        rows = {"shared": ("",), "group": GROUP_NAMES, "axis": names, "full": names}[p.share]
        v = v.reshape(len(rows), -1)
        sets = SETS if v.shape[1] == N_RULES else ("",)
        for i, r in enumerate(rows):
            for j, s in enumerate(sets):
                out["_".join(x for x in (p.name, r, s) if x)] = float(v[i, j])
    return out
