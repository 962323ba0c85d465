"""What every subcommand shares: the ``--config`` / ``--set`` arguments and the error exit (code 2, the message
on stderr naming the key, nothing written)."""

from __future__ import annotations

import argparse
import sys

EXIT_CONFIG = 2


def error(msg: str) -> int:
    """Report a bad input on stderr; returns the exit code of a configuration error."""
    print(f"afsmc: error: {msg}", file=sys.stderr)
    return EXIT_CONFIG


def add_resume_arguments(ap: argparse.ArgumentParser, what: str, record: str) -> None:
    """``--fresh`` and ``--allow-mixed``, the same for every resumable command: ``what`` is resumed from DIR,
    ``record`` says where the mix of code versions is recorded."""
    ap.add_argument("--fresh", action="store_true", help=f"discard {what} in DIR instead of resuming it")
    ap.add_argument(
        "--allow-mixed",
        action="store_true",
        help=f"resume {what} in DIR that another code version began ({record})",
    )


def add_config_arguments(ap: argparse.ArgumentParser, *, required: bool, config_help: str, set_help: str) -> None:
    """``--config FILE.toml`` (repeatable, later files override earlier ones table by table) and ``--set KEY=VALUE``
    (repeatable, TOML value, applied after the files in order), the same for every command."""
    ap.add_argument(
        "--config",
        metavar="FILE.toml",
        action="append",
        required=required,
        help=config_help + "; repeatable: later files override earlier ones table by table (e.g. a full config then "
        "the [controller] fragment written by afsmc tune)",
    )
    ap.add_argument(
        "--set",
        dest="sets",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help=set_help + " (repeatable; TOML value; applied after --config, in order)",
    )
