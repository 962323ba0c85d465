"""The outputs of a finished sweep, assembled by streaming over its chunks (each file atomically):

* ``samples.parquet`` (and ``samples.csv`` on request or for small sweeps): one row per sample -- index, sampled
  values, metrics, status, t_fail, failure_kind, the fine-step t_fail, the smallest net modal stiffness of the
  linearised loop and whether it predicts instability (:mod:`afsmc_jax.studies.sweep.table`);
* ``summary.json``: metric quantiles, failure rate with a Wilson 95 % interval, worst samples, the linear
  prediction's agreement, config, seed, versions;
* ``plots/``: metric histograms, metric against each sampled parameter, 2-D stability maps for grid pairs;
* ``trajectories.npz``: the chosen samples (indices, worst k by a metric) rerun with trajectories saved.

Memory does not grow with n beyond a few bytes per sample: the chunks are read one at a time into the table
writers and the mergeable reductions of :class:`Tally` (counts, the worst and the earliest-failing candidates);
the exact quantiles then read one metric column at a time from samples.parquet (8 bytes per sample), the plots
only the columns they draw, and the grid maps the five columns they need.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import sys
import time
from typing import NamedTuple

import numpy as np

from afsmc_jax.core.solution import (
    FAILURE_KINDS,
    GROWTH_Q_FLOOR,
    GROWTH_THRESHOLD,
    SETTLE_DRIFT,
    SETTLE_E_FLOOR,
    STATUS_NAMES,
    column_settled,
    column_verdicts,
)
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.studies.sampling import draw, grid_cells, nominal
from afsmc_jax.studies.sweep import table
from afsmc_jax.studies.sweep.chunks import chunk_sources, simulate_values
from afsmc_jax.studies.sweep.plots import make_plots
from afsmc_jax.studies.sweep.table import (
    PARQUET,
    SampleTable,
    TableWriter,
    column_order,
    csv_rows,
    iter_chunks,
)

SUMMARY = "summary.json"
TRAJECTORIES = "trajectories.npz"
PLOTS = "plots"
TRAJECTORY_KEYS = ("t", "z", "zdot", "u", "s", "k", "theta_k", "platform")


class SweepResult(NamedTuple):
    out: str  # output directory
    summary: dict | None  # summary.json's content (None while chunks remain, e.g. for one --worker)
    table: SampleTable | None  # column -> (n,) array, read from samples.parquet on first access (status codes)


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (95 % for the default z)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # exact ends for k = 0 and k = n (the formula gives them only up to rounding)
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))


def write_csv(path: str, cols: dict, man: dict) -> None:
    """samples.csv of columns held in memory (the sweep itself streams it: :class:`~.table.TableWriter`)."""
    data = (",".join(column_order(man)) + "\n").encode() + csv_rows(cols, man)
    fileio.atomic_write(path, lambda fh: fh.write(data))


def read_csv(path: str) -> dict[str, np.ndarray]:
    """samples.csv (or any output CSV) -> {column: array}: numbers as float64 (index, status codes as written), text
    as str."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    out = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        if name in ("status", "failure_kind"):
            out[name] = np.asarray(col, dtype=str)
            continue
        try:
            out[name] = np.asarray([float(x) if x != "" else np.nan for x in col], dtype=np.float64)
        except ValueError:  # a text column of another output (tune's log.csv phase, worst.csv status)
            out[name] = np.asarray(col, dtype=str)
    return out


def _quantiles(x: np.ndarray) -> dict:
    fin = x[np.isfinite(x)]
    q = {"n": int(x.size), "n_nonfinite": int(x.size - fin.size)}
    if fin.size:
        mean = float(fin.mean())  # before the quantiles reorder fin in place (the sum's order sets its last bits)
        for p in (0, 5, 25, 50, 75, 95, 99, 100):
            q[f"p{p}"] = float(np.quantile(fin, p / 100, overwrite_input=True))
        q["mean"] = mean
    return q


