"""The per-sample table of a sweep: its columns, ``samples.parquet`` (and ``samples.csv``) written by streaming over
the chunk files, and the readers (:class:`SampleTable`, :func:`load_samples`).

Columns, in order: ``index`` (int64), the sampled values (float64 as drawn), every metric (float64),
``status`` (category: ``ok`` / ``non-finite`` / ``bound exceeded``), ``t_fail`` [s] (inf if none),
``failure_kind`` (category ``numerical`` / ``physical`` / ``unclassified``, null where the sample did not fail),
``t_fail_fine`` [s] (the dt/refine rerun's t_fail, nan where none ran), ``net_stiffness_min`` [N/m] (the smallest
net modal stiffness of the linearised loop) and ``predicted_unstable`` (bool: it is negative).

The Parquet file is written one row group of at least :data:`ROW_GROUP` samples at a time while the chunk files
are read in order, so memory does not grow with n; its schema metadata (key ``afsmc_jax``) holds the resolved
config, the manifest and the versions. ``samples.csv`` (the same columns, floats as ``repr`` so they round-trip)
is written the same way, only on request or for sweeps of at most :data:`CSV_AUTO_MAX` samples.

In memory (:class:`SampleTable`, ``SweepResult.table``) the columns are NumPy arrays as the summary uses them:
``status`` and ``failure_kind`` as their integer codes (``core.solution.STATUS_NAMES``, ``FAILURE_KINDS``; 0 = not
failed) and ``predicted_unstable`` as int8.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
import warnings
from collections.abc import Iterator, Mapping

import numpy as np

from afsmc_jax.core.solution import FAILURE_KINDS, STATUS_NAMES
from afsmc_jax.studies.sweep.chunks import MANIFEST, chunk_bounds, chunk_path, load_chunk

PARQUET = "samples.parquet"
SAMPLES = "samples.csv"
CSV_AUTO_MAX = 10_000  # samples.csv is written by default up to this n (~1.1 kB per sample: ~11 MB)
ROW_GROUP = 65_536  # samples per Parquet row group (chunks are buffered up to it; ~35 MB of columns)
META_KEY = b"afsmc_jax"
TAIL = ("status", "t_fail", "failure_kind", "t_fail_fine", "net_stiffness_min", "predicted_unstable")
CATEGORIES = {"status": STATUS_NAMES, "failure_kind": {k: v for k, v in FAILURE_KINDS.items() if k}}
CODES = {name: {v: k for k, v in cat.items()} for name, cat in CATEGORIES.items()}


def column_order(man: dict) -> list[str]:
    return ["index", *man["param_names"], *man["metric_names"], *TAIL]


def chunk_columns(data: dict, man: dict) -> dict[str, np.ndarray]:
    """One chunk file's arrays -> its columns (numeric codes, as in :class:`SampleTable`)."""
    cols: dict[str, np.ndarray] = {"index": data["index"]}
    for j, name in enumerate(man["param_names"]):
        cols[name] = data["values"][:, j]
    for j, name in enumerate(man["metric_names"]):
        cols[name] = data["metrics"][:, j]
    for k in TAIL[:-1]:
        cols[k] = data[k]
    cols["predicted_unstable"] = (data["net_stiffness_min"] < 0).astype(np.int8)
    return cols


def iter_chunks(out: str, man: dict, *, missing_ok: bool = False) -> Iterator[tuple[int, dict]]:
    """(chunk, columns) of every finished chunk file in order; a missing one raises unless ``missing_ok``."""
    for c, lo, hi in chunk_bounds(man):
        d = load_chunk(chunk_path(out, c), lo, hi, man["metric_names"])
        if d is None:
            if missing_ok:
                continue
            raise FileNotFoundError(chunk_path(out, c))
        yield c, chunk_columns(d, man)


# --------------------------------------------------------------------------------------------------
# writing


def _arrow_table(cols: dict, man: dict, schema):
    import pyarrow as pa  # deferred: an optional or heavy dependency, loaded on use

    arrays = []
    for name in column_order(man):
        x = cols[name]
        if name in CODES:  # fixed dictionaries in code order: the indices are the codes (failure_kind 0: null)
            names = pa.array([v for _, v in sorted(CATEGORIES[name].items())], pa.string())
            k = np.asarray(x, np.int8) - (name == "failure_kind")
            arrays.append(pa.DictionaryArray.from_arrays(pa.array(k, mask=k < 0), names))
        elif name == "predicted_unstable":
            arrays.append(pa.array(x.astype(bool)))
        elif name == "index":
            arrays.append(pa.array(x.astype(np.int64)))
        else:
            arrays.append(pa.array(np.asarray(x, np.float64)))
    return pa.Table.from_arrays(arrays, schema=schema)


