"""The semantic operator family of mutation testing: the bugs people write, not the operators a tool flips.

Generated from the AST of each module (every site, then a seeded sample per module), four operators:

* ``swap``: two neighbouring positional arguments of a call of the same kind (two local names, two attributes of one
  object, two subscripts of one array; not of a commutative function), swapped: ``f(a, b)`` -> ``f(b, a)``;
* ``slice``: an integer bound of a slice shifted by one: ``z[2:]`` -> ``z[3:]``, ``x[:k]`` -> ``x[:k + 1]``
  (a wrong slice, a window read over the wrong span);
* ``axis``: a reduction over another axis: ``axis=0`` -> ``axis=1``, ``axis=-1`` -> ``axis=0``;
* ``operand``: a function applied to the other operand of a binary operation: ``abs(a) - b`` -> ``a - abs(b)``
  (a transform applied to the wrong quantity).

Each mutant runs the module's **own** tests (``MODULES``; not the full suite) in a copy of the package
(tools/mutate.py's runner: the real files are never touched), and is killed, survives, or errs (a test file that
cannot be collected: not scored). The score per module is killed / scored; docs/testing.md has the last one.

    .venv/bin/python tools/semantic_mutants.py --count                 # sites per module and operator, nothing run
    .venv/bin/python tools/semantic_mutants.py --sample 12 --jobs 2    # the campaign
    .venv/bin/python tools/semantic_mutants.py --list --sample 12      # the sampled mutants, nothing run

Not part of CI.
"""

from __future__ import annotations

import argparse
import ast
import concurrent.futures
import hashlib
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mutate import ROOT, Mutant, run_one  # noqa: E402

MODULES = {
    "core/solution.py": ("tests/test_meaning_verdicts.py", "tests/test_metrics.py"),
    "core/metrics.py": ("tests/test_metrics.py", "tests/test_steady_window.py", "tests/test_meaning_verdicts.py"),
    "core/model.py": (
        "tests/test_model.py",
        "tests/test_symbolic.py",
        "tests/test_realism.py",
        "tests/test_meaning_properties.py",
    ),
    "studies/sampling/design.py": (
        "tests/test_sampling.py",
        "tests/test_meaning_distributions.py",
        "tests/test_meaning_properties.py",
    ),
    "studies/sensitivity/analysis.py": ("tests/test_sensitivity.py", "tests/test_meaning_sensitivity.py"),
    "studies/sweep/engine.py": ("tests/test_sweep.py", "tests/test_meaning_classifier.py"),
    "studies/margin/search.py": ("tests/test_margin.py", "tests/test_meaning_properties.py"),
    "core/gradients.py": ("tests/test_gradients.py",),
}
OPERATORS = ("swap", "slice", "axis", "operand")
SIMPLE = (ast.Name, ast.Attribute, ast.Subscript)
UNARY_FUNCS = {"abs", "sqrt", "log", "exp", "square", "log1p", "expm1", "sin", "cos", "tanh", "sign", "asarray"}


MODULE_NAMES = {"np", "jnp", "math", "jax", "lax", "optax", "statistics"}
COMMUTATIVE = {"minimum", "maximum", "hypot", "logical_and", "logical_or", "add", "multiply", "fmax", "fmin"}


def _kind(node):
    """What a swap must keep alike: two local names; two attributes of one object (spec.seed, spec.n); two
    subscripts of one array (x[0], x[1]). None for anything else (a dtype, a module constant, a literal)."""
    if isinstance(node, ast.Name):
        return ("name",)
    if isinstance(node, ast.Attribute):
        base = ast.unparse(node.value)
        return None if base in MODULE_NAMES else ("attr", base)
    if isinstance(node, ast.Subscript):
        return ("sub", ast.unparse(node.value))
    return None


def _int_of(node) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
        v = node.operand.value
        return -v if type(v) is int else None
    return None


def _func_name(call: ast.Call) -> str | None:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else None)


def _variants(node) -> list[tuple[str, str, ast.AST]]:
    """(operator, description, replacement node) for one node."""
    out = []
    if isinstance(node, ast.Call):
        args = node.args
        for i in range(len(args) - 1):
            a, b = args[i], args[i + 1]
            if _kind(a) is not None and _kind(a) == _kind(b) and ast.unparse(a) != ast.unparse(b):
                if _func_name(node) in COMMUTATIVE:
                    continue
                new = ast.Call(node.func, [*args[:i], b, a, *args[i + 2 :]], node.keywords)
                out.append(("swap", f"arguments {i} and {i + 1} swapped", new))
        for k, kw in enumerate(node.keywords):
            v = _int_of(kw.value) if kw.arg == "axis" else None
            if v is not None:
                alt = 0 if v == -1 else (v + 1 if v >= 0 else v + 1)
                kws = [*node.keywords[:k], ast.keyword("axis", ast.Constant(alt)), *node.keywords[k + 1 :]]
                out.append(("axis", f"axis={v} -> axis={alt}", ast.Call(node.func, node.args, kws)))
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Slice):
        s = node.slice
        for part in ("lower", "upper"):
            v = _int_of(getattr(s, part))
            if v is None:
                continue
            for d in (1, -1):
                if v + d == 0 and part == "upper":
                    continue  # x[:0] is empty: a type of bug, but rarely a plausible one
                ns = ast.Slice(**{**{"lower": s.lower, "upper": s.upper, "step": s.step}, part: ast.Constant(v + d)})
                out.append(("slice", f"slice {part} {v} -> {v + d}", ast.Subscript(node.value, ns, node.ctx)))
    if isinstance(node, ast.BinOp):
        for side, other in (("left", "right"), ("right", "left")):
            c, o = getattr(node, side), getattr(node, other)
            if (
                isinstance(c, ast.Call)
                and len(c.args) == 1
                and not c.keywords
                and _func_name(c) in UNARY_FUNCS
                and isinstance(o, SIMPLE)
            ):
                moved = ast.BinOp(**{side: c.args[0], other: ast.Call(c.func, [o], []), "op": node.op})
                out.append(("operand", f"{_func_name(c)} moved to the {other} operand", moved))
    return out


