"""``afsmc report``: assemble ``results/REPORT.md`` from the experiment reports that exist.

Each experiment writes ``results/<name>/REPORT.md``; this collects them in a fixed order (then any others,
alphabetically), each under its own heading with a link, so the top-level report grows as experiments are added.
"""

from __future__ import annotations

import argparse
import os

ORDER = ("paper", "bench", "robustness", "tuning", "realism")


def assemble(results_dir: str = "results") -> str:
    names = [n for n in os.listdir(results_dir) if os.path.isfile(os.path.join(results_dir, n, "REPORT.md"))]
    names = sorted(names, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))
    parts = ["# afsmc_jax results\n", "Assembled by `afsmc report` from the experiment reports below.\n"]
    for n in names:
        with open(os.path.join(results_dir, n, "REPORT.md")) as fh:
            body = fh.read().strip().splitlines()
        title = body[0].lstrip("# ").strip() if body and body[0].startswith("#") else n
        rest = "\n".join(body[1:] if body and body[0].startswith("#") else body)
        rest = rest.replace("](", f"]({n}/").replace(f"]({n}/http", "](http")
        parts.append(f"\n## {title}\n\n(from [`{n}/REPORT.md`]({n}/REPORT.md))\n\n" + rest.replace("\n## ", "\n### ") + "\n")
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="afsmc report", description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="results directory (default: results)")
    args = ap.parse_args(argv)
    os.makedirs(args.results, exist_ok=True)
    text = assemble(args.results)
    tmp = os.path.join(args.results, ".REPORT.md.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, os.path.join(args.results, "REPORT.md"))
    print(f"wrote {os.path.join(args.results, 'REPORT.md')}")
    return 0