def grid_maps(spec, cols: dict, metric: str) -> list[dict]:
    """For each pair of grid axes: per-cell fractions (physical failure, numerical, predicted) and metric median."""
    axes = spec.grid_axes
    if len(axes) < 2:
        return []
    cells = grid_cells(spec, cols["index"].astype(np.int64))
    phys = cols["failure_kind"] == 2
    numer = cols["failure_kind"] == 1
    pred = cols["predicted_unstable"] == 1
    ok = cols["status"] == 0
    met = cols[metric]
    maps = []
    for a in range(len(axes)):
        for b in range(a + 1, len(axes)):
            na, nb = len(axes[a].values), len(axes[b].values)
            shape = (na, nb)
            F, N, P, M, C = (np.full(shape, np.nan) for _ in range(5))
            for i in range(na):
                for j in range(nb):
                    sel = (cells[:, a] == i) & (cells[:, b] == j)
                    if not sel.any():
                        continue
                    C[i, j] = sel.sum()
                    F[i, j] = phys[sel].mean()
                    N[i, j] = numer[sel].mean()
                    P[i, j] = pred[sel].mean()
                    good = sel & ok & np.isfinite(met)
                    M[i, j] = np.median(met[good]) if good.any() else np.nan
            valid = np.isfinite(F)
            agree = float(np.mean((F[valid] > 0.5) == (P[valid] > 0.5))) if valid.any() else float("nan")
            maps.append(
                {
                    "x": axes[a].target,
                    "y": axes[b].target,
                    "x_values": list(axes[a].values),
                    "y_values": list(axes[b].values),
                    "x_log": bool(axes[a].args.get("log", False)),
                    "y_log": bool(axes[b].args.get("log", False)),
                    "physical_failure_fraction": F.tolist(),
                    "numerical_failure_fraction": N.tolist(),
                    "predicted_unstable_fraction": P.tolist(),
                    "metric": metric,
                    "metric_median": M.tolist(),
                    "samples_per_cell": C.tolist(),
                    "agreement_cells": agree,
                }
            )
    return maps


class Tally:
    """The mergeable part of the summary, fed one chunk's columns at a time (:meth:`add`) in sample order: counts,
    the stable-sample mask (one byte per sample) and the candidates for the worst and the earliest-failing ten.

    The top ten of the whole sweep are among the union of each chunk's top ten, and sorting that union by
    (metric, index) gives exactly what a stable sort of all rows gives, so the result equals one pass over
    every row at once."""

    TOP = 10

    def __init__(self, spec, man: dict):
        self.by, self.params = spec.options["worst_by"], man["param_names"]
        self.n = self.failed = self.growing = self.unsettled = self.pred = self.agree = self.agree_g = 0
        sim = spec.base["sim"]
        # the settle test's window: the last residual_window of the run (as the growth test's fit)
        self.t_end = round(sim["t_final"] / sim["dt"]) * sim["dt"]
        self.window = float(sim["residual_window"])
        self.false_stable = self.false_unstable = 0
        self.settled = 0  # ok samples whose metric window is settled (column_settled); None: columns absent
        self.transient = float(sim["transient"])
        self.status = dict.fromkeys(STATUS_NAMES, 0)
        self.kinds = dict.fromkeys((1, 2, 3), 0)
        self.ok: list[np.ndarray] = []
        self.worst: list[tuple[float, int, dict]] = []
        self.first: list[tuple[float, int, dict]] = []

    def _row(self, cols: dict, i: int) -> dict:
        return {
            "index": int(cols["index"][i]),
            **{p: float(cols[p][i]) for p in self.params},
            self.by: float(cols[self.by][i]),
            "status": STATUS_NAMES[int(cols["status"][i])],
            "t_fail": float(cols["t_fail"][i]),
            "failure_kind": FAILURE_KINDS[int(cols["failure_kind"][i])] or None,
        }

    def add(self, cols: dict) -> None:
        status, kinds = cols["status"], cols["failure_kind"]
        failed = status != 0
        growing, unsettled = column_verdicts(status, cols, self.t_end, self.window)
        # ok: neither failed, nor still growing, nor unsettled (limit cycle); the only samples in the statistics
        ok = ~failed & ~growing & ~unsettled
        settled = column_settled(status, cols)
        if settled is None or self.settled is None:
            self.settled = None
        else:
            self.settled += int(np.sum(settled & ok))
        sim_unstable, pred = kinds == 2, cols["predicted_unstable"] == 1
        self.n += len(status)
        self.failed += int(failed.sum())
        self.growing += int(growing.sum())
        self.unsettled += int(unsettled.sum())
        self.pred += int(pred.sum())
        self.agree += int(np.sum(pred == sim_unstable))
        self.agree_g += int(np.sum(pred == (sim_unstable | growing)))
        self.false_stable += int(np.sum(~pred & sim_unstable))
        self.false_unstable += int(np.sum(pred & ~sim_unstable))
        for s in self.status:
            self.status[s] += int(np.sum(status == s))
        for k in self.kinds:
            self.kinds[k] += int(np.sum(kinds == k))
        self.ok.append(ok)
        met = cols[self.by]
        ok_idx = np.nonzero(ok & np.isfinite(met))[0]
        for i in ok_idx[np.argsort(-met[ok_idx], kind="stable")][: self.TOP]:
            self.worst.append((-float(met[i]), int(cols["index"][i]), self._row(cols, i)))
        fail_idx = np.nonzero(failed)[0]
        for i in fail_idx[np.argsort(cols["t_fail"][fail_idx], kind="stable")][: self.TOP]:
            self.first.append((float(cols["t_fail"][i]), int(cols["index"][i]), self._row(cols, i)))

    def top(self, which: list) -> list[dict]:
        return [r for _, _, r in sorted(which, key=lambda t: (t[0], t[1]))[: self.TOP]]


