"""Where the tuned gains stand against their bounds, and the verdict of a tuning run that says so.

Each positive gain x lives in [lo, hi] through x = exp(log lo + (log hi - log lo) sigmoid(u))
(:mod:`~afsmc_jax.studies.tune.space`). Near a bound the sigmoid flattens, so the gradient in u vanishes there
whatever the loss does: a small gradient norm is no sign of a stationary point. The test is in the gain's own
coordinate instead: the position f = (log x - log lo) / (log hi - log lo) in [0, 1], and the derivative of the loss
in log x, dL/dlog x = (dL/du) / ((log hi - log lo) sigmoid(u) sigmoid(-u)). A gain is *pinned* when f is within
``tol`` of a bound and the loss still falls towards it (dL/dlog x < 0 at the upper bound, > 0 at the lower): the
optimum of the problem lies beyond the box, and the run is "bound-limited" there, never "converged".

The centres' spacings are bounded the same way (their first centre is free and never pinned).
"""

from __future__ import annotations

import math

import numpy as np

from afsmc_jax.studies.tune.space import ParamSpace, columns

POSITION_TOL = 1e-3  # a gain within this fraction of its log-range of a bound is at the bound
# An optimiser that stopped on its own (patience, a stalled line search) has converged only where the gradient at the
# iterate it returns has fallen to this fraction of the first one's: patience also stops a run that jumped off a
# cliff of the loss (a sampled loop turned into a limit cycle at the actuator's limit) and never came back.
GRAD_RATIO = 1e-2


def stationary(rows: list[dict], best_iteration: int, ratio: float = GRAD_RATIO) -> bool:
    """The gradient norm of the training loss at ``best_iteration`` is at most ``ratio`` times the first one's
    (``rows``: the tuner's log, one dict per iteration with "iteration" and "grad_norm"). A gradient of exactly 0
    is a plateau, not a stationary point: a start where every training sample fails costs a constant penalty, so its
    gradient is 0 and a line search stalls at once (experiments/controllers.py's AFSMC at ten times its gains)."""
    g = {int(r["iteration"]): float(r["grad_norm"]) for r in rows}
    first, best = g.get(0, math.nan), g.get(int(best_iteration), math.nan)
    return bool(np.isfinite(first) and np.isfinite(best) and first > 0 and 0 < best <= ratio * first)


def _sig(u):
    return 1.0 / (1.0 + np.exp(-u))


def bound_table(space: ParamSpace, raw: dict, grad: dict, tol: float = POSITION_TOL) -> list[dict]:
    """One row per tuned scalar (in :func:`~afsmc_jax.studies.tune.space.columns` order): name, value, bounds,
    position f in [0, 1] (log scale), dL/dlog x, and ``at``: "upper" / "lower" / None, ``pinned``: at a bound with
    the loss falling outwards. ``grad`` is the loss's gradient in the raw coordinates (as ``raw``)."""
    rows = []
    names = iter(columns(space, raw))
    for p in space.params:
        u = np.asarray(raw[p.name], np.float64)
        g = np.asarray(grad[p.name], np.float64)
        span = math.log(p.high) - math.log(p.low)
        bounded = np.ones(u.shape, bool)
        if p.name == "centers":
            bounded[..., 0] = False  # the first centre is a free position; the others are bounded spacings
        s = _sig(u)
        with np.errstate(divide="ignore", invalid="ignore"):
            dlog = g / (span * s * _sig(-u))
        for idx in np.ndindex(u.shape):
            name = next(names)
            if not bounded[idx]:
                rows.append(dict(name=name, bounded=False, at=None, pinned=False))
                continue
            f = float(s[idx])
            at = "upper" if f >= 1 - tol else ("lower" if f <= tol else None)
            d = float(dlog[idx])
            pinned = at is not None and (d < 0 if at == "upper" else d > 0)
            rows.append(
                dict(
                    name=name,
                    bounded=True,
                    low=p.low,
                    high=p.high,
                    value=float(math.exp(math.log(p.low) + span * f)),
                    position=f,
                    dloss_dlog=d,
                    at=at,
                    pinned=bool(pinned),
                )
            )
    return rows


def verdict(converged: bool, table: list[dict]) -> str:
    """ "bound-limited: <names>" where a gain is pinned; else "converged (interior)" or "not converged"."""
    pinned = list(dict.fromkeys(r["name"] for r in table if r["pinned"]))  # each name once, in order
    if pinned:
        return "bound-limited: " + ", ".join(pinned)
    return "converged (interior)" if converged else "not converged"
