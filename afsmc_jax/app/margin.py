"""``afsmc margin``: the robustness margin of the closed loop, k* = the largest scale of the uncertainty box about
its nominal point at which every specification holds, bracketed k_lo <= k* <= k_hi (the study is
:mod:`afsmc_jax.studies.margin`; this is its command line)."""

from __future__ import annotations

import argparse
import os
import sys

from afsmc_jax.app.common import add_config_arguments, error
from afsmc_jax.runtime.fileio import OutputError, check_out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="afsmc margin",
        description="Robustness margin: how far the [sample.*] box may grow about its nominal point before a "
        "specification breaks, bracketed from both sides.",
    )
    add_config_arguments(
        ap,
        required=True,
        config_help='margin config: a sweep config ([plant] [controller] [sim] [initial], [sample."<target>"]) plus '
        "optional [margin] and [worstcase] tables",
        set_help="override a key: margin.tolerance=0.001, margin.k_max=4, sample.estimate.a_B.low=0.8, ...",
    )
    ap.add_argument(
        "--spec",
        dest="specs",
        action="append",
        default=[],
        metavar="SPEC",
        help='a specification: "<metric column> <= <number>" (e.g. "max_e_theta2 <= 0.01") or "stable" '
        "(no failure, no growth, settled); repeatable: all must hold",
    )
    ap.add_argument("--out", metavar="DIR", required=True, help="output directory (created or updated)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from afsmc_jax.config import ConfigError  # deferred: JAX loads once the arguments parse
    from afsmc_jax.studies.margin import load_margin, run

    try:
        ms = load_margin(args.config, args.sets, args.specs)
        out = os.path.abspath(args.out)
        try:
            check_out(out)  # before any compute
        except OutputError as exc:
            raise ConfigError("--out", str(exc)) from None
        _, summ = run(ms, out, progress=None if args.quiet else sys.stderr)
    except ConfigError as exc:
        return error(str(exc))
    print(f"afsmc margin: {summ['verdict']}  -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
