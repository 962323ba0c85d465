"""Writing outputs so that a reader never sees half of them: atomic files, staged directories, strict JSON.

* :func:`atomic_write` / :func:`write_json`: a file appears complete or not at all (temporary file next to it,
  fsync, ``os.replace``).
* :func:`staging_dir` + :func:`publish_dir`: a command's whole output directory is written into a temporary
  directory beside it and moved into place at the end; a failure (bad input found late, Ctrl-C) leaves the
  previous output untouched and no temporary directory behind.
* :func:`json_safe`: strict JSON has no inf / nan; they become null (or the strings "inf", "-inf", "nan").
* Ownership: a command writes only under its ``--out`` and deletes only what it wrote there itself. Every published
  directory holds :data:`OWNED` (``.afsmc-outputs.json``), the list of the entries the command wrote; the next run
  replaces those and removes the ones it no longer writes, and never touches anything else. A non-empty ``--out``
  without that list was not written by afsmc: :func:`check_out` refuses it before any compute.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile

import numpy as np

OWNED = ".afsmc-outputs.json"


class OutputError(ValueError):
    """An output directory this command may not write into; the message names the option (``--out``)."""


def owned(out: str) -> set[str] | None:
    """The entries of ``out`` that an afsmc command wrote (from its :data:`OWNED` list), or None if it has none."""
    try:
        with open(os.path.join(out, OWNED)) as fh:
            return set(json.load(fh)["entries"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def check_out(out: str, option: str = "--out") -> None:
    """Refuse an output path that is a file, or a non-empty directory that no afsmc command wrote (no OWNED list):
    writing into it could replace files the user put there. Call it before any compute."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise OutputError(f"{option}: {out} exists and is not a directory")
    if os.path.isdir(out) and os.listdir(out) and owned(out) is None:
        raise OutputError(
            f"{option}: {out} is not empty and was not written by afsmc (it has no {OWNED}); "
            "choose a new or empty directory"
        )


def claim(out: str, name: str, command: str | None = None) -> None:
    """Add ``name`` to the entries of ``out`` (a directory :func:`check_out` accepts: ours or empty) that an afsmc
    command wrote: a file written there before the output is published (a resumable run's checkpoint), which the
    published output then replaces (:func:`publish_dir` removes the entries it no longer writes)."""
    check_out(out)  # not ours: refuses
    try:
        with open(os.path.join(out, OWNED)) as fh:
            record = json.load(fh)
    except (OSError, ValueError):
        record = {"entries": [], "command": command}
    if name not in record["entries"]:
        write_json(os.path.join(out, OWNED), {**record, "entries": sorted({*record["entries"], name})})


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


# JSON files of a published directory that are not data: configs to rerun, the sweep's manifest and chunks (whose code
# versions are per chunk), the versions record itself and the list of entries
_NOT_DATA = ("config.json", "manifest.json", "versions.json", OWNED)


def stamp_versions(root: str) -> list[str]:
    """Give every JSON data file under ``root`` (a dict at the top) the record of the code that wrote it, as its
    ``versions`` entry, where it has none: ``root``'s versions.json if the command wrote one, else
    :func:`afsmc_jax.runtime.provenance.versions` now. So a data file copied out of its directory, without versions.json
    beside it, still names its commit. Returns the paths stamped."""
    paths = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if d != "chunks"]
        paths += [os.path.join(dirpath, f) for f in filenames if f.endswith(".json") and f not in _NOT_DATA]
    record, stamped = None, []
    for path in sorted(paths):
        try:
            with open(path) as fh:
                data = json.load(fh)
        except (OSError, ValueError):
            continue
        if not isinstance(data, dict) or "versions" in data:
            continue
        if record is None:
            try:
                with open(os.path.join(root, "versions.json")) as fh:
                    record = json.load(fh)
            except (OSError, ValueError):
                from afsmc_jax.runtime.provenance import versions  # deferred: loads JAX, not needed by --help

                record = versions()
        data["versions"] = record
        text = json.dumps(data, indent=1) + "\n"
        atomic_write(path, lambda fh, text=text: fh.write(text.encode()))
        stamped.append(path)
    return stamped


def publish_dir(tmp: str, out: str, last: str | None = None, command: str | None = None) -> None:
    """Move the staged directory ``tmp`` to ``out``, with the list of its entries (:data:`OWNED`).

    A new ``out`` appears at once (one rename). An existing one (afsmc's own: :func:`check_out`) has each entry
    replaced (files by ``os.replace``, subdirectories swapped), ``last`` after all others -- the file that marks a
    complete output, so a reader who finds it finds the rest; then the entries the previous run wrote and this one
    did not are removed. Entries that no afsmc command wrote are never touched.
    """
    names = sorted((n for n in os.listdir(tmp) if n != OWNED), key=lambda n: n == last)
    stamp_versions(tmp)
    write_json(os.path.join(tmp, OWNED), {"entries": names, "command": command})
    if not os.path.isdir(out):
        try:
            os.rename(tmp, out)
            return
        except OSError:
            if not os.path.isdir(out):  # created by someone else meanwhile: replace entry by entry below
                raise
    check_out(out)
    previous = owned(out) or set()
    for name in [*names, OWNED]:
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
    for name in previous - set(names):  # stale outputs of an earlier run: ours, so ours to remove
        path = os.path.join(out, name)
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
        elif os.path.lexists(path):
            os.unlink(path)
