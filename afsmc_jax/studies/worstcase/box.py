"""The uncertainty box of a worst-case search, read from a sweep's ``[sample."<target>"]`` tables.

Each sampled target with a spread becomes one dimension [lo, hi] of the box:

* ``uniform`` / ``log-uniform``: [low, high] (log-uniform on a log scale);
* ``grid``: [min, max] of its values, on a log scale for ``log = true`` -- the search treats the grid as the
  continuous interval it discretises, so it can find a worst point between two grid values;
* ``normal`` / ``log-normal``: the central ``coverage`` quantile range of the (truncated) distribution, e.g.
  coverage 0.99 -> mean -+ 2.576 sigma for an untruncated normal (log-normal: the same range of ln x, so a log
  scale); a normal has no worst case on its unbounded support, so the range searched is a stated choice;
* ``fixed``: not a dimension (it is the same at every point);
* ``choice``: refused -- an unordered set of values has no interval to ascend on (enumerate it with
  ``afsmc sweep`` instead).

The search moves in the unit cube u in [0, 1]^d; a point's physical value is x = lo + (hi - lo) u, or
x = exp(ln lo + (ln hi - ln lo) u) on a log scale (so a step is a relative change of x, as for tune's gains).
Projection onto the box is a clip of u to [0, 1].
"""

from __future__ import annotations

import dataclasses
import math
import statistics

import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError

_NORMAL = statistics.NormalDist()


@dataclasses.dataclass(frozen=True)
class Dim:
    """One dimension of the box: ``target`` (the sweep's dotted name), [lo, hi] in its unit, log scale or not,
    and the distribution it came from (``source``)."""

    target: str
    lo: float
    hi: float
    log: bool
    source: str


@dataclasses.dataclass(frozen=True)
class Box:
    """The box, hashable (a static argument of the compiled search): ``dims`` in declaration order, and the
    coverage used for the normal families."""

    dims: tuple[Dim, ...]
    coverage: float

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.target for d in self.dims)

    @property
    def size(self) -> int:
        return len(self.dims)

    def physical(self, u):
        """x (..., d) [target units] of unit-cube points u (..., d); jnp, differentiable."""
        lo = jnp.asarray([math.log(d.lo) if d.log else d.lo for d in self.dims])
        hi = jnp.asarray([math.log(d.hi) if d.log else d.hi for d in self.dims])
        log = jnp.asarray([d.log for d in self.dims])
        y = lo + (hi - lo) * u
        return jnp.where(log, jnp.exp(jnp.where(log, y, 0.0)), y)

    def unit(self, x) -> np.ndarray:
        """u (..., d) in the unit cube of physical points x (..., d) (NumPy; not clipped)."""
        x = np.asarray(x, np.float64)
        out = np.empty_like(x)
        for j, d in enumerate(self.dims):
            if d.log:
                out[..., j] = (np.log(x[..., j]) - math.log(d.lo)) / (math.log(d.hi) - math.log(d.lo))
            else:
                out[..., j] = (x[..., j] - d.lo) / (d.hi - d.lo)
        return out

    def as_json(self) -> list[dict]:
        return [dataclasses.asdict(d) for d in self.dims]


def _quantile_range(p, coverage: float) -> tuple[float, float]:
    """The central ``coverage`` range of a (truncated) normal, or of ln x for a log-normal."""
    a = p.args
    log = p.dist == "log-normal"
    mu = math.log(a["median"]) if log else a["mean"]
    f = math.log if log else (lambda x: x)
    ca = _NORMAL.cdf((f(a["low"]) - mu) / a["sigma"]) if "low" in a else 0.0
    cb = _NORMAL.cdf((f(a["high"]) - mu) / a["sigma"]) if "high" in a else 1.0
    q = 0.5 * (1.0 - coverage)
    lo = mu + a["sigma"] * _NORMAL.inv_cdf(ca + (cb - ca) * q)
    hi = mu + a["sigma"] * _NORMAL.inv_cdf(ca + (cb - ca) * (1.0 - q))
    if "low" in a:
        lo = max(lo, f(a["low"]))
    if "high" in a:
        hi = min(hi, f(a["high"]))
    return (math.exp(lo), math.exp(hi)) if log else (lo, hi)


def box_of(spec, coverage: float = 0.99) -> Box:
    """The :class:`Box` of a :class:`~afsmc_jax.studies.sampling.SweepSpec`'s sample tables (see module doc).

    Raises ConfigError naming the table for a ``choice`` distribution, and ``sample`` when nothing has a spread."""
    dims = []
    for p in spec.params:
        key = f'sample."{p.target}"'
        if p.dist == "fixed":
            continue
        if p.dist == "choice":
            raise ConfigError(
                f"{key}.dist",
                f'{key}.dist: "choice" is an unordered set of values, with no interval for a worst-case search to '
                'ascend on; use "uniform" or "grid" over its range, or enumerate the values with afsmc sweep',
            )
        if p.dist in ("uniform", "log-uniform"):
            lo, hi, log = p.args["low"], p.args["high"], p.dist == "log-uniform"
        elif p.dist == "grid":
            lo, hi, log = min(p.values), max(p.values), bool(p.args.get("log", False))
        else:
            lo, hi = _quantile_range(p, coverage)
            log = p.dist == "log-normal"
        if not lo < hi:  # a grid of one value: the same at every point, like fixed
            continue
        dims.append(Dim(p.target, float(lo), float(hi), log, p.dist))
    if not dims:
        raise ConfigError(
            "sample", 'sample: the box is a single point (every [sample."<target>"] is fixed); give a target a range'
        )
    return Box(tuple(dims), float(coverage))
