"""The tuning verdict against the bounds: a gain pinned at a bound with the loss still falling outwards is
"bound-limited", never "converged", although the gradient in the optimiser's coordinate vanishes there."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.studies.tune.bounds import bound_table, verdict
from afsmc_jax.studies.tune.space import ParamSpace, Tunable, from_bounded, physical

SPACE = ParamSpace((Tunable("lam", "group", 5.0, 500.0), Tunable("widths", "shared", 0.005, 2.0)))


def _at(lam, width):
    return {
        "lam": jnp.asarray(from_bounded(np.asarray(lam, np.float64), 5.0, 500.0)),
        "widths": jnp.asarray(from_bounded(np.asarray([width], np.float64), 0.005, 2.0)),
    }


def _loss(raw, lam_opt=(50.0, 5000.0), w_opt=0.1):
    """Quadratic in log of each gain, minimum at lam_opt (the modes' beyond the upper bound 500) and w_opt."""
    p = physical(SPACE, raw)
    return jnp.sum((jnp.log(p["lam"]) - jnp.log(jnp.asarray(lam_opt))) ** 2) + jnp.sum(
        (jnp.log(p["widths"]) - math.log(w_opt)) ** 2
    )


def test_a_gain_pinned_at_its_upper_bound_is_bound_limited_though_its_raw_gradient_vanishes():
    raw = _at([50.0, 500.0 * (1 - 1e-7)], 0.1)
    g = jax.grad(_loss)(raw)
    assert float(jnp.abs(g["lam"][1])) < 1e-5  # the sigmoid's flat end: no signal in the optimiser's coordinate
    table = {r["name"]: r for r in bound_table(SPACE, raw, g)}
    assert table["lam_modes"]["at"] == "upper" and table["lam_modes"]["pinned"]
    # the derivative in log x is the loss's own: 2 (log 500 - log 5000) = -4.605 (finite differences agree)
    assert table["lam_modes"]["dloss_dlog"] == pytest.approx(2 * math.log(500 / 5000), rel=1e-5)
    assert not table["lam_angles"]["pinned"] and table["lam_angles"]["at"] is None
    assert table["lam_angles"]["position"] == pytest.approx(0.5, abs=1e-12)  # 50 is the log-midpoint of 5..500
    assert verdict(True, list(table.values())) == "bound-limited: lam_modes"


def test_an_interior_minimum_is_converged_and_a_bound_the_loss_rises_towards_is_not_pinned():
    raw = _at([50.0, 499.99], 0.1)
    g = jax.grad(lambda r: _loss(r, lam_opt=(50.0, 300.0)))(raw)
    table = bound_table(SPACE, raw, g)
    row = {r["name"]: r for r in table}["lam_modes"]
    assert row["at"] == "upper" and row["dloss_dlog"] > 0 and not row["pinned"]  # the optimum is inside
    assert verdict(True, table) == "converged (interior)"
    assert verdict(False, table) == "not converged"
    # at the lower bound the test mirrors: pinned when the loss falls below it
    raw = _at([50.0, 100.0], 0.005 * (1 + 1e-8))
    g = jax.grad(lambda r: _loss(r, lam_opt=(50.0, 100.0), w_opt=1e-4))(raw)
    assert verdict(True, bound_table(SPACE, raw, g)) == "bound-limited: widths"


def test_a_stop_by_patience_is_converged_only_where_the_gradient_has_fallen():
    from afsmc_jax.studies.tune.bounds import stationary

    # the controller protocol's AFSMC run: the loss fell until iteration 8 (|g| 10.6 -> 0.379), jumped to a limit
    # cycle at iteration 9 and patience stopped it at the iteration-8 gains: not a stationary point
    rows = [
        {"iteration": 0, "grad_norm": 10.6},
        {"iteration": 8, "grad_norm": 0.379},
        {"iteration": 9, "grad_norm": 8e16},
    ]
    assert not stationary(rows, 8)
    assert stationary([{"iteration": 0, "grad_norm": 10.6}, {"iteration": 30, "grad_norm": 0.05}], 30)
    assert not stationary([{"iteration": 0, "grad_norm": float("nan")}], 0)
    # a plateau: every training sample fails at the start, the penalty is flat, the line search stalls at once
    assert not stationary([{"iteration": 0, "grad_norm": 0.0}], 0)
    assert not stationary([{"iteration": 0, "grad_norm": 3.0}, {"iteration": 4, "grad_norm": 0.0}], 4)
