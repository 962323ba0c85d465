"""Warm starts of one run (``afsmc simulate``): what a second identical command would trace again, kept on disk.

A run of (setup, scenario) is traced to a jaxpr, lowered and compiled before it runs, and JAX's persistent
compilation cache (:mod:`afsmc_jax.runtime.compile_cache`) skips only the XLA part. Here the compiled run itself is
kept (``jax.experimental.serialize_executable``: the executable and its input and output structure) under a key of
everything that defines the program and the machine code, and a later process with the same key loads and calls it,
tracing and lowering nothing (0.1 s where calling a ``jax.export``-ed run lowered it again, ~1 s here); the step-size
estimate of the linearised loop, which depends on the scenario's values too, is kept beside it by a key that
includes them.

The key: the setup's repr (every static choice: model, controller, options, method, dt, steps, what is recorded,
the backend), the scenario's structure, shapes and dtypes, the package's source hash
(:func:`afsmc_jax.runtime.provenance.source_hash`), the jax version, the platform, its version, the devices, the
CPU (its model and feature flags: a cache directory shared by machines of other CPUs keys apart) and ``XLA_FLAGS``.
A file that does not load or run (another format, truncated, another machine) is rebuilt. A run is kept only once
its copy, loaded back, has run (it computes that call's result): JAX's persistent cache hands back executables that
do not serialise whole, so where the copy of one fails the run is compiled afresh once, as a program of its own (a
constant output of a random value); a run whose copy still fails runs as a plain jitted run, keeping nothing.
Nothing is kept where the cache is switched off (``AFSMC_CACHE_DIR=off``, ``afsmc --no-cache``) or the warm start
alone is (``AFSMC_WARM=off``), or where the setup's repr holds an object address (a user's controller defined in a
session: no two processes would share the key).
The files are pickles, loaded only from the user's own cache directory (as JAX's own cache does, it trusts it). The
backend is chosen as for any run (:func:`afsmc_jax.core.backends.choose`): its fallback warning and provenance record
stay, and a native backend's custom calls are registered before the kept run is loaded.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import pickle
import platform
import re
import uuid

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import serialize_executable

from afsmc_jax.core import backends
from afsmc_jax.core.simulate import Scenario, SimSetup, simulate
from afsmc_jax.core.solution import Solution
from afsmc_jax.core.stability import stable_dt_estimate
from afsmc_jax.runtime import compile_cache, fileio, provenance

SUBDIR = "warm"
FORMAT = 3  # 1: a jax.export-ed run (.run); 2: the compiled executable (.exe); 3: of (solution, tag)
_ADDRESS = re.compile(r" at 0x[0-9a-f]+")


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


@functools.cache
def _machine() -> str:
    """What the machine code depends on: platform, its version, the devices, the CPU and XLA_FLAGS."""
    cpu = ""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = "".join(sorted({ln for ln in fh if ln.startswith(("model name", "flags", "Features"))}))
    except OSError:
        cpu = platform.processor()
    devices = jax.devices()
    return "\0".join(
        (platform.machine(), devices[0].client.platform_version, str(devices), cpu, os.environ.get("XLA_FLAGS", ""))
    )


def key(setup: SimSetup, sc: Scenario, values: bool = False) -> str | None:
    """The warm-start key of a run (``values``: the scenario's values too, for what depends on them); None where
    the setup cannot be keyed across processes (an object address in its repr)."""
    text = repr(setup)
    if _ADDRESS.search(text):
        return None
    leaves, treedef = jax.tree_util.tree_flatten(sc)
    h = hashlib.sha256()
    for part in (FORMAT, text, str(treedef), jax.__version__, jax.default_backend(), _machine(), _code()):
        h.update(str(part).encode() + b"\0")
    for x in leaves:
        a = np.asarray(x)
        h.update(f"{a.shape}{a.dtype}".encode())
        if values:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _compiled(setup: SimSetup, sc: Scenario, fresh: bool = False):
    """The run of (setup, sc) compiled for flat leaves of the scenario (a jax.stages.Compiled of (solution, tag)).
    ``fresh``: compiled by XLA now, not read from JAX's persistent cache (an executable read from that cache does not
    serialise whole: its copy fails to run, "Function ... not found"): the tag, a constant output, is then a random
    number, so the program is one that no earlier compile wrote to the cache."""
    leaves, treedef = jax.tree_util.tree_flatten(sc)
    tag = uuid.uuid4().int % 2**31 if fresh else 0

    def run(*flat):
        return simulate(setup, jax.tree_util.tree_unflatten(treedef, flat)), jnp.int32(tag)

    return jax.jit(run).lower(*leaves).compile()


def _from_blob(blob: bytes):
    """The kept run, loaded onto the default device, where :func:`_compiled` put it: left to itself,
    ``deserialize_and_load`` loads it for every device of the backend, and with several host devices
    (``--xla_force_host_platform_device_count``) the loaded copy then refuses its one-device arguments ("Expected
    args ... to have 2 shards"), so nothing was ever kept and each run compiled twice."""
    fmt, exe, in_tree, out_tree = pickle.loads(blob)
    if fmt != FORMAT:
        raise ValueError(f"format {fmt}")
    return serialize_executable.deserialize_and_load(exe, in_tree, out_tree, execution_devices=jax.devices()[:1])


def _call(run, leaves) -> Solution:
    """The run's solution, waited for: an executable that cannot run raises here, not later."""
    return jax.block_until_ready(run(*leaves)[0])


def simulate_warm(setup: SimSetup, sc: Scenario) -> Solution:
    """:func:`afsmc_jax.core.simulate.simulate` of (setup, sc), from the compiled run of an earlier process where
    one was kept (see the module doc); the same numbers either way. A run is kept only once its kept copy has run:
    the copy, loaded back, computes this call's solution."""
    d, k = _dir(), key(setup, sc)
    if d is None or k is None:
        return simulate(setup, sc)
    native = backends.choose(setup, sc)  # the fallback warning and record, as for any run
    if native is not None:
        native.available()  # registers its custom calls in this process
    leaves = jax.tree_util.tree_leaves(sc)
    path = os.path.join(d, f"{k}.exe")
    if os.path.isfile(path):
        try:
            with open(path, "rb") as fh:
                return _call(_from_blob(fh.read()), leaves)
        except Exception:  # noqa: BLE001 - another format, a truncated file, another machine's, one that fails to run
            with contextlib.suppress(OSError):
                os.remove(path)
    compiled = None
    for fresh in (False, True):  # from JAX's cache if it has the program; afresh if that copy does not run
        compiled = _compiled(setup, sc, fresh)
        try:
            blob = pickle.dumps((FORMAT, *serialize_executable.serialize(compiled)))
            out = _call(_from_blob(blob), leaves)
        except Exception:  # noqa: BLE001 - an executable that does not serialise, or whose copy does not run
            continue
        with contextlib.suppress(OSError):  # a read-only cache: the run goes on without keeping it
            os.makedirs(d, exist_ok=True)
            fileio.atomic_write(path, lambda fh, b=blob: fh.write(b))
        return out
    return _call(compiled, leaves)  # kept nothing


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