def summarize(spec, tally: Tally, table, man: dict, versions: dict | None = None) -> dict:
    """summary.json from the chunks' :class:`Tally` and the per-sample ``table`` (a mapping column -> array; read
    one metric at a time for the quantiles)."""
    n, k_fail, t = tally.n, tally.failed, tally
    ok = np.concatenate(t.ok) if t.ok else np.zeros(0, bool)
    lo, hi = wilson_interval(k_fail, n)
    by = spec.options["worst_by"]
    nan = float("nan")
    if spec.grid_axes and len(spec.grid_axes) >= 2:
        maps = grid_maps(spec, {k: table[k] for k in ("index", "failure_kind", "predicted_unstable", "status", by)}, by)
    else:
        maps = []
    return {
        "name": spec.name,
        "n": n,
        "seed": spec.seed,
        "design": spec.design,
        "config_hash": man["config_hash"],
        "chunk_size": man["chunk_size"],
        "n_ok": int(ok.sum()),
        "n_failed": k_fail,
        "n_unstable_growing": t.growing,
        "unstable_growing_rate_wilson95": list(wilson_interval(t.growing, n)),
        "n_unsettled": t.unsettled,
        "unsettled_rate_wilson95": list(wilson_interval(t.unsettled, n)),
        "settle_test": {
            "rule": "unsettled = not failed, not growing, and some |s_i| > sim.reach_tol within the last "
            "sim.residual_window (a limit cycle, a persistent oscillation or a reaching phase not over): counted "
            "apart and kept out of the metrics over ok samples",
            "reach_tol": spec.base["sim"]["reach_tol"],
            "window_s": t.window,
        },
        "steady_window": {
            "rule": "settled = ok, and for each boom angle the RMS tracking error of the second half of the metric "
            "window differs from the first half's by at most `drift` of the larger (drift_e_theta*), or the RMS "
            "error over the window is at most `e_floor_rad`; the window's statistics depend on its start where "
            "samples are not settled",
            "window_s": [t.transient, t.t_end],
            "drift": SETTLE_DRIFT,
            "e_floor_rad": SETTLE_E_FLOOR,
            "n_settled": t.settled,
            "of_ok": int(ok.sum()),
            "settled_fraction_wilson95": (
                list(wilson_interval(t.settled, int(ok.sum()))) if t.settled is not None and ok.sum() else None
            ),
        },
        "growth_test": {
            "rule": "growing = not failed, growth_rate_q > threshold (log |q|^2 fitted over the last residual_window) "
            "and growth_rate_ms > threshold (mean square of |q| there against the window before), where the peak "
            "|q| over the last window > q_floor_m",
            "threshold_per_s": GROWTH_THRESHOLD,
            "q_floor_m": GROWTH_Q_FLOOR,
        },
        "failure_rate": k_fail / n if n else 0.0,
        "failure_rate_wilson95": [lo, hi],
        "status_counts": {STATUS_NAMES[s]: t.status[s] for s in STATUS_NAMES},
        "failure_kinds": {FAILURE_KINDS[k]: t.kinds[k] for k in (1, 2, 3)},
        "physical_failure_rate": t.kinds[2] / n if n else 0.0,
        "physical_failure_rate_wilson95": list(wilson_interval(t.kinds[2], n)),
        "linear_prediction": {
            "rule": "unstable iff min_j (k_plant_j - a_B k_model_j + A_j lam_j) < 0 over the 4 deflection modes",
            "predicted_unstable": t.pred,
            "agreement_samples": t.agree / n if n else nan,
            "agreement_samples_with_growth_test": t.agree_g / n if n else nan,
            "false_stable": t.false_stable,
            "false_unstable": t.false_unstable,
        },
        "metrics_over_ok_samples": {m: _quantiles(table[m][ok]) for m in man["metric_names"]},
        "worst_by": by,
        "worst_samples": t.top(t.worst),
        "first_failures": t.top(t.first),
        "maps": maps,
        "sampled": {p.target: {"dist": p.dist, **p.args, **({"feed": p.feed} if p.feed else {})} for p in spec.params},
        "config": spec.raw,
        "options": spec.options,
        "versions": versions if versions is not None else provenance.versions(),
    }


