"""The outputs of ``afsmc worstcase`` and :func:`run`, the whole pipeline writing them.

Outputs (written into a temporary directory next to DIR and moved into place at the end, ``worstcase.json`` last):

* ``worst.csv``: one row per distinct worst point, worst first: the start it came from, its iteration, the point
  (physical and unit-cube), J found by the ascent, and J, status and every objective term confirmed by a plain
  forward run at dt and at dt / dt_check, with their relative difference;
* ``history.csv`` / ``history.npz``: the whole ascent, one row per (iteration, start): u, x, J, J_true, the terms,
  ok, t_fail, the gradient, whether the update was skipped (non-finite gradient);
* ``ascent.png``: J of every start against the iteration, and the starts' paths in the plane of the two box
  dimensions that correlate most with J over the history;
* ``worst.toml``: a sweep config of the worst point (every box target fixed at its value, n = 1):
  ``afsmc sweep --config DIR/worst.toml`` reruns it with the sweep's machinery;
* ``worstcase.json``: box, objective and scales, options, the worst points with their confirmations, the nominal
  point, simulations spent, timings, the resolved config, versions.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys

import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.runtime.checkpoint import EVERY_S, Checkpoint, CheckpointError, fingerprint
from afsmc_jax.studies.worstcase.search import (
    evaluate_corners,
    find_worst,
    forward_cost,
    is_corner,
    nominal_scenario,
    problem,
)


def _rel(a, b) -> float | None:
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    return abs(a - b) / max(abs(b), 1e-300)


def point_rows(pb, res) -> list[dict]:
    """One dict per reported worst point (JSON- and CSV-ready), worst first."""
    names, terms = pb.box.names, pb.objective.terms
    asc = res.ascent
    rows = []
    for r, i in enumerate(res.picked):
        c, f = res.confirm, res.confirm_fine
        row = {
            "rank": r + 1,
            "start": int(i),
            "iteration": int(asc.best_iteration[i]),
            **{n: float(v) for n, v in zip(names, res.x[r], strict=True)},
            **{f"u_{n}": float(v) for n, v in zip(names, res.u[r], strict=True)},
            "J_ascent": float(asc.J[asc.best_iteration[i], i]),
            "J": float(c["J_true"][r]),
            "status": c["status"][r],
            "t_fail": float(c["t_fail"][r]),
            "J_fine": float(f["J_true"][r]),
            "status_fine": f["status"][r],
            "J_rel_diff_fine": _rel(c["J_true"][r], f["J_true"][r]),
        }
        for k, t in enumerate(terms):
            row[t] = float(c["values"][k, r]) if c["ok"][r] else math.nan
            row[f"{t}_fine"] = float(f["values"][k, r]) if f["ok"][r] else math.nan
            row[f"{t}_rel_diff_fine"] = _rel(row[t], row[f"{t}_fine"])
        rows.append(row)
    return rows


def write_csv(path: str, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else ("" if v is None else v)) for k, v in r.items()})


def history_arrays(pb, asc) -> dict[str, np.ndarray]:
    """The ascent's history as arrays with a leading iteration axis (K = iterations + 1, S starts)."""
    x = np.asarray(pb.box.physical(jnp.asarray(asc.u)))
    return {
        "u": asc.u,
        "x": x,
        "J": asc.J,
        "J_true": asc.aux["J_true"],
        "values": asc.aux["values"],  # (K, k, S)
        "ok": asc.aux["ok"],
        "t_fail": asc.aux["t_fail"],
        "grad": asc.grad,
        "skipped": asc.skipped,
        "names": np.asarray(pb.box.names),
        "terms": np.asarray(pb.objective.terms),
    }


def history_rows(pb, h: dict) -> list[dict]:
    names, terms = pb.box.names, pb.objective.terms
    K, S = h["J"].shape
    rows = []
    for it in range(K):
        for i in range(S):
            row = {"iteration": it, "start": i}
            row.update({f"u_{n}": float(h["u"][it, i, j]) for j, n in enumerate(names)})
            row.update({n: float(h["x"][it, i, j]) for j, n in enumerate(names)})
            row["J"] = float(h["J"][it, i])
            row["J_true"] = float(h["J_true"][it, i])
            row.update({t: float(h["values"][it, k, i]) for k, t in enumerate(terms)})
            row["ok"] = int(h["ok"][it, i])
            row["t_fail"] = float(h["t_fail"][it, i])
            row.update({f"grad_{n}": float(h["grad"][it, i, j]) for j, n in enumerate(names)})
            row["skipped"] = int(h["skipped"][it, i])
            rows.append(row)
    return rows


