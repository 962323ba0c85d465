"""``afsmc worstcase``: the worst case of a metric over the uncertainty box of a sweep config, by projected gradient
ascent through the simulation (the study is :mod:`afsmc_jax.studies.worstcase`; this is its command line)."""

from __future__ import annotations

import argparse
import math
import os
import sys

from afsmc_jax.app.common import add_config_arguments, add_resume_arguments, error
from afsmc_jax.runtime.fileio import OutputError, check_out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="afsmc worstcase",
        description="Worst case over the [sample.*] box by projected gradient ascent through the simulation.",
    )
    add_config_arguments(
        ap,
        required=True,
        config_help='worst-case config: a sweep config ([plant] [controller] [sim] [initial], [sample."<target>"]) '
        "plus an optional [worstcase] table",
        set_help="override a key: worstcase.starts=32, worstcase.objective.max_q_q21=0.5, "
        "sample.estimate.a_B.low=0.3, controller.kind=smc_sat, ...",
    )
    ap.add_argument("--out", metavar="DIR", required=True, help="output directory (created or updated)")
    add_resume_arguments(ap, "an interrupted search (its checkpoint)", "worstcase.json records every version")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from afsmc_jax.config import ConfigError  # deferred: JAX loads once the arguments parse
    from afsmc_jax.studies.worstcase import load_worstcase, run

    try:
        ws = load_worstcase(args.config, args.sets)
        out = os.path.abspath(args.out)
        try:
            check_out(out)  # before any compute
        except OutputError as exc:
            raise ConfigError("--out", str(exc)) from None
        _, res, summ = run(
            ws, out, progress=None if args.quiet else sys.stderr, fresh=args.fresh, allow_mixed=args.allow_mixed
        )
    except ConfigError as exc:
        return error(str(exc))
    w = summ["worst"][0]
    point = ", ".join(f"{n} = {w[n]:.4g}" for n in ws.box.names)
    fine = w["J_rel_diff_fine"]
    nom = summ["nominal"]
    print(
        f"afsmc worstcase: worst J = {w['J']:.4g} ({w['status']}; nominal {nom['J']:.4g}) at {point}; "
        f"dt / {ws.options['dt_check']}: {w['J_fine']:.4g}"
        + (f" (rel. diff {fine:.2g})" if fine is not None and math.isfinite(fine) else "")
        + f"; {res.simulations} simulations  -> {args.out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