def sites(rel: str) -> list[Mutant]:
    """Every semantic mutant of afsmc_jax/<rel>: the mutated node's line (with the line before it where the line is
    not unique in the file) as the text to replace."""
    path = os.path.join(ROOT, "afsmc_jax", rel)
    with open(path) as fh:
        text = fh.read()
    lines = text.splitlines(keepends=True)
    tree = ast.parse(text)
    doc_lines = set()
    for n in ast.walk(tree):  # docstrings hold code examples: not code
        if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) and isinstance(n.value.value, str):
            doc_lines.update(range(n.lineno, n.end_lineno + 1))
    out = []
    for node in ast.walk(tree):
        if not hasattr(node, "lineno") or node.lineno != node.end_lineno or node.lineno in doc_lines:
            continue
        seg = ast.get_source_segment(text, node)
        if seg is None:
            continue
        for op, why, new in _variants(node):
            line = lines[node.lineno - 1]
            col = len(line.encode()[: node.col_offset].decode())
            if line[col : col + len(seg)] != seg:
                continue
            new_line = line[:col] + ast.unparse(new) + line[col + len(seg) :]
            old, repl = line, new_line
            k = node.lineno - 1
            while text.count(old) != 1 and k > 0:
                k -= 1
                old, repl = lines[k] + old, lines[k] + repl
            if text.count(old) != 1 or old == repl:
                continue
            name = f"{rel.replace('/', '.')[:-3]}:{node.lineno}:{node.col_offset}:{op}:{why.replace(' ', '-')}"
            out.append(Mutant(name, rel, old, repl, f"{op}: {why} ({seg!r})", MODULES[rel]))
    return out


def sample(muts: list[Mutant], n: int, seed: int = 0) -> list[Mutant]:
    """n mutants, ranked by a hash of the seed and the change itself (not its line or place in the file): the same
    mutants are drawn again after edits elsewhere in the module, and a larger n extends the same sample."""
    if n <= 0 or len(muts) <= n:
        return muts
    rank = lambda m: hashlib.sha256(f"{seed}|{m.path}|{m.old}|{m.new}".encode()).hexdigest()  # noqa: E731
    return sorted(sorted(muts, key=rank)[:n], key=lambda m: m.name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample", type=int, default=12, help="mutants per module (seeded; 0: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--modules", nargs="*", default=list(MODULES), help="paths under afsmc_jax/")
    ap.add_argument("--count", action="store_true", help="sites per module and operator; nothing run")
    ap.add_argument("--list", action="store_true", help="the sampled mutants; nothing run")
    ap.add_argument("--json", metavar="FILE", help="write every result here")
    ap.add_argument("--names", nargs="*", help="only these mutants of the sample (a recheck of survivors)")
    args = ap.parse_args(argv)
    chosen = {rel: sample(sites(rel), args.sample, args.seed) for rel in args.modules}
    if args.names:
        chosen = {rel: [m for m in ms if m.name in args.names] for rel, ms in chosen.items()}
    if args.count:
        for rel in args.modules:
            allm = sites(rel)
            per = {op: sum(m.why.startswith(op + ":") for m in allm) for op in OPERATORS}
            print(f"{rel:34s} {len(allm):4d} sites  {per}")
        return 0
    if args.list:
        for ms in chosen.values():
            for m in ms:
                print(f"{m.name:44s} {m.why}")
        return 0
    jobs = [m for ms in chosen.values() for m in ms]
    t0 = time.perf_counter()
    results = []
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as ex:
        futs = {ex.submit(run_one, m, list(m.tests), args.timeout): m for m in jobs}
        for f in concurrent.futures.as_completed(futs):
            m = futs[f]
            verdict, wall, detail = f.result()
            results.append({"name": m.name, "module": m.path, "why": m.why, "verdict": verdict, "wall_s": wall,
                            "detail": detail})  # fmt: skip
            print(f"{verdict:9s} {wall:6.1f} s  {m.name:44s} {m.why}", flush=True)
    print(f"\n{len(results)} mutants in {time.perf_counter() - t0:.0f} s")
    for rel in args.modules:
        rs = [r for r in results if r["module"] == rel]
        scored = [r for r in rs if r["verdict"] != "error"]
        killed = sum(r["verdict"] in ("killed", "timeout") for r in scored)
        pct = 100 * killed / len(scored) if scored else float("nan")
        print(f"{rel:34s} {killed}/{len(scored)} killed ({pct:.0f} %), {len(rs) - len(scored)} not scored")
        for r in rs:
            if r["verdict"] == "survived":
                print(f"    survived: {r['name']}: {r['why']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
