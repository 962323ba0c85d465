"""A thin loader: a finished Sobol' / Morris sweep directory -> :class:`SensitivityData`.

It reads what the sweep wrote: ``manifest.json`` (the resolved spec, the metric columns) and the per-sample table
(``samples.parquet`` if present, else ``samples.csv``: one row per sample with ``index``, the sampled values, the
metrics and ``status``). The design is rebuilt from the manifest's spec, and the sampled values in the table are
checked against it, so an analysis never pairs outputs with the wrong design. This is the one place that knows the
sweep's file layout.
"""

from __future__ import annotations

import copy
import json
import os

import numpy as np

from afsmc_jax.studies.sensitivity.analysis import SensitivityData

MANIFEST = "manifest.json"
TABLES = ("samples.parquet", "samples.csv")
INDICATOR_COLUMNS = ("predicted_unstable",)  # per-sample 0/1 columns analysed on every sample, beside "failed"


class SweepDataError(ValueError):
    """A directory that holds no finished Sobol' / Morris sweep (the message says what is missing)."""


def spec_from_manifest(man: dict):
    """The :class:`~afsmc_jax.studies.sampling.SweepSpec` a sweep ran, from its manifest's resolved spec."""
    # deferred: afsmc sensitivity --help reads this package without JAX
    from afsmc_jax.studies.sampling import parse_sweep

    raw = man["spec"]
    return parse_sweep({**copy.deepcopy(raw["base"]), "sweep": dict(raw["sweep"]), "sample": dict(raw["sample"])})


def _read_table(out: str):
    # deferred: afsmc sensitivity --help reads this package without JAX
    import pandas as pd

    for name in TABLES:
        path = os.path.join(out, name)
        if os.path.isfile(path):
            if name.endswith(".parquet"):
                return pd.read_parquet(path), name
            # the floats were written with repr; Python's float() reads a repr back exactly, whatever pandas'
            # parser does by default ('' is nan, 'inf' is inf)
            df = pd.read_csv(path, dtype=str, keep_default_na=False)
            for col in df.columns:
                if col not in ("status", "failure_kind"):
                    df[col] = np.array([float(v) if v != "" else np.nan for v in df[col]], np.float64)
            df["index"] = df["index"].astype(np.int64)
            return df, name
    raise SweepDataError(f"{out} has no per-sample table ({' or '.join(TABLES)}): is the sweep finished?")


def load_sweep_data(out: str) -> SensitivityData:
    """The design, metrics, failures (status != ok) and indicator columns of the sweep in ``out``."""
    # deferred: afsmc sensitivity --help reads this package without JAX
    from afsmc_jax.studies.sampling import SA_DESIGNS, config_hash, design_units, draw

    mpath = os.path.join(out, MANIFEST)
    try:
        with open(mpath) as fh:
            man = json.load(fh)
    except (OSError, ValueError):
        raise SweepDataError(f"{out} holds no sweep ({MANIFEST} is missing or unreadable)") from None
    spec = spec_from_manifest(man)
    if spec.design not in SA_DESIGNS:
        raise SweepDataError(
            f'{out} is a sweep with design = "{spec.design}"; a sensitivity analysis needs design = "sobol" or '
            '"morris" (set sweep.design and rerun the sweep)'
        )
    df, table = _read_table(out)
    df = df.sort_values("index", kind="stable")
    idx = df["index"].to_numpy(np.int64)
    if idx.size != spec.n or not np.array_equal(idx, np.arange(spec.n)):
        raise SweepDataError(f"{out}/{table} holds {idx.size} samples, the design {spec.n}: is the sweep finished?")
    names = [p.target for p in spec.factors]
    want = draw(spec, idx)
    for name in names:
        got = df[name].to_numpy(np.float64)
        if not np.array_equal(got, want[name]):
            raise SweepDataError(
                f"{out}/{table}: the values of {name} differ from the design of its manifest "
                "(written by another version of the sampler?)"
            )
    # deferred: afsmc sensitivity --help reads this package without JAX
    from pandas.api.types import is_numeric_dtype

    status = df["status"]  # names ("ok", ...) in the files; integer codes (0 = ok) if a table keeps them
    failed = (status.to_numpy() != 0) if is_numeric_dtype(status) else (status.astype(str) != "ok").to_numpy()
    metrics = {m: df[m].to_numpy(np.float64) for m in man["metric_names"] if m in df.columns}
    indicators = {c: df[c].astype(np.float64).to_numpy() for c in INDICATOR_COLUMNS if c in df.columns}
    kinds = df["failure_kind"].astype(str).to_numpy() if "failure_kind" in df.columns else None
    info = {
        "sweep_dir": os.path.abspath(out),
        "table": table,
        "sweep_name": spec.name,
        "config_hash": config_hash(spec),
        "seed": spec.seed,
        "n_physical_failures": None if kinds is None else int(np.sum(kinds == "physical")),
        "n_numerical_failures": None if kinds is None else int(np.sum(kinds == "numerical")),
    }
    return SensitivityData(
        design=spec.design,
        factors=tuple(names),
        n_base=int(spec.options["n"]),
        units=design_units(spec, idx),
        metrics=metrics,
        failed=np.asarray(failed, bool),
        second_order=bool(spec.options["second_order"]),
        levels=int(spec.options["levels"]),
        indicators=indicators,
        info=info,
    )
