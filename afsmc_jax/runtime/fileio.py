"""Writing outputs so that a reader never sees half of them: atomic files, staged directories, strict JSON.

* :func:`atomic_write` / :func:`write_json`: a file appears complete or not at all (temporary file next to it,
  fsync, ``os.replace``).
* :func:`staging_dir` + :func:`publish_dir`: a command's whole output directory is written into a temporary
  directory beside it and moved into place at the end; a failure (bad input found late, Ctrl-C) leaves the
  previous output untouched and no temporary directory behind.
* :func:`json_safe`: strict JSON has no inf / nan; they become null (or the strings "inf", "-inf", "nan").
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile

import numpy as np


def json_safe(obj, nonfinite: str = "null"):
    """``obj`` with NumPy scalars as Python numbers and non-finite floats as None ("null") or strings ("string")."""
    if nonfinite not in ("null", "string"):
        raise ValueError(f"nonfinite must be 'null' or 'string', got {nonfinite!r}")
    if isinstance(obj, dict):
        return {str(k): json_safe(v, nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v, nonfinite) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if nonfinite == "null" else str(obj)
    return obj


def atomic_write(path: str, write) -> None:
    """Write via ``write(fh)`` (binary file) into a temporary file next to ``path``, fsync, then ``os.replace``."""
    d = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.tmp-", dir=d)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj, nonfinite: str = "null", default=None) -> None:
    """Strict JSON (no NaN literals), indented, written atomically; ``default`` as in :func:`json.dumps`."""
    text = json.dumps(json_safe(obj, nonfinite), indent=2, allow_nan=False, default=default) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


@contextlib.contextmanager
def staging_dir(out: str):
    """A temporary directory beside ``out`` (same file system, so it can be renamed onto it), removed on exit.

    Created with the permissions ``mkdir`` would give (mkdtemp makes 0700). Whatever :func:`publish_dir` has not
    moved out of it when the block ends -- everything, on an exception -- is deleted.
    """
    parent = os.path.dirname(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.tmp-", dir=parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def publish_dir(tmp: str, out: str, last: str | None = None, prune: bool = False) -> None:
    """Move the staged directory ``tmp`` to ``out``.

    A new ``out`` appears at once (one rename). An existing one has each entry replaced (files by ``os.replace``,
    subdirectories swapped), ``last`` after all others -- the file that marks a complete output, so a reader who
    finds it finds the rest. ``prune`` removes entries of ``out`` that ``tmp`` does not have (stale outputs).
    """
    if not os.path.isdir(out):
        try:
            os.rename(tmp, out)
            return
        except OSError:
            if not os.path.isdir(out):  # created by someone else meanwhile: replace entry by entry below
                raise
    names = sorted(os.listdir(tmp), key=lambda n: n == last)
    if prune:
        for name in set(os.listdir(out)) - set(names):
            path = os.path.join(out, name)
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path, ignore_errors=True)
            else:
                os.unlink(path)
    for name in names:
        src, dst = os.path.join(tmp, name), os.path.join(out, name)
        if os.path.isdir(src):
            if os.path.isdir(dst):
                old = dst + f".old-{os.getpid()}"
                os.rename(dst, old)
                os.rename(src, dst)
                shutil.rmtree(old, ignore_errors=True)
            else:
                if os.path.exists(dst):
                    os.unlink(dst)
                os.rename(src, dst)
        else:
            os.replace(src, dst)
