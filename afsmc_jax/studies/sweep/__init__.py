"""``afsmc sweep``: Monte-Carlo robustness sweeps -- chunked, sharded, resumable, failures classified.

``afsmc sweep --config FILE.toml [--set key=value ...] [--out DIR] [--fresh] [--chunk-size N] [--worker I/N]``
(command line: :mod:`afsmc_jax.app.sweep`; samples: :mod:`afsmc_jax.studies.sampling`).

:mod:`~afsmc_jax.studies.sweep.chunks`: one chunk simulated, its failures classified, its file;
:mod:`~afsmc_jax.studies.sweep.run`: the output directory, the manifest and :func:`run_sweep`;
:mod:`~afsmc_jax.studies.sweep.outputs`: samples.csv, summary.json, trajectories.npz;
:mod:`~afsmc_jax.studies.sweep.plots`: the plots. See ``docs/sweep.md``.
"""

from afsmc_jax.studies.sweep.chunks import CHUNKS, TILE, chunk_path, compute_chunk, load_chunks, net_modal_stiffness
from afsmc_jax.studies.sweep.outputs import (
    PLOTS,
    SAMPLES,
    SUMMARY,
    TRAJECTORIES,
    TRAJECTORY_KEYS,
    SweepResult,
    assemble_outputs,
    grid_maps,
    read_csv,
    summarize,
    trajectory_indices,
    wilson_interval,
    write_csv,
    write_trajectories,
)
from afsmc_jax.studies.sweep.plots import make_plots
from afsmc_jax.studies.sweep.run import FORMAT, MANIFEST, REFINE_CHUNK, metric_names, prepare, run_sweep

__all__ = [
    "CHUNKS",
    "FORMAT",
    "MANIFEST",
    "PLOTS",
    "REFINE_CHUNK",
    "SAMPLES",
    "SUMMARY",
    "TILE",
    "TRAJECTORIES",
    "TRAJECTORY_KEYS",
    "SweepResult",
    "assemble_outputs",
    "chunk_path",
    "compute_chunk",
    "grid_maps",
    "load_chunks",
    "make_plots",
    "metric_names",
    "net_modal_stiffness",
    "prepare",
    "read_csv",
    "run_sweep",
    "summarize",
    "trajectory_indices",
    "wilson_interval",
    "write_csv",
    "write_trajectories",
]
