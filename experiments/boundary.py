"""The a_B stability boundary, zoomed: the |q| bound and the growth test against the linearised prediction.

``python experiments/boundary.py [--out results/boundary] [--half-width 1.5e-4] [--step 5e-6] [--t-final 5]``

About the slow reference, deflection mode j of the paper's closed loop obeys
M_j q'' + (a_D lam M_j + A) q' + (k_j - a_B k_j + A lam) q = 0 (the controller cancels a_B times its model's
elastic force; the plant and the model have the same k_j here), so it turns unstable at a_B* = 1 + A lam / k_max,
with the growth rate sigma(a_B) = -(k_j (1 - a_B) + A lam) / (a_D lam M_j + A) just past it (the slow root). One
batch of the paper's scenario on a fine grid of a_B across a_B* (AFSMC, RK4, dt = 1 ms, float64) records, per sample,
the status (failed once |q| > 1 m) and the fitted growth rate of |q| over the last --window seconds
(core/metrics.py). The boundary is the midpoint between the largest a_B that is stable and the smallest that is
not, by each test. Writes REPORT.md, boundary.json (every sample), boundary.png, config.json, versions.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/boundary")
    ap.add_argument("--half-width", type=float, default=1.5e-4, help="grid half-width in a_B around a_B*")
    ap.add_argument("--step", type=float, default=5e-6, help="grid step in a_B")
    ap.add_argument("--t-final", type=float, default=8.0)
    ap.add_argument("--window", type=float, default=3.0, help="sim.residual_window: the growth fit's window [s]")
    args = ap.parse_args(argv)
    if not (args.half_width > 0 and 0 < args.step <= args.half_width and 0 < args.window < args.t_final):
        ap.error("need --half-width > 0, 0 < --step <= --half-width and 0 < --window < --t-final (s)")
    import jax
    import jax.numpy as jnp

    import afsmc_jax as af
    from afsmc_jax.core.metrics import metric_arrays
    from afsmc_jax.core.solution import GROWTH_THRESHOLD, is_growing
    from afsmc_jax.runtime.fileio import OutputError, check_out, publish_dir, staging_dir
    from afsmc_jax.runtime.provenance import versions

    out = os.path.abspath(args.out)
    try:
        check_out(out)
    except OutputError as exc:
        ap.error(str(exc))
    cfg = af.load_config(None, [f"sim.t_final={args.t_final}", f"sim.residual_window={args.window}"])
    setup, sc = af.build_run(cfg)
    setup = dataclasses.replace(setup, save_every=0)
    p = predicted(sc)
    n = int(round(args.half_width / args.step))
    aB = p["aB_star"] + args.step * np.arange(-n, n + 1)
    B = aB.size
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), sc)
    batch = batch._replace(estimate=dataclasses.replace(batch.estimate, a_B=jnp.asarray(aB)))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(af.simulate_batch(setup, batch))
    wall = time.perf_counter() - t0
    status = np.asarray(sol.status)
    arrs = metric_arrays(sol.metrics, setup.dt)
    growth = arrs["growth_rate_q"]
    failed = status != af.STATUS_OK
    growing = is_growing(status, growth, arrs["max_q_end"])
    by_bound, by_growth = boundary(aB, failed), boundary(aB, failed | growing)
    lin = sigma_lin(p, aB)
    past = (aB > p["aB_star"]) & ~failed & np.isfinite(growth)
    far = past & (aB - p["aB_star"] >= 5e-5)
    flagged = failed | growing
    data = dict(
        prediction=p,
        # classifications against the sign of the linearised slow root
        slow_growth_passed=[float(x) for x in (aB[(lin > 0) & ~flagged] - p["aB_star"])],
        false_alarms=[float(x) for x in (aB[(lin <= 0) & flagged] - p["aB_star"])],
        growth_threshold_per_s=GROWTH_THRESHOLD,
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
                sigma_linear=float(sl),
                growing=bool(gr),
            )
            for a, s, g, sl, gr in zip(aB, status, growth, lin, growing, strict=True)
        ],
        wall_s=wall,
    )
    with staging_dir(out) as tmp:
        _plot(os.path.join(tmp, "boundary.png"), aB, growth, lin, failed, growing, p, by_bound, by_growth)
        with open(os.path.join(tmp, "boundary.json"), "w") as fh:
            json.dump(data, fh, indent=1)
        with open(os.path.join(tmp, "config.json"), "w") as fh:
            json.dump(cfg, fh, indent=1)
        with open(os.path.join(tmp, "versions.json"), "w") as fh:
            json.dump(versions(), fh, indent=1)
        with open(os.path.join(tmp, "REPORT.md"), "w") as fh:
            fh.write(_report(data, args, B))
        publish_dir(
            tmp, out, last="REPORT.md", command="python experiments/boundary.py " + " ".join(argv or sys.argv[1:])
        )
    print(f"boundary: bound {data['error_by_bound']}, growth {data['error_by_growth']} from a_B* -> {args.out}")
    return 0


def _plot(path, aB, growth, lin, failed, growing, p, by_bound, by_growth):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from afsmc_jax.core.solution import GROWTH_THRESHOLD

    d = (aB - p["aB_star"]) * 1e4
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ok = ~failed
    ax.plot(d[ok], growth[ok], "o", ms=3, label="fitted growth rate of |q|, last residual_window")
    ax.plot(d, lin, "k-", lw=0.8, label="linearised slow root sigma(a_B)")
    ax.plot(d[failed], np.zeros(failed.sum()), "rx", ms=4, label="failed: |q| > 1 m")
    ax.axhline(GROWTH_THRESHOLD, color="C1", ls=":", label=f"growth threshold {GROWTH_THRESHOLD:g} 1/s")
    ax.axvline(0, color="k", ls="--", lw=0.8, label="predicted boundary a_B*")
    for b, c, name in ((by_bound, "r", "bound"), (by_growth, "C1", "growth test")):
        if b["mid"] is not None:
            ax.axvline((b["mid"] - p["aB_star"]) * 1e4, color=c, lw=0.8, label=f"boundary by {name}")
    ax.set(xlabel="a_B - a_B*  [1e-4]", ylabel="growth rate [1/s]", title=f"a_B* = {p['aB_star']:.6f}")
    ax.set_ylim(-1.2, 2.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _report(d: dict, args, B: int) -> str:
    p, bb, bg = d["prediction"], d["boundary_by_bound"], d["boundary_by_growth"]

    def f(x, spec="{:+.2e}"):
        return "n/a" if x is None else spec.format(x)

    return (
        "# The a_B stability boundary, zoomed\n\n"
        f"Rerun: `python experiments/boundary.py` (code: `experiments/boundary.py`; every sample in `boundary.json`, "
        f"config in `config.json`, versions and commit in `versions.json`). {B} samples of the paper's scenario "
        f"(AFSMC, RK4, dt = 1 ms, float64, {args.t_final:g} s), a_B on a grid of step {args.step:g} across the "
        f"linearised boundary a_B* = 1 + A lam / k_max = {p['aB_star']:.6f} (mode {p['mode']} of q11, q12, q21, "
        f"q22, k = {p['k']:.4g} N/m). Wall time {d['wall_s']:.1f} s.\n\n"
        "| test | largest a_B stable | smallest a_B not | boundary - a_B* |\n|---|---|---|---|\n"
        f"| \\|q\\| > 1 m (failed) | {f(bb['held_max'], '{:.6f}')} | {f(bb['unstable_min'], '{:.6f}')} | "
        f"{f(d['error_by_bound'])} |\n"
        f"| failed, or \\|q\\| growing faster than {d['growth_threshold_per_s']:g} 1/s "
        f"over the last {args.window:g} s | "
        f"{f(bg['held_max'], '{:.6f}')} | {f(bg['unstable_min'], '{:.6f}')} | {f(d['error_by_growth'])} |\n\n"
        "![growth rate against a_B](boundary.png)\n\n"
        "Past the boundary by 5e-5 or more (and not yet failed), the fitted growth rate matches the linearised slow "
        f"root to {f(d['growth_vs_linear_rel_diff_beyond_5em5'], '{:.2g}')} (largest relative difference). "
        f"Against the sign of the linearised root: {len(d['slow_growth_passed'])} samples just past a_B* grow more "
        f"slowly than the threshold ({d['growth_threshold_per_s']:g} 1/s) and count as stable, at a_B - a_B* = "
        f"{', '.join(f'{x:+.1e}' for x in d['slow_growth_passed']) or 'none'}; {len(d['false_alarms'])} stable "
        f"samples read as growing, at {', '.join(f'{x:+.1e}' for x in d['false_alarms']) or 'none'}. Close to a_B* "
        "the critical mode is slow, and a decaying mode beside the quasi-static deflection makes |q| dip and recover, "
        "which a short fit reads as growth or decay: the fit window must span a few time constants (with a 1 s "
        "window on 5 s runs the growth test misreads samples within about 4e-5 of a_B*; `--window 1 --t-final 5` "
        "shows it). The bound alone places the boundary later, because a sample just past it grows for longer than "
        "the run before it reaches 1 m.\n"
    )


if __name__ == "__main__":
    sys.exit(main())
