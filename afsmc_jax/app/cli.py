"""Command line: ``afsmc [--no-cache] simulate | config | reproduce | report | bench | sweep | tune | ...``.

``afsmc simulate [--config FILE.toml] [--set key=value ...] --out DIR`` runs one closed-loop simulation
of the configured scenario (defaults: the seed paper, Section IV) and writes

* ``DIR/trajectory.npz``: t (n,), z, zdot, u, s, k (n, 6), theta_k (n, 6, 5), platform (n, 2);
* ``DIR/summary.json``: metrics, status, t_fail, the full resolved config, versions, the estimated
  stable step of the integrator and the kind of failure (if any).

A bad config is reported on stderr (naming the key) with exit code 2 and nothing is written. Output is
never half-written: the files are made in a temporary directory next to DIR and moved into place at the
end. ``reproduce``, ``report``, ``bench``, ``sweep`` and ``tune`` hand their remaining arguments to the
``main(argv)`` of their modules (:data:`PASSTHROUGH`). ``afsmc config`` prints every documented key at its
default (``configs/paper.toml`` is its output).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import time

from afsmc_jax import __version__
from afsmc_jax.app.common import add_config_arguments, error
from afsmc_jax.runtime.compile_cache import enable
from afsmc_jax.runtime.fileio import OutputError, check_out

TRAJECTORY = "trajectory.npz"
SUMMARY = "summary.json"
TRAJECTORY_KEYS = ("t", "z", "zdot", "u", "s", "k", "theta_k", "platform")

# Subcommands implemented elsewhere, imported only when used; argv after the name is passed through as is.
PASSTHROUGH = {
    "reproduce": ("afsmc_jax.app.reproduce", "reproduce the paper's figures and tables (see afsmc reproduce --help)"),
    "report": ("afsmc_jax.app.report", "write the report from stored results (see afsmc report --help)"),
    "bench": ("afsmc_jax.bench.cli", "benchmark the simulator (see afsmc bench --help)"),
    "sweep": ("afsmc_jax.app.sweep", "Monte-Carlo robustness sweep, resumable (see afsmc sweep --help)"),
    "tune": ("afsmc_jax.app.tune", "gradient-based gain tuning with optax (see afsmc tune --help)"),
    "sensitivity": (
        "afsmc_jax.app.sensitivity",
        "Sobol' / Morris sensitivity indices of a finished sweep DIR (see afsmc sensitivity --help)",
    ),
    "worstcase": (
        "afsmc_jax.app.worstcase",
        "worst case over the [sample.*] box by gradient ascent (see afsmc worstcase --help)",
    ),
    "margin": (
        "afsmc_jax.app.margin",
        "robustness margin: how far the [sample.*] box may grow before a spec breaks (see afsmc margin --help)",
    ),
    "explore": (
        "afsmc_jax.app.explore",
        "one offline HTML page of a study output DIR, linked views (afsmc explore --help)",
    ),
    "cache": ("afsmc_jax.app.cache", "the persistent compilation cache: where, how big; 'afsmc cache clear'"),
}
NO_CACHE = "--no-cache"  # before the command: run it without the persistent compilation cache


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="afsmc",
        description="Adaptive fuzzy sliding-mode control of a flexible folding-boom arm (JAX simulator).",
    )
    ap.add_argument("--version", action="version", version=f"afsmc_jax {__version__}")
    ap.add_argument(NO_CACHE, action="store_true", help="run the command without the persistent compilation cache")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    sim = sub.add_parser(
        "simulate",
        help="run one closed-loop simulation and write trajectory.npz + summary.json",
        description="Run one closed-loop simulation (defaults: the paper's scenario, Section IV).",
    )
    add_config_arguments(
        sim,
        required=False,
        config_help="TOML config (sections plant, controller, sim, initial, actuator, sensor, disturbance)",
        set_help="override one key, e.g. --set controller.lam=50 --set plant.model=full",
    )
    sim.add_argument("--out", metavar="DIR", required=True, help="output directory (created or updated)")
    sub.add_parser(
        "config",
        help="print every documented config key at its default, with units (configs/paper.toml)",
        description="Print every documented config key at its default (the paper's scenario), with units.",
    )
    for name, (_, help_text) in PASSTHROUGH.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    command_line = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == NO_CACHE:
        argv = argv[1:]
        os.environ["AFSMC_CACHE_DIR"] = "off"  # this process and the workers it starts
    if argv and argv[0] != "cache" and (argv[0] in PASSTHROUGH or argv[0] == "simulate"):
        enable()  # a second identical run skips XLA (AFSMC_CACHE_DIR=off to switch it off)
    if argv and argv[0] in PASSTHROUGH:
        name = PASSTHROUGH[argv[0]][0]
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            print(f"afsmc: error: '{argv[0]}' is not available ({name} is not installed)", file=sys.stderr)
            return 1
        rc = module.main(argv[1:])
        return 0 if rc is None else int(rc)
    args = _parser().parse_args(argv)
    if args.command == "simulate":
        rc = _simulate(args)
        if command_line:  # the process ends here: skip the interpreter's teardown of JAX (~0.4 s of a warm run)
            _exit_now(rc)
        return rc
    if args.command == "config":
        # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
        from afsmc_jax.config.schema import paper_toml

        sys.stdout.write(paper_toml())
        return 0
    raise AssertionError(args.command)  # pragma: no cover - argparse rejects anything else


def _exit_now(rc: int) -> None:
    """End the process with ``rc`` at once, once its output is flushed. Only after ``afsmc simulate`` from the command
    line: its files are written and fsync'ed, JAX's compilation cache and the warm start write synchronously, and it
    starts no thread or worker whose exit handlers would be skipped."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _simulate(args: argparse.Namespace) -> int:
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.config import ConfigError, build_run, load_config

    try:
        cfg = load_config(args.config, args.sets)
        setup, scenario = build_run(cfg)
    except ConfigError as exc:
        return error(str(exc))
    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        return error(str(exc))

    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import jax
    import numpy as np

    from afsmc_jax.core.metrics import summarize
    from afsmc_jax.core.solution import STATUS_NAMES
    from afsmc_jax.core.stability import classify_failure
    from afsmc_jax.core.warm import simulate_warm, stable_dt_warm
    from afsmc_jax.runtime.provenance import versions

    # a second identical command traces nothing again: the exported run and the estimate (core/warm.py)
    dt_stable = stable_dt_warm(setup, scenario)
    if setup.dt > dt_stable:
        print(
            f"afsmc: warning: sim.dt = {setup.dt:g} s exceeds the estimated stability limit {dt_stable:.3g} s of "
            f"{setup.method} for the closed loop linearised at the initial state; the run may blow up numerically",
            file=sys.stderr,
        )

    t0 = time.perf_counter()
    sol = jax.block_until_ready(simulate_warm(setup, scenario))
    wall = time.perf_counter() - t0

    status_code = int(sol.status)
    status = STATUS_NAMES[status_code]
    t_fail = _finite_or_none(sol.t_fail)
    metrics = summarize(sol, setup.dt, setup.transient)
    failure_kind = classify_failure(status_code, setup.dt, dt_stable)
    summary = {
        "status": status,
        "t_fail": t_fail,
        "failure_kind": failure_kind,
        "dt_stable_estimate": _finite_or_none(dt_stable),
        "wall_time_s": wall,
        "metrics": metrics,
        "config": cfg,
        "versions": versions(),  # with the commit, whether the code was dirty, and this command
        "backend": jax.default_backend(),
    }
    arrays = {k: np.asarray(getattr(sol, k)) for k in TRAJECTORY_KEYS}
    _write_atomic(out, arrays, summary)

    fail = "" if t_fail is None else f" at t={t_fail:.4g} s ({failure_kind})"
    print(
        f"status={status}{fail}  max|e_theta2|={metrics['max_e']['theta2']:.3e} rad  "
        f"wall={wall:.2f} s (incl. compile)  -> {args.out}"
    )
    return 0


def _write_atomic(out: str, arrays: dict, summary: dict) -> None:
    """Write both files into a temporary directory next to ``out``, then move them into place (summary last)."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import numpy as np

    from afsmc_jax.runtime.fileio import json_safe, publish_dir, staging_dir

    with staging_dir(out) as tmp:
        with open(os.path.join(tmp, TRAJECTORY), "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        with open(os.path.join(tmp, SUMMARY), "w", encoding="utf-8") as fh:
            json.dump(json_safe(summary), fh, indent=2, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        publish_dir(tmp, out, last=SUMMARY, command="afsmc simulate")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
