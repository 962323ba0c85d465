"""The start-up of ``afsmc simulate`` (the paper's run), cold and warm, with and without the warm start
(:mod:`afsmc_jax.core.warm`), measured in one bench run: each command a fresh process of this Python, on an empty
cache directory of its own first, then ``repeats`` more on the same directory. The warm start is switched off by
``AFSMC_WARM=off`` (the XLA cache alone, what the project had before it). The processes get the user's environment,
not the bench's one host device per core (:func:`afsmc_jax.runtime.hostdevices.user_environment`): what a user's
``afsmc simulate`` runs on."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from afsmc_jax.runtime import hostdevices


def _times(env: dict, out: str, runs: int, sets: tuple) -> list[float]:
    argv = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", "simulate"]
    argv += [a for s in sets for a in ("--set", s)] + ["--out", out]
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(argv, env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return times


def bench_startup(repeats: int = 3, sets: tuple = ()) -> dict:
    """{mode: {"cold_s", "warm_s" (list), "warm_median_s"}} for mode "warm start" and "XLA cache only"."""
    base = hostdevices.user_environment()
    res = {"command": "afsmc simulate " + " ".join(f"--set {s}" for s in sets) + " --out DIR", "repeats": repeats,
           "xla_flags": base.get("XLA_FLAGS", "")}  # fmt: skip
    for mode, extra in (("warm_start", {}), ("xla_cache_only", {"AFSMC_WARM": "off"})):
        with tempfile.TemporaryDirectory(prefix="afsmc-startup-") as d:
            env = dict(base, AFSMC_CACHE_DIR=os.path.join(d, "cache"), **extra)
            t = _times(env, os.path.join(d, "run"), 1 + repeats, sets)
        res[mode] = {"cold_s": t[0], "warm_s": t[1:], "warm_median_s": float(np.median(t[1:]))}
    return res


__all__ = ["bench_startup"]
