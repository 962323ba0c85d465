"""The outputs of a finished sweep, assembled from its chunks (each file atomically):

* ``samples.csv``: one row per sample -- index, sampled values, metrics, status, t_fail, failure_kind, the
  fine-step t_fail, the smallest net modal stiffness of the linearised loop and whether it predicts instability;
* ``summary.json``: metric quantiles, failure rate with a Wilson 95 % interval, worst samples, the linear
  prediction's agreement, config, seed, versions;
* ``plots/``: metric histograms, metric against each sampled parameter, 2-D stability maps for grid pairs;
* ``trajectories.npz``: the chosen samples (indices, worst k by a metric) rerun with trajectories saved.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import sys
from typing import NamedTuple

import numpy as np

from afsmc_jax.core.solution import FAILURE_KINDS
from afsmc_jax.runtime import fileio
from afsmc_jax.studies.sweep.chunks import load_chunks, simulate_values
from afsmc_jax.studies.sweep.plots import make_plots

SAMPLES = "samples.csv"
SUMMARY = "summary.json"
TRAJECTORIES = "trajectories.npz"
PLOTS = "plots"
TRAJECTORY_KEYS = ("t", "z", "zdot", "u", "s", "k", "theta_k", "platform")


class SweepResult(NamedTuple):
    out: str  # output directory
    summary: dict | None  # summary.json's content (None while chunks remain, e.g. for one --worker)
    table: dict | None  # column -> (n,) array of samples.csv (strings for status / failure_kind)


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


def _fmt(x) -> str:
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    x = float(x)
    return "" if math.isnan(x) else repr(x)  # repr round-trips exactly; inf -> 'inf'


def write_csv(path: str, cols: dict, man: dict) -> None:
    from afsmc_jax.core.solution import STATUS_NAMES

    order = [
        "index",
        *man["param_names"],
        *man["metric_names"],
        "status",
        "t_fail",
        "failure_kind",
        "t_fail_fine",
        "net_stiffness_min",
        "predicted_unstable",
    ]
    status = [STATUS_NAMES[int(s)] for s in cols["status"]]
    kind = [FAILURE_KINDS[int(k)] for k in cols["failure_kind"]]
    sio = io.StringIO()
    w = csv.writer(sio, lineterminator="\n")
    w.writerow(order)
    numeric = {k: cols[k] for k in order if k not in ("status", "failure_kind")}
    for i in range(len(cols["index"])):
        row = []
        for k in order:
            if k == "status":
                row.append(status[i])
            elif k == "failure_kind":
                row.append(kind[i])
            else:
                row.append(_fmt(numeric[k][i]))
        w.writerow(row)
    data = sio.getvalue().encode()
    fileio.atomic_write(path, lambda fh: fh.write(data))


def read_csv(path: str) -> dict[str, np.ndarray]:
    """samples.csv -> {column: array}: numbers as float64 (index, status codes as written), text as str."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    out = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        if name in ("status", "failure_kind"):
            out[name] = np.asarray(col, dtype=str)
        else:
            out[name] = np.asarray([float(x) if x != "" else np.nan for x in col], dtype=np.float64)
    return out


def _quantiles(x: np.ndarray) -> dict:
    fin = x[np.isfinite(x)]
    q = {"n": int(x.size), "n_nonfinite": int(x.size - fin.size)}
    if fin.size:
        for p in (0, 5, 25, 50, 75, 95, 99, 100):
            q[f"p{p}"] = float(np.quantile(fin, p / 100))
        q["mean"] = float(fin.mean())
    return q


def grid_maps(spec, cols: dict, metric: str) -> list[dict]:
    """For each pair of grid axes: per-cell fractions (physical failure, numerical, predicted) and metric median."""
    from afsmc_jax.studies.sampling import grid_cells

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


