"""``afsmc tune``: gradient-based tuning of the gains (the study is :mod:`afsmc_jax.studies.tune`; this is its
command line)."""

from __future__ import annotations

import argparse
import os
import sys

from afsmc_jax.app.common import add_config_arguments, add_resume_arguments, error
from afsmc_jax.runtime.fileio import OutputError, check_out
from afsmc_jax.runtime.hostdevices import use_all_cores


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="afsmc tune", description="Gradient-based gain tuning with optax.")
    add_config_arguments(
        ap,
        required=True,
        config_help="tune config: a sweep config ([plant] [controller] [sim] [initial], "
        '[sample."<target>"]) plus [tune]',
        set_help='override a key: tune.iterations=10, tune.params.lam.share="axis", sample.estimate.a_B.high=0.9, '
        "controller.lam=80, ...",
    )
    ap.add_argument("--out", metavar="DIR", required=True, help="output directory (created or updated)")
    add_resume_arguments(ap, "an interrupted tuning run (its checkpoint)", "tune.json records every version")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    use_all_cores()  # before JAX starts: one host device per core (the held-out sweeps use them)
    args = _parser().parse_args(argv)
    from afsmc_jax.config import ConfigError  # deferred: JAX loads once the arguments parse
    from afsmc_jax.studies import sweep
    from afsmc_jax.studies.tune import load_tune, run

    try:
        ts = load_tune(args.config, args.sets)
        out = os.path.abspath(args.out)
        try:
            check_out(out)  # before any compute
        except OutputError as exc:
            raise ConfigError("--out", str(exc)) from None
        sweep.prepare(ts.heldout, os.path.join(out, "heldout", "_check"), fresh=True)  # metric names etc.
        res, comp = run(
            ts, out, progress=None if args.quiet else sys.stderr, fresh=args.fresh, allow_mixed=args.allow_mixed
        )
    except ConfigError as exc:
        return error(str(exc))
    fr, ob = comp["failure_rate"], comp["objective"]
    print(
        f"afsmc tune: best iteration {res.best_iteration}: val loss {res.rows[0]['val_loss']:.4g} -> "
        f"{res.rows[res.best_iteration]['val_loss']:.4g}; held-out objective {ob['before']['loss']:.4g} -> "
        f"{ob['after']['loss']:.4g}, failures {100 * fr['before']:.3g} % -> {100 * fr['after']:.3g} %  -> {args.out}",
        file=sys.stderr,
    )
    if "worstcase" in comp:
        # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
        from afsmc_jax.studies.tune.minmax import describe

        print("afsmc tune: " + describe(comp["worstcase"]).replace("\n", "\nafsmc tune: "), file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
