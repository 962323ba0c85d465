"""What produced a result: package and library versions, machine, backend. Written beside every output."""

from __future__ import annotations

import os
import platform

import jax
import numpy as np

from afsmc_jax import __version__


def versions() -> dict:
    import matplotlib
    import optax

    return {
        "afsmc_jax": __version__,
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or _jaxlib_version(),
        "numpy": np.__version__,
        "optax": optax.__version__,
        "matplotlib": matplotlib.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


def _jaxlib_version():
    try:
        import jaxlib

        return jaxlib.__version__
    except Exception:  # pragma: no cover
        return None