def summarize(spec, cols: dict, man: dict) -> dict:
    from afsmc_jax.core.solution import GROWTH_THRESHOLD, STATUS_NAMES, is_growing
    from afsmc_jax.runtime import provenance

    n = len(cols["index"])
    status = cols["status"]
    failed_mask = status != 0
    growing = is_growing(status, cols["growth_rate_q"])
    ok = ~failed_mask & ~growing  # stable: neither failed nor still growing; the only samples in the statistics
    k_fail = int(np.sum(failed_mask))
    lo, hi = wilson_interval(k_fail, n)
    kinds = cols["failure_kind"]
    by = spec.options["worst_by"]
    met = cols[by]
    ok_idx = np.nonzero(ok & np.isfinite(met))[0]
    worst = ok_idx[np.argsort(-met[ok_idx], kind="stable")][:10]
    failed = np.nonzero(failed_mask)[0]
    first_fail = failed[np.argsort(cols["t_fail"][failed], kind="stable")][:10]
    sim_unstable = kinds == 2
    pred = cols["predicted_unstable"] == 1

    def row(i):
        return {
            "index": int(cols["index"][i]),
            **{p: float(cols[p][i]) for p in man["param_names"]},
            by: float(met[i]),
            "status": STATUS_NAMES[int(status[i])],
            "t_fail": float(cols["t_fail"][i]),
            "failure_kind": FAILURE_KINDS[int(kinds[i])] or None,
        }

    return {
        "name": spec.name,
        "n": n,
        "seed": spec.seed,
        "design": spec.design,
        "config_hash": man["config_hash"],
        "chunk_size": man["chunk_size"],
        "n_ok": int(ok.sum()),
        "n_failed": k_fail,
        "n_unstable_growing": int(growing.sum()),
        "unstable_growing_rate_wilson95": list(wilson_interval(int(growing.sum()), n)),
        "growth_test": {
            "rule": "ok = not failed and growth_rate_q <= threshold (|q| fitted over the last residual_window)",
            "threshold_per_s": GROWTH_THRESHOLD,
        },
        "failure_rate": k_fail / n if n else 0.0,
        "failure_rate_wilson95": [lo, hi],
        "status_counts": {STATUS_NAMES[s]: int(np.sum(status == s)) for s in STATUS_NAMES},
        "failure_kinds": {FAILURE_KINDS[k]: int(np.sum(kinds == k)) for k in (1, 2, 3)},
        "physical_failure_rate": float(sim_unstable.mean()) if n else 0.0,
        "physical_failure_rate_wilson95": list(wilson_interval(int(sim_unstable.sum()), n)),
        "linear_prediction": {
            "rule": "unstable iff min_j (k_plant_j - a_B k_model_j + A_j lam_j) < 0 over the 4 deflection modes",
            "predicted_unstable": int(pred.sum()),
            "agreement_samples": float(np.mean(pred == sim_unstable)) if n else float("nan"),
            "agreement_samples_with_growth_test": float(np.mean(pred == (sim_unstable | growing)))
            if n
            else float("nan"),
            "false_stable": int(np.sum(~pred & sim_unstable)),
            "false_unstable": int(np.sum(pred & ~sim_unstable)),
        },
        "metrics_over_ok_samples": {m: _quantiles(cols[m][ok]) for m in man["metric_names"]},
        "worst_by": by,
        "worst_samples": [row(i) for i in worst],
        "first_failures": [row(i) for i in first_fail],
        "maps": [{k: v for k, v in m.items()} for m in grid_maps(spec, cols, by)],
        "sampled": {p.target: {"dist": p.dist, **p.args, **({"feed": p.feed} if p.feed else {})} for p in spec.params},
        "config": spec.raw,
        "options": spec.options,
        "versions": provenance.versions(),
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
    from afsmc_jax.studies.sampling import draw, nominal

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


def assemble_outputs(spec, out: str, man: dict, progress=sys.stderr) -> SweepResult:
    """samples.csv, plots/, trajectories.npz and (last: it marks a complete sweep) summary.json."""
    cols = load_chunks(out, man)
    write_csv(os.path.join(out, SAMPLES), cols, man)
    summary = summarize(spec, cols, man)
    make_plots(spec, cols, man, summary, os.path.join(out, PLOTS))
    idx = trajectory_indices(spec, cols)
    if idx:
        write_trajectories(spec, out, idx)
    summary["trajectories"] = idx
    fileio.write_json(os.path.join(out, SUMMARY), summary)
    if progress:
        lo, hi = summary["failure_rate_wilson95"]
        print(
            f"afsmc sweep {spec.name}: {summary['n']} samples, {summary['n_failed']} failed "
            f"({100 * summary['failure_rate']:.3g} %, 95 % CI {100 * lo:.3g}-{100 * hi:.3g} %; "
            f"physical {summary['failure_kinds']['physical']}, "
            f"numerical {summary['failure_kinds']['numerical']}) -> {out}",
            file=progress,
            flush=True,
        )
    return SweepResult(out, summary, cols)
