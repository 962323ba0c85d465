"""A whole sensitivity analysis of a design's results: every chosen metric and every indicator, the failure policy,
the convergence in N. Plain arrays in (:class:`SensitivityData`), a JSON-ready dict out (:func:`analyze`).

Failure policy. A failed sample has no steady-state metrics, and both estimators need their whole structure (a
Saltelli row's d + 2 samples, a Morris trajectory's d + 1), so failures are handled a block (row or trajectory) at
a time:

* the **failure indicator** (1 for a sample that failed, status != ok) is analysed on every sample: its indices say
  which factors decide whether the loop fails at all;
* a **metric**, by the policy ``"complete"`` (default), is analysed on the blocks none of whose samples failed (nor
  has a non-finite value of that metric, e.g. ``t_reach`` = inf): its indices describe the metric among the runs
  that survive. Where the failure region is a product set of the inputs (e.g. a_B above a threshold) the complete
  rows are exactly a Saltelli design of the inputs restricted to the safe set, so the estimate is the sensitivity
  of the metric under that conditional distribution; otherwise it is an approximation of it. The output records
  how many blocks were used; with no failures the policy changes nothing.
* policy ``"penalty"``: failed (and non-finite) values are replaced by the largest finite value of the metric among
  the samples that did not fail ("a failure is as bad as the worst survivor"), and every block is used; the indices
  then mix the metric's variation with the failure indicator's.

Convergence: the first N' rows of a Saltelli design on a Sobol' sequence are the design of size N' (balanced for N'
a power of 2), and the first r' trajectories a Morris design of r' trajectories, so the indices at N' <= N come
from the same runs, at no extra cost.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from afsmc_jax.studies.sensitivity.estimators import morris_indices, saltelli_step, sobol_indices, z_value

POLICIES = ("complete", "penalty")
FAILED = "failed"  # name of the failure indicator among the outputs
POLICY_TEXT = {
    "complete": (
        "failure indicator (1 = the sample failed) on all samples; each metric on the complete blocks only (Saltelli "
        "rows / Morris trajectories none of whose samples failed or gave a non-finite value of that metric): "
        "the metric's sensitivity among the runs that survive"
    ),
    "penalty": (
        "failure indicator on all samples; each metric on all samples, a failed or non-finite value replaced by the "
        "largest finite value of the metric among the samples that did not fail (a failure counts as the worst "
        "survivor): the indices mix the metric with the failure"
    ),
}
MIN_BLOCKS = 4  # fewer usable blocks than this: no indices (noise)


@dataclasses.dataclass(frozen=True)
class SensitivityData:
    """The results of a Sobol' or Morris design as plain arrays (n samples, d factors).

    design: "sobol" | "morris"; factors: the d factor names (sample targets), in design order; n_base: N rows
    (Sobol') or r trajectories (Morris); second_order: the Saltelli rows hold the BA cross samples; levels: the
    Morris grid's p; units: (n, d) coordinates of the samples in the unit cube (Morris: the grid levels);
    metrics: {name: (n,)} outputs subject to the failure policy; indicators: {name: (n,)} outputs analysed on every
    sample (the failure indicator is added from ``failed``); failed: (n,) bool; info: provenance (JSON-ready).
    """

    design: str
    factors: tuple[str, ...]
    n_base: int
    units: np.ndarray
    metrics: dict
    failed: np.ndarray
    second_order: bool = False
    levels: int = 4
    indicators: dict = dataclasses.field(default_factory=dict)
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def d(self) -> int:
        return len(self.factors)

    @property
    def block(self) -> int:
        """Samples per row (Sobol') or trajectory (Morris)."""
        return saltelli_step(self.d, self.second_order) if self.design == "sobol" else self.d + 1

    def __post_init__(self):
        if self.design not in ("sobol", "morris"):
            raise ValueError(f"design must be 'sobol' or 'morris', got {self.design!r}")
        n = self.n_base * self.block
        for name, y in {**self.metrics, **self.indicators, "failed": self.failed}.items():
            if np.shape(y) != (n,):
                raise ValueError(
                    f"{name}: expected ({n},) values (n_base {self.n_base} x {self.block}), got {np.shape(y)}"
                )
        if np.shape(self.units) != (n, self.d):
            raise ValueError(f"units: expected ({n}, {self.d}), got {np.shape(self.units)}")


def block_mask(y: np.ndarray, failed: np.ndarray, block: int) -> np.ndarray:
    """(n_blocks,) True where every sample of the block did not fail and has a finite value."""
    good = ~np.asarray(failed, bool) & np.isfinite(np.asarray(y, np.float64))
    return good.reshape(-1, block).all(axis=1)


def apply_policy(y, failed, block: int, policy: str) -> tuple[np.ndarray, dict]:
    """(keep, info): the (n_blocks,) blocks to analyse and the values to use, by ``policy`` (module doc)."""
    y = np.asarray(y, np.float64)
    failed = np.asarray(failed, bool)
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    bad = failed | ~np.isfinite(y)
    if policy == "complete":
        keep = block_mask(y, failed, block)
        return keep, dict(values=y, n_replaced=0, penalty=None)
    ok = y[~bad]
    pen = float(ok.max()) if ok.size else math.nan
    vals = np.where(bad, pen, y)
    keep = np.full(y.size // block, ok.size > 0)
    return keep, dict(values=vals, n_replaced=int(bad.sum()), penalty=pen if ok.size else None)


def _indices(data: SensitivityData, y: np.ndarray, keep: np.ndarray, upto: int, *, opts: dict) -> dict:
    """Indices of output ``y`` on the kept blocks among the first ``upto``."""
    B = data.block
    k = np.flatnonzero(keep[:upto])
    rows = (k[:, None] * B + np.arange(B)[None, :]).ravel()
    if data.design == "sobol":
        return sobol_indices(y[rows], data.d, second_order=data.second_order, **opts)
    return morris_indices(data.units[rows], y[rows], data.levels, **opts)


def _prefixes(n_base: int, design: str) -> list[int]:
    """The N' (or r') of the convergence study: powers of 2 from 16 (Sobol'), halvings down to 4 (Morris)."""
    if design == "sobol":
        out = [2**k for k in range(4, 31) if 2**k < n_base]
    else:
        out, r = [], n_base // 2
        while r >= MIN_BLOCKS:
            out.append(r)
            r //= 2
        out.sort()
    return [*out, n_base]


def _listify(a):
    a = np.asarray(a, np.float64)
    return (
        [None if not math.isfinite(float(v)) else float(v) for v in a.ravel()]
        if a.ndim == 1
        else [_listify(row) for row in a]
    )


def analyze(
    data: SensitivityData,
    metrics=None,
    *,
    policy: str = "complete",
    num_resamples: int = 1000,
    conf_level: float = 0.95,
    seed: int = 0,
    convergence: bool = True,
) -> dict:
    """Indices of each metric (``metrics``: names in ``data.metrics``, default all) and each indicator (the failure
    indicator first), with bootstrap intervals; and, if ``convergence``, the same at smaller N. JSON-ready."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    names = list(data.metrics) if metrics is None else list(metrics)
    for m in names:
        if m not in data.metrics:
            raise KeyError(f"unknown metric {m!r}; available: {', '.join(data.metrics)}")
    opts = dict(num_resamples=num_resamples, conf_level=conf_level, seed=seed)
    failed = np.asarray(data.failed, bool)
    B, nb = data.block, data.n_base
    stats = ("S1", "ST", "S2") if data.design == "sobol" else ("mu_star", "mu", "sigma")
    prefixes = _prefixes(nb, data.design) if convergence else [nb]

    def one(y, keep, kind, extra):
        res = {"kind": kind, **extra}
        k_all = int(keep.sum())
        res["n_blocks_used"] = k_all
        res["n_samples_used"] = k_all * B
        used = (keep[:, None] & np.ones(B, bool)).ravel()
        yu = y[used]
        res["mean"] = float(yu.mean()) if yu.size else None
        res["std"] = float(yu.std()) if yu.size else None
        conv = {"n_base": [], "n_blocks_used": []}
        final = None
        for upto in prefixes:
            kk = int(keep[:upto].sum())
            if kk < MIN_BLOCKS:
                continue
            est = _indices(data, y, keep, upto, opts=opts)
            conv["n_base"].append(upto)
            conv["n_blocks_used"].append(kk)
            for s in (*stats, *(f"{s}_conf" for s in stats)):
                if s in est and s not in ("S2", "S2_conf"):
                    conv.setdefault(s, []).append(_listify(est[s]))
            if upto == nb:
                final = est
        if final is None:
            res["indices"] = None
            res["note"] = f"fewer than {MIN_BLOCKS} usable blocks: no indices"
        else:
            res["constant"] = bool(final.pop("constant"))
            if res["constant"]:
                res["note"] = "the output does not vary over the used samples: no indices"
            res["indices"] = {k: _listify(v) for k, v in final.items()}
        res["convergence"] = conv if convergence else None
        return res

    outputs: dict = {}
    indicators = {FAILED: failed.astype(np.float64), **data.indicators}
    for name, y in indicators.items():
        y = np.asarray(y, np.float64)
        keep = np.isfinite(y).reshape(-1, B).all(axis=1)
        outputs[name] = one(y, keep, "indicator", dict(fraction=float(np.nanmean(y)), failure_policy="all samples"))
    for name in names:
        y = np.asarray(data.metrics[name], np.float64)
        keep, info = apply_policy(y, failed, B, policy)
        extra = dict(
            failure_policy=policy,
            n_failed_or_nonfinite=int(np.sum(failed | ~np.isfinite(y))),
            n_replaced=info["n_replaced"],
            penalty=info["penalty"],
        )
        outputs[name] = one(info["values"], keep, "metric", extra)

    return {
        "method": "sobol" if data.design == "sobol" else "morris",
        "factors": list(data.factors),
        "d": data.d,
        "n_base": nb,
        "n_samples": nb * B,
        "samples_per_block": B,
        "second_order": bool(data.second_order) if data.design == "sobol" else None,
        "levels": data.levels if data.design == "morris" else None,
        "statistics": list(stats) if data.second_order or data.design == "morris" else list(stats[:2]),
        "interval": {
            "conf_level": conf_level,
            "z": z_value(conf_level),
            "num_resamples": num_resamples,
            "seed": seed,
            "how": (
                "bootstrap (SALib): the rows of the design (Sobol') or the elementary effects (Morris) resampled "
                "with replacement num_resamples times; interval = estimate +- z * std of the resampled estimates "
                "(the *_conf values are that half-width)"
            ),
        },
        "failure_policy": {"name": policy, "text": POLICY_TEXT[policy], "min_blocks": MIN_BLOCKS},
        "n_failed": int(failed.sum()),
        "failure_fraction": float(failed.mean()),
        "outputs": outputs,
        "info": data.info,
    }
