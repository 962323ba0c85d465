"""JAX's persistent compilation cache for the command-line entry points: a second identical run skips XLA.

The cache lives in ``$AFSMC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/afsmc_jax/xla`` (``~/.cache/afsmc_jax/xla``).
``AFSMC_CACHE_DIR=off`` (or ``0``, ``none``), or ``afsmc --no-cache COMMAND``, switches it off; ``afsmc cache``
shows it and ``afsmc cache clear`` empties it (:mod:`afsmc_jax.app.cache`). Entries are keyed by JAX on the
compiled program, the jax/jaxlib versions, the backend and the XLA flags (so a different device count or a
different machine gets its own entries); a stale entry is never reused for another program. Programs that
compile in under ``MIN_COMPILE_S`` seconds are not stored (they cost more to read than to rebuild).

Library users opt in themselves (``afsmc_jax.runtime.compile_cache.enable()``, or JAX's own
``jax.config.update("jax_compilation_cache_dir", ...)``); importing the package changes no global JAX setting.
"""

from __future__ import annotations

import os
import sys

MIN_COMPILE_S = 0.5
OFF = ("off", "0", "none", "")


def cache_dir() -> str | None:
    """The directory the cache would use, or None when switched off."""
    env = os.environ.get("AFSMC_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in OFF else os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "afsmc_jax", "xla")


def _set_jax(name: str, value) -> None:
    """A JAX setting, without importing JAX: before JAX is imported, its environment variable (JAX reads
    ``NAME.upper()`` when it defines the flag; the command line answers --help and usage errors without JAX);
    after, the config itself."""
    jax = sys.modules.get("jax")
    if jax is not None and hasattr(jax, "config"):
        jax.config.update(name, value)
    else:
        os.environ[name.upper()] = str(value)


def enable(path: str | None = None) -> str | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`cache_dir`); returns the directory used,
    or None if switched off or the directory cannot be created (the run then just compiles, as without a cache)."""
    path = path or cache_dir()
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    _set_jax("jax_compilation_cache_dir", path)
    _set_jax("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    _set_jax("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
