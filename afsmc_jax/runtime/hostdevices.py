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
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" {FLAG}={n}").strip()
    return n
