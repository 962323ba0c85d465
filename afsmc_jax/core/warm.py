"""Warm starts of one run (``afsmc simulate``): what a second identical command would trace again, kept on disk.

A run of (setup, scenario) is traced to a jaxpr and lowered before XLA sees it, and JAX's persistent compilation
cache (:mod:`afsmc_jax.runtime.compile_cache`) skips only the XLA part. Here the run itself is exported
(``jax.export``: the lowered program, its input and output structure) under a key of everything that defines the
program, and a later process with the same key deserialises and calls it, tracing nothing; the step-size estimate
of the linearised loop, which depends on the scenario's values too, is kept beside it by a key that includes them.

The key: the setup's repr (every static choice: model, controller, options, method, dt, steps, what is recorded,
the backend), the scenario's structure, shapes and dtypes, the package's source hash
(:func:`afsmc_jax.runtime.provenance.source_hash`), the jax version and the platform. A file that does not load
(another format, truncated) is rebuilt. Nothing is kept where the cache is switched off (``AFSMC_CACHE_DIR=off``,
``afsmc --no-cache``) or the warm start alone is (``AFSMC_WARM=off``), or where the setup's repr holds an object
address (a user's controller defined in a session: no two processes would share the key). The backend is chosen as
for any run (:func:`afsmc_jax.core.backends.choose`): its fallback warning and provenance record stay, and a native
backend's custom calls are registered before the exported run is called.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re

import jax
import numpy as np
from jax import export

from afsmc_jax.core import backends
from afsmc_jax.core.simulate import Scenario, SimSetup, simulate
from afsmc_jax.core.solution import Metrics, Solution
from afsmc_jax.core.stability import stable_dt_estimate
from afsmc_jax.runtime import compile_cache, fileio, provenance

SUBDIR = "warm"
FORMAT = 1
_ADDRESS = re.compile(r" at 0x[0-9a-f]+")

# the output structure a deserialised run rebuilds (registered once per process)
export.register_namedtuple_serialization(Solution, serialized_name="afsmc_jax.Solution")
export.register_namedtuple_serialization(Metrics, serialized_name="afsmc_jax.Metrics")


def _dir() -> str | None:
    """``<cache>/warm``, or None where the cache is off or the warm start alone is (``AFSMC_WARM=off``: the bench
    measures the XLA cache without it)."""
    d = compile_cache.cache_dir()
    if d is None or os.environ.get("AFSMC_WARM", "").strip().lower() in ("off", "0", "none"):
        return None
    return os.path.join(d, SUBDIR)


@functools.cache
def _code() -> str:
    return provenance.source_hash()


def key(setup: SimSetup, sc: Scenario, values: bool = False) -> str | None:
    """The warm-start key of a run (``values``: the scenario's values too, for what depends on them); None where
    the setup cannot be keyed across processes (an object address in its repr)."""
    text = repr(setup)
    if _ADDRESS.search(text):
        return None
    leaves, treedef = jax.tree_util.tree_flatten(sc)
    h = hashlib.sha256()
    for part in (FORMAT, text, str(treedef), jax.__version__, jax.default_backend(), _code()):
        h.update(str(part).encode() + b"\0")
    for x in leaves:
        a = np.asarray(x)
        h.update(f"{a.shape}{a.dtype}".encode())
        if values:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _exported(setup: SimSetup, sc: Scenario, native):
    leaves, treedef = jax.tree_util.tree_flatten(sc)

    def run(*flat):
        return simulate(setup, jax.tree_util.tree_unflatten(treedef, flat))

    checks = [export.DisabledSafetyCheck.custom_call(t) for t in (native.target_names() if native is not None else ())]
    return export.export(jax.jit(run), disabled_checks=checks)(*leaves)


def simulate_warm(setup: SimSetup, sc: Scenario) -> Solution:
    """:func:`afsmc_jax.core.simulate.simulate` of (setup, sc), from the exported run of an earlier process where
    one was kept (see the module doc); the same numbers either way."""
    d, k = _dir(), key(setup, sc)
    if d is None or k is None:
        return simulate(setup, sc)
    native = backends.choose(setup, sc)  # the fallback warning and record, as for any run
    if native is not None:
        native.available()  # registers its custom calls in this process
    path = os.path.join(d, f"{k}.run")
    exp = None
    if os.path.isfile(path):
        try:
            with open(path, "rb") as fh:
                exp = export.deserialize(bytearray(fh.read()))
        except Exception:  # noqa: BLE001 - a file of another format or a truncated one: rebuilt below
            exp = None
    if exp is None:
        exp = _exported(setup, sc, native)
        try:
            os.makedirs(d, exist_ok=True)
            blob = bytes(exp.serialize())
            fileio.atomic_write(path, lambda fh: fh.write(blob))
        except OSError:  # a read-only cache: the run goes on without keeping it
            pass
    return exp.call(*jax.tree_util.tree_leaves(sc))


def stable_dt_warm(setup: SimSetup, sc: Scenario) -> float:
    """:func:`afsmc_jax.core.stability.stable_dt_estimate` of (setup, sc), kept by a key of its values too."""
    d, k = _dir(), key(setup, sc, values=True)
    path = None if d is None or k is None else os.path.join(d, f"{k}.dt.json")
    if path is not None and os.path.isfile(path):
        try:
            with open(path) as fh:
                return float(json.load(fh)["dt_stable"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    dt = float(stable_dt_estimate(setup, sc))
    if path is not None:
        try:
            os.makedirs(d, exist_ok=True)
            fileio.write_json(path, {"dt_stable": dt}, nonfinite="string")
        except OSError:
            pass
    return dt


__all__ = ["key", "simulate_warm", "stable_dt_warm"]
