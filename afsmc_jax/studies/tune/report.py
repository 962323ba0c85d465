"""The outputs of ``afsmc tune``: the tuned [controller] table and the TOML writers, the log and loss plot, the
held-out comparison before / after, and :func:`run`, the whole pipeline writing every output.

Outputs (written into a temporary directory next to DIR and moved into place at the end):

* ``tuned.toml``: a ``[controller]`` table (all its keys, the tuned gains substituted) that
  ``afsmc simulate --config`` accepts as is;
* ``heldout.toml``: the complete held-out sweep config with the tuned gains (``afsmc sweep --config``);
* ``log.csv``: one row per iteration: loss, validation loss, gradient norm, learning rate, skipped, gains;
* ``loss.png``: training and validation loss, gradient norm;
* ``comparison.json`` + ``comparison.png``: the held-out samples run through :func:`sweep.run_sweep` with the
  starting and the tuned gains, at dt and at dt / ``tune.dt_check``: metric distributions, failure rates,
  and the held-out objective; the sweeps themselves in ``heldout/{before,after,before_dt4,after_dt4}/``;
* ``worstcase.json`` (with ``[tune.minmax]``, ``report = true``): the worst case of the per-sample training loss
  over the box at the starting and at the tuned gains, each worst point evaluated at both (:mod:`.minmax`), and
  every search made during training;
* ``tune.json``: resolved config, options, scales, best iteration, timings, versions.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import os
import sys
import time

import jax.numpy as jnp
import numpy as np

from afsmc_jax import config as cfgmod
from afsmc_jax.config.checks import ConfigError
from afsmc_jax.core.controllers import resolve
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.runtime.checkpoint import EVERY_S, Checkpoint, CheckpointError
from afsmc_jax.studies import objective as objmod
from afsmc_jax.studies import sweep
from afsmc_jax.studies.tune import minmax
from afsmc_jax.studies.tune.bounds import GRAD_RATIO, bound_table, stationary, verdict
from afsmc_jax.studies.tune.space import columns, expand_param, physical
from afsmc_jax.studies.tune.spec import TuneSpec, sample_spec
from afsmc_jax.studies.tune.training import TuneResult, batch, config_hash, evaluate, grad_fn, optimise

HELDOUT_RUNS = ("before", "after", "before_dt4", "after_dt4")
COMPARE_METRICS = (
    "rms_platform_x",
    "rms_platform_y",
    "max_platform_norm",
    "rms_e_theta1",
    "rms_e_theta2",
    "rms_u_theta1",
    "rms_u_theta2",
    "tv_u_per_s_theta1",
    "tv_u_per_s_theta2",
    "rms_q_q11",
    "rms_q_q21",
    "max_q_q11",
    "max_q_q21",
)


def controller_table(ts: TuneSpec, raw: dict) -> dict:
    """The [controller] table of the base config with the tuned gains substituted (TOML-ready values):
    a shared gain as a number, otherwise one value per axis (widths per set: 6 lists of 5); a controller with its own
    gains pytree gets them in its controller.gains table."""
    ctrl = copy.deepcopy(ts.train.base["controller"])
    phys = physical(ts.space, raw)
    own = resolve(ctrl["kind"]).gains is not None  # its own gains pytree: the tuned ones go to controller.gains
    for p in ts.space.params:
        v = np.asarray(phys[p.name], np.float64)
        full = np.asarray(expand_param(p, jnp.asarray(v)), np.float64)
        if own:
            ctrl["gains"] = {**ctrl.get("gains", {}), p.name: float(v[0]) if p.share == "shared" else full.tolist()}
        elif p.name == "centers":
            ctrl[p.name] = v.tolist() if p.share == "shared" else full.tolist()
        elif p.share == "shared":
            ctrl[p.name] = float(v[0])
        elif p.share == "full":
            ctrl[p.name] = full.tolist()
        else:
            ctrl[p.name] = (full[:, 0] if p.name == "widths" else full).tolist()
    return ctrl


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if not math.isfinite(x):
            raise ValueError(f"non-finite value {x} cannot be written to TOML")
        return repr(x)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_table(header: str, table: dict) -> str:
    lines = [f"[{header}]"]
    for k, v in table.items():
        if isinstance(v, dict):
            continue
        lines.append(f"{k} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    for k, v in table.items():
        if isinstance(v, dict) and v:
            text += "\n" + _toml_table(f"{header}.{k}", v)
    return text


def tuned_toml(ts: TuneSpec, res: TuneResult, ctrl: dict) -> str:
    head = (
        "# Gains tuned by `afsmc tune` (afsmc_jax.studies.tune): the best-validation iteration "
        f"{res.best_iteration} of {len(res.rows) - 1}.\n"
        f"# Tuned: {', '.join(f'{p.name} ({p.share})' for p in ts.space.params)}; "
        "the other keys are the base config's.\n"
        "# Use it as is:  afsmc simulate --config tuned.toml --out DIR  (plant, sim, initial: the defaults),\n"
        "# or paste the table into a simulate / sweep config.\n\n"
    )
    return head + _toml_table("controller", ctrl)


def sweep_toml(spec) -> str:
    """A complete sweep config (every section of the nominal config, the realism options' included, then [sweep] and
    [sample."..."]) of a SweepSpec: ``afsmc sweep --config`` of it reruns the same samples."""
    base = spec.base
    text = "# Held-out sweep of `afsmc tune` with the tuned gains: afsmc sweep --config heldout.toml --out DIR\n\n"
    for section, table in base.items():
        text += _toml_table(section, table) + "\n"
    sw = {k: v for k, v in spec.raw["sweep"].items()}
    text += _toml_table("sweep", sw) + "\n"
    for target, table in spec.raw["sample"].items():
        text += _toml_table(f'sample."{target}"', table) + "\n"
    return text


def write_log(path: str, rows: list) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def plot_loss(path: str, rows: list, best_it: int) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    it = [r["iteration"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(it, [r["loss"] for r in rows], "o-", ms=3, label="training")
    a.plot(it, [r["val_loss"] for r in rows], "s-", ms=3, label="validation")
    a.axvline(best_it, color="k", ls=":", label=f"best validation (it {best_it})")
    a.set(xlabel="iteration", ylabel="loss", title="loss")
    if all(r["loss"] > 0 for r in rows) and all(r["val_loss"] > 0 for r in rows):
        a.set_yscale("log")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    b.semilogy(it, [max(r["grad_norm"], 1e-300) for r in rows], "o-", ms=3)
    b.set(xlabel="iteration", ylabel="|grad| (raw coordinates)", title="gradient norm")
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _heldout_spec(ts: TuneSpec, ctrl: dict | None, dt_factor: int, label: str):
    data = copy.deepcopy(ts.data)
    if ctrl is not None:
        data["controller"] = copy.deepcopy(ctrl)
    if dt_factor > 1:
        data.setdefault("sim", {})
        data["sim"] = {**data["sim"], "dt": ts.train.base["sim"]["dt"] / dt_factor}
    sw = dict(data.get("sweep", {}))
    sw.pop("name", None)
    data["sweep"] = sw
    spec = sample_spec(data, ts.options["heldout"], ts.options["seed"], f"heldout-{label}")
    return spec


def heldout_comparison(ts: TuneSpec, res: TuneResult, ctrl_after: dict, out: str) -> tuple[dict, dict]:
    """Run the held-out samples through the sweep machinery before / after, at dt and dt / dt_check."""
    runs, tables = {}, {}
    k = ts.options["dt_check"]
    for label in HELDOUT_RUNS:
        ctrl = ctrl_after if label.startswith("after") else None
        spec = _heldout_spec(ts, ctrl, k if label.endswith("dt4") else 1, label)
        r = sweep.run_sweep(spec, os.path.join(out, "heldout", label), fresh=True, progress=None)
        s = r.summary
        runs[label] = {
            "dt": spec.base["sim"]["dt"],
            "n": s["n"],
            "n_failed": s["n_failed"],
            # still-growing samples (growth test) are not failed, but never enter the metrics over ok samples
            "n_unstable_growing": s.get("n_unstable_growing"),
            "failure_rate": s["failure_rate"],
            "failure_rate_wilson95": s["failure_rate_wilson95"],
            "metrics_over_ok_samples": {m: q for m, q in s["metrics_over_ok_samples"].items() if m in COMPARE_METRICS},
        }
        tables[label] = r.table
    # the objective itself on the held-out samples (same scales as training)
    held = batch(ts.heldout, np.arange(ts.options["heldout"]))
    obj, phases = {}, {}
    for label, raw in (("before", res.raw_init), ("after", res.raw_best)):
        v, aux = evaluate(ts.setup, ts.space, ts.objective, raw, held, res.scales)
        obj[label] = {
            "loss": float(v),
            "per_sample_median": float(np.median(np.asarray(aux.per_sample))),
            "n_failed": int(np.sum(~np.asarray(aux.ok))),
        }
        phases[label] = phase_errors(aux, ts.objective.split)

    def med(label, m):
        return runs[label]["metrics_over_ok_samples"].get(m, {}).get("p50")

    change, dt_check = {}, {"before": {}, "after": {}}
    for m in COMPARE_METRICS:
        b, a = med("before", m), med("after", m)
        if b is None or a is None:
            continue
        change[m] = {"before_median": b, "after_median": a, "ratio": a / b if b else None}
        for lab in ("before", "after"):
            x, y = med(lab, m), med(f"{lab}_dt4", m)
            if x is not None and y is not None:
                dt_check[lab][m] = {"median_dt": x, "median_fine": y, "rel_diff": abs(x - y) / abs(y) if y else None}
    for lab in ("before", "after"):
        dt_check[lab]["failure_rate"] = {"dt": runs[lab]["failure_rate"], "fine": runs[f"{lab}_dt4"]["failure_rate"]}
    comp = {
        "heldout": {
            "n": ts.options["heldout"],
            "sweep_seed": ts.options["seed"],
            "note": "samples 0..n-1 of the held-out stream; never used for gradients or early stopping",
        },
        "dt_check_factor": k,
        "runs": runs,
        "objective": obj,
        "change": change,
        # RMS platform and angle errors of the reaching phase and of the steady window, from the objective's own
        # terms (medians over the samples that survived both gain sets): which number measures what
        "phases": phase_change(phases, ts.setup),
        "failure_rate": {"before": runs["before"]["failure_rate"], "after": runs["after"]["failure_rate"]},
        "dt_check": dt_check,
        "max_rel_diff_dt_check_after": max(
            (
                v["rel_diff"]
                for m, v in dt_check["after"].items()
                if isinstance(v, dict) and v.get("rel_diff") is not None
            ),
            default=None,
        ),
    }
    return comp, tables


def phase_errors(aux, split: bool) -> dict:
    """{name: (B,) RMS error}, nan where the sample failed: the platform error norm [m] and the two boom angles'
    error norm [rad], over the reaching phase (t < sim.steady_start) and the steady window (t >= it) where the
    objective splits them, over the whole run where it does not."""
    ok = np.asarray(aux.ok)
    t = aux.terms
    names = (
        {"platform_reaching": t.platform, "angles_reaching": t.angles}
        if split
        else {"platform_whole": t.platform, "angles_whole": t.angles}
    )
    if split:
        names.update(platform_steady=t.platform_steady, angles_steady=t.angles_steady)
    return {k: np.where(ok, np.sqrt(np.asarray(v, np.float64)), np.nan) for k, v in names.items()}


def phase_change(phases: dict, setup) -> dict:
    """Before / after medians of :func:`phase_errors` over the samples that survived both, with their windows."""
    both = np.all([np.isfinite(v) for p in phases.values() for v in p.values()], axis=0)
    t0, t_end, ts = setup.transient, setup.n_steps * setup.dt, setup.steady_start
    window = {"reaching": [t0, ts], "steady": [ts, t_end], "whole": [t0, t_end]}
    out = {"n_both_ok": int(np.sum(both))}
    for k in phases["before"]:
        b, a = (float(np.median(phases[lab][k][both])) if np.any(both) else None for lab in ("before", "after"))
        out[k] = {
            "window_s": window[k.split("_")[1]],
            "before_median": b,
            "after_median": a,
            "ratio": a / b if b and a is not None else None,
        }
    return out


def plot_comparison(path: str, tables: dict, comp: dict) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    names = [m for m in COMPARE_METRICS if m in tables["before"]][:9]
    ncol = 3
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, names, strict=False):
        data, labels = [], []
        for lab in HELDOUT_RUNS:
            t = tables[lab]
            x = np.asarray(t[m], np.float64)[(np.asarray(t["status"]) == 0)]
            data.append(x[np.isfinite(x)])
            labels.append(lab.replace("_dt4", f"\ndt/{comp['dt_check_factor']}"))
        ax.boxplot([d if d.size else np.array([np.nan]) for d in data], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
        if all(d.size and np.all(d > 0) for d in data):
            ax.set_yscale("log")
        ax.set_title(m, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    fr = comp["failure_rate"]
    fig.suptitle(
        f"held-out samples (n = {comp['heldout']['n']}): failure rate {100 * fr['before']:.3g} % -> "
        f"{100 * fr['after']:.3g} %; objective {comp['objective']['before']['loss']:.4g} -> "
        f"{comp['objective']['after']['loss']:.4g}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bounds_record(ts: TuneSpec, res: TuneResult) -> dict:
    """Where the tuned gains (validation's pick) and the last iterate stand against their bounds
    (:mod:`~afsmc_jax.studies.tune.bounds`, the gradient of the training loss at each), and the verdict: "bound-limited:
    <names>" where a gain is pinned at a bound with the loss still falling outwards, else "converged (interior)" when
    the optimiser stopped on its own (patience or a stalled line search) at a gradient fallen to GRAD_RATIO of the
    first (:func:`~afsmc_jax.studies.tune.bounds.stationary`), and "not converged" otherwise."""
    grad = grad_fn(ts.options["mode"])
    tables = {}
    for name, raw in (("tuned", res.raw_best), ("last", res.raw_last)):
        g = grad(ts.setup, ts.space, ts.objective, raw, res.train_batch, res.scales)[2]
        tables[name] = bound_table(ts.space, raw, g)
    stopped = res.timings.get("stopped")
    still = stationary(res.rows, res.best_iteration)
    return {
        "rule": "pinned: within 1e-3 of a bound (log scale) with dL/dlog x pointing out of the box; converged: the "
        f"optimiser stopped on its own and the gradient at the tuned gains is at most {GRAD_RATIO:g} of the first",
        "stopped": stopped,
        "stationary": still,
        "verdict": verdict(stopped in ("patience", "stalled") and still, tables["last"] + tables["tuned"]),
        **tables,
    }


def run(
    ts: TuneSpec,
    out: str,
    progress=sys.stderr,
    *,
    fresh: bool = False,
    allow_mixed: bool = False,
    every_s: float | None = None,
) -> tuple[TuneResult, dict]:
    """Optimise, compare on held-out samples and write every output into ``out`` atomically.

    The optimisation resumes from ``out``'s checkpoint (:mod:`afsmc_jax.runtime.checkpoint`, saved at most every
    ``every_s`` seconds) unless ``fresh``; one made by another code version is refused unless ``allow_mixed``, and
    then tune.json's ``code_versions`` lists both."""
    out = os.path.abspath(out)
    try:
        fileio.check_out(out)
        ck = Checkpoint(out, "tune", config_hash(ts), fresh=fresh, allow_mixed=allow_mixed, command="afsmc tune",
                        every_s=EVERY_S if every_s is None else every_s)  # fmt: skip
    except (fileio.OutputError, CheckpointError) as exc:
        raise ConfigError("--out", str(exc)) from None
    res = optimise(ts, progress, checkpoint=ck)
    bounds = bounds_record(ts, res)
    with fileio.staging_dir(out) as tmp:
        ctrl = controller_table(ts, res.raw_best)
        cfgmod.validate({**ts.train.base, "controller": ctrl})  # the fragment must be a valid [controller]
        with open(os.path.join(tmp, "tuned.toml"), "w") as fh:
            fh.write(tuned_toml(ts, res, ctrl))
        write_log(os.path.join(tmp, "log.csv"), res.rows)
        plot_loss(os.path.join(tmp, "loss.png"), res.rows, res.best_iteration)
        t0 = time.perf_counter()
        comp, tables = heldout_comparison(ts, res, ctrl, tmp)
        comp_s = time.perf_counter() - t0
        with open(os.path.join(tmp, "heldout.toml"), "w") as fh:
            fh.write(sweep_toml(_heldout_spec(ts, ctrl, 1, "after")))
        fileio.write_json(os.path.join(tmp, "comparison.json"), comp)
        plot_comparison(os.path.join(tmp, "comparison.png"), tables, comp)
        mm = minmax.prepare(ts)
        if mm is not None and mm.options["report"]:
            t1 = time.perf_counter()
            wc = minmax.worst_before_after(ts, mm, res.raw_init, res.raw_best, res.scales)
            wc["searches"] = res.searches
            comp["worstcase"] = {k: wc[k] for k in ("before", "after")}
            fileio.write_json(os.path.join(tmp, "worstcase.json"), wc)
            comp_s += time.perf_counter() - t1
        summary = {
            "best_iteration": res.best_iteration,
            "iterations_run": len(res.rows),
            "best_val_loss": res.rows[res.best_iteration]["val_loss"],
            "initial": columns(ts.space, res.raw_init),
            "tuned": columns(ts.space, res.raw_best),
            "scales": {k: np.asarray(getattr(res.scales, k)).tolist() for k in objmod.TERMS},
            "objective": dataclasses.asdict(ts.objective),
            "options": ts.options,
            "setup": {
                "dt": ts.setup.dt,
                "n_steps": ts.setup.n_steps,
                "checkpoint": ts.setup.checkpoint,
                "transient": ts.setup.transient,
            },
            "timings": {**res.timings, "heldout_comparison_s": comp_s},
            "minmax_searches": res.searches,
            "bounds": bounds,
            "config": ts.data,
            "base": ts.train.base,
            "versions": provenance.versions(),
            "code_versions": ck.codes,  # every code version that ran part of the optimisation (resumed: see timings)
        }
        fileio.write_json(os.path.join(tmp, "tune.json"), summary)
        fileio.publish_dir(tmp, out, last="tune.json", command="afsmc tune")  # tune.json marks a complete output
    return res, comp
