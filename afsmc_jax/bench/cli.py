"""``afsmc bench``: its arguments, parsed and checked before JAX is imported (``afsmc bench --help`` answers at once);
the bench itself is :func:`afsmc_jax.bench.main.run`."""

from __future__ import annotations

import argparse
import os

from afsmc_jax.runtime.fileio import OutputError, check_out
from afsmc_jax.runtime.hostdevices import use_all_cores

DEFAULT_OUT = "results/bench"
DESCRIPTION = "afsmc bench: throughput of the batched closed loop against its alternatives, measured in one run."


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="afsmc bench", description=DESCRIPTION)
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--batches", default="1,64,1024,4096,16384,65536")
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed run (sample-steps/s is reported)")
    ap.add_argument("--max-sample-steps", type=float, default=2e7, help="cap on B x steps per timed run")
    ap.add_argument(
        "--chunk",
        type=int,
        default=256,
        help="compiled chunk of the project's rows (256: the fused step's working set stays in L2, as the sweep tile)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plain-batch", type=int, default=256, help="batch of the plain vmap+solve baseline")
    ap.add_argument("--grad-samples", type=int, default=256, help="batch of the large gradient case")
    ap.add_argument("--grad-steps", type=int, default=10_000, help="steps of the large gradient case")
    ap.add_argument("--grad-small-samples", type=int, default=64, help="batch of the small gradient case")
    ap.add_argument("--grad-small-steps", type=int, default=2000, help="steps of the small gradient case")
    ap.add_argument(
        "--numpy-workers", type=int, default=os.cpu_count() or 1, help="processes of the NumPy twin's all-cores row"
    )
    ap.add_argument("--memory-samples", type=int, default=256, help="size of the compile-only gradient memory check")
    ap.add_argument("--memory-steps", type=int, default=10_000)
    ap.add_argument("--lever-batch", type=int, default=2048, help="batch (one chunk, one device) of the lever table")
    ap.add_argument("--modes", default="1,2,3,4,6,8", help="assumed modes per beam of the throughput-against-n table")
    ap.add_argument("--modes-batch", type=int, default=1024, help="batch (one chunk, one device) of that table")
    ap.add_argument("--diffrax-batch", type=int, default=1024, help="batch (one device) of the diffrax peer")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    return ap


def check_args(ap: argparse.ArgumentParser, args) -> tuple[list[int], list[int]]:
    """The batch sizes and the mode counts; every bad option is reported (naming it) before anything is compiled
    or written."""
    try:
        batches = [int(b) for b in args.batches.split(",")]
    except ValueError:
        ap.error(f"--batches must be a comma-separated list of positive integers, got {args.batches!r}")
    if not batches or min(batches) < 1:
        ap.error(f"--batches must be a comma-separated list of positive integers, got {args.batches!r}")
    for name in (
        "steps",
        "chunk",
        "repeats",
        "plain_batch",
        "grad_samples",
        "grad_steps",
        "grad_small_samples",
        "grad_small_steps",
        "numpy_workers",
        "memory_samples",
        "memory_steps",
        "lever_batch",
        "modes_batch",
        "diffrax_batch",
    ):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    # deferred: afsmc bench --help answers without JAX
    from afsmc_jax.core.nmode import MAX_MODES

    try:
        modes = [int(n) for n in args.modes.split(",")]
    except ValueError:
        modes = []
    if not modes or min(modes) < 1 or max(modes) > MAX_MODES:
        ap.error(f"--modes must be a comma-separated list of integers in 1..{MAX_MODES}, got {args.modes!r}")
    if not args.max_sample_steps >= 1:
        ap.error(f"--max-sample-steps must be >= 1, got {args.max_sample_steps}")
    try:
        check_out(os.path.abspath(args.out))
    except OutputError as exc:
        ap.error(str(exc))
    return batches, modes


def main(argv=None) -> int:
    use_all_cores()  # one host device per core, requested before the JAX backend starts
    ap = parser()
    args = ap.parse_args(argv)
    from afsmc_jax.bench.main import run  # deferred: JAX and the peers load once the arguments parse

    return run(ap, args, argv)
