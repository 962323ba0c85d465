"""The seeded sample designs of a :class:`~afsmc_jax.studies.sampling.spec.SweepSpec`: :func:`draw` gives the
values of any subset of samples -- per random target a uniform stream (:func:`uniforms`), its Latin-hypercube
strata for ``sweep.design = "lhs"`` (:func:`lhs_strata`) and the inverse CDF of its distribution; the grid cell of
sample i is i mod G (:func:`grid_cells`). The designs of a sensitivity analysis place the d random axes (the
factors, :attr:`SweepSpec.factors`) jointly: :func:`design_units` gives their coordinates in the unit cube.

* ``"sobol"``: Saltelli's scheme. Row j (of N) is point j of a 2d-dimensional Sobol' sequence: A = its first d
  coordinates, B = its last d. The row's samples, in the order SALib's estimators read them, are A, AB_1 .. AB_d
  (A with factor k taken from B), [BA_1 .. BA_d (B with factor k from A), if second order,] B: sample i is
  position i mod (d + 2) (or 2d + 2) of row i // (d + 2). The unscrambled points come from scipy's Sobol'
  generator (Joe and Kuo's direction numbers: fixed, no randomness); each coordinate is then scrambled by a random
  linear matrix and a digital shift (LMS + shift, as scipy's ``scramble=True``) drawn from threefry keyed by
  (seed, target), so that the design depends on the seed, and the scrambled point lies in the centre of its
  2**-30 cell, strictly inside (0, 1), so that an unbounded inverse CDF stays finite.
* ``"morris"``: trajectory t (of N) is d + 1 points on the grid {0, 1/(p-1), .., 1} of p = ``sweep.levels``
  levels: from a start point, one factor after another (in a random order) moves by Delta = p / (2 (p - 1)),
  up or down (Morris 1991; SALib's ``morris.sample`` without the optimisation of Campolongo et al.). Sample i is
  step i mod (d + 1) of trajectory i // (d + 1). The start, the order and the directions come from threefry keyed
  by (seed, t). A level x enters the inverse CDF as u = x, the ends 0 and 1 included (the usual Morris grid on the
  factor's probability range), so the factors' distributions must be bounded (checked by the spec).

Reproducibility: sample i's value of target ``name`` is a function of (seed, name, i) only -- a uniform from
``fold_in(fold_in(PRNGKey(seed), crc32(name)), i)`` (threefry, identical on every backend), pushed through the
inverse CDF. So a sample does not depend on the chunk size, the device count, or how many samples follow it;
the Latin hypercube's permutation (and the grid) depend on the declared n, which is part of the config. A Sobol' or
Morris sample is a function of (seed, the list of factors, i): of its row's Sobol' point or its trajectory, never
of the chunk it is drawn in.
"""

from __future__ import annotations

import functools
import math
import statistics
import warnings
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.studies.sampling.spec import SA_DESIGNS, ParamSpec, SweepSpec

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
    if spec.design in SA_DESIGNS:
        units = design_units(spec, idx)  # Morris: the grid levels themselves, 0 and 1 included (bounded dists)
        for k, p in enumerate(spec.factors):
            out[p.target] = _transform(p, units[:, k])
    g = 0
    for p in spec.params:
        if p.target in out:
            continue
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


# --------------------------------------------------------------------------------------------------
# designs of a sensitivity analysis

SOBOL_BITS = 30  # binary digits of a Sobol' coordinate (scipy's default; N <= 2**30 points)


@functools.lru_cache(maxsize=256)
def _scramble(seed: int, name: str, which: int) -> tuple[np.ndarray, int]:
    """(L, shift): a random lower-triangular binary matrix with unit diagonal and a random 30-bit digital shift."""
    key = jax.random.fold_in(_name_key(seed, name), which)
    k1, k2 = jax.random.split(key)
    with jax.default_device(jax.devices("cpu")[0]):
        bits = np.asarray(jax.random.bits(k1, (SOBOL_BITS, SOBOL_BITS), jnp.uint32)) & 1
        shift = int(np.asarray(jax.random.bits(k2, (), jnp.uint32))) >> (32 - SOBOL_BITS)
    L = np.tril(bits, -1).astype(np.int64) + np.eye(SOBOL_BITS, dtype=np.int64)
    L.setflags(write=False)
    return L, shift


