"""``afsmc sweep``: a Monte-Carlo robustness sweep, chunked and resumable, in this process or on Dask workers (the
study is :mod:`afsmc_jax.studies.sweep`; this is its command line)."""

from __future__ import annotations

import argparse
import os
import sys

from afsmc_jax.app.common import add_config_arguments, add_resume_arguments, error
from afsmc_jax.runtime.hostdevices import use_all_cores

EXIT_ENGINE = 1  # the engine broke off (scheduler gone); finished chunks kept, rerun to resume


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="afsmc sweep", description="Monte-Carlo robustness sweep (resumable).")
    add_config_arguments(
        ap,
        required=True,
        config_help='sweep config: the nominal [plant] [controller] [sim] [initial] ..., [sweep], [sample."<target>"]',
        set_help="override a key: section.key, sweep.key or sample.<target>.<key>, e.g. "
        "--set sweep.n=100 --set sample.plant.m.high=200 --set controller.kind=smc",
    )
    ap.add_argument("--out", metavar="DIR", help="output directory (default: results/<sweep name>)")
    add_resume_arguments(ap, "a previous sweep", "the summary records every version and its chunks")
    ap.add_argument(
        "--chunk-size", type=int, metavar="N", help="samples per compiled chunk (speed only; default sweep.chunk_size)"
    )
    where = ap.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="run the chunks as Dask tasks on a LocalCluster of N worker processes on this machine "
        "(one core each; needs pip install -e '.[distributed]')",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks as Dask tasks on the running Dask scheduler at ADDRESS (e.g. tcp://head:8786; "
        "see docs/distributed.md); this process writes every result, the workers need no shared file system",
    )
    where.add_argument(
        "--worker",
        metavar="I/N",
        default="0/1",
        help="without Dask: run only chunks c with c %% N == I (several processes or hosts sharing DIR); the "
        "outputs are assembled by whichever worker finds every chunk done",
    )
    ap.add_argument(
        "--csv",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also write samples.csv beside samples.parquet (default: only for n <= 10000)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    use_all_cores()  # before JAX starts: one host device per core
    args = _parser().parse_args(argv)
    from afsmc_jax.config import ConfigError  # deferred: JAX loads once the arguments parse

    try:  # hand freed Arrow buffers back to the OS at once (jemalloc keeps them ~1 s): RSS then tracks what is in use
        # deferred: an optional or heavy dependency, loaded on use
        import pyarrow

        pyarrow.jemalloc_set_decay_ms(0)
    except Exception:  # another allocator (no jemalloc in this build): nothing to tune
        pass
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.studies.sampling import load_sweep
    from afsmc_jax.studies.sweep import DaskEngine, EngineError, require_dask, run_sweep

    try:
        if args.chunk_size is not None and args.chunk_size < 1:
            raise ConfigError("--chunk-size", f"--chunk-size must be >= 1, got {args.chunk_size}")
        try:
            me, of = (int(x) for x in args.worker.split("/"))
            assert of >= 1 and 0 <= me < of
        except (ValueError, AssertionError):
            raise ConfigError("--worker", f"--worker must be I/N with 0 <= I < N, got {args.worker!r}") from None
        engine = None
        if args.workers is not None:
            if args.workers < 1:
                raise ConfigError("--workers", f"--workers must be >= 1, got {args.workers}")
            require_dask("--workers")
            engine = DaskEngine(workers=args.workers)
        elif args.scheduler is not None:
            if not args.scheduler.strip():
                raise ConfigError("--scheduler", "--scheduler needs an address, e.g. tcp://head:8786")
            require_dask("--scheduler")
            engine = DaskEngine(scheduler=args.scheduler)
        spec = load_sweep(args.config, args.sets)
        out = args.out or os.path.join("results", spec.name)
        res = run_sweep(
            spec,
            out,
            fresh=args.fresh,
            chunk_size=args.chunk_size,
            worker=(me, of),
            progress=None if args.quiet else sys.stderr,
            engine=engine,
            csv=args.csv,
            allow_mixed=args.allow_mixed,
        )
    except ConfigError as exc:
        return error(str(exc))
    except EngineError as exc:
        print(f"afsmc: error: {exc}", file=sys.stderr)
        return EXIT_ENGINE
    if res.summary is None:
        print(f"afsmc sweep: worker {args.worker} done; other chunks remain in {res.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
