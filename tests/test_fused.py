"""The fused step (``sim.kernel``, afsmc_jax/native/fused.py) against the XLA loop it replaces.

* float64, the bench workload (a batch with samples that diverge, asserted): statuses and failure times equal, every
  metric and the final state to 1e-9 relative (of each array's largest entry), with a transient, a steady window and
  a residual window in use; again with every input of the kernel's constants varied per sample (a plant that is not
  the controller's model, damping, per-rule fuzzy sets, a moving initial state);
* float32 tracks the float64 XLA run as the XLA float32 run does;
* each lane computes alone: chunk sizes, batch sizes and ``vmap`` of one-sample runs give identical bits;
* derivatives are the XLA loop's: ``jacfwd`` through a fused run equals it through ``"xla"`` (``grad``:
  test_fused_adjoint.py);
* ``"auto"`` takes the XLA loop where the kernel does not apply (bit-identical to ``"xla"``); ``"fused"`` there is an
  error naming the setting; a bad ``sim.kernel`` is an error naming the key.

Skipped where the kernel cannot be built (no C++ compiler; not a CPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import varied

from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.core.batch import simulate_batch, to_batch_last
from afsmc_jax.core.simulate import SimSetup, run, simulate
from afsmc_jax.native import fused

pytestmark = pytest.mark.skipif(not fused.available(), reason=f"fused kernel: {fused.description()}")

B = 21
N = 300
SETUP = SimSetup(dt=DT, n_steps=N, save_every=0, transient=0.01, steady_start=0.1, residual_window=0.1)


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    fin = np.isfinite(b)
    np.testing.assert_array_equal(np.isfinite(a), fin)
    a, b = a[fin], b[fin]
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30)) if b.size else 0.0


def _assert_matches(got, ref, tol=1e-9):
    """Statuses and failure times equal; every metric and the final state to ``tol`` (of each array's largest)."""
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.t_fail, ref.t_fail)
    for name in ref.metrics._fields:
        assert _rel(getattr(got.metrics, name), getattr(ref.metrics, name)) <= tol, name
    for a, b in zip(got.final, ref.final, strict=True):
        assert _rel(a, b) <= tol


def _pair(dtype, setup=SETUP, n=B):
    sc = workload(n, dtype)
    out = {k: simulate_batch(dataclasses.replace(setup, kernel=k), sc) for k in ("xla", "fused")}
    return out["xla"], out["fused"]


def test_kernel_is_used_and_matches_the_xla_loop_in_float64():
    ref, got = _pair(jnp.float64)
    assert (np.asarray(ref.status) != 0).any() and (np.asarray(ref.status) == 0).any()
    _assert_matches(got, ref)
    # the compiled loop calls the kernel (and "xla" does not)
    sc = to_batch_last(workload(4, jnp.float64))
    hlo = lambda k: jax.jit(lambda s: run(dataclasses.replace(SETUP, kernel=k), s).status).lower(sc).as_text()  # noqa: E731
    assert "afsmc_fused_step_f64" in hlo("fused") and "afsmc_fused_step_f64" in hlo("auto")
    assert "afsmc_fused_step" not in hlo("xla")


def test_matches_with_every_constantvaried():
    sc = varied()
    assert not np.allclose(sc.plant.m, sc.model.m)
    setup = dataclasses.replace(SETUP, n_steps=200)
    ref, got = (simulate_batch(dataclasses.replace(setup, kernel=k), sc) for k in ("xla", "fused"))
    assert (np.asarray(ref.status) == 0).sum() >= 4
    _assert_matches(got, ref)


@pytest.mark.slow  # ~10 s; float64 against the XLA loop runs by default
def test_float32_tracks_float64_as_the_xla_loop_does():
    ref64, _ = _pair(jnp.float64)
    ref, got = _pair(jnp.float32)
    held = (np.asarray(ref64.status) == 0) & (np.asarray(got.status) == 0) & (np.asarray(ref.status) == 0)
    assert held.sum() >= B // 2
    for name in ("sum_e2", "max_e", "sum_u2", "max_q", "sum_hp2"):
        x64 = np.asarray(getattr(ref64.metrics, name))[held]
        err_fused = _rel(np.asarray(getattr(got.metrics, name))[held], x64)
        err_xla = _rel(np.asarray(getattr(ref.metrics, name))[held], x64)
        assert err_fused <= max(3 * err_xla, 1e-4), (name, err_fused, err_xla)