def _lms_shift(ints: np.ndarray, L: np.ndarray, shift: int) -> np.ndarray:
    # digit 0 is the most significant; digit i of the result mixes digits 0..i of the point (linear matrix
    # scramble over GF(2)), which keeps the net property of the sequence, and the shift XORs all of them
    place = np.int64(1) << np.arange(SOBOL_BITS - 1, -1, -1, dtype=np.int64)
    digits = (ints[:, None] // place) % 2
    return ((digits @ L.T) % 2) @ place ^ shift


def _sobol_points(rows: np.ndarray, dim: int) -> np.ndarray:
    """(len(rows), dim) unscrambled Sobol' points as integers in 0..2**30 - 1 (scipy, Joe-Kuo numbers)."""
    from scipy.stats import qmc  # deferred: an optional or heavy dependency, loaded on use

    uniq, inv = np.unique(rows, return_inverse=True)
    out = np.zeros((uniq.size, dim), np.int64)
    # contiguous runs of rows: one fast-forwarded generator each (a chunk is one run)
    starts = np.flatnonzero(np.diff(uniq, prepend=-2) != 1)
    ends = np.append(starts[1:], uniq.size)
    for a, b in zip(starts, ends, strict=True):
        eng = qmc.Sobol(dim, scramble=False, bits=SOBOL_BITS)
        if uniq[a] > 0:  # scipy's fast_forward(0) underflows
            eng.fast_forward(int(uniq[a]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "balance properties ... power of 2": a part of a balanced whole
            pts = eng.random(int(b - a))
        out[a:b] = np.rint(pts * 2.0**SOBOL_BITS).astype(np.int64)
    return out[inv]


def sobol_rows(spec: SweepSpec, rows) -> tuple[np.ndarray, np.ndarray]:
    """(A, B), each (len(rows), d): rows ``rows`` of the scrambled Saltelli base matrices, values in (0, 1)."""
    names = [p.target for p in spec.factors]
    d = len(names)
    rows = np.asarray(rows, np.int64).ravel()
    ints = _sobol_points(rows, 2 * d)
    u = np.empty(ints.shape, np.float64)
    for k, name in enumerate(names):
        for col, which in ((k, 2), (d + k, 3)):
            L, shift = _scramble(int(spec.seed), name, which)
            u[:, col] = (_lms_shift(ints[:, col], L, shift) + 0.5) * 2.0**-SOBOL_BITS
    return u[:, :d], u[:, d:]


def saltelli_units(spec: SweepSpec, indices) -> np.ndarray:
    """(len(indices), d) unit coordinates of Saltelli samples: row i // step, position i mod step (module doc)."""
    d = len(spec.factors)
    second = bool(spec.options["second_order"])
    step = 2 * d + 2 if second else d + 2
    idx = np.asarray(indices, np.int64).ravel()
    row, pos = idx // step, idx % step
    A, B = sobol_rows(spec, row)
    out = A.copy()
    k = np.arange(d)[None, :]
    ab = (pos >= 1) & (pos <= d)  # AB_k: A, factor k = pos - 1 from B
    out = np.where(ab[:, None] & (k == pos[:, None] - 1), B, out)
    if second:
        ba = (pos > d) & (pos <= 2 * d)  # BA_k: B, factor k = pos - d - 1 from A
        out = np.where(ba[:, None], np.where(k == pos[:, None] - d - 1, A, B), out)
    return np.where((pos == step - 1)[:, None], B, out)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _morris_jit(key, trajs, d: int, half: int):
    def one(t):
        k1, k2, k3 = jax.random.split(jax.random.fold_in(key, t), 3)
        return (
            jax.random.permutation(k1, d),
            jax.random.bernoulli(k2, 0.5, (d,)),
            jax.random.randint(k3, (d,), 0, half),
        )

    return jax.vmap(one)(trajs)


def morris_trajectories(spec: SweepSpec, trajs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(order, up, start) of trajectories ``trajs``, each (len, d): the step at which each factor moves (0..d-1),
    whether it moves up, and its start level in 0..p/2 - 1 (of the lower end of its move)."""
    d, p = len(spec.factors), int(spec.options["levels"])
    t = np.asarray(trajs, np.int64).ravel()
    key = jax.random.fold_in(jax.random.PRNGKey(spec.seed), zlib.crc32(b"morris") & 0x7FFFFFFF)
    pad = (-t.size) % _BLOCK
    padded = np.concatenate([t, np.zeros(pad, np.int64)]).astype(np.uint32)
    parts = []
    with jax.default_device(jax.devices("cpu")[0]):
        for i in range(0, padded.size, _BLOCK):
            parts.append([np.asarray(x) for x in _morris_jit(key, jnp.asarray(padded[i : i + _BLOCK]), d, p // 2)])
    if not parts:
        z = np.zeros((0, d), np.int64)
        return z, z.astype(bool), z
    perm, up, lo = (np.concatenate([pt[j] for pt in parts])[: t.size] for j in range(3))
    order = np.argsort(perm, axis=1)  # perm[s] moves at step s -> order[f] = the step at which f moves
    return order.astype(np.int64), up.astype(bool), lo.astype(np.int64)


def morris_levels(spec: SweepSpec, indices) -> np.ndarray:
    """(len(indices), d) grid coordinates in {0, 1/(p-1), .., 1} of Morris samples (step i mod (d + 1) of
    trajectory i // (d + 1))."""
    d, p = len(spec.factors), int(spec.options["levels"])
    idx = np.asarray(indices, np.int64).ravel()
    traj, step = idx // (d + 1), idx % (d + 1)
    order, up, lo = morris_trajectories(spec, traj)
    delta = p / (2 * (p - 1))
    low = lo / (p - 1)
    moved = order < step[:, None]  # factors already moved at this step
    # up: from the lower end to the upper; down: from the upper end to the lower
    return np.where(up, low + moved * delta, low + (~moved) * delta)


def design_units(spec: SweepSpec, indices) -> np.ndarray:
    """(len(indices), d) coordinates of samples ``indices`` in the unit cube of the factors
    (:attr:`SweepSpec.factors`): for "sobol" the uniforms fed to the inverse CDFs, for "morris" the grid levels
    (also fed to the inverse CDFs, ends included), for "random" / "lhs" the (stratified) uniforms."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= spec.n):
        raise IndexError(f"sample indices must be in 0..{spec.n - 1}")
    if spec.design == "sobol":
        return saltelli_units(spec, idx)
    if spec.design == "morris":
        return morris_levels(spec, idx)
    cols = []
    for p in spec.factors:
        u = uniforms(spec.seed, p.target, idx)
        if spec.design == "lhs":
            u = (lhs_strata(spec.seed, p.target, spec.n)[idx] + u) / spec.n
        cols.append(u)
    return np.stack(cols, axis=1) if cols else np.zeros((idx.size, 0))
