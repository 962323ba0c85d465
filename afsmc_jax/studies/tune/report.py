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

And the report of ``experiments/tuning.py`` around such a run (:func:`experiment_report`, :func:`plot_landscape`).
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
from afsmc_jax.core import model, simulate
from afsmc_jax.core.controllers import resolve
from afsmc_jax.core.params import BoomParams
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.runtime.checkpoint import EVERY_S, Checkpoint, CheckpointError
from afsmc_jax.runtime.report import figure, num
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


# ------------------------------------------------------------------------------------------------------------------
# experiments/tuning.py: the tuning in the realistic loop, its landscape and its boundary (results/tuning/REPORT.md)


def plot_landscape(path: str, maps: dict) -> None:
    """The training loss on each grid of lam and A factors (log2 axes), its centre and its minimum marked."""
    with figure(path, 1, len(maps), figsize=(5.2 * len(maps), 4.2), squeeze=False) as (fig, axes):
        for ax, (title, m) in zip(axes.flat, maps.items(), strict=True):
            f = np.asarray(m["factors"])
            L = np.asarray(m["loss"])
            cs = ax.contourf(np.log2(f), np.log2(f), L.T, levels=20, cmap="viridis")
            fig.colorbar(cs, ax=ax, label="training loss")
            ax.plot(0, 0, "w+", ms=12, mew=2, label="centre")
            a = m["argmin_factors"]
            ax.plot(np.log2(a[0]), np.log2(a[1]), "rx", ms=10, mew=2, label="grid minimum")
            ax.set(xlabel="log2 (lam / lam_centre)", ylabel="log2 (A / A_centre)", title=title)
            ax.legend(fontsize=7, loc="upper right")


def _reaching_rate(ts, init: dict) -> float:
    """A / D_22 [1/s] at the initial state: the rate at which s of theta2 decays in the reaching phase."""
    z0 = jnp.asarray(ts.train.base["initial"]["z0"], jnp.float64)
    D22 = float(model.mass_matrix(BoomParams(), z0)[1, 1])
    A = init.get("A_angles", init.get("A"))
    return float(A) / D22


def _pinned_text(rows) -> str:
    """'lam_modes (position 0.99999 of its log-range, dL/dlog x = -3.2e-3), ...' of the pinned gains."""
    return ", ".join(
        f"{r['name']} (at its {r['at']} bound {r['high' if r['at'] == 'upper' else 'low']:g}: position "
        f"{r['position']:.6f} of its log-range, dL/dlog x = {r['dloss_dlog']:.3g})"
        for r in rows
        if r["pinned"]
    )


def loop_text(base: dict) -> str:
    """The loop the gains are tuned in, in words, from the config's own tables (actuator, sensor, sampling)."""
    act, sen, sim = base.get("actuator", {}), base.get("sensor", {}), base.get("sim", {})
    parts = []
    if act.get("kind") == "lag":
        lim = [f"|u{i + 1}| <= {u:g}" for i, u in enumerate(np.atleast_1d(act.get("u_max", 0.0)).tolist()) if u]
        parts.append(
            f"first-order actuator lag tau = {1e3 * act['tau']:g} ms"
            + (f", limits {', '.join(lim)} (N m | N; 0 in the config: none)" if lim else "")
            + (f", rate limit {act['rate_max']:g}" if act.get("rate_max") else "")
        )
    if sim.get("control_period", 0.0) > 0:
        parts.append(
            f"the controller sampled every {1e3 * sim['control_period']:g} ms (zero-order hold)"
            + (f" on a measurement {sen['delay']} sample(s) old" if sen.get("delay") else "")
        )
    nz, nzd = (np.atleast_1d(sen.get(k, 0.0)) for k in ("noise_z", "noise_zdot"))
    if np.any(nz) or np.any(nzd):
        parts.append(
            f"white measurement noise (std {', '.join(f'{x:g}' for x in nz)} on z, "
            f"{', '.join(f'{x:g}' for x in nzd)} on zdot; seed {sen.get('seed', 0)}, the same draw at every iteration)"
        )
    if not parts:
        return "The loop is the paper's idealised one (continuous control, ideal actuators and sensors)."
    return (
        "The loop has the costs a real one puts on high gain: "
        + "; ".join(parts)
        + " (docs/realism.md). So large gains buy tracking at the price of noise amplified into u, saturation and "
        "the phase lag of the actuator and the sampling, which the objective sees."
    )


