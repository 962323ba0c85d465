"""The a_B stability boundary, zoomed: the |q| bound and the growth test against the linearised prediction, at the
windows the studies use; and the growth test's false alarms on a noisy stable loop.

``python experiments/boundary.py [--out results/boundary] [--half-width 1.5e-4] [--step 5e-6]
[--settings 8:3,5:1,4:1] [--noise-n 512]``

About the slow reference, deflection mode j of the paper's closed loop obeys
M_j q'' + (a_D lam M_j + A) q' + (k_j - a_B k_j + A lam) q = 0 (the controller cancels a_B times its model's
elastic force; the plant and the model have the same k_j here), so it turns unstable at a_B* = 1 + A lam / k_max,
with the growth rate sigma(a_B) = -(k_j (1 - a_B) + A lam) / (a_D lam M_j + A) just past it (the slow root). One
batch of the paper's scenario on a fine grid of a_B across a_B* (AFSMC, RK4, dt = 1 ms, float64) records, per sample,
the status (failed once |q| > 1 m) and both estimates of the growth rate of |q| (core/metrics.py), at each
(run length, residual_window) of --settings. The boundary is the midpoint between the largest a_B that is stable and
the smallest that is not, by each test; the band within which the verdict can differ from the linearised root's
sign is reported per setting. Then --noise-n samples of the controller comparison's noisy loop (all stable) through
``afsmc sweep``: the scatter of each growth estimate and the false alarms of each and of the verdict. Writes
REPORT.md, boundary.json (every sample), boundary.png, config.json, versions.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def predicted(sc) -> dict:
    from afsmc_jax.core import model

    k = np.asarray(model.modal_stiffness(sc.plant), np.float64)
    M = np.asarray(model.modal_mass(sc.plant), np.float64)
    A, lam, aD = float(sc.gains.A[2]), float(sc.gains.lam[2]), float(sc.estimate.a_D)
    j = int(np.argmax(k))
    return dict(aB_star=1 + A * lam / k[j], mode=j, k=k[j], M=M[j], A=A, lam=lam, a_D=aD)


def sigma_lin(p: dict, aB) -> np.ndarray:
    """Growth rate [1/s] of the slow root of the critical mode (overdamped near the boundary)."""
    kn = p["k"] * (1 - np.asarray(aB)) + p["A"] * p["lam"]
    c, M = p["a_D"] * p["lam"] * p["M"] + p["A"], p["M"]
    return (-c + np.sqrt(c * c - 4 * M * kn + 0j)).real / (2 * M)


def boundary(aB, unstable) -> dict:
    aB, unstable = np.asarray(aB), np.asarray(unstable, bool)
    held, failed = aB[~unstable], aB[unstable]
    if not held.size or not failed.size:
        return dict(held_max=None, unstable_min=None, mid=None, sharp=False)
    hm, fm = float(held.max()), float(failed.min())
    return dict(held_max=hm, unstable_min=fm, mid=0.5 * (hm + fm), sharp=bool(hm < fm))


FAR = 5e-5  # past a_B* by this much or more, the fitted rate is compared with the linearised root
SETTINGS = "8:3,5:1,4:1"  # (t_final, residual_window) [s]: the reference, the robustness sweeps', the comparison's
NOISE_CONFIG = "configs/controllers/protocol.toml"  # the controller comparison's loop: 1 kHz, sensor noise, actuator
# ... run for longer than the comparison's 4 s, so that the deflection has decayed to its noise-driven level before the
# two windows (at 4 s the AFSMC's default gains still show the transient's decay there)
NOISE_T_FINAL = 8.0


def parse_settings(text: str) -> list[tuple[float, float]]:
    out = []
    for item in text.split(","):
        try:
            tf, w = (float(x) for x in item.split(":"))
        except ValueError:
            raise ValueError(f"--settings: {item!r} is not T_FINAL:WINDOW (seconds)") from None
        if not 0 < 2 * w <= tf:
            raise ValueError(f"--settings: {item!r} needs 0 < 2 WINDOW <= T_FINAL (the growth test's two windows)")
        out.append((tf, w))
    return out


def grid(af, aB_of, t_final: float, window: float) -> dict:
    """The zoomed a_B grid at one (t_final, residual_window): each sample's status, both growth estimates and the
    sweep's verdict, against the linearised slow root."""
    import jax
    import jax.numpy as jnp

    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import is_growing

    cfg = af.load_config(None, [f"sim.t_final={t_final}", f"sim.residual_window={window}"])
    setup, sc = af.build_run(cfg)
    setup = dataclasses.replace(setup, save_every=0)
    p = predicted(sc)
    aB = aB_of(p["aB_star"])
    B = aB.size
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), sc)
    batch = batch._replace(estimate=dataclasses.replace(batch.estimate, a_B=jnp.asarray(aB)))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(af.simulate_batch(setup, batch))
    wall = time.perf_counter() - t0
    status = np.asarray(sol.status)
    arrs = metric_arrays(sol.metrics, setup.dt)
    growth, growth_ms = arrs["growth_rate_q"], arrs["growth_rate_ms"]
    failed = status != af.STATUS_OK
    growing = is_growing(status, growth, arrs["max_q_end"], growth_ms)
    by_bound, by_growth = boundary(aB, failed), boundary(aB, failed | growing)
    lin = sigma_lin(p, aB)
    past = (aB > p["aB_star"]) & ~failed & np.isfinite(growth)
    far = past & (aB - p["aB_star"] >= FAR)
    flagged = failed | growing
    missed = aB[(lin > 0) & ~flagged] - p["aB_star"]
    alarms = aB[(lin <= 0) & flagged] - p["aB_star"]
    wrong = np.concatenate([missed, alarms])
    return dict(
        cfg=cfg,
        prediction=p,
        t_final=t_final,
        window=window,
        # classifications against the sign of the linearised slow root
        slow_growth_passed=[float(x) for x in missed],
        false_alarms=[float(x) for x in alarms],
        # every sample farther than this from a_B* is classified as the linearised root says
        misread_within=float(np.max(np.abs(wrong))) if wrong.size else 0.0,
        boundary_by_bound=by_bound,
        boundary_by_growth=by_growth,
        error_by_bound=None if by_bound["mid"] is None else by_bound["mid"] - p["aB_star"],
        error_by_growth=None if by_growth["mid"] is None else by_growth["mid"] - p["aB_star"],
        growth_vs_linear_rel_diff_beyond_5em5=(
            float(np.max(np.abs(growth[far] / lin[far] - 1))) if far.any() else None
        ),
        samples=[
            dict(
                a_B=float(a),
                status=af.STATUS_NAMES[int(s)],
                growth_rate_q=None if not np.isfinite(g) else float(g),
                growth_rate_ms=None if not np.isfinite(gm) else float(gm),
                sigma_linear=float(sl),
                growing=bool(gr),
            )
            for a, s, g, gm, sl, gr in zip(aB, status, growth, growth_ms, lin, growing, strict=True)
        ],
        wall_s=wall,
        arrays=dict(aB=aB, growth=growth, growth_ms=growth_ms, lin=lin, failed=failed, growing=growing),
    )


