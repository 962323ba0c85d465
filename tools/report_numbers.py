"""Every number a report states, against the numbers its data files hold.

``python tools/report_numbers.py [RESULTS] [--section S] [--show]``

A section of results/ is a REPORT.md beside the data it was written from (JSON and CSV files, any depth, chunks
excluded). A number in the report's prose or tables is *supported* when a number of the data rounds to it at the
precision it is printed with: the value itself, or the value in another unit prefix or as a percentage (times
10^k for k in 0, +-2, +-3, +-6, +-9), of either sign. Numbers inside code spans (commands, file names) and link or
image targets are not read; integers up to 10 in magnitude are structural (figure numbers, counts of items) and
dotted version strings are skipped. An unsupported number is one the report's generator computed or typed without
writing it to the data beside the report: a derived ratio, a constant in a sentence, or a number left over from
an earlier run. The check is one-sided -- a supported number may still be the wrong one of the data -- so it catches
numbers that come from nowhere, not numbers read from the wrong place.

Exit status 1 when some section holds an unsupported number (listed, with ``--show`` in context).
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import re
import sys
import warnings

import numpy as np
import pandas as pd

NUMBER = re.compile(r"(?<![\w.])[-+\u2212]?\d+(?:,\d{3})*(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.]*\d)")
SCALES = (1.0, 1e-2, 1e2, 1e-3, 1e3, 1e-6, 1e6, 1e-9, 1e9)
STRUCTURAL = 10  # integers up to this magnitude are not claims read from the data
MAX_CSV_BYTES = 20e6


def _parse(token: str) -> float | None:
    try:
        return float(token.replace(",", "").replace("\u2212", "-"))
    except ValueError:
        return None


def _walk(obj, out: list) -> None:
    stack = [obj]
    while stack:
        x = stack.pop()
        if isinstance(x, dict):
            stack.extend(x.values())
            stack.extend(x.keys())
        elif isinstance(x, list):
            stack.extend(x)
        elif isinstance(x, bool) or x is None:
            continue
        elif isinstance(x, (int, float)):
            out.append(float(x))
        elif isinstance(x, str):
            out.extend(v for v in map(_parse, NUMBER.findall(x)) if v is not None)


def _csv_numbers(path: str) -> list:
    """The numbers of a CSV file's cells, each read as :func:`_parse` reads it (the header too). A column pandas
    reads as numbers is taken as they are (its C parser: ~3x faster than float() per cell on the
    sweeps' tables); every other column, and a file pandas cannot read, cell by cell."""
    with open(path, newline="") as fh:
        header = next(csv.reader(fh), [])
    try:
        with warnings.catch_warnings():  # a row longer than the header: pandas would drop cells with a warning
            warnings.simplefilter("error", pd.errors.ParserWarning)
            df = pd.read_csv(path, header=None, skiprows=1, names=list(range(len(header))), index_col=False,
                             keep_default_na=False, na_values=[""])  # fmt: skip
    except (pd.errors.ParserError, pd.errors.ParserWarning, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError):
        return _csv_numbers_slow(path)
    out = [v for v in map(_parse, header) if v is not None]
    for name in df.columns:
        col = df[name]
        if col.dtype.kind in "iuf":
            out.extend(col.to_numpy(np.float64)[col.notna().to_numpy()].tolist())
        elif col.dtype.kind == "O":
            out.extend(v for v in map(_parse, col.dropna().astype(str)) if v is not None)
    return out


def _csv_numbers_slow(path: str) -> list:
    """The numbers of a CSV file, cell by cell (csv.reader, :func:`_parse`)."""
    with open(path, newline="") as fh:
        return [v for row in csv.reader(fh) for v in map(_parse, row) if v is not None]


def data_numbers(section_dir: str) -> np.ndarray:
    """Sorted unique numbers of every JSON and CSV file under a section (values, keys, numbers inside strings)."""
    vals: list[float] = []
    for path in glob.glob(os.path.join(section_dir, "**", "*"), recursive=True):
        if os.sep + "chunks" + os.sep in path or os.path.isdir(path):
            continue
        if path.endswith(".json"):
            try:
                with open(path) as fh:
                    _walk(json.load(fh), vals)
            except (OSError, ValueError):
                continue
        elif path.endswith(".csv") and os.path.getsize(path) <= MAX_CSV_BYTES:
            vals.extend(_csv_numbers(path))
    arr = np.asarray(vals, np.float64)
    return np.unique(arr[np.isfinite(arr)])


def report_text(text: str) -> str:
    """The prose and tables of a report: code spans, image and link targets removed."""
    text = re.sub(r"```.*?```", " ", text, flags=re.S)
    text = re.sub(r"`[^`]*`", " ", text)
    text = re.sub(r"!\[[^\]]*\]\([^)]*\)", " ", text)
    return re.sub(r"\]\([^)]*\)", "]", text)


def supported(token: str, data: np.ndarray) -> bool:
    """Whether a number of ``data`` rounds to ``token`` at its printed precision (in some unit prefix, either sign)."""
    v = _parse(token)
    if v is None:
        return True
    s = token.replace(",", "").lstrip("+-\u2212").lower()
    mant, _, exp = s.partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    half = 0.5 * 10.0 ** ((int(exp) if exp else 0) - decimals) * (1 + 1e-9)
    for scale in SCALES:
        for sign in (1.0, -1.0):
            c, tol = sign * v * scale, half * scale + 1e-12 * abs(v * scale)
            i = np.searchsorted(data, c - tol)
            if i < data.size and data[i] <= c + tol:
                return True
    return False


def unsupported(section_dir: str) -> list[tuple[str, str]]:
    """(token, context) of every number of the section's REPORT.md that its data do not hold."""
    with open(os.path.join(section_dir, "REPORT.md")) as fh:
        text = report_text(fh.read())
    data = data_numbers(section_dir)
    out = []
    for m in NUMBER.finditer(text):
        tok = m.group()
        v = _parse(tok)
        if v is None or (float(v).is_integer() and abs(v) <= STRUCTURAL and "." not in tok and "e" not in tok.lower()):
            continue
        if not supported(tok, data):
            out.append((tok, " ".join(text[max(0, m.start() - 70) : m.end() + 20].split())))
    return out


def sections(results: str) -> list[str]:
    return sorted(d for d in os.listdir(results) if os.path.isfile(os.path.join(results, d, "REPORT.md")))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", default=os.path.join(os.path.dirname(__file__), "..", "results"))
    ap.add_argument("--section", action="append", help="only these sections (repeatable)")
    ap.add_argument("--show", action="store_true", help="print each unsupported number in its context")
    args = ap.parse_args(argv)
    bad = 0
    for name in args.section or sections(args.results):
        found = unsupported(os.path.join(args.results, name))
        bad += len(found)
        print(f"{name}: {len(found)} unsupported" + (f": {sorted({t for t, _ in found})}" if found else ""))
        if args.show:
            for tok, ctx in found:
                print(f"    {tok:>12}  ... {ctx} ...")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
