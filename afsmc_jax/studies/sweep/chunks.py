"""One chunk of a sweep: its samples simulated, failures classified, the linear prediction -- and its file.

The samples of a :class:`~afsmc_jax.studies.sampling.SweepSpec` are run in chunks of ``chunk_size`` through one compiled
function (:func:`~afsmc_jax.core.simulate.simulate_batch`; the last chunk is padded to the same size, so nothing
recompiles), its tiles spread over all local devices when there are several. Only the metrics reduced inside
the scan come back. A failed sample is rerun at dt / refine (same t_final): it is a *numerical* failure if the
finer step survives (the integrator, not the plant, blew up) and a *physical* one if it fails again.

Linearised prediction (see docs/sweep.md): about the slowly moving reference the error dynamics of mode j are
M_j q'' + (a_D lam_j M_j + A_j) q' + (k_j - a_B k_hat_j + A_j lam_j) q = 0 (the controller cancels a_B times
the elastic force k_hat q of its own model and adds -A s, s = q' + lam q), with k_j = ``model.modal_stiffness``.
Damping is positive, so the loop is predicted unstable exactly where a net stiffness is negative.

Each chunk's results are one ``chunks/chunk_NNNNNN.npz`` (written by :mod:`afsmc_jax.studies.sweep.run`);
:mod:`afsmc_jax.studies.sweep.table` reads them back as the columns of the per-sample table.
"""

from __future__ import annotations

import dataclasses
import os
import zipfile

import jax
import numpy as np

from afsmc_jax.core import dynamics
from afsmc_jax.core.batch import simulate_batch
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.core.solution import STATUS_OK
from afsmc_jax.studies.sampling import draw, scenario_batch

CHUNKS = "chunks"
MANIFEST = "manifest.json"  # the sweep's record beside its chunks (studies/sweep/run.py)
# samples per compiled call; a chunk of more is split into tiles spread over the devices. 256: the fused step's
# working set (its constants, the state and the metrics of a tile) stays in L2; on this project's 2-core machine
# 256 ran 1.3-1.8x faster than 512-1024 in float64 (the XLA loop is the same at 256-1024)
TILE = 256


def net_modal_stiffness(sc) -> np.ndarray:
    """(B, 2 n_plant) net stiffness [N/m] of the plant's modes (q11, q12, q21, q22 for 2) in the closed loop
    linearised about the reference: k_plant - a_B k_model + A lam on the modes the controller models (it cancels
    a_B times its model's elastic force, -A s adds A lam), k_plant on the others (no input, no measurement)."""
    n_p = (np.shape(sc.z0)[1] - 2) // 2
    n_c = (np.shape(sc.gains.lam)[1] - 2) // 2
    net = np.asarray(dynamics.modal_stiffness(sc.plant, n_p), np.float64).T.copy()
    km = np.asarray(dynamics.modal_stiffness(sc.model, n_c), np.float64).T
    aB = np.asarray(sc.estimate.a_B, np.float64)[:, None]
    A = np.asarray(sc.gains.A, np.float64)[:, 2:]
    lam = np.asarray(sc.gains.lam, np.float64)[:, 2:]
    cols = dynamics.controller_index(n_p, n_c)[2:] - 2  # the controller's modes among the plant's
    net[:, cols] += -aB * km + A * lam
    return net


def _pad(values: dict, size: int) -> tuple[dict, int]:
    """Pad every column to a multiple of ``size`` by repeating the last sample (dropped afterwards)."""
    B = len(next(iter(values.values())))
    pad = (-B) % size
    if pad:
        values = {k: np.concatenate([v, np.repeat(v[-1:], pad)]) for k, v in values.items()}
    return values, B


def local_devices():
    """This process's own devices when it has several (the tiles are spread over them), else None (one device)."""
    devs = jax.local_devices()  # also under jax.distributed: never another host's devices
    return devs if len(devs) > 1 else None


def simulate_values(spec, setup, values: dict, size: int, devices):
    """Simulate the samples in ``values`` in batches of exactly ``size`` (one compiled shape) -> (Solution, sc)."""
    values, B = _pad(values, size)
    _, sc = scenario_batch(spec, values)
    # the compiled unit is a tile of at most TILE samples, whatever the device count, so the results do not
    # depend on how many devices share the tiles (simulate_batch: bit-identical to one device)
    sol = simulate_batch(setup, sc, chunk_size=min(size, TILE), devices=devices)
    sol = jax.tree_util.tree_map(lambda x: np.asarray(x)[:B], sol)
    sc = jax.tree_util.tree_map(lambda x: np.asarray(x)[:B], sc)
    return sol, sc


def compute_chunk(spec, setup, lo: int, hi: int, chunk: int, refine_chunk: int, devices) -> dict:
    """Results of samples lo..hi-1 as a dict of arrays (the content of one chunk file)."""
    idx = np.arange(lo, hi)
    values = draw(spec, idx)
    sol, sc = simulate_values(spec, setup, values, chunk, devices)
    status = sol.status.astype(np.int32)
    cols = metric_columns(sol.metrics, setup.dt, setup.transient)
    failed = np.nonzero(status != STATUS_OK)[0]
    kind = np.zeros(idx.size, np.int8)
    t_fine = np.full(idx.size, np.nan)
    if failed.size and spec.options["classify"] == "rerun":
        r = spec.options["refine"]
        fine = dataclasses.replace(setup, dt=setup.dt / r, n_steps=setup.n_steps * r)
        fsol, _ = simulate_values(spec, fine, {k: v[failed] for k, v in values.items()}, refine_chunk, devices)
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


def chunk_bounds(man: dict) -> list[tuple[int, int, int]]:
    """(chunk, lo, hi) of every chunk of the manifest's sweep."""
    chunk, n = man["chunk_size"], man["n"]
    return [(c, c * chunk, min((c + 1) * chunk, n)) for c in range(man["n_chunks"])]


def chunk_path(out: str, c: int) -> str:
    return os.path.join(out, CHUNKS, f"chunk_{c:06d}.npz")


def load_chunk(path: str, lo: int, hi: int, metric_names: list[str]) -> dict | None:
    """A finished chunk file, or None if it is missing or not the expected one."""
    try:
        with np.load(path, allow_pickle=False) as d:
            data = {k: d[k] for k in d.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # missing, truncated, garbage
        return None
    idx = data.get("index")
    if idx is None or idx.shape != (hi - lo,) or not np.array_equal(idx, np.arange(lo, hi)):
        return None
    if list(data.get("metric_names", [])) != metric_names:
        return None
    return data


def chunk_done(path: str, lo: int, hi: int, metric_names: list[str]) -> bool:
    """Whether the chunk file is the finished chunk lo..hi (reads only its index and column names)."""
    try:
        with np.load(path, allow_pickle=False) as d:
            idx, names = d["index"], list(d["metric_names"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # missing, truncated, garbage
        return False
    return idx.shape == (hi - lo,) and np.array_equal(idx, np.arange(lo, hi)) and names == metric_names


def chunk_sources(out: str, man: dict) -> dict[str, int]:
    """How many of the sweep's chunk files each code version made: {source hash: chunks} ("" for a chunk that
    records none). Reads one small entry per file."""
    counts: dict[str, int] = {}
    for c, _, _ in chunk_bounds(man):
        try:
            with np.load(chunk_path(out, c), allow_pickle=False) as d:
                src = str(d["code_source"]) if "code_source" in d.files else ""
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            continue
        counts[src] = counts.get(src, 0) + 1
    return counts
