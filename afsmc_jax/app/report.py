"""``afsmc report``: run the experiments, then assemble ``results/REPORT.md`` from their reports.

Each experiment (``experiments/<name>.py``, a ``main(argv)``) writes ``results/<name>/REPORT.md`` with its
figures, config and versions beside it. ``afsmc report`` runs them in order, each in a process of its own --
paper (the same as ``afsmc reproduce``), ablations, robustness, boundary, sensitivity, tuning, minmax, worstcase,
realism, modes; each is resumable or cheap to rerun -- and then collects every ``results/*/REPORT.md`` in a fixed
order (then any others, alphabetically), each under its own heading with a link, so the top-level report grows as
experiments are added. ``afsmc bench`` and ``experiments/sweep_scale.py`` are not rerun here (they want the machine
to themselves); their stored sections are included. ``--assemble-only`` just collects; ``--only a,b`` runs a
subset. Every section records the commit it was made at (``versions.json``); sections made at different
commits are not assembled unless ``--allow-mixed`` is given, and then the report says which is which.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

ORDER = (
    "paper",
    "ablations",
    "bench",
    "sweep_scale",
    "robustness",
    "boundary",
    "sensitivity",
    "tuning",
    "minmax",
    "worstcase",
    "controllers",
    "margin",
    "realism",
    "modes",
)
# rerun by afsmc report (bench and sweep_scale are measurements that want the machine to themselves: not rerun here)
EXPERIMENTS = (
    "paper",
    "ablations",
    "robustness",
    "boundary",
    "sensitivity",
    "tuning",
    "minmax",
    "worstcase",
    "controllers",
    "margin",
    "realism",
    "modes",
)
# the arguments of each experiment's run here: the robustness sweeps start over (their chunks are not committed, and a
# resume at another code version or config is refused: studies/sweep/run.py), then any further runs whose files the
# section holds (tuning's gradients.json: --measure-gradients)
RUN_ARGS = {"robustness": ["--fresh"]}
EXTRA_RUNS = {"tuning": (["--measure-gradients"],)}
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository


class MixedCommitsError(RuntimeError):
    """The sections of the report were made at different commits (or at unknown ones)."""


def _sections(results_dir: str) -> list[str]:
    names = [n for n in os.listdir(results_dir) if os.path.isfile(os.path.join(results_dir, n, "REPORT.md"))]
    return sorted(names, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))


def commit_of(section_dir: str) -> str:
    """The commit a results directory was made at, from its versions.json (or bench.json's machine entry):
    the hash, with "+dirty" if the code had uncommitted changes; "unknown" if it records none."""
    for name, key in (("versions.json", None), ("bench.json", "machine")):
        try:
            with open(os.path.join(section_dir, name)) as fh:
                data = json.load(fh)
        except (OSError, ValueError):
            continue
        git = (data.get(key, {}) if key else data).get("git") or {}
        if git.get("commit"):
            return git["commit"][:12] + ("+dirty" if git.get("dirty") else "")
    return "unknown"


def code_of(section_dir: str) -> str:
    """The code version a results directory was made with: the hash of the code's git trees (versions.json's
    git.code, see runtime/provenance.py) with "+dirty" if it had uncommitted changes; the commit where no code hash
    was recorded; "unknown" if neither."""
    for name, key in (("versions.json", None), ("bench.json", "machine")):
        try:
            with open(os.path.join(section_dir, name)) as fh:
                data = json.load(fh)
        except (OSError, ValueError):
            continue
        git = (data.get(key, {}) if key else data).get("git") or {}
        if git.get("code"):
            return "code " + git["code"][:12] + ("+dirty" if git.get("dirty") else "")
    return commit_of(section_dir)


def commits(results_dir: str = "results") -> dict[str, str]:
    """{section: commit} of every section the report would assemble."""
    return {n: commit_of(os.path.join(results_dir, n)) for n in _sections(results_dir)}


def code_versions(results_dir: str = "results") -> dict[str, str]:
    """{section: code version} of every section: what decides whether the report mixes versions."""
    return {n: code_of(os.path.join(results_dir, n)) for n in _sections(results_dir)}


def assemble(results_dir: str = "results", allow_mixed: bool = False) -> str:
    """The top-level report; refuses (MixedCommitsError) to join sections made at different or unknown commits,
    unless ``allow_mixed`` -- then it says so at the top, section by section."""
    names = _sections(results_dir)
    made = commits(results_dir)
    code = code_versions(results_dir)
    mixed = len(set(code.values())) > 1 or "unknown" in code.values() or any("+dirty" in c for c in code.values())
    if mixed and not allow_mixed:
        listing = ", ".join(f"{n}: {c}" for n, c in made.items())
        raise MixedCommitsError(
            f"the results were made at different commits ({listing}); rerun them at one commit "
            "(afsmc report, afsmc bench) or pass --allow-mixed"
        )
    parts = ["# afsmc_jax results\n", "Assembled by `afsmc report` from the experiment reports below.\n"]
    if made and not mixed:
        parts.append(
            f"Every section was made with one version of the code (`{next(iter(code.values()))}`; commits "
            + ", ".join(sorted({f"`{c}`" for c in made.values()}))
            + ", which differ in results and docs only).\n"
        )
    elif made:
        parts.append(
            "**Made at different commits** (assembled with --allow-mixed): "
            + ", ".join(f"{n} `{c}`" for n, c in made.items())
            + ".\n"
        )
    for n in names:
        with open(os.path.join(results_dir, n, "REPORT.md")) as fh:
            body = fh.read().strip().splitlines()
        title = body[0].lstrip("# ").strip() if body and body[0].startswith("#") else n
        rest = "\n".join(body[1:] if body and body[0].startswith("#") else body)
        rest = rest.replace("](", f"]({n}/").replace(f"]({n}/http", "](http")
        parts.append(
            f"\n## {title}\n\n(from [`{n}/REPORT.md`]({n}/REPORT.md))\n\n" + rest.replace("\n## ", "\n### ") + "\n"
        )
    return "\n".join(parts)


def write(results_dir: str, allow_mixed: bool = False) -> str:
    """Assemble and write ``results_dir/REPORT.md`` atomically; returns its path."""
    os.makedirs(results_dir, exist_ok=True)
    text = assemble(results_dir, allow_mixed)
    tmp = os.path.join(results_dir, ".REPORT.md.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
    path = os.path.join(results_dir, "REPORT.md")
    os.replace(tmp, path)
    return path


def _experiment(name: str) -> str:
    """The path of ``experiments/<name>.py`` (scripts live beside the package in the source tree)."""
    path = os.path.join(ROOT, "experiments", f"{name}.py")
    if not os.path.isfile(path):
        raise SystemExit(f"afsmc report: error: {path} not found (run from a source checkout: pip install -e .)")
    return path


def _run(path: str, args: list[str]) -> int:
    """One experiment in a process of its own: ten experiments' compiled programs in one process ran out of memory
    mappings (LLVM "Unable to allocate section memory" at vm.max_map_count 65530, with 23 GB free)."""
    return subprocess.run([sys.executable, path, *args], cwd=ROOT).returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="afsmc report", description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="results directory (default: results)")
    ap.add_argument("--assemble-only", action="store_true", help="do not run experiments, only collect reports")
    ap.add_argument("--only", metavar="A,B", help=f"run only these experiments (of {', '.join(EXPERIMENTS)})")
    ap.add_argument(
        "--allow-mixed",
        action="store_true",
        help="assemble even if the sections were made at different commits (the report then lists them)",
    )
    ap.add_argument(
        "--html",
        action="store_true",
        help="also write results/index.html and an offline explorer page of every study in each section",
    )
    args = ap.parse_args(argv)
    todo = [] if args.assemble_only else list(EXPERIMENTS)
    if args.only and not args.assemble_only:
        todo = [s.strip() for s in args.only.split(",") if s.strip()]
        bad = [s for s in todo if s not in EXPERIMENTS]
        if bad:
            print(
                f"afsmc report: error: --only: unknown experiment(s) {bad}; choose from {list(EXPERIMENTS)}",
                file=sys.stderr,
            )
            return 2
    mains = {name: _experiment(name) for name in todo}  # all found before any runs
    if todo and not args.allow_mixed:
        # the sections not rerun here must already be at this commit, or the assembly at the end would refuse
        from afsmc_jax.runtime.provenance import git_state

        g = git_state()
        now = "unknown" if not g.get("code") else "code " + g["code"][:12] + ("+dirty" if g["dirty"] else "")
        old = {n: c for n, c in code_versions(args.results).items() if n not in todo and c != now}
        if old or now == "unknown" or "+dirty" in now:
            listing = ", ".join(f"{n}: {c}" for n, c in old.items()) or "none"
            print(
                f"afsmc report: error: the sections not rerun here were made with another version of the code than "
                f"this one ({now}): {listing}; rerun them too (e.g. afsmc bench), commit, or pass --allow-mixed",
                file=sys.stderr,
            )
            return 2
    for name, path in mains.items():
        t0 = time.perf_counter()
        for extra in (RUN_ARGS.get(name, []), *EXTRA_RUNS.get(name, ())):
            print(f"afsmc report: running experiment {' '.join([name, *extra])}", flush=True)
            rc = _run(path, list(extra))
            if rc:
                print(f"afsmc report: error: experiment {name} failed (exit {rc})", file=sys.stderr)
                return int(rc)
        print(f"afsmc report: {name} done in {time.perf_counter() - t0:.0f} s", flush=True)
    try:
        print(f"wrote {write(args.results, args.allow_mixed)}")
    except MixedCommitsError as exc:
        print(f"afsmc report: error: {exc}", file=sys.stderr)
        return 2
    if args.html:
        # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
        from afsmc_jax.app.explore import write_index

        print(f"wrote {write_index(args.results, _sections(args.results))}")
    return 0
