"""Where a sweep's chunks are simulated: in this process, or as Dask tasks on a cluster's workers.

An engine maps the missing chunks to their results and yields ``(chunk, data)`` as each one finishes; the
bookkeeping around it (manifest, resume, atomic chunk files, progress, outputs) is one code path for both
(:func:`afsmc_jax.studies.sweep.run.run_sweep`). The results do not depend on the engine: a chunk is a pure
function of the config and its index range, run through the same compiled tile shape on every process.

* :class:`InProcess`: one chunk after another, its tiles spread over this process's devices.
* :class:`DaskEngine`: ``scheduler=ADDRESS`` (a running ``dask scheduler``) or ``workers=N`` (a ``LocalCluster``
  of N worker processes on this machine). Every chunk is one task (:func:`chunk_task`); the client receives the
  result and the caller stores it, so the workers need no shared file system. A worker that dies mid-chunk is
  replaced by the scheduler and its chunk reruns elsewhere; a lost scheduler is an :class:`EngineError` with the
  finished chunks already on disk.

JAX in the workers: a LocalCluster's workers are started with ``spawn`` (never a fork of a process in which XLA
runs), one thread each (one task at a time), and each worker is one XLA process with one CPU host device whose
Eigen thread pool is off (:func:`worker_env`), so N workers use N cores and do not oversubscribe them. A worker
compiles the tile once (JAX's cache in the process) and reads and writes the persistent compilation cache of
:mod:`afsmc_jax.runtime.compile_cache` (``AFSMC_CACHE_DIR``, inherited by the workers; ``off`` switches it off), so
a worker that replaces a dead one, or the next sweep of the same shapes, does not compile again.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from concurrent.futures import CancelledError

from afsmc_jax.config import ConfigError
from afsmc_jax.runtime.compile_cache import enable
from afsmc_jax.runtime.hostdevices import FLAG
from afsmc_jax.studies.sampling import config_hash, nominal
from afsmc_jax.studies.sweep.chunks import compute_chunk, local_devices

DASK_HINT = "pip install -e '.[distributed]'"
MAX_RESUBMITS = 3  # a chunk whose task the scheduler cancelled (while still connected) is resubmitted this often
# one CPU host device and no intra-op thread pool per worker: N workers = N busy cores
CONNECT_TIMEOUT = 20.0  # [s] to reach a --scheduler before giving up (nothing written by then)
WORKER_XLA = f"{FLAG}=1 --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class EngineError(RuntimeError):
    """The engine broke off (e.g. the Dask scheduler is gone); the chunks finished so far are kept."""


def require_dask(option: str) -> None:
    """ConfigError naming ``option`` (before any compute) when dask.distributed is not installed."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError(option, f"{option} needs dask.distributed, which is not installed: {DASK_HINT}") from None


def worker_env(environ=None) -> dict[str, str]:
    """The environment of a LocalCluster's worker processes: XLA_FLAGS with one host device and one thread (any
    other XLA flag of this process kept), the BLAS pools at one thread."""
    env = os.environ if environ is None else environ
    other = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith((FLAG, "--xla_cpu_multi_thread_eigen"))]
    other = [f for f in other if not f.startswith("intra_op_parallelism_threads")]
    flags = " ".join([*other, WORKER_XLA])
    return {"XLA_FLAGS": flags, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def chunk_task(spec, lo: int, hi: int, chunk: int, refine_chunk: int) -> dict:
    """One chunk, run in whichever process executes it (a Dask worker), on that process's local devices."""
    enable()  # the persistent XLA cache (AFSMC_CACHE_DIR, inherited): a restarted worker does not recompile

    setup, _ = nominal(spec)
    return compute_chunk(spec, setup, lo, hi, chunk, refine_chunk, local_devices())


class InProcess:
    """The chunks one after another in this process."""

    name = "in-process"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, spec, jobs, chunk: int, refine_chunk: int) -> Iterator[tuple[int, dict]]:
        for c, lo, hi in jobs:
            yield c, chunk_task(spec, lo, hi, chunk, refine_chunk)


