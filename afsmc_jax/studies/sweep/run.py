"""Running a sweep: the output directory checked against the config, the manifest, the missing chunks computed.

Resumable: ``DIR/manifest.json`` (config hash, n, chunk size) is written first, then one ``chunks/chunk_NNNNNN.npz``
per chunk, each atomically (temporary file + ``os.replace``) by this process as the results arrive from the
engine (:mod:`afsmc_jax.studies.sweep.engine`: in-process or Dask workers); rerunning the same command skips the
finished chunks, so a sweep killed at any moment and resumed gives the same results as one that ran through. A
different config in DIR is an error unless ``--fresh``. Each chunk records the code version that made it (commit,
dirty flag, source hash: :func:`afsmc_jax.runtime.provenance.code_version`); a resume at another code version is an
error naming both, unless ``--fresh`` (start over) or ``--allow-mixed`` (continue; the manifest and summary.json list
every code version and how many chunks each made). ``worker=(I, N)`` keeps only the chunks c with
c mod N == I (several processes sharing DIR by hand, no dependency). When every chunk is there the outputs are
assembled (:mod:`afsmc_jax.studies.sweep.outputs`).
"""

from __future__ import annotations

import dataclasses
import difflib
import io
import json
import os
import shutil
import sys

import jax
import numpy as np

from afsmc_jax.config import ConfigError
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.core.simulate import simulate
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.studies.sampling import config_hash, nominal
from afsmc_jax.studies.sampling.spec import SA_DESIGNS
from afsmc_jax.studies.sweep.chunks import CHUNKS, MANIFEST, chunk_bounds, chunk_done, chunk_path, local_devices
from afsmc_jax.studies.sweep.engine import InProcess
from afsmc_jax.studies.sweep.outputs import PLOTS, SUMMARY, TRAJECTORIES, SweepResult, assemble_outputs
from afsmc_jax.studies.sweep.progress import Progress
from afsmc_jax.studies.sweep.table import PARQUET, SAMPLES

FORMAT = 1
REFINE_CHUNK = 256  # batch size of the fine-step reruns of failed samples (fixed: one compile)


def metric_names(spec) -> list[str]:
    """The metric columns a sweep will produce, found by tracing (no compute) so bad names fail up front."""
    setup, sc = nominal(spec)
    setup = dataclasses.replace(setup, n_steps=1)
    shapes = jax.eval_shape(lambda s: simulate(setup, s).metrics, sc)
    met = jax.tree_util.tree_map(lambda x: np.ones((1, *x.shape), np.float64), shapes)
    return list(metric_columns(met, setup.dt))


def chunk_code(code: dict) -> dict[str, np.ndarray]:
    """The code version stamped on a chunk file (strings: npz holds no None)."""
    return {
        "code_commit": np.asarray(code.get("commit") or ""),
        "code_dirty": np.asarray(bool(code.get("dirty"))),
        "code_source": np.asarray(code.get("source") or ""),
    }


def _refine_size(chunk: int, devices) -> int:
    return min(chunk, REFINE_CHUNK)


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
    for name in (MANIFEST, SAMPLES, PARQUET, SUMMARY, TRAJECTORIES):
        p = os.path.join(out, name)
        if os.path.exists(p):
            os.unlink(p)
    for name in (CHUNKS, PLOTS):
        shutil.rmtree(os.path.join(out, name), ignore_errors=True)


def _manifest(spec, chash: str, chunk: int, refine_chunk: int, mnames: list[str], ndev: int, code: dict) -> dict:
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
        "codes": [code],  # every code version that wrote chunks here (more than one only with --allow-mixed)
    }


def prepare(
    spec,
    out: str,
    *,
    fresh: bool = False,
    chunk_size: int | None = None,
    allow_mixed: bool = False,
    code: dict | None = None,
) -> dict:
    """Check ``out`` against the spec and return the manifest to use; raises ConfigError (nothing written).

    ``code``: the code version of this process (default :func:`afsmc_jax.runtime.provenance.code_version`)."""
    code = code if code is not None else provenance.code_version()
    mnames = metric_names(spec)
    for key, name in (
        ("sweep.worst_by", spec.options["worst_by"]),
        ("sweep.save_trajectories.by", spec.options["save_trajectories"]["by"]),
    ):
        if name not in mnames:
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
    if os.path.isdir(out) and os.listdir(out) and not os.path.isfile(mpath):
        # not a sweep's directory: writing (or --fresh deleting) there could replace the user's files
        raise ConfigError(
            "--out", f"--out: {out} is not empty and holds no sweep ({MANIFEST}); choose a new or empty directory"
        )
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
                f"{str(old.get('config_hash'))[:12]} != {chash[:12]}); "
                "use --fresh to discard it or choose another --out",
            )
        if old.get("metric_names") != mnames or old.get("format") != FORMAT:
            raise ConfigError("--out", f"--out: {out} was written by a version with other metrics; use --fresh")
        codes = old.get("codes") or [None]  # a sweep from before chunks recorded their code: unknown
        if code["source"] not in {(c or {}).get("source") for c in codes}:
            if not allow_mixed:
                made = "; ".join(provenance.describe_code(c) for c in codes)
                raise ConfigError(
                    "--out",
                    f"--out: the chunks in {out} were made by {made}, and this is {provenance.describe_code(code)}; "
                    "resuming would mix results of two code versions. Use --fresh to start over, or --allow-mixed to "
                    "continue and record the mix in the summary",
                )
            old = {**old, "codes": [*codes, code]}
        if chunk_size is not None and chunk_size != old["chunk_size"]:
            raise ConfigError(
                "--chunk-size",
                f"--chunk-size {chunk_size} differs from the chunk size {old['chunk_size']} "
                f"of the sweep in {out}; resuming reuses its chunking (omit --chunk-size, or --fresh)",
            )
        return old
    chunk = int(chunk_size or spec.chunk_size)
    chunk = min(chunk, spec.n)
    devs = local_devices()
    return _manifest(spec, chash, chunk, _refine_size(chunk, devs), mnames, len(devs) if devs else 1, code)


