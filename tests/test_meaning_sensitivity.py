"""The failure policies of ``afsmc sensitivity`` (docs/sensitivity.md, "Failed samples") on metrics with inf and NaN
values in samples that held, each outcome computed here from the docs' words:

* complete: a metric is analysed on the rows none of whose samples failed or gave a non-finite value;
* penalty: failed and non-finite values become the largest finite value among the samples that did not fail, and
  every row is used -- so the indices equal those of the complete policy on the values replaced by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import LINEAR_C, LINEAR_INPUTS, RESAMPLES, data_of, sweep_spec, values

from afsmc_jax.studies.sensitivity import analyze

ROWS = 256


def _case():
    spec = sweep_spec(LINEAR_INPUTS, ROWS, seed=1)
    x = values(spec)
    y = x @ LINEAR_C
    n = spec.n
    rng = np.random.default_rng(0)
    failed = np.zeros(n, bool)
    failed[rng.choice(n, 20, replace=False)] = True
    held = np.nonzero(~failed)[0]
    inf_at, nan_at = held[:7], held[7:12]
    y = y.copy()
    y[inf_at] = np.inf  # e.g. t_reach = inf: the run held but never settled
    y[nan_at] = np.nan
    y[failed] = 1e9  # a failed run's value is no survivor's: it must never be the penalty
    return spec, y, failed


def test_complete_drops_every_row_with_a_failed_or_non_finite_sample():
    spec, y, failed = _case()
    block = spec.n // ROWS
    res = analyze(data_of(spec, {"y": y}, failed), num_resamples=RESAMPLES, convergence=False)
    assert res["statistics"] == ["S1", "ST"]  # first order and total: the statistics a first-order design gives
    bad = (failed | ~np.isfinite(y)).reshape(ROWS, block).any(axis=1)
    assert res["outputs"]["y"]["n_blocks_used"] == int((~bad).sum())
    assert res["outputs"]["y"]["n_blocks_used"] < ROWS - 20  # the non-finite held samples dropped rows too


def test_penalty_is_the_worst_finite_survivor_and_gives_the_indices_of_the_replaced_values():
    spec, y, failed = _case()
    res = analyze(data_of(spec, {"y": y}, failed), policy="penalty", num_resamples=RESAMPLES, convergence=False)
    out = res["outputs"]["y"]
    survivors = y[~failed & np.isfinite(y)]
    worst = float(survivors.max())
    assert out["penalty"] == worst and worst < 1e9
    assert out["n_replaced"] == int((failed | ~np.isfinite(y)).sum()) == 32
    assert out["n_blocks_used"] == ROWS
    by_hand = np.where(failed | ~np.isfinite(y), worst, y)
    ref = analyze(data_of(spec, {"y": by_hand}, np.zeros_like(failed)), num_resamples=RESAMPLES, convergence=False)
    for stat in ("S1", "ST"):
        np.testing.assert_allclose(out["indices"][stat], ref["outputs"]["y"]["indices"][stat], rtol=0, atol=1e-12)


@pytest.mark.parametrize("policy", ["complete", "penalty"])
def test_the_failure_indicator_uses_every_sample_whatever_the_policy(policy):
    spec, y, failed = _case()
    res = analyze(data_of(spec, {"y": y}, failed), policy=policy, num_resamples=RESAMPLES, convergence=False)
    ind = res["outputs"]["failed"]
    assert ind["n_blocks_used"] == ROWS and ind["fraction"] == pytest.approx(failed.mean())