def influential_dims(h: dict) -> tuple[int, int]:
    """The two box dimensions whose coordinate correlates most (|Spearman|) with J over the whole history: the
    plane the paths are drawn in."""
    u = h["u"].reshape(-1, h["u"].shape[-1])
    J = h["J_true"].reshape(-1)
    rank = lambda v: np.argsort(np.argsort(v, kind="stable"), kind="stable")  # noqa: E731
    rJ = rank(J)
    score = []
    for j in range(u.shape[1]):
        ru = rank(u[:, j])
        c = np.corrcoef(ru, rJ)[0, 1] if np.std(ru) > 0 and np.std(rJ) > 0 else 0.0
        score.append(abs(c) if np.isfinite(c) else 0.0)
    j0, j1 = np.argsort(score, kind="stable")[::-1][:2]
    return int(min(j0, j1)), int(max(j0, j1))


def plot_ascent(path: str, pb, h: dict, picked: list) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    names = pb.box.names
    K, S = h["J"].shape
    fig, axes = plt.subplots(1, 2 if len(names) >= 2 else 1, figsize=(11 if len(names) >= 2 else 6, 4.2))
    axes = np.atleast_1d(axes)
    a = axes[0]
    it = np.arange(K)
    for i in range(S):
        a.plot(it, h["J_true"][:, i], "-", lw=0.8, color="C0" if i not in picked else "C3", alpha=0.6)
    a.plot(it, np.maximum.accumulate(np.max(h["J_true"], axis=1)), "k-", lw=1.5, label="worst so far")
    a.set(xlabel="iteration", ylabel="J (true metric)", title=f"ascent of {S} starts (red: reported)")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    if len(names) >= 2:
        b = axes[1]
        j0, j1 = influential_dims(h)
        for i in range(S):
            b.plot(h["x"][:, i, j0], h["x"][:, i, j1], "-", lw=0.7, color="C0", alpha=0.5)
        b.plot(h["x"][0, :, j0], h["x"][0, :, j1], "o", ms=3, color="C0", label="starts (Latin hypercube)")
        b.plot(h["x"][-1, :, j0], h["x"][-1, :, j1], "x", ms=5, color="C1", label="last iterate")
        for r, i in enumerate(picked):
            bi = int(np.argmax(h["J"][:, i]))
            b.plot(
                h["x"][bi, i, j0], h["x"][bi, i, j1], "*", ms=11, color="C3", label="worst points" if r == 0 else None
            )
        d0, d1 = pb.box.dims[j0], pb.box.dims[j1]
        b.set(xlim=(d0.lo, d0.hi), ylim=(d1.lo, d1.hi), xlabel=d0.target, ylabel=d1.target, title="paths in the box")
        if d0.log:
            b.set_xscale("log")
        if d1.log:
            b.set_yscale("log")
        b.grid(alpha=0.3)
        b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")  # pragma: no cover


def _table(name: str, t: dict) -> str:
    return f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in t.items())


def worst_toml(ws, x) -> str:
    """A sweep config of one point: the nominal sections, [sweep] n = 1, every box target fixed at x (d,)."""
    spec = ws.sweep
    text = (
        "# The worst point found by afsmc worstcase, as a sweep of one sample:\n"
        "#     afsmc sweep --config worst.toml --out DIR\n\n"
    )
    for section, table in spec.base.items():
        if isinstance(table, dict):
            text += _table(section, table) + "\n"
    text += _table("sweep", {"name": f"{spec.name}-worst", "n": 1, "seed": 0}) + "\n"
    value = dict(zip(ws.box.names, (float(v) for v in x), strict=True))
    for p in spec.params:
        t = {"dist": "fixed", "value": value.get(p.target, p.args.get("value", p.values[0] if p.values else None))}
        if p.feed is not None:
            t["feed"] = p.feed
        text += _table(f'sample."{p.target}"', t) + "\n"
    return text


