"""A cosmic-ray mutation campaign of the physics and control core, sized for a small machine.

cosmic-ray (https://cosmic-ray.readthedocs.io) makes the mutants and runs a test command for each; this script
chooses what it mutates, what judges the mutants and how the work is spread, and reports the score per module.

- **Operators: one replacement per site.** cosmic-ray's core set makes ~10 mutants of every binary operator
  (``*`` -> ``+ - / // % ** << >> | & ^``). Kept here: the one plausible slip per operator (``+``<->``-``,
  ``*``<->``/``, ``**`` -> ``*``), each comparison negated (``<`` -> ``>=``, ``==`` -> ``!=``, ``is`` -> ``is not``
  ...), a unary minus dropped, ``not`` dropped or added, ``True``<->``False``, ``and``<->``or``, a loop run zero
  times, ``break``<->``continue`` and every number literal plus one (``NumberReplacer``'s first occurrence: a wrong
  index, coefficient or exponent). Left out: bit operators on floats (type errors, killed by any test),
  boundary shifts of float comparisons (``<`` -> ``<=``, equivalent on continuous data), removed decorators
  (``jax.jit`` / ``named_scope`` change no value), the exception and variable operators.
- **Tests: one fast selection per module**, ordered so that the cheapest discriminating test comes first
  (``pytest -x`` stops a killed mutant there). Every run shares one compilation cache (``AFSMC_CACHE_DIR``): XLA
  programs a mutant does not change, and the native kernel, are cache hits.
- **Work: one scratch copy of the repository per worker** (cosmic-ray writes each mutant into the file on disk),
  modules spread over ``--jobs`` workers. The session files keep every result: rerunning the same command resumes
  where it stopped.

    .venv/bin/pip install -r tools/mutation-requirements.txt
    .venv/bin/python tools/cosmic_campaign.py --count               # mutants per module, nothing run
    .venv/bin/python tools/cosmic_campaign.py --jobs 2              # every module (resumes a stopped campaign)
    .venv/bin/python tools/cosmic_campaign.py fuzzy integrators     # some modules
    .venv/bin/python tools/cosmic_campaign.py --report              # score and survivors of what has run

Not part of CI. docs/testing.md has the last score, its command and the time it took.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from typing import NamedTuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_WORK = os.path.join(os.environ.get("TMPDIR", "/tmp"), "afsmc-cosmic-ray")

KEEP_OPERATORS = (
    "core/ReplaceBinaryOperator_Add_Sub",
    "core/ReplaceBinaryOperator_Sub_Add",
    "core/ReplaceBinaryOperator_Mul_Div",
    "core/ReplaceBinaryOperator_Div_Mul",
    "core/ReplaceBinaryOperator_FloorDiv_Mul",
    "core/ReplaceBinaryOperator_Pow_Mul",
    "core/ReplaceComparisonOperator_Lt_GtE",
    "core/ReplaceComparisonOperator_LtE_Gt",
    "core/ReplaceComparisonOperator_Gt_LtE",
    "core/ReplaceComparisonOperator_GtE_Lt",
    "core/ReplaceComparisonOperator_Eq_NotEq",
    "core/ReplaceComparisonOperator_NotEq_Eq",
    "core/ReplaceComparisonOperator_Is_IsNot",
    "core/ReplaceComparisonOperator_IsNot_Is",
    "core/ReplaceUnaryOperator_USub_UAdd",
    "core/ReplaceUnaryOperator_Delete_Not",
    "core/AddNot",
    "core/ReplaceTrueWithFalse",
    "core/ReplaceFalseWithTrue",
    "core/ReplaceAndWithOr",
    "core/ReplaceOrWithAnd",
    "core/ReplaceBreakWithContinue",
    "core/ReplaceContinueWithBreak",
    "core/ZeroIterationForLoop",
    "core/NumberReplacer",
)


class Module(NamedTuple):
    name: str
    path: str  # relative to the repository
    tests: tuple[str, ...]  # pytest node ids / files, cheapest discriminating first


_LOOP = ("tests/test_lyapunov.py", "tests/test_fused.py", "tests/test_controller_properties.py")
MODULES = [
    Module(
        "model",
        "afsmc_jax/core/model.py",
        ("tests/test_model.py", "tests/test_symbolic.py", "tests/test_lyapunov.py", "tests/test_fused.py"),
    ),
    Module("fuzzy", "afsmc_jax/core/fuzzy.py", ("tests/test_fuzzy.py", *_LOOP)),
    Module(
        "integrators",
        "afsmc_jax/core/integrators.py",
        (
            "tests/test_convergence_order.py",
            "tests/test_nmode_loop.py::test_strang_step_is_exact_on_its_linear_part",
            "tests/test_nmode_loop.py::test_rk4_split_is_second_order_and_holds_beyond_rk4s_step_at_three_modes",
            "tests/test_fused.py",
            "tests/test_simulate.py",
        ),
    ),
    Module(
        "controllers",
        "afsmc_jax/core/controllers.py",
        (
            *_LOOP,
            "tests/test_option_behaviour.py",
            "tests/test_nmode_loop.py::test_a_two_mode_controller_on_a_four_mode_plant_leaves_the_extra_modes_alone",
            "tests/test_nmode_loop.py::test_a_controller_of_all_the_modes_acts_on_every_axis",
            "tests/test_simulate.py",
        ),
    ),
    Module("metrics", "afsmc_jax/core/metrics.py", ("tests/test_metrics.py", "tests/test_steady_window.py")),
    Module(
        "sampling",
        "afsmc_jax/studies/sampling/design.py",
        (
            "tests/test_sampling.py",
            *(
                f"tests/test_sensitivity.py::test_{name}"
                for name in (
                    "saltelli_rows_have_the_structure_salib_reads",
                    "morris_trajectories_move_one_factor_at_a_time",
                    "sizes_and_fixed_axes",
                    "design_values_depend_only_on_seed_and_index",
                    "indices_do_not_depend_on_the_chunk_size",
                    "morris_needs_bounded_distributions",
                    "ishigami_first_total_and_second_order",
                    "linear_function_of_non_uniform_inputs",
                    "morris_of_a_linear_function_is_exact",
                    "morris_ranks_ishigami_and_sees_the_interaction",
                    "convergence_uses_prefixes_of_the_same_design",
                )
            ),
        ),
    ),
    Module(
        "objective",
        "afsmc_jax/studies/objective.py",
        (
            *(
                f"tests/test_tune.py::test_{name}"
                for name in (
                    "sample_terms_are_the_documented_means",
                    "aggregates",
                    "combine_weights_every_term_by_its_scale",
                    "the_objectives_defaults_are_the_configs",
                    "failed_samples_never_give_nan_gradients",
                    "reverse_gradient_matches_finite_differences",
                    "auto_mode_and_checkpoint_are_chosen_by_cost",
                    "afsmc_tune_writes_everything",
                )
            ),
            "tests/test_tune_minmax.py::test_afsmc_tune_reports_the_worst_case_before_and_after",
            "tests/test_tune_minmax.py::test_lbfgs_never_raises_the_training_loss",
        ),
    ),
    Module(
        "simulate",
        "afsmc_jax/core/simulate.py",
        (
            "tests/test_lyapunov.py",
            "tests/test_simulate.py",
            "tests/test_fused.py",
            "tests/test_option_behaviour.py",
            # modal_split (the rk4_split step of experiments/modes.py, API only)
            "tests/test_nmode_loop.py::test_rk4_split_is_second_order_and_holds_beyond_rk4s_step_at_three_modes",
            "tests/test_nmode_loop.py::test_rk4_split_needs_unmodelled_modes_and_is_not_a_config_option",
        ),
    ),
]
BY_NAME = {m.name: m for m in MODULES}

# Survivors shown equivalent (no input of the code's domain tells them apart), keyed by where cosmic-ray put them:
# (file, line, column, operator) -> why. The line numbers are those of the code the campaign ran on.
EQUIVALENT = {
    ("afsmc_jax/core/fuzzy.py", 20, 15, "core/NumberReplacer"): (
        "clip at 10001 widths for 1e4: beyond a few widths xi is one-hot to the last bit, either way"
    ),
    ("afsmc_jax/core/metrics.py", 90, 36, "core/NumberReplacer"): (
        "m.hp[4] for m.hp[3]: hp has 4 rows and JAX clamps an index out of bounds, so hp[4] is hp[3]"
    ),
    ("afsmc_jax/core/metrics.py", 232, 35, "core/NumberReplacer"): (
        "a.reshape(-2) for a.reshape(-1): NumPy takes any negative size as the one to infer"
    ),
    ("afsmc_jax/core/metrics.py", 202, 105, "core/ReplaceTrueWithFalse"): (
        "zip(..., strict=False): the names are made for z_final[2:]'s length, so the lengths always agree"
    ),
    ("afsmc_jax/core/model.py", 266, 81, "core/ReplaceBinaryOperator_Mul_Div"): (
        "0.0 / c2 for 0.0 * c2: zero either way (cos of a float is never exactly 0), derivatives too"
    ),
    ("afsmc_jax/studies/sampling/design.py", 79, 29, "core/NumberReplacer"): (
        "lru_cache(maxsize=65) for 64: the size of a cache, not a value"
    ),
    ("afsmc_jax/studies/sampling/design.py", 51, 9, "core/NumberReplacer"): (
        "_BLOCK = 1025: uniform i comes from fold_in(key, i) alone; the block only fixes the compiled shape"
    ),
    ("afsmc_jax/studies/sampling/design.py", 179, 29, "core/NumberReplacer"): (
        "lru_cache(maxsize=257) for 256: the size of a cache, not a value"
    ),
    ("afsmc_jax/studies/sampling/design.py", 126, 52, "core/NumberReplacer"): (
        "[2.0] * n for [1.0] * n as the default weights of a choice: they are normalised (cumsum / sum)"
    ),
    ("afsmc_jax/studies/sampling/design.py", 122, 22, "core/ReplaceOrWithAnd"): (
        "a one-sided truncation not clipped: the inverse CDF on [Phi(a), 1] already gives x >= a; the clip only"
        " guards rounding at u -> 0, which a uniform of 53 bits + 1/2 never reaches"
    ),
    ("afsmc_jax/studies/sampling/design.py", 249, 33, "core/NumberReplacer"): (
        "pos <= 3 d for pos <= 2 d: the positions above 2 d are only 2 d + 1 (the B row), whose k = d matches no"
        " factor and which the last line sets to B anyway"
    ),
    ("afsmc_jax/studies/sampling/design.py", 230, 31, "core/NumberReplacer"): (
        "A's columns scrambled with B's stream (which = 3 for both): A and B are still different Sobol' dimensions,"
        " another valid randomisation of the same design; no property of the design tells them apart"
    ),
    ("afsmc_jax/studies/sampling/design.py", 232, 62, "core/NumberReplacer"): (
        "(k + 1.5) 2^-30 for (k + 0.5) 2^-30: as the (k - 0.5) mutant, every point moves by one cell of 2^-30;"
        " not equivalent, but no test of a feasible size tells them apart"
    ),
    ("afsmc_jax/studies/sampling/design.py", 195, 21, "core/NumberReplacer"): (
        "place = 2 << ... for 1 << ...: the digits read are bits 30..1, so the point's top digit is 0 and its last"
        " bit is dropped: a still valid unit lower-triangular scramble of 29 bits (stratified down to 2^-29);"
        " not equivalent, but no test of a feasible size tells them apart"
    ),
    ("afsmc_jax/studies/sampling/design.py", 60, 51, "core/NumberReplacer"): (
        "(k + 1.5) 2^-53 for (k + 0.5) 2^-53: every uniform moves by one cell of 2^-53; it reaches 1 only for the"
        " largest of 2^53 values: not equivalent, but no test of a feasible size tells them apart"
    ),
    ("afsmc_jax/studies/sampling/design.py", 273, 11, "core/ReplaceUnaryOperator_USub_UAdd"): (
        "pad = t.size % BLOCK: the last block gets another length (one more compilation), but each trajectory is"
        " drawn from fold_in(key, t) alone and the padding is cut off, so the values are the same"
    ),
    ("afsmc_jax/studies/sampling/design.py", 232, 60, "core/ReplaceBinaryOperator_Add_Sub"): (
        "(k - 0.5) 2^-30 for (k + 0.5) 2^-30: every Sobol' point moves by one cell of 2^-30, the points of another"
        " digital shift; a point leaves (0, 1) only if its scrambled integer k is 0 (N in 2^30): not equivalent,"
        " but no test of a feasible size tells them apart"
    ),
    ("afsmc_jax/core/simulate.py", 427, 11, "core/AddNot"): (
        "the sampled branch for a continuous controller when recording: i % 0 is 0 in JAX, so that branch"
        " recomputes the law at every recorded state, the output the right-hand side gives (no test tells them"
        " apart; the branch is a shortcut)"
    ),
    ("afsmc_jax/core/controllers.py", 200, 64, "core/NumberReplacer"): (
        "r.shape[2:] for r.shape[1:]: the reference is (6,), common to a batch, so both are ()"
    ),
}


def _exclude_regexes() -> list[str]:
    # cr-filter-operators skips what matches; the complement of KEEP_OPERATORS, as one anchored alternative
    keep = "|".join(op.replace("/", "/") for op in KEEP_OPERATORS)
    return [f"(?!(?:{keep})$).*"]


# the fused step's derivatives are jax.jvp of the XLA step by construction: a mutant of the core changes both sides
# of that comparison, and the test is a third of the selection's time
_DESELECT = "--deselect tests/test_fused.py::test_derivatives_are_those_of_the_xla_loop"


def _test_command(module: Module) -> str:
    return f"{sys.executable} -m pytest -x -q -p no:cacheprovider -m 'not slow' {_DESELECT} {' '.join(module.tests)}"


def _config(module: Module, timeout: float) -> str:
    cmd = _test_command(module)
    exclude = json.dumps(_exclude_regexes())
    return f"""[cosmic-ray]
