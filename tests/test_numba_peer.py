"""The Numba peer of the bench against the NumPy twin (``simulate_numpy``) on the bench workload.

* float64: status, t_fail, final state and every implemented metric to 1e-9 relative (of each array's largest
  entry), from t = 0 and with a transient; the batch has a sample that diverges (asserted);
* float32: the kernel computes in float32 (outputs float32, no double arithmetic in the compiled kernel) and tracks
  the twin's float32 run to 1e-3;
* the bench entry point and its report text.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from helpers import rel

pytest.importorskip("numba")

from afsmc_jax.bench import numba_peer  # noqa: E402
from afsmc_jax.bench.peers import numpy_leaves  # noqa: E402
from afsmc_jax.bench.workload import DT, workload  # noqa: E402
from afsmc_jax.twins.numpy_reference import simulate_numpy  # noqa: E402

B = 24
N_STEPS = 400  # sample 1 of workload(24) leaves the deflection bound at t = 63 ms
STATES = ("z_final", "zdot_final", "theta_final")
KEYS = numba_peer.METRIC_KEYS + STATES


def _run(dtype, **kw):
    leaves = numpy_leaves(workload(B, dtype))
    opts = dict(dt=DT, n_steps=N_STEPS, dtype=dtype, **kw)
    return numba_peer.simulate_numba(*leaves, **opts), simulate_numpy(*leaves, **opts)


@pytest.fixture(scope="module")
def f64():
    return _run(np.float64)


@pytest.fixture(scope="module")
def f32():
    return _run(np.float32)


def test_float64_matches_the_numpy_twin(f64):
    nb, ref = f64
    assert (ref["status"] != 0).any() and (ref["status"] == 0).any()
    np.testing.assert_array_equal(nb["status"], ref["status"])
    np.testing.assert_array_equal(nb["t_fail"], ref["t_fail"])
    for k in KEYS:
        assert nb[k].shape == ref[k].shape, k
        assert rel(nb[k], ref[k]) <= 1e-9, k


def test_transient_delays_the_metrics():
    transient = 0.05
    nb, ref = _run(np.float64, transient=transient)
    np.testing.assert_array_equal(nb["status"], ref["status"])
    np.testing.assert_array_equal(nb["t_fail"], ref["t_fail"])
    held = nb["status"] == 0
    np.testing.assert_array_equal(nb["n"][held], np.sum(np.arange(N_STEPS) * DT >= transient))
    for k in KEYS:
        assert rel(nb[k], ref[k]) <= 1e-9, k


@pytest.mark.slow  # ~15 s (its own Numba build); float64 by default
def test_float32_computes_in_float32_and_tracks_the_twin(f32, f64):
    nb, ref = f32
    for k, v in nb.items():
        assert v.dtype == (np.int32 if k == "status" else np.float32), k
    # no double-precision arithmetic anywhere in the float32 specialisation (the parfor body is in its IR)
    irs = [ir for sig, ir in numba_peer._kernel().inspect_llvm().items() if str(sig[0].dtype) == "float32"]
    assert irs
    assert not re.search(r"\b(fadd|fsub|fmul|fdiv|fpext|sitofp|uitofp) double\b|to double\b", irs[0])
    # samples far from the bounds in float64 hold; those that fail in float64 fail within a few steps
    ref64 = f64[1]
    far = (ref64["status"] == 0) & (ref64["max_q"].max(axis=1) < 0.5)
    assert far.sum() >= B // 2
    assert (nb["status"][far] == 0).all() and (ref["status"][far] == 0).all()
    bad = ref64["status"] != 0
    assert (nb["status"][bad] != 0).all()
    assert np.all(np.abs(nb["t_fail"][bad] - ref64["t_fail"][bad]) <= 5 * DT)
    held = (nb["status"] == 0) & (ref["status"] == 0)
    for k in KEYS:
        assert rel(nb[k], ref[k], held) <= 1e-3, k


def test_bench_entry_and_text():
    r = numba_peer.bench_numba(8, 20, np.float64, repeats=1)
    assert r["B"] == 8 and r["n_steps"] == 20 and r["dtype"] == "float64" and r["failed"] == 0
    assert r["threads"] >= 1 and r["all_threads"]["sample_steps_per_s"] > 0 and r["one_thread"]["median_s"] > 0
    import numba

    assert numba.get_num_threads() == r["threads"]  # restored after the one-thread run
    t = numba_peer.text([r])
    assert "| float64 |" in t and "one thread" in t
    assert "not installed" in numba_peer.text(None)