def _same(a, b):
    """The kernel's outputs (status, t_fail, final state) bit for bit; the metrics, which the XLA loop reduces around
    the kernel, to rounding: within 4 ulp of each leaf's largest magnitude. XLA vectorises the reductions differently
    for each batch size, and the high-pass filter's output y = b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2 cancels: its
    state differs by 7.7e-16 of the filter's scale between chunks of 5 and 21 (1.3e-12 of its own value)."""
    for p, q in ((a.status, b.status), (a.t_fail, b.t_fail), *zip(a.final, b.final, strict=True)):
        np.testing.assert_array_equal(p, q)
    eps = np.finfo(np.float64).eps
    for p, q in zip(jax.tree_util.tree_leaves(a.metrics), jax.tree_util.tree_leaves(b.metrics), strict=True):
        q = np.asarray(q)
        scale = np.max(np.abs(q[np.isfinite(q)]), initial=0.0)
        np.testing.assert_allclose(p, q, rtol=1e-15, atol=4 * eps * scale)


@pytest.mark.slow  # ~23 s; each lane computes alone (the generated kernel's lanes: by default)
def test_lanes_are_independent_of_chunks_batches_and_vmap():
    setup = dataclasses.replace(SETUP, kernel="fused", n_steps=80)
    sc = workload(B, jnp.float64)
    whole = simulate_batch(setup, sc)
    for chunk in (5, 8, 16):
        _same(simulate_batch(setup, sc, chunk_size=chunk), whole)
    # vmap over one-sample runs (the kernel gets a leading vmap axis)
    _same(jax.vmap(lambda s: simulate(setup, s))(sc), whole)


def _loss(kernel, lam, A):
    sc = to_batch_last(workload(6, jnp.float64))
    sc = sc._replace(gains=dataclasses.replace(sc.gains, lam=lam, A=A))
    sol = run(dataclasses.replace(SETUP, kernel=kernel, n_steps=30, checkpoint=30), sc)
    return jnp.sum(jnp.where(sol.status == 0, jnp.sum(sol.metrics.sum_e2, axis=0), 0.0))


@pytest.mark.slow  # ~29 s; the fused step's derivatives are the XLA step's jvp by construction (adjoint: by default)
def test_derivatives_are_those_of_the_xla_loop():
    sc = to_batch_last(workload(6, jnp.float64))
    lam, A = sc.gains.lam, sc.gains.A
    # reverse mode through the fused step: tests/test_fused_adjoint.py (its own adjoint against the XLA loop's
    # gradient in the gains and the plant, 1e-10); here forward mode and the value
    j = {k: jax.jit(jax.jacfwd(lambda a, k=k: _loss(k, a * lam, A)))(jnp.float64(1.0)) for k in ("xla", "fused")}
    np.testing.assert_allclose(j["fused"], j["xla"], rtol=1e-12)
    # the value of a non-differentiated fused run is the kernel's, within rounding of the XLA loop's
    v = {k: float(jax.jit(lambda a, b, k=k: _loss(k, a, b))(lam, A)) for k in ("xla", "fused")}
    assert v["fused"] == pytest.approx(v["xla"], rel=1e-10)


@pytest.mark.parametrize(
    "change, setting",
    [
        (dict(control_every=1), "sim.control_period"),
        (dict(method="heun"), "sim.method"),
        (dict(plant_model="paper"), "plant.model"),
    ],
)
def test_auto_falls_back_and_fused_names_the_setting(change, setting):
    auto = dataclasses.replace(SETUP, n_steps=40, **change)
    assert fused.unsupported_setup(auto) is not None
    sc = workload(5, jnp.float64)
    a, x = simulate_batch(auto, sc), simulate_batch(dataclasses.replace(auto, kernel="xla"), sc)
    for p, q in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(x), strict=True):
        np.testing.assert_array_equal(p, q)
    with pytest.raises(ValueError, match=setting):
        dataclasses.replace(auto, kernel="fused")


def test_a_bad_kernel_names_the_key():
    with pytest.raises(ValueError, match="sim.kernel"):
        SimSetup(kernel="gpu")


def test_without_the_native_build_fused_is_refused_and_auto_runs_the_xla_loop(monkeypatch):
    monkeypatch.setattr(fused, "_library", lambda: (None, "no C++ compiler here"))
    with pytest.raises(ValueError, match='sim.kernel = "fused" cannot run this configuration: not available: no C'):
        SimSetup(kernel="fused")
    from conftest import make_scenario

    setup = SimSetup(kernel="auto", n_steps=5, save_every=0)
    from afsmc_jax.core import backends

    monkeypatch.setattr(backends, "_FALLBACKS", {})
    with pytest.warns(backends.KernelFallbackWarning, match="no C"):
        assert backends.choose(setup, make_scenario()) is None
