"""The SIMD peer of the bench (the closed loop fused and vectorised across samples, C++) against the NumPy twin.

* float64: status, t_fail, final state and every implemented metric to 1e-9 relative (of each array's largest
  entry), from t = 0 and with a transient; the batch has a sample that diverges (asserted) and is not a multiple of
  the vector width, so a tile mixes failed, held and padding lanes;
* a batch smaller than one tile, and the thread count not changing a bit of the result;
* float32: outputs float32 and track the twin's float32 run to 1e-3 on the samples both hold;
* the bench entry point and its report text.

Skipped when no C++ compiler is installed (the bench then says so).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rel

from afsmc_jax.bench import numba_peer, simd_peer
from afsmc_jax.bench.peers import numpy_leaves
from afsmc_jax.bench.workload import DT, workload
from afsmc_jax.twins.numpy_reference import simulate_numpy

pytestmark = pytest.mark.skipif(not simd_peer.available(), reason=f"SIMD kernel: {simd_peer.why_not()}")

B = 21
N_STEPS = 400  # sample 1 of the workload leaves the deflection bound at t = 63 ms
KEYS = numba_peer.METRIC_KEYS + ("z_final", "zdot_final", "theta_final")


def _run(dtype, B=B, **kw):
    leaves = numpy_leaves(workload(B, dtype))
    opts = dict(dt=DT, n_steps=N_STEPS, dtype=dtype, **kw)
    return simd_peer.simulate_simd(*leaves, **opts), simulate_numpy(*leaves, **opts)


def _assert_matches(got, ref, tol=1e-9):
    np.testing.assert_array_equal(got["status"], ref["status"])
    np.testing.assert_array_equal(got["t_fail"], ref["t_fail"])
    for k in KEYS:
        assert got[k].shape == ref[k].shape, k
        assert rel(got[k], ref[k]) <= tol, k


def test_float64_matches_the_numpy_twin():
    got, ref = _run(np.float64)
    assert (ref["status"] != 0).any() and (ref["status"] == 0).any()
    assert B % simd_peer.lanes(np.float64) != 0 or simd_peer.lanes(np.float64) == 1
    _assert_matches(got, ref)


def test_transient_and_a_batch_below_one_tile():
    got, ref = _run(np.float64, B=3, transient=0.05)
    _assert_matches(got, ref)
    held = got["status"] == 0
    np.testing.assert_array_equal(got["n"][held], np.sum(np.arange(N_STEPS) * DT >= 0.05))


def test_threads_do_not_change_the_result():
    leaves = numpy_leaves(workload(B, np.float64))
    a, b = (simd_peer.simulate_simd(*leaves, dt=DT, n_steps=50, threads=t) for t in (1, 2))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_float32_tracks_the_twin():
    got, ref = _run(np.float32)
    for k, v in got.items():
        assert v.dtype == (np.int32 if k == "status" else np.float32), k
    held = (got["status"] == 0) & (ref["status"] == 0)
    assert held.sum() >= B // 2
    for k in KEYS:
        assert rel(got[k], ref[k], held) <= 1e-3, k


def test_bench_entry_and_text():
    r = simd_peer.bench_simd(8, 20, np.float64, repeats=1)
    assert r["B"] == 8 and r["n_steps"] == 20 and r["dtype"] == "float64" and r["failed"] == 0
    assert r["lanes"] >= 1 and r["all_threads"]["sample_steps_per_s"] > 0 and r["one_thread"]["median_s"] > 0
    t = simd_peer.text([r])
    assert "| float64 |" in t and "one thread" in t
    assert "not measured" in simd_peer.text(None)
