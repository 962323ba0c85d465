"""``afsmc sweep``: Monte-Carlo robustness sweeps -- chunked, sharded, resumable, failures classified, in this process
or on Dask workers.

``afsmc sweep --config FILE.toml [--set key=value ...] [--out DIR] [--fresh] [--chunk-size N]
[--workers N | --scheduler ADDRESS | --worker I/N] [--csv | --no-csv]`` (command line: :mod:`afsmc_jax.app.sweep`;
samples: :mod:`afsmc_jax.studies.sampling`).

:mod:`~afsmc_jax.studies.sweep.chunks`: one chunk simulated, its failures classified, its file;
:mod:`~afsmc_jax.studies.sweep.engine`: where the chunks run (in-process, Dask);
:mod:`~afsmc_jax.studies.sweep.progress`: the progress bar / lines;
:mod:`~afsmc_jax.studies.sweep.run`: the output directory, the manifest and :func:`run_sweep`;
:mod:`~afsmc_jax.studies.sweep.table`: the per-sample table (samples.parquet, samples.csv, :func:`load_samples`);
:mod:`~afsmc_jax.studies.sweep.outputs`: the streamed summary.json, trajectories.npz;
:mod:`~afsmc_jax.studies.sweep.plots`: the plots. See ``docs/sweep.md`` and ``docs/distributed.md``.
"""

from afsmc_jax.studies.sweep.chunks import (
    CHUNKS,
    TILE,
    chunk_done,
    chunk_path,
    compute_chunk,
    local_devices,
    net_modal_stiffness,
)
from afsmc_jax.studies.sweep.engine import DaskEngine, EngineError, InProcess, chunk_task, require_dask, worker_env
from afsmc_jax.studies.sweep.outputs import (
    PLOTS,
    SUMMARY,
    TRAJECTORIES,
    TRAJECTORY_KEYS,
    SweepResult,
    Tally,
    assemble_outputs,
    grid_maps,
    read_csv,
    summarize,
    trajectory_indices,
    wilson_interval,
    write_csv,
    write_table,
    write_trajectories,
)
from afsmc_jax.studies.sweep.plots import make_plots
from afsmc_jax.studies.sweep.progress import Progress
from afsmc_jax.studies.sweep.run import FORMAT, MANIFEST, REFINE_CHUNK, metric_names, prepare, run_sweep
from afsmc_jax.studies.sweep.table import (
    CSV_AUTO_MAX,
    PARQUET,
    SAMPLES,
    SampleTable,
    iter_chunks,
    load_chunks,
    load_samples,
    read_columns,
)

__all__ = [
    "CHUNKS",
    "CSV_AUTO_MAX",
    "FORMAT",
    "MANIFEST",
    "PARQUET",
    "PLOTS",
    "REFINE_CHUNK",
    "SAMPLES",
    "SUMMARY",
    "TILE",
    "TRAJECTORIES",
    "TRAJECTORY_KEYS",
    "DaskEngine",
    "EngineError",
    "InProcess",
    "Progress",
    "SampleTable",
    "SweepResult",
    "Tally",
    "assemble_outputs",
    "chunk_done",
    "chunk_path",
    "chunk_task",
    "compute_chunk",
    "grid_maps",
    "iter_chunks",
    "load_chunks",
    "load_samples",
    "local_devices",
    "make_plots",
    "metric_names",
    "net_modal_stiffness",
    "prepare",
    "read_columns",
    "read_csv",
    "require_dask",
    "run_sweep",
    "summarize",
    "trajectory_indices",
    "wilson_interval",
    "worker_env",
    "write_csv",
    "write_table",
    "write_trajectories",
]