def trajectory_indices(spec, cols: dict) -> list[int]:
    st = spec.options["save_trajectories"]
    chosen = list(st["indices"])
    if st["worst"]:
        met = cols[st["by"]]
        ok = np.nonzero((cols["status"] == 0) & np.isfinite(met))[0]
        chosen += [int(cols["index"][i]) for i in ok[np.argsort(-met[ok], kind="stable")][: st["worst"]]]
    return list(dict.fromkeys(chosen))


def write_trajectories(spec, out: str, indices: list[int]) -> None:
    """Rerun ``indices`` with trajectories saved (every sim.save_every-th step) -> trajectories.npz."""
    path = os.path.join(out, TRAJECTORIES)
    if os.path.isfile(path):
        try:
            with np.load(path) as d:
                if list(d["index"]) == indices:
                    return
        except (OSError, ValueError, KeyError):
            pass
    setup, _ = nominal(spec)
    setup = dataclasses.replace(setup, save_every=spec.base["sim"]["save_every"])
    sol, _ = simulate_values(spec, setup, draw(spec, np.asarray(indices)), len(indices), None)
    arrays = {k: np.asarray(getattr(sol, k)) for k in TRAJECTORY_KEYS}
    arrays.update(index=np.asarray(indices, np.int64), status=np.asarray(sol.status), t_fail=np.asarray(sol.t_fail))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    fileio.atomic_write(path, lambda fh: fh.write(buf.getvalue()))


def write_table(spec, out: str, man: dict, *, csv: bool | None = None, versions: dict | None = None) -> Tally:
    """samples.parquet (+ samples.csv when ``csv``, by default for n <= CSV_AUTO_MAX) from the chunk files, one
    chunk in memory at a time; returns the chunks' :class:`Tally`."""
    meta = {
        "config": spec.raw,
        "manifest": {k: v for k, v in man.items() if k != "spec"},
        "versions": versions if versions is not None else provenance.versions(),
    }
    writer = TableWriter(out, man, meta, csv=man["n"] <= table.CSV_AUTO_MAX if csv is None else csv)
    tally = Tally(spec, man)
    try:
        for _, cols in iter_chunks(out, man):
            writer.add(cols)
            tally.add(cols)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return tally


def code_record(out: str, man: dict) -> dict:
    """What code made the chunks: the versions the manifest lists, the chunks each made, and whether they mix.
    ``versions.git`` of summary.json is the process that assembled the outputs; this is the code of the results."""
    by = chunk_sources(out, man)
    return {
        "versions": man.get("codes", []),
        "chunks_by_source": by,
        "mixed": len(by) > 1,
        "unrecorded_chunks": by.get("", 0),
    }


def assemble_outputs(spec, out: str, man: dict, progress=sys.stderr, csv: bool | None = None) -> SweepResult:
    """samples.parquet (+ .csv), plots/, trajectories.npz and (last: it marks a complete sweep) summary.json."""
    versions = provenance.versions()
    t0 = time.perf_counter()
    tally = write_table(spec, out, man, csv=csv, versions=versions)
    t_table = time.perf_counter() - t0
    path = os.path.join(out, PARQUET)
    table = SampleTable(path, cache=False)  # one column in memory at a time
    summary = summarize(spec, tally, table, man, versions)
    make_plots(spec, table, man, summary, os.path.join(out, PLOTS))
    idx = trajectory_indices(spec, table)
    if idx:
        write_trajectories(spec, out, idx)
    summary["trajectories"] = idx
    summary["code"] = code_record(out, man)
    fileio.write_json(os.path.join(out, SUMMARY), summary)
    if progress:
        lo, hi = summary["failure_rate_wilson95"]
        print(
            f"afsmc sweep {spec.name}: {summary['n']} samples, {summary['n_failed']} failed "
            f"({100 * summary['failure_rate']:.3g} %, 95 % CI {100 * lo:.3g}-{100 * hi:.3g} %; "
            f"physical {summary['failure_kinds']['physical']}, "
            f"numerical {summary['failure_kinds']['numerical']}) -> {out} "
            f"(table {t_table:.1f} s, all outputs {time.perf_counter() - t0:.1f} s)",
            file=progress,
            flush=True,
        )
    return SweepResult(out, summary, SampleTable(path))
