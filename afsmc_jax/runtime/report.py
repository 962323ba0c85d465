"""Writing a study's report and the files beside it, as the experiments (``experiments/*.py``) do.

* numbers for the text: :func:`num` (a format spec; "n/a" where the data hold none) and :func:`pct`;
* markdown tables: :func:`row` and :func:`table` (header cells, rows of cells -> the table's lines);
* the output directory: :func:`checked_out` before any compute, :func:`publishing` around the writing (a staged
  directory published at the end, REPORT.md last: :mod:`afsmc_jax.runtime.fileio`);
* beside the report: :func:`save_data` (strict JSON, read back: the report is written from the file alone),
  :func:`save_json` (a config or a record), :func:`save_versions` (versions.json) and :func:`save_report`
  (REPORT.md and the numbers it quoted); :func:`figure`, a matplotlib figure saved on leaving the block.
"""

from __future__ import annotations

import contextlib
import json
import math
import os

from afsmc_jax.runtime.fileio import OutputError, check_out, json_safe, publish_dir, staging_dir, write_json


def num(x, spec: str = ".4g", missing: str = "n/a") -> str:
    """``x`` formatted with ``spec`` (as :func:`format`); ``missing`` where there is no number: None (null in a data
    file) or a non-finite float."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return missing
    return format(x, spec)


def pct(x) -> str:
    """A fraction as a percentage that never reads 100 % (or 0 %) unless it is exactly that: 0.9997 -> 99.97 %."""
    if x is None or not math.isfinite(x):
        return "n/a"
    if x in (0.0, 1.0):
        return f"{100 * x:.0f} %"
    digits = 3
    while digits < 9 and float(f"{100 * x:.{digits}g}") in (0.0, 100.0):
        digits += 1
    return f"{100 * x:.{digits}g} %"


def row(cells) -> str:
    """One markdown table row: ``| a | b |`` (an empty cell: ``| |``)."""
    return "|" + "".join(f" {c} |" if str(c) else " |" for c in cells)


def table(header, rows) -> list[str]:
    """A markdown table's lines: the header, its rule (``|---|---|``) and one line per row of cells."""
    header = list(header)
    return [row(header), "|" + "---|" * len(header), *(row(r) for r in rows)]


def checked_out(out: str, error) -> str:
    """``out`` as an absolute path, refused through ``error(message)`` (an ``ArgumentParser.error``) where
    :func:`~afsmc_jax.runtime.fileio.check_out` refuses it. Call it before any compute."""
    out = os.path.abspath(out)
    try:
        check_out(out)
    except OutputError as exc:
        error(str(exc))
    return out


@contextlib.contextmanager
def publishing(out: str, command: str, last: str = "REPORT.md"):
    """A staging directory for the outputs, published onto ``out`` when the block ends (``last`` moved last; the
    list of entries names ``command``); an exception leaves ``out`` as it was."""
    with staging_dir(out) as tmp:
        yield tmp
        publish_dir(tmp, out, last=last, command=command)


def save_data(directory: str, name: str, obj) -> dict:
    """``obj`` as strict JSON (non-finite floats as null) in ``directory/name``, and that file read back: what the
    report is written from, so that it holds only what the data file holds."""
    path = os.path.join(directory, name)
    write_json(path, obj)
    with open(path) as fh:
        return json.load(fh)


def save_json(path: str, obj, indent: int = 1) -> None:
    """``obj`` as :func:`json.dump` writes it: a config or a record beside a report."""
    with open(path, "w") as fh:
        json.dump(obj, fh, indent=indent)


def save_versions(directory: str, indent: int = 1, **extra) -> None:
    """``directory/versions.json``: :func:`afsmc_jax.runtime.provenance.versions` (the code, the machine, the
    backend), with ``extra`` entries."""
    from afsmc_jax.runtime.provenance import versions  # deferred: loads JAX (the backend it records)

    save_json(os.path.join(directory, "versions.json"), json_safe({**versions(), **extra}), indent)


def save_report(directory: str, text: str, quoted=None) -> None:
    """``directory/REPORT.md``, and the numbers its sentences derived (a :class:`~afsmc_jax.runtime.quoted.Quoted`,
    as quoted.json) where given."""
    with open(os.path.join(directory, "REPORT.md"), "w") as fh:
        fh.write(text)
    if quoted is not None:
        quoted.write(directory)


@contextlib.contextmanager
def figure(path: str, *args, dpi: int = 110, **kwargs):
    """``(fig, axes)`` of ``plt.subplots(*args, **kwargs)`` (Agg), laid out tight and saved to ``path`` when the
    block ends; closed either way."""
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    fig, axes = plt.subplots(*args, **kwargs)
    try:
        yield fig, axes
        fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