class DaskEngine:
    """Chunks as Dask tasks on a running scheduler (``scheduler``), on a LocalCluster of ``workers`` processes, or
    through a ``client`` of your own (any cluster: dask-jobqueue's ``SLURMCluster``, ...; left open on exit)."""

    def __init__(
        self,
        *,
        scheduler: str | None = None,
        workers: int | None = None,
        client=None,
        connect_timeout: float | None = None,
    ):
        if sum(x is not None for x in (scheduler, workers, client)) != 1:
            raise ValueError("give exactly one of scheduler, workers, client")
        self.scheduler, self.workers = scheduler, workers
        self.timeout = CONNECT_TIMEOUT if connect_timeout is None else connect_timeout
        self.own = client is None
        self.cluster, self.client = None, client
        self.name = (
            f"dask scheduler {scheduler}"
            if scheduler
            else f"dask LocalCluster of {workers} workers"
            if workers
            else f"dask client {client}"
        )

    def __enter__(self):
        if not self.own:
            return self
        require_dask("--scheduler" if self.scheduler else "--workers")

        import dask  # deferred: an optional or heavy dependency, loaded on use
        from distributed import Client, LocalCluster  # deferred: an optional or heavy dependency, loaded on use

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=self.timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(
                    "--scheduler", f"--scheduler: no Dask scheduler reachable at {self.scheduler} ({exc})"
                ) from None
            return self
        with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
            self.cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                env=worker_env(),
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
        self.client = Client(self.cluster)
        return self

    def __exit__(self, etype, *exc):
        if not self.own:
            return False
        if etype is EngineError:  # the lost scheduler is reported once, by us, not by distributed's tracebacks
            for name in ("distributed", "distributed.client"):
                logging.getLogger(name).setLevel(logging.CRITICAL)
        for x in (self.client, self.cluster):
            if x is not None:
                try:
                    x.close()
                except Exception:  # a lost scheduler cannot be closed cleanly; nothing is left to save
                    pass
        return False

    def map(self, spec, jobs, chunk: int, refine_chunk: int) -> Iterator[tuple[int, dict]]:
        from distributed import KilledWorker, as_completed  # deferred: an optional or heavy dependency, loaded on use

        if not jobs:
            return

        tag = config_hash(spec)[:12]
        try:
            spec_f = self.client.scatter(spec, broadcast=True, hash=False)
            futures = {
                self.client.submit(
                    chunk_task, spec_f, lo, hi, chunk, refine_chunk, key=f"afsmc-chunk-{tag}-{c:06d}-{lo}-{hi}"
                ): c
                for c, lo, hi in jobs
            }
        except (OSError, CancelledError, TimeoutError) as exc:
            raise self._lost(exc) from None
        done, retries = 0, {}
        where = {c: (lo, hi) for c, lo, hi in jobs}
        try:
            ac = as_completed(futures)
            for fut in ac:
                c = futures.pop(fut)
                try:
                    data = fut.result()
                except CancelledError:
                    # a task cancelled while the scheduler is still there (e.g. its worker died and the scheduler
                    # forgot it): resubmit that chunk, with the spec itself rather than the scattered copy
                    if self.client.status != "running" or retries.get(c, 0) >= MAX_RESUBMITS:
                        raise
                    retries[c] = retries.get(c, 0) + 1
                    lo, hi = where[c]
                    new = self.client.submit(
                        chunk_task,
                        spec,
                        lo,
                        hi,
                        chunk,
                        refine_chunk,
                        key=f"afsmc-chunk-{tag}-{c:06d}-{lo}-{hi}-r{retries[c]}",
                    )
                    futures[new] = c
                    ac.add(new)
                    continue
                fut.release()
                done += 1
                yield c, data
        except KilledWorker as exc:
            raise EngineError(
                f"the workers running one chunk died too often (distributed.scheduler.allowed-failures; {exc}); "
                f"{done} chunk(s) of this run finished and are kept; rerun the same command to resume"
            ) from None
        except (OSError, CancelledError, TimeoutError) as exc:
            raise self._lost(exc, done) from None
        if futures:  # as_completed ended early: the client lost its scheduler
            raise self._lost(RuntimeError("connection closed"), done)

    def _lost(self, exc, done: int = 0) -> EngineError:
        what = f"the Dask scheduler at {self.scheduler}" if self.scheduler else "the Dask scheduler"
        return EngineError(
            f"{what} is gone ({type(exc).__name__}: {exc}); {done} chunk(s) of this run finished and are kept; "
            "rerun the same command to resume"
        )
