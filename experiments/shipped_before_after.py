"""The bench's "shipped" lever row, timed for two versions of the code in the same run.

``python experiments/shipped_before_after.py [--base REV] [--rounds 5] [--out results/bench/shipped_before_after.json]``

The lever (``afsmc bench``, first row of the lever table): one device, one compiled chunk of B = 2048 samples,
float32, 300 steps of the paper's closed loop (AFSMC, RK4, dt = 1 ms, metrics only), batch on the last axis. REV's
tree is checked out into a temporary git worktree; each round runs the lever once in a fresh process of each
version, alternating, so slow drift of the machine is shared. Each process compiles, then times ``--repeats``
calls; the row is the median over rounds of the per-process medians. Compile time is reported apart. Each process
also fingerprints XLA's optimised program (names and source locations removed): equal fingerprints mean the two
versions run the same machine code, so any difference in time is the machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The timed process: experiments/shipped_lever.py, run with the tree under test first on the path.
LEVER = os.path.join(ROOT, "experiments", "shipped_lever.py")


def _git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def _time(tree: str, B: int, n: int, repeats: int) -> dict:
    # one host device (the lever's), and the tree's own package first on the path
    env = dict(os.environ, AFSMC_DEVICES="1", XLA_FLAGS="", PYTHONPATH=tree)
    out = subprocess.run(
        [sys.executable, LEVER, str(B), str(n), str(repeats)],
        cwd=tree,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="d6f6237", help="git revision of the 'before' version")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "bench", "shipped_before_after.json"))
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.repeats < 1 or args.batch < 1 or args.steps < 1:
        ap.error("--rounds, --repeats, --batch and --steps must be >= 1")
    base = _git("rev-parse", args.base)
    head = _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    rows = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as tmp:
        wt = os.path.join(tmp, "before")
        _git("worktree", "add", "--detach", wt, base)
        try:
            for r in range(args.rounds):
                for label, tree in (
                    (("before", wt), ("after", ROOT)) if r % 2 == 0 else (("after", ROOT), ("before", wt))
                ):
                    res = _time(tree, args.batch, args.steps, args.repeats)
                    rows[label].append(res)
                    print(f"round {r}: {label:<6} {res['sample_steps_per_s']:.4g} sample-steps/s", flush=True)
        finally:
            _git("worktree", "remove", "--force", wt)
    summary = {
        label: dict(
            median_s=statistics.median(x["median_s"] for x in v),
            sample_steps_per_s=statistics.median(x["sample_steps_per_s"] for x in v),
            compile_s=statistics.median(x["compile_s"] for x in v),
            rounds=v,
        )
        for label, v in rows.items()
    }
    ratio = summary["after"]["sample_steps_per_s"] / summary["before"]["sample_steps_per_s"]
    prints = {label: sorted({x["compiled_sha256"] for x in v}) for label, v in rows.items()}
    same_program = len(prints["before"]) == 1 and prints["before"] == prints["after"]
    result = dict(
        lever="shipped (batch last, Schur, unroll 1)",
        B=args.batch,
        n_steps=args.steps,
        dtype="float32",
        devices=1,
        before_rev=base,
        after_rev=head + (" + uncommitted changes" if dirty else ""),
        after_over_before=ratio,
        same_compiled_program=same_program,
        compiled_sha256=prints,
        command=" ".join(["python", "experiments/shipped_before_after.py", *(argv or sys.argv[1:])]),
        **summary,
    )
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=1)
    print(
        f"after / before = {ratio:.3f} (median over {args.rounds} rounds); same compiled XLA program: {same_program}"
        f" -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