def summary(ws, pb, res, cost: dict, rows: list) -> dict:
    o = ws.options
    nom = res.nominal
    return {
        "box": pb.box.as_json(),
        "objective": {
            "terms": dict(zip(pb.objective.terms, pb.objective.weights, strict=True)),
            "scales": dict(zip(pb.objective.terms, pb.objective.scales, strict=True)),
            "scales_from": o["scales"] if isinstance(o["scales"], str) else "table",
            "penalty": pb.objective.penalty,
            "surrogate": pb.objective.surrogate,
        },
        "mode": pb.mode,
        "setup": {
            "dt": pb.setup.dt,
            "n_steps": pb.setup.n_steps,
            "t_final": pb.t_final,
            "transient": pb.setup.transient,
            "checkpoint": pb.setup.checkpoint,
            "dt_check": o["dt_check"],
        },
        "worst": rows,
        "nominal": None
        if nom is None
        else {
            "J": float(nom["J_true"][0]),
            "status": nom["status"][0],
            **{t: float(nom["values"][k, 0]) for k, t in enumerate(pb.objective.terms)},
        },
        "simulations": res.simulations,
        "starts": int(res.ascent.u.shape[1]),
        "iterations": int(res.ascent.u.shape[0] - 1),
        "skipped_updates": int(res.ascent.skipped.sum()),
        "failed_points_visited": int((~res.ascent.aux["ok"]).sum()),
        "cost": cost,
        "timings": res.timings,
        "options": o,
        "config": ws.data,
        "base": ws.sweep.base,
    }


def corner_record(pb, res, cor: dict, is_corner) -> dict:
    """The search against the box's corners: the worst corner, whether the search's worst point is a corner, and
    whether the search found more than every corner (its confirmed J at dt against the corners' at dt)."""
    names = pb.box.names
    w = cor["worst"]
    j_search = float(res.confirm["J_true"][0]) if len(res.picked) else math.nan
    return {
        "n": cor["n"],
        "exhaustive": cor["exhaustive"],
        "rule": "every corner of the box for d <= 10, else a seeded sample of 1024; plain forward runs at dt",
        "simulations": cor["n"],
        "worst_J": float(cor["J"][w]),
        "worst": {n: float(v) for n, v in zip(names, cor["x"][w], strict=True)},
        "search_J": j_search,
        "search_point_is_corner": bool(is_corner(res.u[:1])[0]) if len(res.picked) else None,
        "search_minus_worst_corner": j_search - float(cor["J"][w]),
    }


def config_hash(ws) -> str:
    """sha256 of what defines a worst-case search's result: the config's tables with every --set, and [worstcase]."""
    return fingerprint({"data": ws.data, "worstcase": ws.options})


def run(ws, out: str, progress=sys.stderr, *, fresh: bool = False, allow_mixed: bool = False, every_s=None):
    """Search, confirm and write every output into ``out`` atomically; returns (Problem, WorstCase, summary).

    The ascent resumes from ``out``'s checkpoint (:mod:`afsmc_jax.runtime.checkpoint`, saved at most every
    ``every_s`` seconds) unless ``fresh``; one made by another code version is refused unless ``allow_mixed``, and
    then worstcase.json's ``code_versions`` lists both."""
    out = os.path.abspath(out)
    try:
        fileio.check_out(out)
        ck = Checkpoint(out, "worstcase", config_hash(ws), fresh=fresh,
                        allow_mixed=allow_mixed, command="afsmc worstcase",
                        every_s=EVERY_S if every_s is None else every_s)  # fmt: skip
    except (fileio.OutputError, CheckpointError) as exc:
        raise ConfigError("--out", str(exc)) from None
    pb = problem(ws)
    res = find_worst(pb, progress=progress, nominal_sc=nominal_scenario(ws), checkpoint=ck)
    t_fwd = forward_cost(pb, res.ascent.u[0])
    cost = {
        "forward_batch_s": t_fwd,
        "gradient_batch_s": res.timings["median_s"],
        "gradient_over_forward": res.timings["median_s"] / t_fwd if t_fwd > 0 else None,
    }
    rows = point_rows(pb, res)
    h = history_arrays(pb, res.ascent)
    summ = summary(ws, pb, res, cost, rows)
    summ["corners"] = corner_record(pb, res, evaluate_corners(pb, seed=ws.options["seed"]), is_corner)
    summ["versions"] = provenance.versions()
    summ["code_versions"] = ck.codes  # every code version that ran part of the ascent (resumed: timings.resumed_at)
    with fileio.staging_dir(out) as tmp:
        write_csv(os.path.join(tmp, "worst.csv"), rows)
        write_csv(os.path.join(tmp, "history.csv"), history_rows(pb, h))
        with open(os.path.join(tmp, "history.npz"), "wb") as fh:
            np.savez(fh, **h)
        plot_ascent(os.path.join(tmp, "ascent.png"), pb, h, res.picked)
        with open(os.path.join(tmp, "worst.toml"), "w") as fh:
            fh.write(worst_toml(ws, res.x[0]))
        fileio.write_json(os.path.join(tmp, "worstcase.json"), summ)
        fileio.publish_dir(tmp, out, last="worstcase.json", command="afsmc worstcase")
    return pb, res, summ