def schema(man: dict, metadata: dict):
    import pyarrow as pa  # deferred: an optional or heavy dependency, loaded on use

    cat = pa.dictionary(pa.int8(), pa.string())
    kinds = {"index": pa.int64(), "status": cat, "failure_kind": cat, "predicted_unstable": pa.bool_()}
    fields = [pa.field(n, kinds.get(n, pa.float64()), nullable=n == "failure_kind") for n in column_order(man)]
    text = json.dumps(metadata, allow_nan=False, default=str)
    return pa.schema(fields, metadata={META_KEY: text.encode()})


def _fmt(x) -> str:
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    x = float(x)
    return "" if math.isnan(x) else repr(x)  # repr round-trips exactly; inf -> 'inf'


def csv_rows(cols: dict, man: dict) -> bytes:
    """The samples.csv rows of per-sample columns (no header), in the manifest's column order."""
    order = column_order(man)
    status = [STATUS_NAMES[int(s)] for s in cols["status"]]
    kind = [FAILURE_KINDS[int(k)] for k in cols["failure_kind"]]
    num = [(j, cols[k].tolist() if cols[k].dtype.kind in "iu" else cols[k]) for j, k in enumerate(order)]
    sio = io.StringIO()
    w = csv.writer(sio, lineterminator="\n")
    for i in range(len(cols["index"])):
        row = [_fmt(c[i]) for _, c in num]
        row[order.index("status")] = status[i]
        row[order.index("failure_kind")] = kind[i]
        w.writerow(row)
    return sio.getvalue().encode()