def bounds_rows(rows) -> str:
    """The rows of the bounds table: each bounded gain, its bounds, its value and whether it is pinned."""
    return "\n".join(
        f"| {r['name']} | {r['low']:g} | {r['high']:g} | {r['value']:.6g} | {r['position']:.6f} | "
        f"{r['dloss_dlog']:.3g} | {'yes' if r['pinned'] else 'no'} |"
        for r in rows
        if r["bounded"]
    )


def experiment_report(ts, res, comp, maps, timings, quick, config_path, conv, shift) -> str:
    """REPORT.md of experiments/tuning.py: the tuning run (``res``, ``comp``: :func:`run`'s), the loss landscapes
    ``maps``, the convergence record ``conv`` and the a_B boundary at both gain sets ``shift``."""
    init, best = columns(ts.space, res.raw_init), columns(ts.space, res.raw_best)
    ideal = loop_text(ts.train.base).startswith("The loop is the paper's idealised")
    ideal_in = "In the paper's idealised loop " if ideal else ""
    ideal_note = (
        ""
        if ideal
        else ", a prediction for the idealised loop; the lag and the sampling move the boundary of this one, and the "
        "failures below are measured"
    )
    gains_rows = "\n".join(
        f"| {k} | {num(init[k], '.6g')} | {num(best[k], '.6g')} | {num(best[k] / init[k], '.3g')} |" for k in init
    )
    ch = comp["change"]
    change_rows = "\n".join(
        f"| {m} | {num(v['before_median'])} | {num(v['after_median'])} | {num(v['ratio'], '.3g')} | "
        f"{num(comp['dt_check']['after'].get(m, {}).get('rel_diff'), '.2g')} |"
        for m, v in ch.items()
    )
    fr = comp["failure_rate"]
    runs = comp["runs"]
    o = ts.options
    sc = res.scales
    land = "\n".join(
        f"| {k} | {num(m['centre_loss'])} | {num(m['grid_min'])} | {m['argmin_factors'][0]:.3g}, "
        f"{m['argmin_factors'][1]:.3g} | {'yes' if m['centre_is_grid_min'] else 'no'} |"
        for k, m in maps.items()
    )
    last = res.rows[-1]
    md = comp["max_rel_diff_dt_check_after"]
    same_fail = runs["after"]["n_failed"] == runs["after_dt4"]["n_failed"]
    verdict = (
        "below 5 % and the same failures: the tuned gains do not exploit the integration error"
        if md is not None and md < 0.05 and same_fail
        else "NOT negligible: part of the improvement may come from the integration error at dt; check before use"
    )
    grad_s = res.timings.get("grad_median_s")
    n_raw = int(sum(np.size(v) for v in res.raw_init.values()))
    mode_text = (
        f"jax.jacfwd, {n_raw} tangents" if o["mode"] == "forward" else f"reverse, {simulate.remat_text(ts.setup)}"
    )
    # convergence is judged where the optimiser ended; the tuned gains are the best-validation iterate
    fine = maps.get("around the last iterate", maps["around the tuned gains"])
    where = "the last iterate" if "around the last iterate" in maps else "the tuned gains"
    last = res.rows[-1]
    picked = res.rows[res.best_iteration]
    pick_text = (
        ""
        if where == "the tuned gains"
        else f" The tuned gains are validation's pick, iteration {res.best_iteration} (validation loss "
        f"{picked['val_loss']:.5g} against {last['val_loss']:.5g} at the last iterate); their training loss is "
        f"{100 * (picked['loss'] / last['loss'] - 1):.2g} % above the last iterate's: the optimiser's further "
        f"progress on the {ts.options['train']} training samples is not confirmed by the "
        f"{ts.options['validation']} validation samples."
    )
    rt = {m: ch[m]["ratio"] for m in ("rms_e_theta2", "rms_u_theta2", "tv_u_per_s_theta2") if m in ch}
    trade_text = (
        "Tracking against effort and chattering (held-out medians, tuned / paper): "
        f"RMS e_theta2 x{num(rt.get('rms_e_theta2'), '.3g')}, RMS u2 x{num(rt.get('rms_u_theta2'), '.3g')}, "
        f"TV(u2) x{num(rt.get('tv_u_per_s_theta2'), '.3g')}, at the effort and chattering weights "
        f"{o['weights']['effort']:g} and {o['weights']['chattering']:g}."
    )
    ph = comp.get("phases", {})
    phase_rows = "\n".join(
        f"| {k.replace('_', ' ')} | {v['window_s'][0]:g}-{v['window_s'][1]:g} s | {num(v['before_median'])} | "
        f"{num(v['after_median'])} | {num(v['ratio'], '.3g')} |"
        for k, v in ph.items()
        if isinstance(v, dict)
    )
    phase_text = (
        "Which number measures what: the RMS columns of the table above are over the whole run, "
        f"0-{ts.setup.n_steps * ts.setup.dt:g} s, so they mix the reaching phase (how fast the initial error is "
        "removed) with steady tracking"
        + (
            ", and max_platform_norm, equal for both gain sets, is the initial error. "
            if ch.get("max_platform_norm", {}).get("ratio") == 1.0
            else ". "
        )
        + "Split at sim.steady_start, from the objective's own terms (RMS of the platform error norm [m] and of the "
        f"two angle errors' norm [rad]; medians over the {ph.get('n_both_ok')} held-out samples that survived both "
        "gain sets):\n\n| error | window | paper gains | tuned | ratio |\n|---|---|---|---|---|\n" + phase_rows
        if phase_rows
        else ""
    )
    conv_text = (
        f"Iterates 0 to {conv['last_iteration']} of a budget of {conv['budget']} iterations ({o['iterations']} "
        f"{o['optimizer']['name']}, then up to {o['optimizer']['polish']} L-BFGS"
        + (f", L-BFGS from iteration {conv['lbfgs_from']}" if conv["lbfgs_from"] is not None else "")
        + "; "
        + {
            "patience": "stopped by patience",
            "stalled": "stopped when L-BFGS's line search found no further decrease",
            "budget": "the whole budget",
        }[conv["stopped"]]
        + f", patience {conv['patience']}); "
        f"best validation loss at iteration {conv['best_iteration']} ({conv['best_before_end_by']} before the last). "
        f"Over the last {conv['window']} iterations the training loss changed by "
        f"{100 * conv['train_loss_rel_change_last_window']:.2g} %; the gradient norm went from "
        f"{conv['grad_norm_first']:.3g} to {conv['grad_norm_last']:.3g}. "
        + (
            "The optimiser stopped moving (the loss is flat at the end, or validation stopped improving well "
            "before it). "
            if conv["converged"]
            else "The loss was still falling at the end of the budget. "
        )
        + (
            f"Against the bounds (the gradient at the last iterate in each gain's log coordinate, `run/tune.json` "
            f'"bounds"): {_pinned_text(conv["bounds_last"])} pinned, so the grid minimum at the centre of the '
            "landscape below means nothing there (its points beyond the bounds are not evaluated). Verdict: "
            f"{conv['verdict']}: the optimum of this objective lies beyond the box in those gains; their tuned values "
            "are the bounds, not an optimum found."
            if conv["verdict"].startswith("bound-limited")
            else f"From outside the optimiser, the landscape around {where} (below) has its minimum at the "
            "centre: a local minimum in lam and A (points beyond the parameters' bounds are not evaluated), and no "
            f"gain is pinned at a bound. Verdict: {conv['verdict']}."
            if fine["centre_is_grid_min"] and conv["verdict"] == "converged (interior)"
            else f"From outside the optimiser, the landscape around {where} (below) finds a "
            f"{100 * (1 - fine['grid_min'] / fine['centre_loss']):.2g} % lower training loss at factors "
            f"(f_lam, f_A) = ({fine['argmin_factors'][0]:.3g}, {fine['argmin_factors'][1]:.3g}). Verdict: "
            + ("NOT converged." if not conv["converged"] else "stalled short of the minimum, NOT converged.")
        )
        + pick_text
    )
    brows = "\n".join(
        f"| {lab} | {b['A_modes']:.4g} | {b['lam_modes']:.4g} | {b['predicted']:.6f} | {num(b['measured'], '.7g')} | "
        f"{num(b['error'], '+.1e')} | {b['grid'][2]:.2g} |"
        for lab, b in shift.items()
    )
    bp, bt = shift.get("paper", {}), shift.get("tuned", {})
    bound_text = (
        "Predicted a_B* = 1 + A_modes lam_modes / k_max (k_max the stiffest mode's, "
        f"{bp.get('k_max', float('nan')):.4g} N/m); measured by the growth test (failed, or |q| growing) on a grid "
        "across the prediction, 8 s runs with a 3 s fit window, the paper's scenario otherwise "
        "(`experiments/boundary.py`'s method).\n\n"
        "| gains | A_modes | lam_modes | predicted a_B* | measured | measured - predicted | grid step |\n"
        "|---|---|---|---|---|---|---|\n"
        f"{brows}\n\n"
        + (
            f"The tuned modal gains move the boundary from {bp['measured']:.6f} to {bt['measured']:.6f}, as "
            f"A lam / k predicts ({bp['predicted']:.6f} -> {bt['predicted']:.6f})."
            if bp.get("measured") is not None and bt.get("measured") is not None
            else "One of the grids found no boundary (see the table)."
        )
    )
    return f"""# Robust gain tuning by gradient through the simulation
{"**QUICK SMOKE RUN (--quick): tiny sizes, not a result.**" if quick else ""}
Rerun: `python experiments/tuning.py{" --quick" if quick else ""}` (config `{os.path.relpath(config_path)}`, copied to
`config.toml`; versions in `versions.json`; the tuning run itself, with `log.csv`, `loss.png`, `tuned.toml`,
`comparison.json` and the held-out sweeps, in `run/`).

## Set-up

Uncertainty: {
        ", ".join(f"{p.target} ~ {p.dist}[{p.args.get('low', '')}, {p.args.get('high', '')}]" for p in ts.train.params)
    } (the controller's model-error factors, widened around the paper's
(0.9, 0.8, 0.7)); nominal plant, paper initial state, AFSMC, RK4, dt = {ts.setup.dt:g} s, t_final =
{ts.setup.n_steps * ts.setup.dt:g} s. {loop_text(ts.train.base)} Tuned: {
        ", ".join(f"{p.name} ({p.share}, bounds [{p.low:g}, {p.high:g}])" for p in ts.space.params)
    }.

Objective (`afsmc_jax/studies/objective.py`): per sample w_platform platform + w_angles angles + w_effort effort +
w_chattering chattering + w_vibration vibration with weights {o["weights"]}, each term divided by its mean at
the paper's gains on the training set (so the start is ~{sum(o["weights"].values()):g}): scales platform
{num(float(sc.platform))} m^2, angles {num(float(sc.angles))} rad^2, vibration {num(float(sc.vibration))} J, effort
{np.array2string(np.asarray(sc.effort), precision=3)} (N m)^2 | N^2, chattering
{np.array2string(np.asarray(sc.chattering), precision=3)} (N m | N)/s. Aggregate: {o["aggregate"]}; a diverged
sample costs {o["penalty"]:g} (1 + (t_final - t_fail)/t_final).

Samples: {o["train"]} training (fixed set, common random numbers: every iteration sees the same samples, so the
objective is deterministic), {o["validation"]} validation (early stopping, patience {o["patience"]}), {o["heldout"]}
held-out; independent seeded streams ({o["seed"]}, {o["seed"] + 1}, {o["seed"] + 2}). Optimiser: {o["optimizer"]}.

Budget: gradient mode {o["mode"]} ({mode_text}), {o["iterations"]} iterations; measured here:
{num(grad_s, ".3g")} s per gradient after a {num(res.timings["grad_first_s"], ".3g")} s first call that includes the
compile (the gradient against a forward run of this problem, both modes: `--measure-gradients`, gradients.json).
The horizon, t_final = {ts.setup.n_steps * ts.setup.dt:g} s, holds the reaching phase and steady tracking, weighted
separately: with sim.steady_start = {ts.setup.steady_start:g} s the platform and angle terms are split into a reaching
part (t < {ts.setup.steady_start:g} s; weights platform {o["weights"]["platform"]:g}, angles {o["weights"]["angles"]:g})
and a steady part (t >= {ts.setup.steady_start:g} s; weights platform_steady {o["weights"]["platform_steady"]:g},
angles_steady {o["weights"]["angles_steady"]:g}), each normalised at the paper's gains (at the paper's gains s
decays from the start at ~A / D_22 = {_reaching_rate(ts, init):.3g} 1/s, D_22 the plant's at z0). {
        ideal_in
    }The a_B range crosses the stability boundary a_B* = 1 + A lam /
k_max ({shift.get("paper", {}).get("predicted", float("nan")):.4f} at the paper's gains{
        ideal_note
    }), so failure rates can change. A sample that fails costs the
penalty, which is constant in the gains: the gradient does not see a failure, only the growing deflection of samples
near the boundary (through the vibration term), and the validation loss does, through early stopping.

## Result

Iterations run: {len(res.rows)} (best validation at iteration {res.best_iteration}); training loss
{num(res.rows[0]["loss"])} -> {num(res.rows[res.best_iteration]["loss"])}, validation loss
{num(res.rows[0]["val_loss"])} -> {num(res.rows[res.best_iteration]["val_loss"])}; last gradient norm
{num(last["grad_norm"], ".3g")}.

| gain | paper | tuned | ratio |
|---|---|---|---|
{gains_rows}

Against the bounds (verdict **{conv["verdict"]}**; a gain is pinned when it is within 1e-3 of a bound in its log-range
and the training loss still falls towards the bound, dL/dlog x < 0 at the upper and > 0 at the lower; the gradient
norm in the optimiser's sigmoid coordinate vanishes there whatever the loss does). The tuned gains:

| gain | low | high | tuned | position in log-range | dL/dlog x | pinned |
|---|---|---|---|---|---|---|
{bounds_rows(conv["bounds_tuned"])}

### Held-out samples ({comp["heldout"]["n"]}, never seen by the optimiser)

Objective {num(comp["objective"]["before"]["loss"])} -> {
        num(comp["objective"]["after"]["loss"])
    }; failure rate (|q| > 1 m)
{100 * fr["before"]:.3g} % -> {100 * fr["after"]:.3g} %, and {runs["before"].get("n_unstable_growing")} ->
{runs["after"].get("n_unstable_growing")} more samples still growing at the end (growth test; excluded from the
medians) (95 % Wilson on the failure rate: before
{[round(100 * x, 2) for x in runs["before"]["failure_rate_wilson95"]]} %, after
{[round(100 * x, 2) for x in runs["after"]["failure_rate_wilson95"]]} %).

| metric (median, surviving) | paper gains | tuned | ratio | tuned: rel. diff dt vs dt/{comp["dt_check_factor"]} |
|---|---|---|---|---|
{change_rows}

{trade_text}

{phase_text}

Simulator check: the held-out comparison rerun at dt/{comp["dt_check_factor"]} changes the tuned gains' medians by
at most
{num(comp["max_rel_diff_dt_check_after"], ".2g")} (relative) and the failure rate from
{100 * runs["after"]["failure_rate"]:.3g} % to {100 * runs["after_dt4"]["failure_rate"]:.3g} % ({verdict}).
![comparison](run/comparison.png)

## Convergence

{conv_text}

## The a_B boundary at the paper's and at the tuned gains

{bound_text}

## Loss landscape

Training loss on a {len(next(iter(maps.values()))["factors"])}x{len(next(iter(maps.values()))["factors"])} grid of
factors on lam and A (all entries of each scaled together; the width fixed): 0.5-2x around the paper's gains, and
0.8-1.25x around the tuned gains (is the tuned iterate a local minimum of the training loss?):

| centre | loss at centre | grid minimum | argmin (f_lam, f_A) | centre is the grid minimum |
|---|---|---|---|---|
{land}

![landscape](landscape.png) ![loss](run/loss.png)

## Timings (this machine)

{json.dumps(timings, indent=1)}
"""
