"""``afsmc sensitivity DIR``: the global sensitivity analysis of a finished Sobol' / Morris sweep in DIR (the
analysis is :mod:`afsmc_jax.studies.sensitivity`; this is its command line).

Writes ``sensitivity.json``, ``sensitivity.csv``, ``sensitivity_indices.png`` and ``sensitivity_convergence.png``
into DIR, beside the sweep's own outputs (nothing else there is touched). A DIR that holds no such sweep, or an
unknown metric, is reported on stderr with exit code 2 and nothing is written. See ``docs/sensitivity.md``.
"""

from __future__ import annotations

import argparse
import os
import sys

from afsmc_jax.app.common import error


def _parser() -> argparse.ArgumentParser:
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.studies.sensitivity.analysis import POLICIES
    from afsmc_jax.studies.sensitivity.outputs import DEFAULT_METRICS

    ap = argparse.ArgumentParser(
        prog="afsmc sensitivity",
        description="Sobol' / Morris sensitivity indices of a finished sweep (design = sobol or morris), with "
        "bootstrap intervals, for each metric and the failure indicator.",
    )
    ap.add_argument("dir", metavar="DIR", help="the sweep's output directory (manifest.json + samples table)")
    ap.add_argument(
        "--metrics",
        metavar="NAME[,NAME...]",
        help=f"metric columns to analyse (default: those of {', '.join(DEFAULT_METRICS)} the sweep has)",
    )
    ap.add_argument(
        "--policy",
        choices=POLICIES,
        default="complete",
        help="failed samples in a metric: 'complete' (default) analyses the Saltelli rows / Morris trajectories "
        "without failures; 'penalty' sets failed values to the worst survivor's (the failure indicator always uses "
        "every sample)",
    )
    ap.add_argument("--resamples", type=int, default=1000, metavar="R", help="bootstrap resamples (default 1000)")
    ap.add_argument("--conf", type=float, default=0.95, metavar="P", help="interval level (default 0.95)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    ap.add_argument("--no-convergence", action="store_true", help="skip the indices at smaller N")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.resamples < 2:
        return error(f"--resamples must be >= 2, got {args.resamples}")
    if not 0 < args.conf < 1:
        return error(f"--conf must be in (0, 1), got {args.conf}")
    if args.seed < 0:
        return error(f"--seed must be >= 0, got {args.seed}")
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.studies.sensitivity import SweepDataError, analyze_sweep

    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()] if args.metrics else None
    try:
        res = analyze_sweep(
            os.path.abspath(args.dir),
            metrics,
            policy=args.policy,
            num_resamples=args.resamples,
            conf_level=args.conf,
            seed=args.seed,
            convergence=not args.no_convergence,
        )
    except SweepDataError as exc:
        return error(f"DIR: {exc}")
    except KeyError as exc:
        return error(f"--metrics: {exc.args[0]}")
    print(_summary(res), file=sys.stderr)
    print(f"afsmc sensitivity: {res['method']}, {res['n_samples']} samples -> {args.dir}", file=sys.stderr)
    return 0


def _summary(res: dict) -> str:
    """One line per output: the factors in order of their total index (Morris: mu*)."""
    key = "ST" if res["method"] == "sobol" else "mu_star"
    lines = []
    for name, out in res["outputs"].items():
        ind = out.get("indices")
        if not ind:
            lines.append(f"  {name}: {out.get('note', 'no indices')}")
            continue
        vals = [(v, f) for v, f in zip(ind[key], res["factors"], strict=True) if v is not None]
        if not vals:
            lines.append(f"  {name}: {out.get('note', 'no indices')}")
            continue
        top = sorted(vals, reverse=True)[:3]
        lines.append(f"  {name}: " + ", ".join(f"{f} {key} {v:.3g}" for v, f in top))
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