def noise_floor(n: int) -> dict:
    """The growth estimates of n stable samples of the controller comparison's noisy loop (its box and its sweep, at
    the AFSMC's default gains): a stationary random deflection, so every sample above the threshold is a false
    alarm. Run by the sweep machinery ``afsmc sweep`` runs (studies.sweep.run_sweep), in a temporary directory."""
    import tempfile

    import pandas as pd

    from afsmc_jax.core.solution import GROWTH_THRESHOLD, STATUS_NAMES
    from afsmc_jax.studies.sampling import load_sweep
    from afsmc_jax.studies.sweep import run_sweep, wilson_interval

    spec = load_sweep(os.path.join(ROOT, NOISE_CONFIG), [f"sweep.n={n}", f"sim.t_final={NOISE_T_FINAL}"])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        summary = run_sweep(spec, os.path.join(d, "sweep"), progress=None).summary
        df = pd.read_parquet(os.path.join(d, "sweep", "samples.parquet"))
    wall = time.perf_counter() - t0
    status = df["status"].map({name: code for code, name in STATUS_NAMES.items()}).to_numpy()
    ok = status == 0
    fit, ms = df["growth_rate_q"].to_numpy()[ok], df["growth_rate_ms"].to_numpy()[ok]
    t_final = float(spec.base["sim"]["t_final"])

    def row(x):
        k = int(np.sum(x > GROWTH_THRESHOLD))
        return dict(mean=float(np.mean(x)), std=float(np.std(x)), above=k, wilson95=list(wilson_interval(k, x.size)))

    both = np.minimum(fit, ms)
    return dict(
        config=NOISE_CONFIG,
        n=int(len(df)),
        n_ok_status=int(ok.sum()),
        t_final=t_final,
        window_s=summary["settle_test"]["window_s"],
        fit=row(fit),
        ms=row(ms),
        both=row(both),
        growing_by_verdict=int(summary["n_unstable_growing"]),
        wall_s=wall,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/boundary")
    ap.add_argument("--half-width", type=float, default=1.5e-4, help="grid half-width in a_B around a_B*")
    ap.add_argument("--step", type=float, default=5e-6, help="grid step in a_B")
    ap.add_argument(
        "--settings",
        default=SETTINGS,
        help="T_FINAL:WINDOW pairs [s], comma-separated: the run length and sim.residual_window of each grid; the "
        f"first is plotted (default {SETTINGS}: the reference, the robustness sweeps', the controller comparison's)",
    )
    ap.add_argument("--noise-n", type=int, default=512, help="samples of the noisy loop's false-alarm check (0: skip)")
    args = ap.parse_args(argv)
    if not (args.half_width > 0 and 0 < args.step <= args.half_width and args.noise_n >= 0):
        ap.error("need --half-width > 0, 0 < --step <= --half-width and --noise-n >= 0")
    try:
        settings = parse_settings(args.settings)
    except ValueError as exc:
        ap.error(str(exc))

    import afsmc_jax as af
    from afsmc_jax.core.solution import GROWTH_Q_FLOOR, GROWTH_THRESHOLD
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    n = int(round(args.half_width / args.step))
    grids = [grid(af, lambda a: a + args.step * np.arange(-n, n + 1), tf, w) for tf, w in settings]
    with staging_dir(out) as tmp:
        noise = noise_floor(args.noise_n) if args.noise_n else None
        head = grids[0]
        data = dict(
            prediction=head["prediction"],
            growth_threshold_per_s=GROWTH_THRESHOLD,
            growth_q_floor_m=GROWTH_Q_FLOOR,
            far_from_boundary=FAR,
            grids=[{k: v for k, v in g.items() if k not in ("arrays", "cfg")} for g in grids],
            noise_floor=noise,
            versions=versions(),
        )
        a = head["arrays"]
        _plot(os.path.join(tmp, "boundary.png"), a, head["prediction"], head, GROWTH_THRESHOLD)
        with open(os.path.join(tmp, "boundary.json"), "w") as fh:
            json.dump(data, fh, indent=1)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump(dict(grids={f"{g['t_final']:g}:{g['window']:g}": g["cfg"] for g in grids}), fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(data["versions"], fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(_report(data, args))
        publish_dir(
            tmp, out, last="REPORT.md", command="python experiments/boundary.py " + " ".join(argv or sys.argv[1:])
        )
    print(f"boundary: misread within {[g['misread_within'] for g in grids]} of a_B* -> {args.out}")
    return 0


def _plot(path, a, p, g, threshold):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = (a["aB"] - p["aB_star"]) * 1e4
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ok = ~a["failed"]
    ax.plot(d[ok], a["growth"][ok], "o", ms=3, label="growth rate of |q|: log-linear fit, last window")
    ax.plot(d[ok], a["growth_ms"][ok], "s", ms=3, mfc="none", label="growth rate of |q|: mean-square ratio")
    ax.plot(d, a["lin"], "k-", lw=0.8, label="linearised slow root sigma(a_B)")
    ax.plot(d[a["failed"]], np.zeros(a["failed"].sum()), "rx", ms=4, label="failed: |q| > 1 m")
    ax.axhline(threshold, color="C1", ls=":", label=f"growth threshold {threshold:g} 1/s")
    ax.axvline(0, color="k", ls="--", lw=0.8, label="predicted boundary a_B*")
    for b, c, name in ((g["boundary_by_bound"], "r", "bound"), (g["boundary_by_growth"], "C1", "growth test")):
        if b["mid"] is not None:
            ax.axvline((b["mid"] - p["aB_star"]) * 1e4, color=c, lw=0.8, label=f"boundary by {name}")
    ax.set(
        xlabel="a_B - a_B*  [1e-4]",
        ylabel="growth rate [1/s]",
        title=f"a_B* = {p['aB_star']:.6f}; {g['t_final']:g} s runs, {g['window']:g} s window",
    )
    ax.set_ylim(-1.2, 2.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _report(d: dict, args) -> str:
    p, thr = d["prediction"], d["growth_threshold_per_s"]

    def f(x, spec="{:+.2e}"):
        return "n/a" if x is None else spec.format(x)

    g0 = d["grids"][0]
    lines = [
        "# The a_B stability boundary, zoomed, and the growth test's false alarms under noise\n",
        f"Rerun: `python experiments/boundary.py` (code: `experiments/boundary.py`; every sample in `boundary.json`, "
        f"configs in `config.json`, versions and commit in `versions.json` and inside boundary.json). "
        f"{len(g0['samples'])} samples of the paper's scenario (AFSMC, RK4, dt = 1 ms, float64) per setting, a_B on "
        f"a grid of step {args.step:g} across the linearised boundary a_B* = 1 + A lam / k_max = "
        f"{p['aB_star']:.6f} (mode {p['mode']} of q11, q12, q21, q22, k = {p['k']:.4g} N/m). A sample is growing "
        f"when both estimates of its growth rate exceed {thr:g} 1/s (docs/sweep.md): the log-linear fit over the "
        "last window and the mean square of |q| there against the window before.\n",
        "## The boundary at each setting\n",
        "| run [s] | window [s] | boundary by the bound - a_B* | by the growth test - a_B* | slower than the "
        "threshold, past a_B* | stable, read as growing | misread within | wall [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g in d["grids"]:
        lines.append(
            f"| {g['t_final']:g} | {g['window']:g} | {f(g['error_by_bound'])} | {f(g['error_by_growth'])} | "
            f"{len(g['slow_growth_passed'])} | {len(g['false_alarms'])} | {g['misread_within']:.1e} | "
            f"{g['wall_s']:.1f} |"
        )
    lines += [
        "",
        '"Misread within": the largest |a_B - a_B*| of a sample whose verdict (failed or growing, against ok) '
        "differs from the sign of the linearised slow root; every sample farther from a_B* is read right. Near a_B* "
        "the critical mode is slow (its rate falls to zero there), and a decaying mode beside the quasi-static "
        "deflection makes |q| dip and recover, so the verdict there depends on the window; the bound alone places "
        "the boundary later, because a sample just past it grows for longer than the run before it reaches 1 m.\n",
        f"![growth rates against a_B, {g0['t_final']:g} s runs](boundary.png)\n",
        f"At {g0['t_final']:g} s runs with a {g0['window']:g} s window, past the boundary by "
        f"{d['far_from_boundary']:g} or more (and not yet failed), the fitted growth rate matches the linearised "
        "slow root to "
        f"{f(g0['growth_vs_linear_rel_diff_beyond_5em5'], '{:.2g}')} (largest relative difference).\n",
    ]
    nz = d["noise_floor"]
    if nz:
        lines += [
            "## False alarms on a noisy stable loop\n",
            f"{nz['n']} samples of the controller comparison's loop (`{nz['config']}`: its box, 1 kHz sampled "
            f"control, sensor noise, lag actuator with limits; the AFSMC at its default gains; {nz['t_final']:g} s "
            f"runs, {nz['window_s']:g} s window), run by `afsmc sweep`; {nz['n_ok_status']} did not fail. Every one "
            "is stable (a_B <= 1, far inside a_B*) and its deflection is a stationary response to the noise, so a "
            "rate above the threshold is a false alarm. Rates over the samples that did not fail:\n",
            "| estimate | mean [1/s] | std [1/s] | above the threshold | Wilson 95 % |",
            "|---|---|---|---|---|",
        ]
        for key, name in (
            ("fit", "log-linear fit (growth_rate_q)"),
            ("ms", "mean-square ratio (growth_rate_ms)"),
            ("both", "both (the verdict's rate: the smaller)"),
        ):
            r = nz[key]
            lo, hi = r["wilson95"]
            lines.append(
                f"| {name} | {r['mean']:+.3f} | {r['std']:.3f} | {r['above']} / {nz['n_ok_status']} | "
                f"{100 * lo:.2f}-{100 * hi:.2f} % |"
            )
        lines += [
            "",
            f"The sweep's verdict counts {nz['growing_by_verdict']} of them growing (with the amplitude floor "
            f"{d['growth_q_floor_m']:g} m).\n",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
