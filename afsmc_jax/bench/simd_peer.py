"""What a fused step would reach: the Numba peer's closed loop in C++, vectorised across samples.

:mod:`afsmc_jax.bench.numba_peer` fuses the closed loop into one kernel but runs it scalar, one sample per thread.
``simd_kernel.cpp`` is the same computation (same operations in the same order, same inputs: :func:`numba_peer.prepare`)
written for the vector unit: a tile of W samples (8 float64 or 16 float32 lanes with AVX-512) is stepped to the end
together, every intermediate a W-vector in registers or L1, the tiles spread over OpenMP threads, ``exp`` / ``sin``
/ ``cos`` from glibc's vector math. It is the measured answer to "what would a loop body fused into one kernel per
step reach on this CPU", the lever that XLA:CPU does not produce from the project's graph (docs/performance.md).

The loop body is ``afsmc_jax/native/closed_loop.h``, shared with the project's fused step. It is compiled at first use
(:mod:`afsmc_jax.native.build`, with ``-fopenmp``) and loaded with ctypes; without a C++ compiler (or if the build
fails) :func:`available` is False, :func:`bench_simd` returns None and the bench says so.
"""

from __future__ import annotations

import ctypes
import functools
import os
from typing import Any

import numpy as np

from afsmc_jax.bench import numba_peer
from afsmc_jax.bench.peers import numpy_leaves
from afsmc_jax.bench.workload import DT, time_median, workload
from afsmc_jax.native import build

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "simd_kernel.cpp")


@functools.cache
def _library() -> tuple[ctypes.CDLL | None, str, float]:
    """(the loaded library or None, the vector math used or why not, compile seconds in this process)."""
    lib, why = build.library("simd_peer", SOURCE, openmp=True)
    if lib is None:
        return None, why, 0.0
    lib.simd_math.restype = ctypes.c_char_p
    ptr = ctypes.c_void_p
    for name in ("simd_run_f64", "simd_run_f32"):
        fn = getattr(lib, name)
        fn.argtypes = [ptr] * 7 + [ctypes.c_int64, ctypes.c_int64, ctypes.c_int, ctypes.c_int]
        fn.restype = None
    return lib, lib.simd_math().decode(), build.build_seconds("simd_peer")


def available() -> bool:
    return _library()[0] is not None


def why_not() -> str:
    return "" if available() else _library()[1]


def lanes(dtype) -> int:
    lib = _library()[0]
    return int(lib.simd_lanes_f64() if np.dtype(dtype) == np.float64 else lib.simd_lanes_f32())


def simulate_simd(*args: Any, threads: int | None = None, **kw: Any) -> dict[str, np.ndarray]:
    """:func:`numba_peer.simulate_numba` (same inputs and outputs) on the SIMD kernel, with ``threads`` OpenMP
    threads (default: one per core this process may use)."""
    lib, why, _ = _library()
    if lib is None:
        raise RuntimeError(f"the SIMD kernel is not available: {why}")
    P, G, TT, X, M, status, t_fail, uniform = numba_peer.prepare(*args, **kw)
    nt = threads or len(os.sched_getaffinity(0))
    fn = lib.simd_run_f64 if X.dtype == np.float64 else lib.simd_run_f32
    arrs = [np.ascontiguousarray(a) for a in (P, G, TT)]
    fn(*(a.ctypes.data for a in (*arrs, X, M, status, t_fail)), X.shape[0], TT.shape[0], int(uniform), nt)
    return numba_peer.outputs(X, M, status, t_fail)


def bench_simd(B: int, n_steps: int, dtype, repeats: int = 3) -> dict | None:
    """Throughput on the bench workload on every core and on one; None without a compiler."""
    if not available():
        return None

    leaves = numpy_leaves(workload(B, dtype))
    n_all = len(os.sched_getaffinity(0))
    run = lambda nt: simulate_simd(*leaves, dt=DT, n_steps=n_steps, dtype=dtype, threads=nt)  # noqa: E731
    _, med, _ = time_median(lambda: run(n_all), repeats)
    failed = int(np.sum(run(n_all)["status"] != 0))
    _, med1, _ = time_median(lambda: run(1), repeats)
    rate = lambda s: dict(median_s=s, sample_steps_per_s=B * n_steps / s)  # noqa: E731
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=np.dtype(dtype).name,
        threads=n_all,
        lanes=lanes(dtype),
        vector_math=_library()[1],
        all_threads=rate(med),
        one_thread=rate(med1),
        compile_s=_library()[2],
        failed=failed,
    )


def text(res) -> str:
    """Markdown for the bench report from a list of :func:`bench_simd` results (None: not measured)."""
    res = [r for r in (res or []) if r is not None]
    if not res:
        return f"The SIMD kernel (`afsmc_jax/bench/simd_kernel.cpp`) was not measured: {why_not() or 'not run'}."
    rows = [
        f"| {r['dtype']} | {r['lanes']} | {r['all_threads']['sample_steps_per_s']:.3g} ({r['threads']} threads) "
        f"| {r['one_thread']['sample_steps_per_s']:.3g} | {r['failed']} |"
        for r in res
    ]
    b = res[0]
    return (
        "The same closed loop hand-fused and vectorised across samples (C++, a tile of W samples per vector, "
        f"OpenMP threads over the tiles, {b['vector_math']} for exp / sin / cos, no fast-math; "
        f"`afsmc_jax/bench/simd_kernel.cpp`, compiled in {b['compile_s']:.1f} s (0: from the cache)), B = {b['B']}, "
        f"{b['n_steps']} steps of the workload:\n\n"
        "| dtype | lanes W | sample-steps/s, all threads | one thread | samples failed |\n"
        "|---|---|---|---|---|\n" + "\n".join(rows)
    )
