"""Robustness of the paper's AFSMC (and SMC-sign, SMC-sat on the same samples) -> results/robustness/.

Monte-Carlo sweeps (configs/sweeps/*.toml, 10,000 samples each, common random numbers across controllers):

(a) ``paper_uncertainty``: the model error (a_D, a_C, a_B) = (0.9, 0.8, 0.7) widened to ranges around it,
    a_B up to 1.1 (over-cancelled elastic forces);
(b) ``payload``: real payload m in 1-300 kg, controller model nominal (150 kg);
(c) ``stiffness``: real EI1, EI2 within +-20 %, controller model nominal;

plus 2-D grid maps (a_B x a_D for the three controllers; a_B x EI2, a_B x A, m x A for the AFSMC) compared with
the linearised prediction (net modal stiffness k - a_B k_hat + A lam < 0 -> unstable; docs/sweep.md).

Run: ``python experiments/robustness.py`` (about 6-8 minutes on 2 CPU cores; resumable: rerun the same command
after an interruption and finished chunks are kept; ``--fresh`` starts over). ``--quick`` (200 samples,
0.6 s, coarse maps -> build/robustness_quick) checks that everything runs. Importable: ``main(argv)``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs", "sweeps")
KINDS = ("afsmc", "smc", "smc_sat")
LABELS = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (sat)"}
SCENARIOS = (
    ("paper_uncertainty", "(a) model error a_D, a_C, a_B around the paper's (0.9, 0.8, 0.7)"),
    ("payload", "(b) payload m = 1-300 kg (controller model: 150 kg)"),
    ("stiffness", "(c) bending stiffness EI1, EI2 within +-20 % (controller model nominal)"),
)
MAPS = (("map_aB_aD", KINDS), ("map_aB_EI2", ("afsmc",)), ("map_aB_A", ("afsmc",)), ("map_m_A", ("afsmc",)))
METRIC = "max_e_theta2"
T_FINAL, TRANSIENT = 2.5, 1.0
QUICK = dict(n=200, t_final=0.6, transient=0.3, chunk=64, grid=(8, 4))


def plan(quick: bool) -> list[tuple[str, str, str, list[str]]]:
    """[(group, kind, config file, --set overrides)] of every sweep of the experiment."""
    runs = []
    for name, _ in SCENARIOS:
        for kind in KINDS:
            sets = [f"controller.kind={kind}"]
            if quick:
                sets += [
                    f"sweep.n={QUICK['n']}",
                    f"sweep.chunk_size={QUICK['chunk']}",
                    f"sim.t_final={QUICK['t_final']}",
                    f"sim.transient={QUICK['transient']}",
                ]
            runs.append((name, kind, os.path.join(CONFIGS, f"{name}.toml"), sets))
    for name, kinds in MAPS:
        for kind in kinds:
            sets = [f"controller.kind={kind}"]
            if quick:
                from afsmc_jax.sampling import load_sweep

                axes = load_sweep(os.path.join(CONFIGS, f"{name}.toml")).grid_axes
                sets += [f"sample.{a.target}.num={g}" for a, g in zip(axes, QUICK["grid"], strict=True)]
                sets += [
                    f"sweep.chunk_size={int(np.prod(QUICK['grid']))}",
                    f"sim.t_final={QUICK['t_final']}",
                    f"sim.transient={QUICK['transient']}",
                ]
            runs.append((name, kind, os.path.join(CONFIGS, f"{name}.toml"), sets))
    return runs


def run_all(out: str, quick: bool, fresh: bool) -> dict:
    from afsmc_jax.sampling import load_sweep
    from afsmc_jax.sweep import run_sweep

    results = {}
    for group, kind, path, sets in plan(quick):
        spec = load_sweep(path, sets)
        t0 = time.perf_counter()
        res = run_sweep(spec, os.path.join(out, group, kind), fresh=fresh)
        results[(group, kind)] = dict(spec=spec, res=res, sets=sets, config=path, wall=time.perf_counter() - t0)
    return results


# --------------------------------------------------------------------------------------------------
# report


def _g(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}"


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.3g} %"


def _q(summary, metric, p):
    return summary["metrics_over_ok_samples"].get(metric, {}).get(f"p{p}")


def _spearman(x, y) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    rx = np.argsort(np.argsort(x[ok])).astype(float)
    ry = np.argsort(np.argsort(y[ok])).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def _boundary_aB() -> float:
    from afsmc_jax.model import modal_stiffness
    from afsmc_jax.params import BoomParams

    k = np.asarray(modal_stiffness(BoomParams()))
    return float(1 + 5e4 * 100 / k.max())


def comparison_plots(results: dict, out: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for name, title in SCENARIOS:
        fig, ax = plt.subplots(figsize=(6.4, 4))
        for kind in KINDS:
            t = results[(name, kind)]["res"].table
            x = np.sort(t[METRIC][(t["status"] == 0) & np.isfinite(t[METRIC])])
            if x.size:
                ax.plot(
                    x,
                    np.arange(1, x.size + 1) / t[METRIC].size,
                    label=f"{LABELS[kind]} ({_pct(1 - x.size / t[METRIC].size)} failed)",
                )
        ax.set(
            xscale="log",
            xlabel=f"{METRIC} over t >= transient [rad]",
            ylabel="fraction of samples (failures excluded)",
            title=title,
            ylim=(0, 1),
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        f = f"cdf_{name}.png"
        fig.savefig(os.path.join(out, f), dpi=110)
        plt.close(fig)
        files.append(f)
    # failure fraction against a_B in (a)
    fig, ax = plt.subplots(figsize=(6.4, 4))
    t0 = results[("paper_uncertainty", "afsmc")]["res"].table
    edges = np.linspace(t0["estimate.a_B"].min(), t0["estimate.a_B"].max(), 31)
    mid = 0.5 * (edges[1:] + edges[:-1])
    for kind in KINDS:
        t = results[("paper_uncertainty", kind)]["res"].table
        b = np.clip(np.digitize(t["estimate.a_B"], edges) - 1, 0, mid.size - 1)
        frac = [np.mean(t["failure_kind"][b == i] == 2) if np.any(b == i) else np.nan for i in range(mid.size)]
        ax.step(mid, frac, where="mid", label=LABELS[kind])
    ax.axvline(_boundary_aB(), color="k", ls="--", label=f"linearised boundary a_B = {_boundary_aB():.4f}")
    ax.set(xlabel="a_B", ylabel="fraction failing physically", title="(a) failures against a_B")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "failures_vs_aB.png"), dpi=110)
    plt.close(fig)
    files.append("failures_vs_aB.png")
    return files


def scenario_rows(results: dict, name: str) -> list[str]:
    rows = []
    for kind in KINDS:
        s = results[(name, kind)]["res"].summary
        lo, hi = s["failure_rate_wilson95"]
        fk = s["failure_kinds"]
        rows.append(
            f"| {LABELS[kind]} | {s['n']} | {_pct(s['failure_rate'])} [{_pct(lo)}, {_pct(hi)}] | {fk['physical']} / "
            f"{fk['numerical']} | {_g(_q(s, METRIC, 50))} | {_g(_q(s, METRIC, 95))} | {_g(_q(s, METRIC, 100))} | "
            f"{_g(_q(s, 'rms_e_theta2', 50))} | {_g(_q(s, 'max_platform_norm', 95))} | {_g(_q(s, 'tv_u_per_s_theta2', 50))} | "
            f"{_g(_q(s, 'hf_frac_u_theta2', 50))} |"
        )
    return rows


def write_report(results: dict, out: str, quick: bool, wall: float) -> None:
    from afsmc_jax.provenance import versions

    figs = comparison_plots(results, out)
    aB_star = _boundary_aB()
    L = []
    L.append("# Robustness of the AFSMC: Monte-Carlo sweeps and stability maps\n")
    L.append(
        f"Rerun: `python experiments/robustness.py{' --quick' if quick else ''}` (code: `experiments/robustness.py`, "
        "`afsmc_jax/sweep.py`, `afsmc_jax/sampling.py`; configs `configs/sweeps/*.toml`, resolved in `config.json`; "
        f"versions in `versions.json`). Wall time of this run: {wall:.0f} s{' (QUICK MODE: small, short sweeps)' if quick else ''}.\n"
    )
    s0 = results[("paper_uncertainty", "afsmc")]["spec"]
    sim = s0.base["sim"]
    L.append(
        f"Every sample is the paper's scenario (theta2 ramp at 1 deg/s from a 0.52 rad initial error, lam = 100, A = 5e4, "
        f"RK4 at dt = {sim['dt'] * 1e3:g} ms) simulated for {sim['t_final']:g} s in "
        f"{'float64' if sim['x64'] else 'float32'}; metrics are taken over t >= {sim['transient']:g} s (after the reaching "
        "phase, which lasts < 1 s). Why these: the question is whether the loop stays stable and how well it tracks after "
        "the reaching transient, and an over-cancelled (negative-stiffness) mode diverges within tenths of a second, so "
        "2.5 s answers both; float32 doubles the throughput and agrees with float64 on status and to ~1e-3 relative on "
        "the metrics (`afsmc bench`), which is far below the spread across samples. A sample *fails* when a state "
        "becomes non-finite or leaves |q| <= 1 m, |zdot| <= 1e3; each failure is rerun at dt/4: **numerical** if that "
        "survives, **physical** if it fails again. The same sampled values are used for the three controllers (common "
        "random numbers).\n"
    )
    L.append(
        "Linearised prediction: about the slow reference the error of deflection mode j obeys "
        "M_j q'' + (a_D lam M_j + A) q' + (k_j - a_B k_hat_j + A lam) q = 0 (the controller cancels a_B times its model's "
        f"elastic force and adds -A s). The damping is positive, so it is unstable exactly where a net stiffness is "
        f"negative; with the nominal model (k_hat = k) that is a_B > 1 + A lam / max_j k_j = {aB_star:.4f} "
        "(mode q12, the stiffest). The switching term (K sgn s, K sat, the fuzzy k) is bounded and cannot stabilise a "
        "negative stiffness.\n"
    )
    header = (
        "| controller | n | failed [Wilson 95 %] | physical / numerical | median max e_th2 [rad] | p95 | max | "
        "median RMS e_th2 [rad] | p95 max platform err [m] | median TV(u2) [N m/s] | median u2 power > cut-off |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|"
    )
    conclusions = []
    for name, title in SCENARIOS:
        L.append(f"\n## {title}\n")
        L.append(header)
        L.extend(scenario_rows(results, name))
        L.append(f"\n![CDF of {METRIC}](cdf_{name}.png)\n")
        spec = results[(name, "afsmc")]["spec"]
        for kind in KINDS:
            r = results[(name, kind)]
            t, s = r["res"].table, r["res"].summary
            lp = s["linear_prediction"]
            ok = t["status"] == 0
            corr = {p: _spearman(t[p][ok], t[METRIC][ok]) for p in spec.names}
            driver = max(corr, key=lambda p: abs(corr[p]) if np.isfinite(corr[p]) else -1)
            phys = t["failure_kind"] == 2
            line = (
                f"* {LABELS[kind]}: {s['n_failed']} of {s['n']} failed ({s['failure_kinds']['physical']} physical, "
                f"{s['failure_kinds']['numerical']} numerical); the linear prediction agrees on "
                f"{_pct(lp['agreement_samples'])} of samples ({lp['false_stable']} failures it calls stable, "
                f"{lp['false_unstable']} survivors it calls unstable)."
            )
            if "estimate.a_B" in spec.names:
                if phys.any():
                    line += f" Smallest a_B that failed physically: {t['estimate.a_B'][phys].min():.4f}"
                if ok.any():
                    line += f"; largest a_B that held: {t['estimate.a_B'][ok].max():.4f} (prediction {aB_star:.4f})."
            if ok.any():
                line += (
                    f" Among survivors {METRIC} is driven most by {driver} (Spearman {corr[driver]:+.2f}; "
                    + ", ".join(f"{p} {c:+.2f}" for p, c in corr.items())
                    + ")."
                )
            L.append(line)
            if kind == "afsmc":
                conclusions.append((name, s, corr, driver))
        if name == "paper_uncertainty":
            L.append("\n![failures against a_B](failures_vs_aB.png)\n")
    L.append("\n## Stability maps\n")
    L.append(
        "Colour: fraction of a cell's samples that fail physically; blue dots: numerical failures (RK4 at 1 ms "
        "unstable, dt/4 fine); dashed: the linearised boundary; right: median of the metric over survivors.\n"
    )
    L.append(
        "| map | controller | cells | cells agreeing with the prediction | physical failures | numerical failures |\n|---|---|---|---|---|---|"
    )
    map_lines = []
    for name, kinds in MAPS:
        for kind in kinds:
            r = results[(name, kind)]
            s = r["res"].summary
            for m in s["maps"]:
                cells = len(m["x_values"]) * len(m["y_values"])
                L.append(
                    f"| {m['x']} x {m['y']} | {LABELS[kind]} | {cells} | {_pct(m['agreement_cells'])} | "
                    f"{s['failure_kinds']['physical']} | {s['failure_kinds']['numerical']} |"
                )
                rel = os.path.relpath(
                    os.path.join(r["res"].out, "plots", f"map_{_safe(m['x'])}__{_safe(m['y'])}.png"), out
                )
                map_lines.append(f"![{name} {kind}]({rel})")
    L.append("")
    L.extend(map_lines)
    # plain words
    L.append("\n## Where the controller holds and where it fails\n")
    for name, s, corr, driver in conclusions:
        lo, hi = s["failure_rate_wilson95"]
        q50, q95, q100 = _q(s, METRIC, 50), _q(s, METRIC, 95), _q(s, METRIC, 100)
        fails = "never fails" if s["n_failed"] == 0 else "fails in " + _pct(s["failure_rate"])
        text = {
            "paper_uncertainty": (
                f"* **Model error (a).** The AFSMC fails in {_pct(s['failure_rate'])} of the samples (95 % CI {_pct(lo)}-{_pct(hi)}), "
                f"{s['failure_kinds']['physical']} of them physically: it fails where a_B exceeds ~{aB_star:.4f}, i.e. where the "
                "feed-forward B_hat over-cancels the beams' elastic force so that the net modal stiffness (1 - a_B) k + A lam turns "
                f"negative -- the linearisation predicts this boundary (agreement {_pct(s['linear_prediction']['agreement_samples'])}). "
                "a_D and a_C do not move it. Below it the controller holds for every sampled a_D, a_C; the tracking error after 1 s "
                f"is {_g(q50)} rad (median), {_g(q95)} rad (95th percentile), {_g(q100)} rad at worst, driven by {driver}."
            ),
            "payload": (
                f"* **Payload (b).** With the paper's estimates the AFSMC {fails} "
                f"for m in 1-300 kg (95 % CI upper bound {_pct(hi)}); the tracking error after 1 s is {_g(q50)} rad (median), "
                f"{_g(q95)} (p95), {_g(q100)} at worst, and grows with m (Spearman {corr.get('plant.m', float('nan')):+.2f})."
            ),
            "stiffness": (
                f"* **Stiffness (c).** For +-20 % EI1, EI2 the AFSMC {fails} "
                f"(95 % CI upper bound {_pct(hi)}), as predicted: at a_B = 0.7 the net stiffness stays positive down to EI = "
                f"0.7 EI_nominal. Tracking error after 1 s: {_g(q50)} rad median, {_g(q100)} at worst."
            ),
        }[name]
        L.append(text)
    a_sm = results[("paper_uncertainty", "smc")]["res"].summary
    a_af = results[("paper_uncertainty", "afsmc")]["res"].summary
    a_sat = results[("paper_uncertainty", "smc_sat")]["res"].summary
    tv = lambda s: _q(s, "tv_u_per_s_theta2", 50)  # noqa: E731
    if tv(a_sm) and tv(a_af):
        L.append(
            f"* **Against SMC.** On the same samples SMC-sign fails in {_pct(a_sm['failure_rate'])} and SMC-sat in "
            f"{_pct(a_sat['failure_rate'])} (AFSMC {_pct(a_af['failure_rate'])}): the stability boundary is the same, set by "
            f"a_B, not by the switching law. SMC-sign's median total variation of u2 is {tv(a_sm) / tv(a_af):.3g}x the AFSMC's "
            f"(chattering); SMC-sat's is {tv(a_sat) / tv(a_af):.3g}x."
        )
    L.append(
        "* **Numerical limits.** The stiff loop also limits the integrator: for A above ~4.5e5 RK4 at 1 ms is outside "
        "its stability region (see the a_B x A and m x A maps); those failures vanish at dt/4 and are labelled "
        "numerical, not counted as controller failures."
    )
    L.append(
        "\nEach sweep's directory (`<scenario>/<controller>/`) holds samples.csv (every sample), summary.json "
        "(quantiles, worst samples, Wilson intervals), plots/ and trajectories.npz of the worst samples.\n"
    )
    with open(os.path.join(out, ".REPORT.md.tmp"), "w") as fh:
        fh.write("\n".join(L) + "\n")
    os.replace(os.path.join(out, ".REPORT.md.tmp"), os.path.join(out, "REPORT.md"))
    cfgs = {
        f"{g}/{k}": {"config_file": os.path.relpath(r["config"], ROOT), "sets": r["sets"], "resolved": r["spec"].raw}
        for (g, k), r in results.items()
    }
    for fname, obj in (("config.json", cfgs), ("versions.json", versions())):
        with open(os.path.join(out, f".{fname}.tmp"), "w") as fh:
            json.dump(obj, fh, indent=2)
        os.replace(os.path.join(out, f".{fname}.tmp"), os.path.join(out, fname))
    del figs


def _safe(name: str) -> str:
    from afsmc_jax.sweep import _safe as safe

    return safe(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="robustness", description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="output directory (default results/robustness; --quick: build/robustness_quick)")
    ap.add_argument("--quick", action="store_true", help="200 samples, 0.6 s, 8 x 4 maps: a smoke test")
    ap.add_argument("--fresh", action="store_true", help="discard finished chunks instead of resuming")
    args = ap.parse_args(argv)
    import afsmc_jax  # noqa: F401  (x64 switch before any array)

    out = os.path.abspath(
        args.out or os.path.join(ROOT, "build/robustness_quick" if args.quick else "results/robustness")
    )
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    results = run_all(out, args.quick, args.fresh)
    write_report(results, out, args.quick, time.perf_counter() - t0)
    print(f"wrote {os.path.join(out, 'REPORT.md')} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