def run_sweep(
    spec,
    out: str,
    *,
    fresh: bool = False,
    chunk_size: int | None = None,
    worker: tuple[int, int] = (0, 1),
    progress=sys.stderr,
    assemble: bool = True,
    engine=None,
    csv: bool | None = None,
    allow_mixed: bool = False,
    code: dict | None = None,
) -> SweepResult:
    """Run (or resume) the sweep into ``out``; returns the assembled results once every chunk is done.

    ``engine``: where the chunks run (default :class:`~afsmc_jax.studies.sweep.engine.InProcess`; or a
    :class:`~afsmc_jax.studies.sweep.engine.DaskEngine`); it is entered before anything is written, so an
    unreachable scheduler leaves ``out`` as it was. ``csv``: also write samples.csv (None: for small sweeps).
    ``allow_mixed``: resume a sweep that other code versions began (recorded); ``code``: this process's code version
    (default :func:`afsmc_jax.runtime.provenance.code_version`, stamped on every chunk it writes)."""
    out = os.path.abspath(out)
    code = code if code is not None else provenance.code_version()
    man = prepare(spec, out, fresh=fresh, chunk_size=chunk_size, allow_mixed=allow_mixed, code=code)
    engine = engine if engine is not None else InProcess()
    chunk, n_chunks = man["chunk_size"], man["n_chunks"]
    bounds = chunk_bounds(man)
    with engine:
        if fresh and os.path.isdir(out):
            _remove_outputs(out)
        os.makedirs(os.path.join(out, CHUNKS), exist_ok=True)
        _clean_tmp(out)
        mpath = os.path.join(out, MANIFEST)
        if not os.path.isfile(mpath) or allow_mixed:
            fileio.write_json(mpath, man)
        if isinstance(engine, InProcess):
            devs = local_devices()
            if (len(devs) if devs else 1) != man["devices"] and progress:
                print(
                    f"afsmc sweep: note: {out} was started on {man['devices']} device(s), now "
                    f"{len(devs) if devs else 1} (results do not depend on it)",
                    file=progress,
                )
        me, of = worker
        done = {c for c, lo, hi in bounds if chunk_done(chunk_path(out, c), lo, hi, man["metric_names"])}
        todo = [b for b in bounds if b[0] % of == me and b[0] not in done]
        size = {c: hi - lo for c, lo, hi in todo}
        prog = Progress(
            progress, spec.name, total_chunks=n_chunks, done_chunks=len(done), todo_samples=sum(size.values())
        )
        try:
            for c, data in engine.map(spec, todo, chunk, man["refine_chunk"]):
                if list(data["metric_names"]) != man["metric_names"]:
                    raise RuntimeError(f"chunk {c}: metric columns differ from the manifest's (other code version?)")
                buf = io.BytesIO()
                np.savez(buf, **data, **chunk_code(code))
                fileio.atomic_write(chunk_path(out, c), lambda fh, b=buf: fh.write(b.getvalue()))
                done.add(c)
                prog.update(size[c], int(np.sum(data["status"] != 0)))
        finally:
            prog.close()
    if not assemble:
        return SweepResult(out, None, None)
    rest = [(c, lo, hi) for c, lo, hi in bounds if c not in done]
    if any(not chunk_done(chunk_path(out, c), lo, hi, man["metric_names"]) for c, lo, hi in rest):
        return SweepResult(out, None, None)  # another worker's chunks are still missing
    res = assemble_outputs(spec, out, man, progress=progress, csv=csv)
    if spec.design in SA_DESIGNS:  # a Sobol' / Morris design: its sensitivity indices belong with the outputs
        _sensitivity(spec, out, progress)
    return res


def _sensitivity(spec, out: str, progress) -> None:
    try:
        from afsmc_jax.studies.sensitivity import analyze_sweep  # deferred: sensitivity reads sweeps (a cycle)

        analyze_sweep(out, spec.options.get("plot_metrics") or None)
    except ImportError as exc:  # SALib is the optional extra "sensitivity"
        if progress is not None:
            print(
                f"afsmc sweep: sensitivity indices not computed ({exc}); pip install -e '.[sensitivity]', then "
                f"afsmc sensitivity {out}",
                file=progress,
            )