class _Atomic:
    """A file written in pieces into a temporary file beside ``path``, moved into place by :meth:`commit`."""

    def __init__(self, path: str):
        self.path = path
        fd, self.tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.tmp-", dir=os.path.dirname(path))
        self.fh = os.fdopen(fd, "wb")

    def commit(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.fh.close()
        os.chmod(self.tmp, 0o644)
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self.fh.close()
        if os.path.exists(self.tmp):
            os.unlink(self.tmp)


class TableWriter:
    """samples.parquet (and samples.csv if ``csv``), fed chunk by chunk in order (:meth:`add`), each file
    appearing complete or not at all (:meth:`close`)."""

    def __init__(self, out: str, man: dict, metadata: dict, *, csv: bool):
        import pyarrow.parquet as pq  # deferred: an optional or heavy dependency, loaded on use

        self.man = man
        self.schema = schema(man, metadata)
        self.pq = _Atomic(os.path.join(out, PARQUET))
        self.writer = pq.ParquetWriter(self.pq.fh, self.schema, compression="zstd")
        self.csv = _Atomic(os.path.join(out, SAMPLES)) if csv else None
        if self.csv:
            self.csv.fh.write((",".join(column_order(man)) + "\n").encode())
        self.buf: list = []
        self.rows = 0

    def add(self, cols: dict) -> None:
        self.buf.append(_arrow_table(cols, self.man, self.schema))
        self.rows += len(cols["index"])
        if self.rows >= ROW_GROUP:
            self._flush()
        if self.csv:
            self.csv.fh.write(csv_rows(cols, self.man))

    def _flush(self) -> None:
        import pyarrow as pa  # deferred: an optional or heavy dependency, loaded on use

        if self.buf:
            self.writer.write_table(pa.concat_tables(self.buf).combine_chunks(), row_group_size=max(self.rows, 1))
        self.buf, self.rows = [], 0

    def close(self) -> None:
        self._flush()
        self.writer.close()
        self.pq.commit()
        if self.csv:
            self.csv.commit()

    def abort(self) -> None:
        for f in (self.pq, self.csv):
            if f:
                f.abort()


# --------------------------------------------------------------------------------------------------
# reading


def _numeric(name: str, arr) -> np.ndarray:
    """One Arrow column -> the NumPy array of the in-memory table (codes for the categories)."""
    import pyarrow as pa  # deferred: an optional or heavy dependency, loaded on use

    if pa.types.is_dictionary(arr.type):
        codes = CODES[name]
        out = np.zeros(len(arr), np.int32 if name == "status" else np.int8)
        pos = 0
        for ch in arr.chunks:
            lut = np.asarray([codes[s] for s in ch.dictionary.to_pylist()] or [0], out.dtype)
            idx = np.asarray(ch.indices.fill_null(0).to_numpy(zero_copy_only=False), np.int64)
            valid = ~np.asarray(ch.is_null().to_numpy(zero_copy_only=False), bool)
            out[pos : pos + len(ch)] = np.where(valid, lut[idx], 0)
            pos += len(ch)
        return out
    x = arr.to_numpy()
    return x.astype(np.int8) if name == "predicted_unstable" else x


def read_column(path: str, name: str) -> np.ndarray:
    """One column of a samples.parquet as a NumPy array (codes for the categories), filled one row group at a time
    so that the column is in memory once (not once as Arrow and once as NumPy)."""
    import pyarrow.parquet as pq  # deferred: an optional or heavy dependency, loaded on use

    pf = pq.ParquetFile(path)
    out, pos = None, 0
    for g in range(pf.num_row_groups):
        part = _numeric(name, pf.read_row_group(g, columns=[name], use_threads=False).column(0))
        if out is None:
            out = np.empty(pf.metadata.num_rows, part.dtype)
        out[pos : pos + part.size] = part
        pos += part.size
    if out is None:  # no row group: an empty table
        return _numeric(name, pf.schema_arrow.empty_table().column(name))
    return out


def read_columns(path: str, names) -> dict[str, np.ndarray]:
    """Only the columns ``names`` of a samples.parquet, as NumPy arrays (codes for the categories)."""
    return {n: read_column(path, n) for n in names}


def metadata(path: str) -> dict:
    """The ``afsmc_jax`` metadata of a samples.parquet: resolved config, manifest, versions."""
    import pyarrow.parquet as pq  # deferred: an optional or heavy dependency, loaded on use

    return json.loads(pq.read_schema(path).metadata[META_KEY])


class SampleTable(Mapping):
    """samples.parquet as a read-only mapping column -> (n,) array, each column read on first access (kept when
    ``cache``, so repeated access is free; without it only the column being used is in memory)."""

    def __init__(self, path: str, cache: bool = True):
        import pyarrow.parquet as pq  # deferred: an optional or heavy dependency, loaded on use

        self.path = path
        self.names = list(pq.read_schema(path).names)
        self.cache: dict | None = {} if cache else None

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.names:
            raise KeyError(name)
        if self.cache is not None and name in self.cache:
            return self.cache[name]
        x = read_column(self.path, name)
        if self.cache is not None:
            self.cache[name] = x
        return x

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"SampleTable({self.path!r}, {len(self.names)} columns)"


def load_samples(out: str, columns: list[str] | None = None):
    """The per-sample results of the sweep in ``out`` as a pandas DataFrame (one row per sample; the columns of
    this module, ``status`` and ``failure_kind`` categorical), optionally only ``columns``.

    A finished sweep is read from samples.parquet. A sweep still running or interrupted is read from its finished
    chunk files: the frame holds the samples done so far, ``df.attrs["missing_chunks"]`` lists the chunks still
    missing (with their sample ranges in ``df.attrs["missing_samples"]``) and a warning says so. ``df.attrs`` also
    holds ``complete``, ``n`` (the sweep's size) and ``afsmc_jax`` (config, manifest, versions; finished sweeps).
    """
    import pandas as pd  # deferred: an optional or heavy dependency, loaded on use
    import pyarrow as pa  # deferred: an optional or heavy dependency, loaded on use

    out = os.fspath(out)
    mpath = os.path.join(out, MANIFEST)
    if not os.path.isfile(mpath):
        raise FileNotFoundError(f"{out} holds no sweep (no {MANIFEST})")
    with open(mpath) as fh:
        man = json.load(fh)
    ppath = os.path.join(out, PARQUET)
    summary = os.path.join(out, "summary.json")
    if os.path.isfile(ppath) and os.path.isfile(summary):
        meta = metadata(ppath)
        if meta.get("manifest", {}).get("config_hash") == man["config_hash"]:
            df = pd.read_parquet(ppath, columns=columns)
            df.attrs.update(complete=True, n=man["n"], missing_chunks=[], missing_samples=[], afsmc_jax=meta)
            return df
    sch = schema(man, {})
    parts, have = [], set()
    for c, cols in iter_chunks(out, man, missing_ok=True):
        t = _arrow_table(cols, man, sch)
        parts.append(t.select(columns) if columns else t)
        have.add(c)
    missing = [(c, lo, hi) for c, lo, hi in chunk_bounds(man) if c not in have]
    if parts:
        df = pa.concat_tables(parts).to_pandas()
    else:
        empty = sch.empty_table()
        df = (empty.select(columns) if columns else empty).to_pandas()
    df.attrs.update(
        complete=not missing,
        n=man["n"],
        missing_chunks=[c for c, _, _ in missing],
        missing_samples=[[lo, hi] for _, lo, hi in missing],
        afsmc_jax={"manifest": {k: v for k, v in man.items() if k != "spec"}, "config": man.get("spec")},
    )
    if missing:
        shown = ", ".join(str(c) for c, _, _ in missing[:20]) + (", ..." if len(missing) > 20 else "")
        warnings.warn(
            f"{out}: sweep not finished: {len(missing)} of {man['n_chunks']} chunks missing ({shown}); "
            f"{len(df)} of {man['n']} samples loaded",
            stacklevel=2,
        )
    return df


def load_chunks(out: str, man: dict) -> dict[str, np.ndarray]:
    """All chunk files -> columns (n,) at once (small sweeps; the outputs stream over the chunks instead:
    :func:`iter_chunks`)."""
    parts = [cols for _, cols in iter_chunks(out, man)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