module-path = "{module.path}"
timeout = {timeout}
excluded-modules = []
test-command = "{cmd}"

[cosmic-ray.distributor]
name = "local"

[cosmic-ray.filters.operators-filter]
exclude-operators = {exclude}
"""


def _copy_repo(dest: str) -> None:
    # the working tree as it is (uncommitted tests included), without the environment, results or git
    skip = {".venv", ".git", "results", ".ruff_cache", ".pytest_cache", "__pycache__", "build", "dist"}
    shutil.copytree(ROOT, dest, ignore=lambda d, names: [n for n in names if n in skip or n.endswith(".egg-info")])


def _env(work: str) -> dict[str, str]:
    env = dict(os.environ)
    env["AFSMC_CACHE_DIR"] = os.path.join(work, "cache")  # shared by every mutant run: unchanged programs are hits
    env.setdefault("JAX_PLATFORMS", "cpu")
    # the tests compile in-process, outside the command-line cache: XLA's persistent cache on for them too
    env["JAX_COMPILATION_CACHE_DIR"] = os.path.join(work, "cache", "xla")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    return env


def _cr(args: list[str], cwd: str, env: dict[str, str], log) -> None:
    exe = os.path.join(os.path.dirname(sys.executable), args[0])
    subprocess.run([exe, *args[1:]], cwd=cwd, env=env, check=True, stdout=log, stderr=subprocess.STDOUT)


def _session(work: str, module: Module) -> tuple[str, str, str]:
    scratch = os.path.join(work, module.name)
    return scratch, os.path.join(scratch, "cr.toml"), os.path.join(work, f"{module.name}.sqlite")


def prepare(work: str, module: Module, timeout: float, sample: int | None = None, held_out: str | None = None) -> str:
    """Scratch copy, config, mutants (init) and the operator filter; a session that exists is kept (resume)."""
    scratch, cfg, db = _session(work, module)
    if not os.path.isdir(scratch):
        _copy_repo(scratch)
    else:
        # a campaign stopped mid-mutant leaves that mutant on disk: the package comes back from the working tree;
        # the tests stay as the campaign began with them (tests added since are for --recheck)
        shutil.rmtree(os.path.join(scratch, "afsmc_jax"))
        shutil.copytree(os.path.join(ROOT, "afsmc_jax"), os.path.join(scratch, "afsmc_jax"))
    with open(cfg, "w") as f:
        f.write(_config(module, timeout))
    if not os.path.exists(db):
        with open(os.path.join(work, f"{module.name}.log"), "a") as log:
            _cr(["cosmic-ray", "init", cfg, db + ".part"], scratch, _env(work), log)
            _cr(["cr-filter-operators", db + ".part", cfg], scratch, _env(work), log)
            _skip_second_number_offsets(db + ".part")
            if held_out:
                skip_those_run_in(db + ".part", _session(held_out, module)[2])
        os.replace(db + ".part", db)
    apply_sample(db, sample)
    return db


NOT_IN_SAMPLE = "Not in the sample"


def apply_sample(db: str, n: int | None, seed: int = 0) -> None:
    """Keep a uniform random sample of ``n`` of the module's mutants (all of them for ``None``); skip the rest.

    The sample is drawn once from a seeded shuffle of every mutant the filters kept, so a larger ``n`` later adds
    mutants to it (the next ones of the same shuffle) and keeps every result so far.
    """
    import random

    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM work_results WHERE output = ?", (NOT_IN_SAMPLE,))
        rows = con.execute(
            "SELECT w.job_id FROM work_items w JOIN mutation_specs m ON w.job_id = m.job_id "
            "LEFT JOIN work_results r ON w.job_id = r.job_id WHERE r.job_id IS NULL OR LOWER(r.worker_outcome) != "
            "'skipped' ORDER BY m.start_pos_row, m.start_pos_col, m.operator_name, m.occurrence"
        ).fetchall()
    if n is None or len(rows) <= n:
        return
    order = [r[0] for r in rows]
    random.Random(seed).shuffle(order)
    with use_db(db, WorkDB.Mode.open) as wdb:
        done = {job for job, r in wdb.results if r.worker_outcome != WorkerOutcome.SKIPPED}
        # the results so far are a uniform sample too (cosmic-ray runs the pending mutants in a random order): they
        # count towards n, and the rest of the sample comes in the shuffle's order
        keep = done | set([j for j in order if j not in done][: max(0, n - len(done))])
        skip = WorkResult(output=NOT_IN_SAMPLE, worker_outcome=WorkerOutcome.SKIPPED)
        wdb.set_multiple_results([j for j in order if j not in keep], skip)


HELD_OUT = "Run in the first campaign"


def _key(m) -> tuple:
    return (str(m.module_path), tuple(m.start_pos), m.operator_name, m.occurrence)


def skip_those_run_in(db: str, first_db: str) -> None:
    """Skip every mutant that the session ``first_db`` ran (matched by file, position, operator and occurrence):
    what is left are mutants no test was written against, for a held-out estimate of the final tests' score."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(first_db, WorkDB.Mode.open) as first:
        ran = {job for job, r in first.results if r.worker_outcome != WorkerOutcome.SKIPPED}
        seen = {_key(m) for item in first.work_items if item.job_id in ran for m in item.mutations}
    with use_db(db, WorkDB.Mode.open) as wdb:
        jobs = [item.job_id for item in wdb.pending_work_items if any(_key(m) in seen for m in item.mutations)]
        wdb.set_multiple_results(jobs, WorkResult(output=HELD_OUT, worker_outcome=WorkerOutcome.SKIPPED))


