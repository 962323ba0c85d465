"""``afsmc cache``: where the persistent XLA compilation cache is, how big it is, and emptying it.

``afsmc cache`` (or ``afsmc cache info``) prints the directory, its entries and size; ``afsmc cache clear`` removes
every entry (the directory stays). ``afsmc --no-cache COMMAND ...`` runs one command without the cache, as
``AFSMC_CACHE_DIR=off`` does (:mod:`afsmc_jax.runtime.compile_cache`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

from afsmc_jax.runtime.compile_cache import cache_dir


def _entries(path: str) -> tuple[int, int]:
    n = size = 0
    for root, _, files in os.walk(path):
        for f in files:
            n += 1
            try:
                size += os.path.getsize(os.path.join(root, f))
            except OSError:
                pass
    return n, size


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="afsmc cache", description=__doc__.splitlines()[0])
    ap.add_argument("action", nargs="?", default="info", choices=("info", "clear"))
    args = ap.parse_args(argv)
    path = cache_dir()
    if path is None:
        print("afsmc cache: off (AFSMC_CACHE_DIR=off)")
        return 0
    if not os.path.isdir(path):
        print(f"afsmc cache: {path} (empty: not created yet)")
        return 0
    n, size = _entries(path)
    if args.action == "info":
        print(f"afsmc cache: {path}: {n} entries, {size / 1e6:.1f} MB")
        return 0
    for name in os.listdir(path):
        p = os.path.join(path, name)
        if os.path.isdir(p) and not os.path.islink(p):
            shutil.rmtree(p, ignore_errors=True)
        else:
            try:
                os.remove(p)
            except OSError as exc:
                print(f"afsmc cache: could not remove {p}: {exc}", file=sys.stderr)
                return 1
    print(f"afsmc cache: cleared {path} ({n} entries, {size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
