"""One JAX host device per CPU core, so that batches can be spread over all cores (see simulate_batch).

XLA's CPU client exposes one device unless ``--xla_force_host_platform_device_count`` is set before the
backend starts; a single device runs one chunk at a time. The command-line entry points that run batches
(``afsmc sweep``, ``tune``, ``bench``) call :func:`use_all_cores` first. It does nothing if the flag is
already given (the user's choice wins), if the backend has already started, or if ``AFSMC_DEVICES`` is set
(an explicit count, e.g. ``AFSMC_DEVICES=1`` for one device).
"""

from __future__ import annotations

import os
import sys

FLAG = "--xla_force_host_platform_device_count"
_BEFORE: list[str | None] = []  # XLA_FLAGS as it was before use_all_cores added the device count (once it did)


def use_all_cores() -> int | None:
    """Request one host device per core; returns the count requested, or None if nothing was changed."""
    if FLAG in os.environ.get("XLA_FLAGS", ""):
        return None
    if "jax" in sys.modules:  # without JAX imported no backend has started (and this does not import it)
        try:
            from jax._src import xla_bridge  # deferred: JAX must not load before the flag is set

            if xla_bridge.backends_are_initialized():
                return None
        except (ImportError, AttributeError):  # private API moved: only set the flag (harmless once started)
            pass
    n = int(os.environ.get("AFSMC_DEVICES", 0)) or (os.cpu_count() or 1)
    _BEFORE[:] = [os.environ.get("XLA_FLAGS")]
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" {FLAG}={n}").strip()
    return n


def user_environment() -> dict[str, str]:
    """This process's environment as the user gave it: without the device count :func:`use_all_cores` added (a
    child process that measures a command, e.g. the bench's start-up of ``afsmc simulate``, runs what a user runs)."""
    env = dict(os.environ)
    if _BEFORE:
        if _BEFORE[0] is None:
            env.pop("XLA_FLAGS", None)
        else:
            env["XLA_FLAGS"] = _BEFORE[0]
    return env
