"""The seeded sample designs of a :class:`~afsmc_jax.studies.sampling.spec.SweepSpec`: :func:`draw` gives the
values of any subset of samples -- per random target a uniform stream (:func:`uniforms`), its Latin-hypercube
strata for ``sweep.design = "lhs"`` (:func:`lhs_strata`) and the inverse CDF of its distribution; the grid cell of
sample i is i mod G (:func:`grid_cells`).

Reproducibility: sample i's value of target ``name`` is a function of (seed, name, i) only -- a uniform from
``fold_in(fold_in(PRNGKey(seed), crc32(name)), i)`` (threefry, identical on every backend), pushed through the
inverse CDF. So a sample does not depend on the chunk size, the device count, or how many samples follow it;
the Latin hypercube's permutation (and the grid) depend on the declared n, which is part of the config.
"""

from __future__ import annotations

import functools
import math
import statistics
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.studies.sampling.spec import ParamSpec, SweepSpec

INDEX = "index"  # key of the sample indices in draw()'s values (not a target: targets have a dot)


def _name_key(seed: int, name: str):
    # crc32 of the name (stable across runs and Python versions, unlike hash()) keys the parameter's stream.
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(name.encode()) & 0x7FFFFFFF)


_BLOCK = 1024  # uniforms are drawn in blocks of this many indices, so one compiled function serves every call


@jax.jit
def _uniforms_jit(key, indices):
    """Open-interval uniforms in (0, 1), float64: 53 random bits + 1/2, so the inverse CDFs stay finite."""

    def one(i):
        bits = jax.random.bits(jax.random.fold_in(key, i), (), jnp.uint64)
        return ((bits >> 11).astype(jnp.float64) + 0.5) * (2.0**-53)

    return jax.vmap(one)(indices)


def uniforms(seed: int, name: str, indices) -> np.ndarray:
    """(len(indices),) uniforms in (0, 1) of target ``name``; entry k depends only on (seed, name, indices[k])."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    key = jax.random.fold_in(_name_key(seed, name), 0)
    pad = (-idx.size) % _BLOCK
    padded = np.concatenate([idx, np.zeros(pad, np.int64)]).astype(np.uint32)
    with jax.default_device(jax.devices("cpu")[0]):
        parts = [
            np.asarray(_uniforms_jit(key, jnp.asarray(padded[i : i + _BLOCK]))) for i in range(0, padded.size, _BLOCK)
        ]
    out = np.concatenate(parts) if parts else np.zeros(0)
    return out[: idx.size].astype(np.float64)


@functools.lru_cache(maxsize=64)
def _lhs_strata_cached(seed: int, name: str, n: int) -> np.ndarray:
    key = jax.random.fold_in(_name_key(seed, name), 1)
    with jax.default_device(jax.devices("cpu")[0]):
        out = np.asarray(jax.random.permutation(key, n)).astype(np.int64)
    out.setflags(write=False)
    return out


def lhs_strata(seed: int, name: str, n: int) -> np.ndarray:
    """(n,) the Latin-hypercube stratum of each sample: a permutation of 0..n-1 keyed by (seed, name, n)."""
    return _lhs_strata_cached(int(seed), str(name), int(n))


_NORMAL = statistics.NormalDist()
_inv_cdf = np.frompyfunc(_NORMAL.inv_cdf, 1, 1)


def _ndtri(u) -> np.ndarray:
    # statistics.NormalDist.inv_cdf is Wichura's AS241 (full double precision) and pure Python: no compile.
    return np.asarray(_inv_cdf(np.asarray(u, np.float64)), dtype=np.float64)


def _ndtr(x: float) -> float:
    return _NORMAL.cdf(float(x))


def _transform(p: ParamSpec, u: np.ndarray) -> np.ndarray:
    """Inverse CDF of p's distribution at u in (0, 1)."""
    a = p.args
    if p.dist == "uniform":
        return a["low"] + (a["high"] - a["low"]) * u
    if p.dist == "log-uniform":
        lo, hi = math.log(a["low"]), math.log(a["high"])
        return np.exp(lo + (hi - lo) * u)
    if p.dist in ("normal", "log-normal"):
        log = p.dist == "log-normal"
        mu = math.log(a["median"]) if log else a["mean"]
        f = math.log if log else (lambda x: x)
        # Truncation by inverse CDF on [Phi(a), Phi(b)]: exact, no rejection loop, one u per sample.
        ca = _ndtr((f(a["low"]) - mu) / a["sigma"]) if "low" in a else 0.0
        cb = _ndtr((f(a["high"]) - mu) / a["sigma"]) if "high" in a else 1.0
        x = mu + a["sigma"] * _ndtri(ca + (cb - ca) * u)
        if "low" in a or "high" in a:
            x = np.clip(x, f(a["low"]) if "low" in a else -np.inf, f(a["high"]) if "high" in a else np.inf)
        return np.exp(x) if log else x
    if p.dist == "choice":
        w = np.asarray(p.weights if p.weights else [1.0] * len(p.values), dtype=np.float64)
        cw = np.cumsum(w) / w.sum()
        k = np.minimum(np.searchsorted(cw, u, side="right"), len(p.values) - 1)
        return np.asarray(p.values, dtype=np.float64)[k]
    raise AssertionError(p.dist)


def grid_cells(spec: SweepSpec, indices: np.ndarray) -> np.ndarray:
    """(len(indices), n_grid_axes) cell coordinates: sample i sits in cell i mod G (first grid axis slowest)."""
    shape = spec.grid_shape
    idx = np.asarray(indices, dtype=np.int64)
    if not shape:
        return np.zeros((idx.size, 0), dtype=np.int64)
    return np.stack(np.unravel_index(idx % int(np.prod(shape)), shape), axis=-1)


def draw(spec: SweepSpec, indices) -> dict[str, np.ndarray]:
    """{target: (len(indices),) float64 values} of samples ``indices`` (any subset, any order), and
    ``"index"``: the sample indices themselves (int64; :func:`scenario_batch` makes them the noise streams)."""
    idx = np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= spec.n):
        raise IndexError(f"sample indices must be in 0..{spec.n - 1}")
    cells = grid_cells(spec, idx)
    out: dict[str, np.ndarray] = {}
    g = 0
    for p in spec.params:
        if p.dist == "fixed":
            out[p.target] = np.full(idx.size, p.args["value"], dtype=np.float64)
        elif p.dist == "grid":
            out[p.target] = np.asarray(p.values, dtype=np.float64)[cells[:, g]]
            g += 1
        else:
            u = uniforms(spec.seed, p.target, idx)
            if spec.design == "lhs":
                # Stratum perm[i] of n equal strata, position inside it from u: each stratum holds one sample.
                u = (lhs_strata(spec.seed, p.target, spec.n)[idx] + u) / spec.n
            out[p.target] = _transform(p, u)
    out[INDEX] = idx.copy()
    return out
