"""What produced a result: the commit of the code (and whether its tree had uncommitted changes), the command line,
package and library versions, machine, backend. Written beside every output (``versions.json`` or a
``versions`` entry)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import jax
import numpy as np

from afsmc_jax import __version__

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# what "the code" is: a change under these paths makes the tree dirty (results/ and docs/ do not)
CODE_PATHS = ("afsmc_jax", "experiments", "configs", "pyproject.toml")


def git_state(repo: str = REPO) -> dict:
    """{"commit": HEAD, "dirty": uncommitted changes to the code, "code": the identity of the code at HEAD} of the
    checkout the package runs from; all None outside a git checkout (e.g. an installed wheel).

    "code" hashes the git trees of :data:`CODE_PATHS` at HEAD: two commits that differ only in results/ or docs/
    (committing a result, say) have the same code, so results made at either are results of one code version."""

    def git(*args):
        return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, timeout=10, check=True).stdout

    try:
        commit = git("rev-parse", "HEAD").strip()
        dirty = bool(git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS).strip())
        trees = git("rev-parse", *(f"HEAD:{p}" for p in CODE_PATHS)).split()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None, "code": None}
    import hashlib

    code = hashlib.sha256(" ".join(trees).encode()).hexdigest()
    return {"commit": commit, "dirty": dirty, "code": code}


def command_line() -> str:
    """The command that is running, as typed (program name without its directory)."""
    return " ".join([os.path.basename(sys.argv[0]) if sys.argv else "python", *sys.argv[1:]])


def versions() -> dict:
    import matplotlib
    import optax

    return {
        "git": git_state(),
        "command": command_line(),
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
        "fused_kernel": _fused(),
    }


def _fused() -> str:
    """What sim.kernel = "auto" / "fused" runs here (afsmc_jax/native/fused.py): lanes and math, or why not."""
    from afsmc_jax.native import fused

    return fused.description()


def _jaxlib_version():
    try:
        import jaxlib

        return jaxlib.__version__
    except Exception:  # pragma: no cover
        return None