def _skip_second_number_offsets(db: str) -> None:
    # NumberReplacer makes n+1 (occurrence 0) and n-1 (occurrence 1) at every literal: one per site is kept
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(db, WorkDB.Mode.open) as wdb:
        for item in list(wdb.pending_work_items):
            if any(m.operator_name == "core/NumberReplacer" and m.occurrence % 2 for m in item.mutations):
                skip = WorkResult(output="One offset per site", worker_outcome=WorkerOutcome.SKIPPED)
                wdb.set_result(item.job_id, skip)


def run_module(work: str, module: Module, timeout: float, sample: int | None, held_out: str | None = None) -> str:
    scratch, cfg, db = _session(work, module)
    prepare(work, module, timeout, sample, held_out)
    t0 = time.time()
    with open(os.path.join(work, f"{module.name}.log"), "a") as log:
        _cr(["cosmic-ray", "baseline", cfg], scratch, _env(work), log)
        _cr(["cosmic-ray", "exec", cfg, db], scratch, _env(work), log)
    with open(os.path.join(work, f"{module.name}.time"), "a") as f:
        f.write(f"{time.time() - t0:.0f}\n")
    return module.name


def counts(db: str) -> dict[str, int]:
    with sqlite3.connect(db) as con:
        total = con.execute("SELECT COUNT(*) FROM work_items").fetchone()[0]
        unsampled = con.execute("SELECT COUNT(*) FROM work_results WHERE output = ?", (NOT_IN_SAMPLE,)).fetchone()[0]
        res = dict(
            con.execute(
                "SELECT LOWER(COALESCE(test_outcome, worker_outcome)), COUNT(*) FROM work_results GROUP BY 1"
            ).fetchall()
        )
    skipped = res.pop("skipped", 0)
    done = sum(res.values())
    return {
        "kept": total - skipped + unsampled,
        "sample": total - skipped,
        "done": done,
        "killed": res.get("killed", 0) + res.get("incompetent", 0) + res.get("timeout", 0),
        "survived": res.get("survived", 0),
        "other": sum(v for k, v in res.items() if k not in ("killed", "incompetent", "timeout", "survived")),
    }


