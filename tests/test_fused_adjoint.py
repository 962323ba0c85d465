"""The fused step's own adjoint (``SimSetup.reverse``: native/fused.rk4_step_reverse, fused_step.cpp's ``adjoint``,
adjoint.h) against reverse mode through the XLA loop, an independent route (JAX's transpose of the XLA step).

* float64, the scenario with every constant of the kernel varied per sample and samples that diverge (asserted):
  the gradient of a loss that reads every metric, with respect to every leaf of the scenario (plant, the
  controller's model, gains, estimate factors, initial state), equals the XLA loop's to 1e-10, for every
  rematerialisation (none, every step, nested blocks with a tail);
* float32 (the kernel's 16-lane instantiation): the same gradient within 1e-4 of the float64 one, leaf by leaf
  relative to the leaf's largest entry (measured: at most 2e-5; the XLA loop's own float32 gradient is 4e-2 off on
  the membership widths, so it is no reference for float32);
* a sample that overflows to inf / NaN within one step from a finite state (lane 0, lam = 1e200) contributes no
  NaN: its gradient is exactly zero, as the loss never reads it (each lane of the kernel's adjoint selects rather
  than multiplies by zero; reverse mode through the XLA loop gives NaN in that lane, so the comparison is of the
  other lanes);
* the compiled gradient calls the adjoint kernel, and a run with ``reverse`` set is the same run forward.

Skipped where the kernel cannot be built (no C++ compiler; not a CPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import adjoint_loss as _loss
from helpers import assert_leaves_close as _assert_close
from helpers import assert_projection_close as _assert_projection_close
from helpers import leaves as _leaves
from helpers import poisoned as _poisoned
from helpers import varied

from afsmc_jax.bench.workload import DT
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import SimSetup, run
from afsmc_jax.core.solution import STATUS_NONFINITE
from afsmc_jax.native import fused

pytestmark = pytest.mark.skipif(not fused.available(), reason=f"fused kernel: {fused.description()}")

N = 30
SETUP = SimSetup(dt=DT, n_steps=N, save_every=0, transient=0.005, steady_start=0.02, residual_window=0.01)
# (a run of 30 steps: every window of the metrics lies inside it, the growth fit and its mean-square windows too)


def _grads(setup, sc):
    return {
        k: jax.jit(jax.grad(lambda s, st=st: _loss(st, s)))(sc)
        for k, st in (
            ("xla", dataclasses.replace(setup, kernel="xla")),
            ("adjoint", dataclasses.replace(setup, kernel="fused", reverse=True)),
        )
    }


def test_gradient_projected_on_a_random_tangent_equals_the_xla_loops_forward_mode():
    """The default tier's check of the adjoint (the leaf-by-leaf comparison with reverse mode through the XLA loop,
    below, compiles ~3x longer): <adjoint gradient, v> against the XLA loop's jvp along v, one random tangent."""
    sc = to_batch_last(_poisoned(varied(B=10)))
    setup = dataclasses.replace(SETUP, checkpoint=N)
    sol = run(dataclasses.replace(setup, kernel="fused"), sc)
    status = np.asarray(sol.status)
    assert status[0] == STATUS_NONFINITE and float(sol.t_fail[0]) == pytest.approx(DT)
    assert (status[1:] != 0).any() and (status == 0).sum() >= 3
    rev = dataclasses.replace(setup, kernel="fused", reverse=True)
    g = jax.jit(jax.grad(lambda s: _loss(rev, s)))(sc)
    for name, a in _leaves(g):  # the failed lane: exactly 0, no inf or NaN of its stages
        assert np.all(a[..., 0] == 0), name
    nonzero = [name for name, a in _leaves(g) if np.any(a[..., 1:] != 0)]
    assert any("gains" in n for n in nonzero) and any("plant" in n for n in nonzero), nonzero
    _assert_projection_close(lambda s: _loss(dataclasses.replace(setup, kernel="xla"), s), sc, g, 1e-12)


# ~55 s of compilation (reverse mode through the XLA loop) at each checkpointing: the projection above runs by default
@pytest.mark.parametrize("checkpoint", [pytest.param(c, marks=pytest.mark.slow) for c in (N, 0, 7)])
def test_gradient_equals_the_xla_loops(checkpoint):
    sc = to_batch_last(_poisoned(varied(B=10)))
    setup = dataclasses.replace(SETUP, checkpoint=checkpoint)
    sol = run(dataclasses.replace(setup, kernel="xla"), sc)
    status = np.asarray(sol.status)
    assert status[0] == STATUS_NONFINITE and float(sol.t_fail[0]) == pytest.approx(DT)
    assert (status[1:] != 0).any() and (status == 0).sum() >= 3
    g = _grads(setup, sc)
    # lane 0 failed in its first step and the loss reads only the samples that held: its gradient is exactly 0,
    # and no inf or NaN of its failed stages reaches it (reverse mode through the XLA loop gives NaN there: the
    # cotangent zero of a select times the inf partials of the branch it did not take)
    for name, a in _leaves(g["adjoint"]):
        assert np.all(a[..., 0] == 0), name
    lanes = jax.tree_util.tree_map(lambda a: a[..., 1:], g)
    nonzero = [name for name, a in _leaves(lanes["xla"]) if np.any(a != 0)]
    assert any("gains" in n for n in nonzero) and any("plant" in n for n in nonzero), nonzero
    _assert_close(lanes["adjoint"], lanes["xla"], 1e-10)


@pytest.mark.slow  # ~32 s; the float64 adjoint against the XLA loop's gradient runs by default (above)
def test_float32_within_1e_4_of_the_float64_gradient():
    sc64 = to_batch_last(varied(B=6))
    sc32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, sc64)
    setup = dataclasses.replace(SETUP, n_steps=30, checkpoint=30, max_rate=50.0)
    ref = jax.jit(jax.grad(lambda s: _loss(dataclasses.replace(setup, kernel="xla"), s)))(sc64)
    got = jax.jit(jax.grad(lambda s: _loss(dataclasses.replace(setup, kernel="fused", reverse=True), s)))(sc32)
    _assert_close(got, ref, 1e-4)


def test_the_gradient_calls_the_adjoint_and_the_forward_run_is_unchanged():
    sc = to_batch_last(varied(B=4))
    setup = dataclasses.replace(SETUP, kernel="fused", n_steps=20, checkpoint=20)
    rev = dataclasses.replace(setup, reverse=True)
    hlo = jax.jit(jax.grad(lambda s: _loss(rev, s))).lower(sc).as_text()
    assert "afsmc_fused_adjoint_f64" in hlo
    assert "afsmc_fused_adjoint" not in jax.jit(jax.grad(lambda s: _loss(setup, s))).lower(sc).as_text()
    a, b = (jax.jit(lambda s, st=st: run(st, s))(sc) for st in (setup, rev))
    for p, q in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(p, q)
