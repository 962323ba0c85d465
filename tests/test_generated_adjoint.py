"""The generated kernel's own reverse mode (``SimSetup.reverse`` with ``sim.kernel = "generated"``): the VJP of the
loop's step is JAX's transpose of it, traced to a jaxpr and emitted as C++ like the step (native/generated.py,
``adjoint``); no derivative is written by hand. Against reverse mode through the XLA loop (JAX's transpose of the XLA
step, an independent route: XLA's compiler, not the generator):

* float64, every constant varied per sample, samples that diverge (asserted): the gradient of a loss that reads every
  metric, with respect to every leaf of the scenario, equals the XLA loop's to 1e-10 in every lane but the one that
  overflows within its first step, and that lane is non-finite exactly where the XLA loop's is (the same transpose);
* blocks of the reverse pass (the stored states every k steps and the tail): k = 7 on 30 steps gives the same
  gradient as one block;
* a run with ``reverse`` set is the same run forward, bit for bit.

The adjoint's build (~20-45 s of C++ here) makes these slow; ``supports_setup``'s rules run by default.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from helpers import adjoint_loss, leaves, poisoned, varied

from afsmc_jax.bench.workload import DT
from afsmc_jax.core.batch import to_batch_last
from afsmc_jax.core.simulate import SimSetup, run
from afsmc_jax.core.solution import STATUS_NONFINITE
from afsmc_jax.native import generated

needs_cxx = pytest.mark.skipif(not generated.available(), reason=f"generated kernel: {generated.description()}")

N = 30
SETUP = SimSetup(dt=DT, n_steps=N, save_every=0, transient=0.005, steady_start=0.02, residual_window=0.01)


def test_reverse_mode_is_the_generated_kernels_own_and_a_checkpoint_needs_it():
    assert generated.supports_setup(dataclasses.replace(SETUP, reverse=True)) is None
    assert generated.supports_setup(dataclasses.replace(SETUP, reverse=True, checkpoint=7)) is None
    why = generated.supports_setup(dataclasses.replace(SETUP, checkpoint=7))
    assert "checkpointed" in why and "reverse" in why
    assert generated.block_of(dataclasses.replace(SETUP, checkpoint=7), N) == 7
    assert generated.block_of(SETUP, N) == 5 and generated.block_of(dataclasses.replace(SETUP, checkpoint=N), N) == 5


@needs_cxx
@pytest.mark.slow  # the adjoint's C++ build, then two reverse-mode compilations
def test_gradient_equals_the_xla_loops_and_blocks_change_nothing():
    sc = to_batch_last(poisoned(varied(B=10)))
    ref = run(dataclasses.replace(SETUP, kernel="xla"), sc)
    status = np.asarray(ref.status)
    assert status[0] == STATUS_NONFINITE and (status[1:] != 0).any() and (status == 0).sum() >= 3
    grad = lambda st: jax.jit(jax.grad(lambda s: adjoint_loss(st, s)))(sc)  # noqa: E731
    gx = leaves(grad(dataclasses.replace(SETUP, kernel="xla", checkpoint=N)))
    gen = dataclasses.replace(SETUP, kernel="generated", reverse=True)
    gg, g7 = leaves(grad(gen)), leaves(grad(dataclasses.replace(gen, checkpoint=7)))
    nonzero = [n for n, a in gx if np.any(a[..., 1:] != 0)]
    assert any("gains" in n for n in nonzero) and any("plant" in n for n in nonzero), nonzero
    for (name, a), (_, b), (_, c) in zip(gg, gx, g7, strict=True):
        np.testing.assert_array_equal(np.isfinite(a[..., 0]), np.isfinite(b[..., 0]), err_msg=name)
        a, b, c = a[..., 1:], b[..., 1:], c[..., 1:]
        assert np.all(np.isfinite(a)), name
        scale = max(float(np.max(np.abs(b))), 1e-300)
        assert float(np.max(np.abs(a - b))) <= 1e-10 * scale, (name, float(np.max(np.abs(a - b))) / scale)
        assert float(np.max(np.abs(c - a))) <= 1e-12 * scale, (name, float(np.max(np.abs(c - a))) / scale)
    fwd, plain = run(gen, sc), run(dataclasses.replace(gen, reverse=False), sc)
    for p, q in zip(jax.tree_util.tree_leaves(fwd), jax.tree_util.tree_leaves(plain), strict=True):
        np.testing.assert_array_equal(p, q)
