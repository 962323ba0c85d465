"""The fused step's own adjoint (``SimSetup.reverse``: native/fused.rk4_step_reverse, fused_step.cpp's ``adjoint``,
adjoint.h) against reverse mode through the XLA loop, an independent route (JAX's transpose of the XLA step).

* float64, the scenario with every constant of the kernel varied per sample and samples that diverge (asserted):
  the gradient of a loss that reads every metric, with respect to every leaf of the scenario (plant, the
  controller's model, gains, estimate factors, initial state), equals the XLA loop's to 1e-10, for every
  rematerialisation (none, every step, nested blocks with a tail);
* float32: the same gradient to the XLA float32 gradient's own distance from float64;
* a sample that diverges contributes no NaN: the gradient stays finite (each lane of the kernel's adjoint selects
  rather than multiplies by zero);
* the compiled gradient calls the adjoint kernel, and a run with ``reverse`` set is the same run forward.

Skipped where the kernel cannot be built (no C++ compiler; not a CPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.bench.workload import DT
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import SimSetup, run
from afsmc_jax.native import fused
from tests.test_fused import _varied

pytestmark = pytest.mark.skipif(not fused.available(), reason=f"fused kernel: {fused.description()}")

N = 60
SETUP = SimSetup(dt=DT, n_steps=N, save_every=0, transient=0.005, steady_start=0.02, residual_window=0.02)


def _loss(setup, sc):
    """Every metric of the samples that held, each with a weight of its own (a fixed draw) and scaled to O(1)."""
    sol = run(setup, sc)
    ok = sol.status == 0
    total = 0.0
    rng = np.random.default_rng(0)
    for name in sol.metrics._fields:
        m = getattr(sol.metrics, name)
        if not jnp.issubdtype(m.dtype, jnp.floating):
            continue
        m = jnp.where(jnp.isfinite(m), m, 0.0)
        w = float(rng.uniform(0.5, 1.5))
        per = jnp.sum(m.reshape((-1,) + ok.shape), axis=0)
        total = total + w * jnp.sum(jnp.where(ok, per, 0.0)) / (1.0 + jnp.max(jnp.abs(jax.lax.stop_gradient(per))))
    return total


def _grads(setup, sc):
    return {
        k: jax.jit(jax.grad(lambda s, st=st: _loss(st, s)))(sc)
        for k, st in (
            ("xla", dataclasses.replace(setup, kernel="xla")),
            ("adjoint", dataclasses.replace(setup, kernel="fused", reverse=True)),
        )
    }


def _leaves(g):
    return [(jax.tree_util.keystr(p), np.asarray(a)) for p, a in jax.tree_util.tree_leaves_with_path(g)]


def _assert_close(got, ref, tol):
    for (name, a), (_, b) in zip(_leaves(got), _leaves(ref), strict=True):
        assert np.all(np.isfinite(a)), name
        scale = max(float(np.max(np.abs(b))), 1e-300)
        assert float(np.max(np.abs(a - b))) <= tol * scale, (name, float(np.max(np.abs(a - b))) / scale)


@pytest.mark.parametrize(
    "checkpoint", [N, pytest.param(0, marks=pytest.mark.slow), pytest.param(7, marks=pytest.mark.slow)]
)
def test_gradient_equals_the_xla_loops(checkpoint):
    sc = to_batch_last(_varied(B=10))
    setup = dataclasses.replace(SETUP, checkpoint=checkpoint)
    status = np.asarray(run(dataclasses.replace(setup, kernel="xla"), sc).status)
    assert (status != 0).any() and (status == 0).sum() >= 3
    g = _grads(setup, sc)
    nonzero = [name for name, a in _leaves(g["xla"]) if np.any(a != 0)]
    assert any("gains" in n for n in nonzero) and any("plant" in n for n in nonzero), nonzero
    _assert_close(g["adjoint"], g["xla"], 1e-10)


def test_float32_as_close_as_the_xla_loops_own_float32():
    sc64 = to_batch_last(_varied(B=6))
    sc32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, sc64)
    setup = dataclasses.replace(SETUP, n_steps=30, checkpoint=30, max_rate=50.0)
    ref = _grads(setup, sc64)["xla"]
    g = _grads(setup, sc32)
    for (name, a), (_, b), (_, r) in zip(_leaves(g["adjoint"]), _leaves(g["xla"]), _leaves(ref), strict=True):
        scale = max(float(np.max(np.abs(r))), 1e-30)
        err_adj = float(np.max(np.abs(a - r))) / scale
        err_xla = float(np.max(np.abs(b - r))) / scale
        assert np.all(np.isfinite(a)) and err_adj <= max(3 * err_xla, 1e-4), (name, err_adj, err_xla)


def test_the_gradient_calls_the_adjoint_and_the_forward_run_is_unchanged():
    sc = to_batch_last(_varied(B=4))
    setup = dataclasses.replace(SETUP, kernel="fused", n_steps=20, checkpoint=20)
    rev = dataclasses.replace(setup, reverse=True)
    hlo = jax.jit(jax.grad(lambda s: _loss(rev, s))).lower(sc).as_text()
    assert "afsmc_fused_adjoint_f64" in hlo
    assert "afsmc_fused_adjoint" not in jax.jit(jax.grad(lambda s: _loss(setup, s))).lower(sc).as_text()
    a, b = (jax.jit(lambda s, st=st: run(st, s))(sc) for st in (setup, rev))
    for p, q in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(p, q)
