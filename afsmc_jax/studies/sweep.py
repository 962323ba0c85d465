"""``afsmc sweep``: Monte-Carlo robustness sweeps -- chunked, sharded, resumable, failures classified.

``afsmc sweep --config FILE.toml [--set key=value ...] [--out DIR] [--fresh] [--chunk-size N] [--worker I/N]``

The samples of a :class:`~afsmc_jax.studies.sampling.SweepSpec` are run in chunks of ``chunk_size`` through one compiled
function (:func:`~afsmc_jax.core.simulate.simulate_batch`; the last chunk is padded to the same size, so nothing
recompiles), its tiles spread over all local devices when there are several. Only the metrics reduced inside
the scan come back. A failed sample is rerun at dt / refine (same t_final): it is a *numerical* failure if the
finer step survives (the integrator, not the plant, blew up) and a *physical* one if it fails again.

Resumable: ``DIR/manifest.json`` (config hash, n, chunk size) is written first, then one ``chunks/chunk_NNNNNN.npz``
per chunk, each atomically (temporary file + ``os.replace``); rerunning the same command skips the finished
chunks, so a sweep killed at any moment and resumed gives the same results as one that ran through. A
different config in DIR is an error unless ``--fresh``. When every chunk is there the outputs are assembled
(each file atomically):

* ``samples.csv``: one row per sample -- index, sampled values, metrics, status, t_fail, failure_kind, the
  fine-step t_fail, the smallest net modal stiffness of the linearised loop and whether it predicts instability;
* ``summary.json``: metric quantiles, failure rate with a Wilson 95 % interval, worst samples, the linear
  prediction's agreement, config, seed, versions;
* ``plots/``: metric histograms, metric against each sampled parameter, 2-D stability maps for grid pairs;
* ``trajectories.npz``: the chosen samples (indices, worst k by a metric) rerun with trajectories saved.

Linearised prediction (see docs/sweep.md): about the slowly moving reference the error dynamics of mode j are
M_j q'' + (a_D lam_j M_j + A_j) q' + (k_j - a_B k_hat_j + A_j lam_j) q = 0 (the controller cancels a_B times
the elastic force k_hat q of its own model and adds -A s, s = q' + lam q), with k_j = ``model.modal_stiffness``.
Damping is positive, so the loop is predicted unstable exactly where a net stiffness is negative.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import shutil
import sys
import time
from typing import NamedTuple

import numpy as np

from afsmc_jax.config import ConfigError
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.core.solution import FAILURE_KINDS
from afsmc_jax.runtime import fileio
from afsmc_jax.studies.sweep_plots import make_plots

MANIFEST = "manifest.json"
CHUNKS = "chunks"
SAMPLES = "samples.csv"
SUMMARY = "summary.json"
TRAJECTORIES = "trajectories.npz"
PLOTS = "plots"
FORMAT = 1
REFINE_CHUNK = 256  # batch size of the fine-step reruns of failed samples (fixed: one compile)
TILE = 512  # samples per compiled call; a chunk of more is split into tiles spread over the devices
TRAJECTORY_KEYS = ("t", "z", "zdot", "u", "s", "k", "theta_k", "platform")


class SweepResult(NamedTuple):
    out: str  # output directory
    summary: dict | None  # summary.json's content (None while chunks remain, e.g. for one --worker)
    table: dict | None  # column -> (n,) array of samples.csv (strings for status / failure_kind)


# --------------------------------------------------------------------------------------------------
# metrics and the linear prediction


def metric_names(spec) -> list[str]:
    """The metric columns a sweep will produce, found by tracing (no compute) so bad names fail up front."""
    import jax

    from afsmc_jax.core.simulate import simulate
    from afsmc_jax.studies.sampling import nominal

    setup, sc = nominal(spec)
    setup = dataclasses.replace(setup, n_steps=1)
    shapes = jax.eval_shape(lambda s: simulate(setup, s).metrics, sc)
    met = jax.tree_util.tree_map(lambda x: np.ones((1, *x.shape), np.float64), shapes)
    return list(metric_columns(met, setup.dt))


def net_modal_stiffness(sc) -> np.ndarray:
    """(B, 4) net stiffness [N/m] of q11, q12, q21, q22 in the closed loop linearised about the reference:
    k_plant - a_B k_model + A lam (the controller cancels a_B times its model's elastic force, -A s adds A lam)."""
    from afsmc_jax.core import model

    kp = np.asarray(model.modal_stiffness(sc.plant), np.float64).T
    km = np.asarray(model.modal_stiffness(sc.model), np.float64).T
    aB = np.asarray(sc.estimate.a_B, np.float64)[:, None]
    A = np.asarray(sc.gains.A, np.float64)[:, 2:]
    lam = np.asarray(sc.gains.lam, np.float64)[:, 2:]
    return kp - aB * km + A * lam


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


# --------------------------------------------------------------------------------------------------
# running chunks


def _pad(values: dict, size: int) -> tuple[dict, int]:
    """Pad every column to a multiple of ``size`` by repeating the last sample (dropped afterwards)."""
    B = len(next(iter(values.values())))
    pad = (-B) % size
    if pad:
        values = {k: np.concatenate([v, np.repeat(v[-1:], pad)]) for k, v in values.items()}
    return values, B


def _simulate(spec, setup, values: dict, size: int, devices):
    """Simulate the samples in ``values`` in batches of exactly ``size`` (one compiled shape) -> (Solution, sc)."""
    import jax

    from afsmc_jax.core.batch import simulate_batch
    from afsmc_jax.studies.sampling import scenario_batch

    values, B = _pad(values, size)
    _, sc = scenario_batch(spec, values)
    # the compiled unit is a tile of at most TILE samples, whatever the device count, so the results do not
    # depend on how many devices share the tiles (simulate_batch: bit-identical to one device)
    sol = simulate_batch(setup, sc, chunk_size=min(size, TILE), devices=devices)
    sol = jax.tree_util.tree_map(lambda x: np.asarray(x)[:B], sol)
    sc = jax.tree_util.tree_map(lambda x: np.asarray(x)[:B], sc)
    return sol, sc


def _devices(size: int):
    import jax

    devs = jax.local_devices()  # this process's own devices (all of them on one host)
    return devs if len(devs) > 1 else None


def _refine_size(chunk: int, devices) -> int:
    return min(chunk, REFINE_CHUNK)


def compute_chunk(spec, setup, lo: int, hi: int, chunk: int, refine_chunk: int, devices) -> dict:
    """Results of samples lo..hi-1 as a dict of arrays (the content of one chunk file)."""
    from afsmc_jax.core.solution import STATUS_OK
    from afsmc_jax.studies.sampling import draw

    idx = np.arange(lo, hi)
    values = draw(spec, idx)
    sol, sc = _simulate(spec, setup, values, chunk, devices)
    status = sol.status.astype(np.int32)
    cols = metric_columns(sol.metrics, setup.dt, setup.transient)
    failed = np.nonzero(status != STATUS_OK)[0]
    kind = np.zeros(idx.size, np.int8)
    t_fine = np.full(idx.size, np.nan)
    if failed.size and spec.options["classify"] == "rerun":
        r = spec.options["refine"]
        fine = dataclasses.replace(setup, dt=setup.dt / r, n_steps=setup.n_steps * r)
        fsol, _ = _simulate(spec, fine, {k: v[failed] for k, v in values.items()}, refine_chunk, devices)
        kind[failed] = np.where(fsol.status == STATUS_OK, 1, 2)
        t_fine[failed] = fsol.t_fail
    elif failed.size:
        kind[failed] = 3
    net = net_modal_stiffness(sc)
    return {
        "index": idx.astype(np.int64),
        "values": np.stack([values[n] for n in spec.names], axis=1).astype(np.float64),
        "status": status,
        "t_fail": sol.t_fail.astype(np.float64),
        "failure_kind": kind,
        "t_fail_fine": t_fine,
        "net_stiffness_min": net.min(axis=1),
        "metrics": np.stack(list(cols.values()), axis=1) if cols else np.zeros((idx.size, 0)),
        "metric_names": np.asarray(list(cols), dtype=str),
    }


# --------------------------------------------------------------------------------------------------
# files


def chunk_path(out: str, c: int) -> str:
    return os.path.join(out, CHUNKS, f"chunk_{c:06d}.npz")


def _load_chunk(path: str, lo: int, hi: int, metric_names: list[str]) -> dict | None:
    """A finished chunk file, or None if it is missing or not the expected one."""
    try:
        with np.load(path, allow_pickle=False) as d:
            data = {k: d[k] for k in d.files}
    except (OSError, ValueError, KeyError, EOFError):
        return None
    idx = data.get("index")
    if idx is None or idx.shape != (hi - lo,) or not np.array_equal(idx, np.arange(lo, hi)):
        return None
    if list(data.get("metric_names", [])) != metric_names:
        return None
    return data


def _clean_tmp(out: str) -> None:
    for d in (out, os.path.join(out, CHUNKS), os.path.join(out, PLOTS)):
        if os.path.isdir(d):
            for name in os.listdir(d):
                if name.startswith(".") and ".tmp-" in name:
                    try:
                        os.unlink(os.path.join(d, name))
                    except OSError:
                        pass


def _remove_outputs(out: str) -> None:
    """--fresh: remove what a sweep writes (and nothing else) from ``out``."""
    for name in (MANIFEST, SAMPLES, SUMMARY, TRAJECTORIES):
        p = os.path.join(out, name)
        if os.path.exists(p):
            os.unlink(p)
    for name in (CHUNKS, PLOTS):
        shutil.rmtree(os.path.join(out, name), ignore_errors=True)


def _manifest(spec, chash: str, chunk: int, refine_chunk: int, mnames: list[str], ndev: int) -> dict:
    n_chunks = -(-spec.n // chunk)
    return {
        "format": FORMAT,
        "name": spec.name,
        "config_hash": chash,
        "n": spec.n,
        "chunk_size": chunk,
        "n_chunks": n_chunks,
        "refine_chunk": refine_chunk,
        "param_names": list(spec.names),
        "metric_names": mnames,
        "devices": ndev,
        "spec": spec.raw,
    }


def prepare(spec, out: str, *, fresh: bool = False, chunk_size: int | None = None) -> dict:
    """Check ``out`` against the spec and return the manifest to use; raises ConfigError (nothing written)."""
    from afsmc_jax.studies.sampling import config_hash

    mnames = metric_names(spec)
    for key, name in (
        ("sweep.worst_by", spec.options["worst_by"]),
        ("sweep.save_trajectories.by", spec.options["save_trajectories"]["by"]),
    ):
        if name not in mnames:
            import difflib

            hint = difflib.get_close_matches(name, mnames, n=1)
            tip = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise ConfigError(key, f"{key}: unknown metric column {name!r}{tip}; columns: {', '.join(mnames)}")
    for name in spec.options["plot_metrics"]:
        if name not in mnames:
            raise ConfigError("sweep.plot_metrics", f"sweep.plot_metrics: unknown metric column {name!r}")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError("--out", f"--out: {out} exists and is not a directory")
    chash = config_hash(spec)
    mpath = os.path.join(out, MANIFEST)
    old = None
    if os.path.isfile(mpath) and not fresh:
        try:
            with open(mpath) as fh:
                old = json.load(fh)
        except (OSError, ValueError):
            raise ConfigError("--out", f"--out: {mpath} is unreadable; use --fresh to start over") from None
        if old.get("config_hash") != chash:
            raise ConfigError(
                "--out",
                f"--out: {out} holds a sweep with a different config (hash "
                f"{str(old.get('config_hash'))[:12]} != {chash[:12]}); use --fresh to discard it or choose another --out",
            )
        if old.get("metric_names") != mnames or old.get("format") != FORMAT:
            raise ConfigError("--out", f"--out: {out} was written by a version with other metrics; use --fresh")
        if chunk_size is not None and chunk_size != old["chunk_size"]:
            raise ConfigError(
                "--chunk-size",
                f"--chunk-size {chunk_size} differs from the chunk size {old['chunk_size']} "
                f"of the sweep in {out}; resuming reuses its chunking (omit --chunk-size, or --fresh)",
            )
        return old
    chunk = int(chunk_size or spec.chunk_size)
    chunk = min(chunk, spec.n)
    devs = _devices(chunk)
    return _manifest(spec, chash, chunk, _refine_size(chunk, devs), mnames, len(devs) if devs else 1)


def run_sweep(
    spec,
    out: str,
    *,
    fresh: bool = False,
    chunk_size: int | None = None,
    worker: tuple[int, int] = (0, 1),
    progress=sys.stderr,
    assemble: bool = True,
) -> SweepResult:
    """Run (or resume) the sweep into ``out``; returns the assembled results once every chunk is done."""
    from afsmc_jax.studies.sampling import nominal

    out = os.path.abspath(out)
    man = prepare(spec, out, fresh=fresh, chunk_size=chunk_size)
    if fresh and os.path.isdir(out):
        _remove_outputs(out)
    os.makedirs(os.path.join(out, CHUNKS), exist_ok=True)
    _clean_tmp(out)
    mpath = os.path.join(out, MANIFEST)
    if not os.path.isfile(mpath):
        fileio.write_json(mpath, man)
    chunk, n, n_chunks = man["chunk_size"], man["n"], man["n_chunks"]
    devs = _devices(chunk)
    if (len(devs) if devs else 1) != man["devices"] and progress:
        print(
            f"afsmc sweep: note: {out} was started on {man['devices']} device(s), now {len(devs) if devs else 1} "
            "(results do not depend on it)",
            file=progress,
        )
    setup, _ = nominal(spec)
    mnames = man["metric_names"]
    me, of = worker
    bounds = [(c, c * chunk, min((c + 1) * chunk, n)) for c in range(n_chunks)]
    todo = [b for b in bounds if b[0] % of == me and _load_chunk(chunk_path(out, b[0]), b[1], b[2], mnames) is None]
    done = (
        n_chunks - len(todo)
        if of == 1
        else sum(_load_chunk(chunk_path(out, c), lo, hi, mnames) is not None for c, lo, hi in bounds)
    )
    fails = 0
    t0 = time.perf_counter()
    ran = 0
    tty = bool(progress) and hasattr(progress, "isatty") and progress.isatty()
    for c, lo, hi in todo:
        data = compute_chunk(spec, setup, lo, hi, chunk, man["refine_chunk"], devs)
        if list(data["metric_names"]) != mnames:
            raise RuntimeError("metric columns changed during the sweep")
        buf = io.BytesIO()
        np.savez(buf, **data)
        fileio.atomic_write(chunk_path(out, c), lambda fh, b=buf: fh.write(b.getvalue()))
        done += 1
        ran += hi - lo
        fails += int(np.sum(data["status"] != 0))
        if progress:
            rate = ran / max(time.perf_counter() - t0, 1e-9)
            eta = (sum(h - lo_ for _, lo_, h in todo) - ran) / max(rate, 1e-9)
            line = (
                f"afsmc sweep {spec.name}: chunk {done}/{n_chunks}, {rate:.3g} samples/s, "
                f"failures {fails}/{ran} this run, eta {eta:.0f} s"
            )
            print(("\r" + line + "\x1b[K") if tty else line, end="" if tty else "\n", file=progress, flush=True)
    if progress and tty and todo:
        print(file=progress)
    if not assemble:
        return SweepResult(out, None, None)
    if any(_load_chunk(chunk_path(out, c), lo, hi, mnames) is None for c, lo, hi in bounds):
        return SweepResult(out, None, None)  # another worker's chunks are still missing
    return assemble_outputs(spec, out, man, progress=progress)


# --------------------------------------------------------------------------------------------------
# assembling the outputs


def load_chunks(out: str, man: dict) -> dict[str, np.ndarray]:
    """All chunk files -> columns (n,) (params by name, metrics by name, status, t_fail, ...)."""
    parts = []
    chunk, n = man["chunk_size"], man["n"]
    for c in range(man["n_chunks"]):
        d = _load_chunk(chunk_path(out, c), c * chunk, min((c + 1) * chunk, n), man["metric_names"])
        if d is None:
            raise FileNotFoundError(chunk_path(out, c))
        parts.append(d)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "metric_names"}
    cols: dict[str, np.ndarray] = {"index": cat["index"]}
    for j, name in enumerate(man["param_names"]):
        cols[name] = cat["values"][:, j]
    for j, name in enumerate(man["metric_names"]):
        cols[name] = cat["metrics"][:, j]
    for k in ("status", "t_fail", "failure_kind", "t_fail_fine", "net_stiffness_min"):
        cols[k] = cat[k]
    cols["predicted_unstable"] = (cat["net_stiffness_min"] < 0).astype(np.int8)
    return cols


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
    from afsmc_jax.core.solution import STATUS_NAMES
    from afsmc_jax.runtime import provenance

    n = len(cols["index"])
    status = cols["status"]
    ok = status == 0
    k_fail = int(np.sum(~ok))
    lo, hi = wilson_interval(k_fail, n)
    kinds = cols["failure_kind"]
    by = spec.options["worst_by"]
    met = cols[by]
    ok_idx = np.nonzero(ok & np.isfinite(met))[0]
    worst = ok_idx[np.argsort(-met[ok_idx], kind="stable")][:10]
    failed = np.nonzero(~ok)[0]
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
    sol, _ = _simulate(spec, setup, draw(spec, np.asarray(indices)), len(indices), None)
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
            f"physical {summary['failure_kinds']['physical']}, numerical {summary['failure_kinds']['numerical']}) -> {out}",
            file=progress,
            flush=True,
        )
    return SweepResult(out, summary, cols)
