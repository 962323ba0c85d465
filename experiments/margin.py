"""The robustness margins of every controller over the paper's uncertainty box -> results/margin/REPORT.md.

``python experiments/margin.py [--out results/margin] [--tuned results/controllers] [--quick]``

For each built-in controller, ``afsmc margin`` over the box of configs/sweeps/paper_uncertainty.toml (a_D, a_C, a_B
uniform; k = 1 is that box, scaled about its centre as docs/margin.md states) with two specifications, each
bracketed on its own:

* **stability**: ``stable`` (no failure, no growth, settled: the sweep's verdicts);
* **performance**: ``max_e_theta2 <= 0.01`` rad over 3.5-5 s of a 5 s run (``WINDOW``: a tracking requirement once
  the reaching phase is over; the AFSMC's error is still drifting to its offset there, ~2e-3 rad nominal, so the
  spec bounds the tracking after reaching, not the settled offset of the robustness sweeps' 10-12 s window).

At the controllers' defaults (the paper's gains for the paper's family), and, where ``--tuned`` holds the tuned
gains of experiments/controllers.py (``<kind>/tune/start_x*/tuned.toml``, the start it kept, named in its
results.json), at those too. ``smc`` (K sgn s) runs at its defaults only, like there.

Writes ``results.json`` (every bracket and critical point), ``REPORT.md`` (written from it), ``config.json``,
``versions.json``; one ``afsmc margin`` output directory per run (margin.json, margin.png, margin.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
BOX = os.path.join(HERE, "..", "configs", "sweeps", "paper_uncertainty.toml")
KINDS = ("afsmc", "smc", "smc_sat", "fsmc", "sta", "ntsm", "ctc", "pd")
SPECS = {"stability": "stable", "performance": "max_e_theta2 <= 0.01"}
WINDOW = ["sim.t_final=5.0", "sim.transient=3.5"]  # the box's config runs 12 s (its settled window: 10-12 s)
SETS = [*WINDOW, "sim.x64=true", "margin.tolerance=0.01", "margin.samples=64", "margin.certificate=1000"]
QUICK = ["sim.t_final=0.2", "sim.transient=0.1", "margin.samples=4", "margin.certificate=8", "margin.tolerance=0.2",
         "margin.iterations=1", "margin.starts=2", "margin.k_max=2.0"]  # fmt: skip


def afsmc(*argv):
    cmd = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", *argv]
    print("$ afsmc " + " ".join(argv), file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True)


def tuned_config(tuned_dir: str | None, kind: str) -> str | None:
    """The tuned.toml of the start experiments/controllers.py kept for ``kind``, or None."""
    if not tuned_dir:
        return None
    res = os.path.join(tuned_dir, "results.json")
    if not os.path.exists(res):
        return None
    with open(res) as fh:
        row = json.load(fh)["tuned"].get(kind)
    if not row:
        return None
    path = os.path.join(tuned_dir, kind, "tune", f"start_x{row['start']:g}", "tuned.toml")
    return path if os.path.exists(path) else None


def run_all(out: str, tuned_dir: str | None, quick: bool) -> dict:
    res: dict = {"runs": {}}
    for kind in KINDS:
        for gains in ("defaults", "tuned"):
            extra = [] if gains == "defaults" else [tuned_config(tuned_dir, kind)]
            if None in extra:
                continue
            for name, spec in SPECS.items():
                d = os.path.join(out, kind, gains, name)
                cfgs = [a for c in [BOX, *extra] for a in ("--config", c)]
                sets = [f'controller.kind="{kind}"', *SETS, *(QUICK if quick else [])]
                t0 = time.perf_counter()
                afsmc("margin", *cfgs, *[a for s in sets for a in ("--set", s)], "--spec", spec, "--out", d, "--quiet")
                with open(os.path.join(d, "margin.json")) as fh:
                    m = json.load(fh)
                res["runs"][f"{kind}/{gains}/{name}"] = {
                    "kind": kind,
                    "gains": gains,
                    "spec": spec,
                    "k_lo": m["k_lo"],
                    "k_hi": m["k_hi"],
                    "nominal_violated": m["nominal_violated"],
                    "verdict": m["verdict"],
                    "critical": m["critical"],
                    "certificate": m["certificate"],
                    "budget": m["budget"],
                    "wall_s": time.perf_counter() - t0,
                }
    return res


def _g(x) -> str:
    return "none found" if x is None else f"{x:.4g}"


def write_report(out: str, res: dict) -> None:
    lines = [
        "# Robustness margins over the paper's uncertainty box",
        "",
        "Made by `python experiments/margin.py` (docs/margin.md). k = 1 is the box of "
        "configs/sweeps/paper_uncertainty.toml (a_D ~ U[0.6, 1.2], a_C ~ U[0.4, 1.2], a_B ~ U[0.5, 1.1]); the k-box "
        "spans centre +- k x half-range on every factor. k_hi: the least radius of a violation found and confirmed "
        "at dt / 4; k_lo: the largest k whose search found none, with the certificate below. Every number is read "
        "from results.json.",
        "",
        "| controller | gains | spec | k_lo | k_hi | critical point (a_D, a_C, a_B) | certificate: P(violation) < |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["runs"].values():
        c = r["critical"]
        pt = ", ".join(f"{v:.4g}" for v in c["point"].values()) if c else "-"
        cert = r["certificate"]
        cb = f"{cert['violation_probability_bound']:.2g} at k_lo (95 %)" if cert else "-"
        lines.append(
            f"| {r['kind']} | {r['gains']} | `{r['spec']}` | {r['k_lo']:.4g} | {_g(r['k_hi'])} | {pt} | {cb} |"
        )
    lines += [
        "",
        "A bracket is what the search found: k_hi is a confirmed violating point (a fact), k_lo a search that found "
        "none plus a statement about the volume of the violating set (not a proof). A margin of 0 means the "
        "specification is violated at the box's centre.",
    ]
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(HERE, "..", "results", "margin"))
    ap.add_argument("--tuned", default=os.path.join(HERE, "..", "results", "controllers"),
                    help="experiments/controllers.py's output, for the tuned gains (skipped where absent)")  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="a smoke test of the pipeline (0.2 s runs), not a result")
    args = ap.parse_args(argv)
    from afsmc_jax.runtime import fileio, provenance

    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    res = run_all(out, args.tuned, args.quick)
    res["wall_s"] = time.perf_counter() - t0
    fileio.write_json(os.path.join(out, "results.json"), res)
    cfg = {"box": BOX, "specs": SPECS, "sets": SETS, "quick": args.quick, "tuned": args.tuned}
    fileio.write_json(os.path.join(out, "config.json"), cfg)
    fileio.write_json(os.path.join(out, "versions.json"), provenance.versions())
    with open(os.path.join(out, "results.json")) as fh:
        write_report(out, json.load(fh))
    print(f"-> {out} in {res['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
