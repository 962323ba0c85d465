"""What produced a result: the commit of the code (and whether its tree had uncommitted changes), the command line,
package and library versions, machine, backend. Written beside every output (``versions.json`` or a
``versions`` entry)."""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys
from importlib.metadata import version as _dist_version

import jax
import numpy as np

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

    code = hashlib.sha256(" ".join(trees).encode()).hexdigest()
    return {"commit": commit, "dirty": dirty, "code": code}


PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the afsmc_jax package directory
SOURCE_SUFFIXES = (".py", ".cpp", ".h")


def source_hash(package: str = PACKAGE) -> str:
    """sha256 of the package's source as it is on disk (every .py, .cpp and .h under afsmc_jax/, by relative path
    and contents): the code that computes, committed or not, in a checkout or an installed wheel alike."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(package):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(SOURCE_SUFFIXES):
                path = os.path.join(root, name)
                h.update(os.path.relpath(path, package).replace(os.sep, "/").encode() + b"\0")
                with open(path, "rb") as fh:
                    h.update(fh.read() + b"\0")
    return h.hexdigest()


def code_version() -> dict:
    """{"commit", "dirty", "source"}: the code that makes a result, recorded with every resumable unit (a sweep's
    chunk, a tuning run, a worst-case search) so that a resume can tell whether it runs the same code.

    "source" (:func:`source_hash`) decides; commit and dirty (:func:`git_state`) name it for a reader."""
    g = git_state()
    return {"commit": g["commit"], "dirty": g["dirty"], "source": source_hash()}


def describe_code(v: dict | None) -> str:
    """A code version in words: 'commit 1a2b3c4d5e6f (+ uncommitted changes), source 0f9e8d7c6b5a'."""
    if not v:
        return "an unrecorded code version"
    commit = (v.get("commit") or "no commit")[:12]
    dirty = " (+ uncommitted changes)" if v.get("dirty") else ""
    return f"commit {commit}{dirty}, source {str(v.get('source'))[:12]}"


def command_line() -> str:
    """The command that is running, as typed (program name without its directory)."""
    return " ".join([os.path.basename(sys.argv[0]) if sys.argv else "python", *sys.argv[1:]])


_RECORDS: dict = {}  # name -> fn() of what the layers above add to versions() (core: the backend, its fallbacks)


def register(name: str, fn) -> None:
    """Add ``name: fn()`` to every :func:`versions` record (a layer above runtime records what it knows)."""
    _RECORDS[name] = fn


def records() -> dict:
    """What the layers above have registered (:func:`register`), evaluated now: part of :func:`versions`."""
    return {name: fn() for name, fn in _RECORDS.items()}


def versions() -> dict:
    """The record of the code and the machine that make a result (versions.json, and inside every data file)."""
    return {
        "git": git_state(),
        "source": source_hash(),
        "command": command_line(),
        "afsmc_jax": _dist_version("afsmc_jax"),
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or _jaxlib_version(),
        "numpy": np.__version__,
        # the installed distributions' versions (importlib.metadata): no import of either, which costs 0.2 s
        "optax": _dist_version("optax"),
        "matplotlib": _dist_version("matplotlib"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        **records(),
    }


def _jaxlib_version():
    try:
        import jaxlib  # deferred: guarded, an install without it still records versions

        return jaxlib.__version__
    except Exception:  # pragma: no cover
        return None