def survivors(db: str) -> list[dict]:
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT m.job_id, m.module_path, m.operator_name, m.occurrence, m.start_pos_row, m.start_pos_col, r.diff "
            "FROM mutation_specs m JOIN work_results r ON m.job_id = r.job_id WHERE LOWER(r.test_outcome) = 'survived' "
            "ORDER BY m.start_pos_row, m.start_pos_col"
        ).fetchall()
    keys = ("job_id", "module", "operator", "occurrence", "line", "col", "diff")
    return [dict(zip(keys, r, strict=True)) for r in rows]


def _recheck_file(work: str, module: Module) -> str:
    return os.path.join(work, f"{module.name}.recheck.json")


def recheck(work: str, module: Module, timeout: float, again: bool = False) -> None:
    """Rerun the module's survivors against the tests as they are now (a fresh copy of the working tree).

    Tests are only ever added after a campaign, so a mutant the campaign killed stays killed; the survivors are all
    that a new test can change. The outcomes go to ``<module>.recheck.json`` beside the session.
    """
    _, cfg, db = _session(work, module)
    if not os.path.exists(db):
        return
    copy = os.path.join(work, f"recheck-{module.name}")
    shutil.rmtree(copy, ignore_errors=True)
    _copy_repo(copy)
    cmd = _test_command(module)
    done = {}
    if os.path.exists(_recheck_file(work, module)):
        done = json.load(open(_recheck_file(work, module)))
    for sv in survivors(db):
        if (done.get(sv["job_id"]) == "killed" and not again) or _equivalent(sv):
            continue
        rel = sv["module"]
        exe = os.path.join(os.path.dirname(sys.executable), "cosmic-ray")
        out = subprocess.run(
            [exe, "mutate-and-test", rel, sv["operator"], str(sv["occurrence"]), cmd],
            cwd=copy,
            env=_env(work),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        result = json.loads(out.stdout.strip().splitlines()[-1])
        outcome = result.get("test_outcome", "error")
        failed = [
            ln.split()[1] for ln in (result.get("output") or "").splitlines() if ln.startswith(("FAILED ", "ERROR "))
        ]
        done[sv["job_id"]] = outcome
        if failed:
            done[sv["job_id"] + ":by"] = failed[0]
        print(f"  {sv['module']}:{sv['line']} {sv['operator']} -> {outcome} {failed[:1]}", flush=True)
        with open(_recheck_file(work, module), "w") as f:
            json.dump(done, f, indent=1)


def _equivalent(sv: dict) -> str | None:
    why = EQUIVALENT.get((sv["module"], sv["line"], sv["col"], sv["operator"]))
    if why is None and sv["module"] == "afsmc_jax/core/model.py" and sv["operator"].endswith("Add_Sub"):
        removed = [ln[1:] for ln in (sv["diff"] or "").splitlines() if ln.startswith("-") and not ln.startswith("---")]
        if removed and removed[0].rstrip().rstrip(",").endswith("+ zero"):
            why = "x - zero for x + zero in mass_entries: `zero` is an array of zeros that only sets the batch shape"
    return why


def _fates(work: str, module: Module, db: str) -> list[tuple[dict, str, str | None]]:
    """Each survivor of the session with its fate: ("equivalent", why), ("killed", the test) or ("open", None)."""
    rk_file = _recheck_file(work, module)
    rechecked = json.load(open(rk_file)) if os.path.exists(rk_file) else {}
    out = []
    for sv in survivors(db):
        why = _equivalent(sv)
        if why:
            out.append((sv, "equivalent", why))
        elif rechecked.get(sv["job_id"]) == "killed":
            out.append((sv, "killed", rechecked.get(sv["job_id"] + ":by", "?")))
        else:
            out.append((sv, "open", None))
    return out


def report(work: str, modules: list[Module], show: bool) -> None:
    """Per module: the campaign's kills, then its survivors split into killed on recheck, equivalent and open.

    score = killed / done (the campaign, its tests as they were); final = (killed + killed on recheck) /
    (done - equivalent).
    """
    head = f"{'module':<12} {'mutants':>7} {'sample':>6} {'done':>5} {'killed':>6} {'surv.':>5} {'score':>6}"
    print(f"{head} {'rechk':>5} {'equiv':>5} {'open':>4} {'final':>6}  time")
    tot = dict.fromkeys(("done", "killed", "rk", "eq", "open"), 0)
    for m in modules:
        _, _, db = _session(work, m)
        if not os.path.exists(db):
            print(f"{m.name:<12} (not started)")
            continue
        c = counts(db)
        tfile = os.path.join(work, f"{m.name}.time")
        secs = sum(float(x) for x in open(tfile).read().split()) if os.path.exists(tfile) else float("nan")
        fates = _fates(work, m, db)
        eq, rk, still = ([sv for sv, f, _ in fates if f == kind] for kind in ("equivalent", "killed", "open"))
        score = c["killed"] / c["done"] if c["done"] else float("nan")
        final = (c["killed"] + len(rk)) / (c["done"] - len(eq)) if c["done"] > len(eq) else float("nan")
        row = f"{m.name:<12} {c['kept']:>7} {c['sample']:>6} {c['done']:>5} {c['killed']:>6} {c['survived']:>5}"
        row += f" {score:>6.1%}"
        print(f"{row} {len(rk):>5} {len(eq):>5} {len(still):>4} {final:>6.1%}  {secs:.0f} s")
        for k, v in (("done", c["done"]), ("killed", c["killed"]), ("rk", len(rk)), ("eq", len(eq))):
            tot[k] += v
        tot["open"] += len(still)
        if show:
            for sv, fate, what in fates:
                tag = {"equivalent": f"equivalent: {what}", "killed": f"killed on recheck by {what}"}.get(fate, "OPEN")
                print(f"    {sv['module']}:{sv['line']}:{sv['col']} {sv['operator']}  [{tag}]")
                for line in (sv["diff"] or "").splitlines():
                    if line.startswith(("+", "-")) and not line.startswith(("+++", "---")):
                        print(f"        {line}")
    if tot["done"]:
        score = tot["killed"] / tot["done"]
        final = (tot["killed"] + tot["rk"]) / (tot["done"] - tot["eq"])
        row = f"{'all':<12} {'':>7} {'':>6} {tot['done']:>5} {tot['killed']:>6} {tot['done'] - tot['killed']:>5}"
        row += f" {score:>6.1%}"
        print(f"{row} {tot['rk']:>5} {tot['eq']:>5} {tot['open']:>4} {final:>6.1%}")


def markdown(work: str, modules: list[Module]) -> None:
    """The per-module table and every survivor (with its fate) as Markdown, for docs/testing.md."""
    print("| module | mutants | sample | done | killed | survived | score | recheck kills | equiv. | open | final |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for m in modules:
        _, _, db = _session(work, m)
        if not os.path.exists(db):
            continue
        c = counts(db)
        fates = _fates(work, m, db)
        n_eq, n_rk, n_open = (sum(f == kind for _, f, _ in fates) for kind in ("equivalent", "killed", "open"))
        final = (c["killed"] + n_rk) / (c["done"] - n_eq)
        print(
            f"| {m.path.removeprefix('afsmc_jax/')} | {c['kept']} | {c['sample']} | {c['done']} | {c['killed']} |"
            f" {c['survived']} | {c['killed'] / c['done']:.1%} | {n_rk} | {n_eq} | {n_open} | {final:.1%} |"
        )
        for sv, fate, what in fates:
            diff = [ln for ln in (sv["diff"] or "").splitlines() if ln[:1] in "+-" and ln[:3] not in ("+++", "---")]
            new = diff[-1][1:].strip() if diff else ""
            fate = {"equivalent": f"equivalent: {what}", "killed": f"killed by `{what}`"}.get(fate, "**open**")
            rows.append((f"{m.path.removeprefix('afsmc_jax/')}:{sv['line']}", new, fate))
    print()
    print("| where | mutant (the line as mutated) | fate |")
    print("|---|---|---|")
    bar = "\\|"
    for where, new, fate in rows:
        print(f"| {where} | `{new.replace('|', bar)}` | {fate} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", choices=[[], *BY_NAME], help="default: all")
    ap.add_argument("--jobs", type=int, default=2, help="modules run at once, each in its own scratch copy")
    ap.add_argument("--work", default=DEFAULT_WORK, help="scratch copies, sessions and logs (resume from here)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant (a timeout counts as killed)")
    ap.add_argument(
        "--sample", type=int, help="a uniform random sample of this many mutants per module (all if absent)"
    )
    ap.add_argument(
        "--held-out-from",
        metavar="WORK",
        help="a new campaign (its own --work) of the mutants that the campaign in WORK did not run: a held-out score",
    )
    ap.add_argument("--count", action="store_true", help="make the sessions and count the mutants; run nothing")
    ap.add_argument("--report", action="store_true", help="score of what has run; --survivors lists them")
    ap.add_argument("--survivors", action="store_true")
    ap.add_argument("--recheck", action="store_true", help="rerun the survivors against the tests as they are now")
    ap.add_argument("--markdown", action="store_true", help="the score table and the survivors, as Markdown")
    ap.add_argument("--again", action="store_true", help="with --recheck: those already killed on recheck too")
    args = ap.parse_args(argv)
    modules = [BY_NAME[n] for n in args.modules] if args.modules else MODULES
    os.makedirs(args.work, exist_ok=True)
    if args.recheck:
        for m in modules:
            recheck(args.work, m, args.timeout, args.again)
        report(args.work, modules, True)
        return 0
    if args.markdown:
        markdown(args.work, modules)
        return 0
    if args.report or args.survivors:
        report(args.work, modules, args.survivors)
        return 0
    if args.count:
        for m in modules:
            prepare(args.work, m, args.timeout, args.sample, args.held_out_from)
        report(args.work, modules, False)
        return 0
    for m in modules:  # every scratch copy now, so that all the modules see the same tests
        prepare(args.work, m, args.timeout, args.sample, args.held_out_from)
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        futures = {
            pool.submit(run_module, args.work, m, args.timeout, args.sample, args.held_out_from): m for m in modules
        }
        for fut in concurrent.futures.as_completed(futures):
            print(f"done: {fut.result()}", flush=True)
    report(args.work, modules, False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
