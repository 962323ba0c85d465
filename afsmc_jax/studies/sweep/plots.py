"""Plots of a sweep (matplotlib, Agg): metric histograms, metric against each sampled parameter, 2-D maps of a
grid with the linearised stability boundary. Written by :func:`afsmc_jax.studies.sweep.outputs.assemble_outputs`.

``cols`` is a mapping column -> array (a :class:`~afsmc_jax.studies.sweep.table.SampleTable` reads each column when
asked): the plots fetch only the columns they draw, one at a time, and the scatter plots draw at most
:data:`SCATTER_MAX` samples that did not fail and as many failures (every k-th, in index order), so a sweep of
millions plots in the memory of a few columns."""

from __future__ import annotations

import io
import os

import numpy as np

from afsmc_jax.runtime.fileio import atomic_write

# metrics plotted when the config names none (beside sweep.worst_by)
HEADLINE = (
    "rms_e_theta2",
    "max_platform_norm",
    "max_q_q11",
    "max_q_end_q11",
    "tv_u_per_s_theta2",
    "hf_frac_u_theta2",
    "t_reach_theta2",
    "rms_u_theta2",
)


SCATTER_MAX = 20_000  # points per class (ok / failed) in the scatter plots


def thin(mask: np.ndarray, most: int = SCATTER_MAX) -> np.ndarray:
    """Indices of ``mask``, every k-th of them so that at most ``most`` remain (deterministic, spread over n)."""
    idx = np.nonzero(mask)[0]
    return idx[:: -(-idx.size // most)] if idx.size > most else idx


def safe_name(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name).strip("_")


def _savefig(fig, path: str) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write(path, lambda fh: fh.write(buf.getvalue()))


def _edges(values, log: bool) -> np.ndarray:
    v = np.log(values) if log else np.asarray(values, np.float64)
    if v.size == 1:
        e = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        mid = 0.5 * (v[1:] + v[:-1])
        e = np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])
    return np.exp(e) if log else e


def plot_metrics(spec, man: dict) -> list[str]:
    chosen = spec.options["plot_metrics"] or [spec.options["worst_by"], *HEADLINE]
    return [m for m in dict.fromkeys(chosen) if m in man["metric_names"]]


def make_plots(spec, cols: dict, man: dict, summary: dict, pdir: str) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    os.makedirs(pdir, exist_ok=True)
    ok = cols["status"] == 0
    failed = ~ok
    names = plot_metrics(spec, man)

    # 1. histograms of the headline metrics over the samples that did not fail
    k = len(names)
    ncol = min(3, k)
    nrow = -(-k // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, names, strict=False):
        x = cols[m]
        x = x[ok & np.isfinite(x)]
        if x.size and np.all(x > 0) and x.max() > 10 * x.min():
            # at most 15 decades (a metric at the last bits, e.g. 1e-300, would leave the log axis no ticks)
            lo = max(float(x.min()), float(x.max()) * 1e-15)
            ax.hist(np.clip(x, lo, None), bins=np.geomspace(lo, x.max(), 40))
            ax.set_xscale("log")
        elif x.size:
            # values equal to the last bits (e.g. max |u| at a torque limit) cannot be split into 40 bins
            lo, hi = float(x.min()), float(x.max())
            pad = 1e-6 * max(abs(lo), abs(hi), 1e-300)
            ax.hist(x, bins=40) if hi - lo > pad else ax.hist(x, bins=1, range=(lo - pad, hi + pad))
        ax.set(title=m, xlabel=m, ylabel="samples")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[k:]:
        ax.axis("off")
    fig.suptitle(f"{spec.name}: metrics of the {int(ok.sum())} samples that did not fail ({int(failed.sum())} failed)")
    fig.tight_layout()
    _savefig(fig, os.path.join(pdir, "histograms.png"))
    plt.close(fig)

    # 2. the worst-by metric against each sampled (non-fixed) parameter; failures as crosses on the top edge
    by = spec.options["worst_by"]
    varied = [p for p in spec.params if p.dist != "fixed"]
    if varied:
        ncol = min(3, len(varied))
        nrow = -(-len(varied) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
        y = cols[by]
        good = ok & np.isfinite(y)
        top = np.max(y[good]) * 1.5 if good.any() else 1.0
        phys = cols["failure_kind"] == 2
        show = thin(good)
        show_phys, show_other = thin(failed & phys), thin(failed & ~phys)
        y_show, all_pos = y[show], bool(np.all(y[good] > 0))
        del y
        for ax, p in zip(axes.flat, varied, strict=False):
            x = cols[p.target]
            ax.scatter(x[show], y_show, s=4, alpha=0.5, label="ok" if show.size == good.sum() else "ok (thinned)")
            if failed.any():
                ax.scatter(
                    x[show_phys],
                    np.full(show_phys.size, top),
                    marker="x",
                    s=12,
                    color="C3",
                    label="failed (physical)",
                )
                ax.scatter(
                    x[show_other],
                    np.full(show_other.size, top),
                    marker="+",
                    s=12,
                    color="C1",
                    label="failed (numerical / unclassified)",
                )
            if good.any() and all_pos:
                ax.set_yscale("log")
            if p.dist in ("log-uniform", "log-normal") or p.args.get("log"):
                ax.set_xscale("log")
            ax.set(xlabel=p.target, ylabel=by)
            ax.grid(alpha=0.3)
        axes.flat[0].legend(fontsize=7)
        for ax in list(axes.flat)[len(varied) :]:
            ax.axis("off")
        drawn = f" ({show.size} of {int(good.sum())} drawn)" if show.size < good.sum() else ""
        fig.suptitle(f"{spec.name}: {by} against each sampled parameter{drawn}")
        fig.tight_layout()
        _savefig(fig, os.path.join(pdir, "metric_vs_params.png"))
        plt.close(fig)

    # 3. stability maps of grid pairs, with the linearised prediction's boundary
    for m in summary["maps"]:
        plot_map(m, os.path.join(pdir, f"map_{safe_name(m['x'])}__{safe_name(m['y'])}.png"), spec.name)


def plot_map(m: dict, path: str, title: str = "") -> None:
    """Physical-failure fraction per cell (colour), numerical failures (dots), predicted boundary (dashed), and
    the median metric of the cells' surviving samples."""
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    xv, yv = np.asarray(m["x_values"]), np.asarray(m["y_values"])
    F = np.asarray(m["physical_failure_fraction"], np.float64)
    N = np.asarray(m["numerical_failure_fraction"], np.float64)
    P = np.asarray(m["predicted_unstable_fraction"], np.float64)
    M = np.asarray(m["metric_median"], np.float64)
    ex, ey = _edges(xv, m["x_log"]), _edges(yv, m["y_log"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    ax = axes[0]
    pc = ax.pcolormesh(ex, ey, F.T, cmap="Reds", vmin=0, vmax=1, shading="flat")
    fig.colorbar(pc, ax=ax, label="fraction of samples failing physically")
    gx, gy = np.meshgrid(xv, yv, indexing="ij")
    sel = N > 0
    if sel.any():
        ax.scatter(gx[sel], gy[sel], s=10, color="C0", marker="o", label="numerical failure (dt/refine survives)")
    if np.nanmin(P) < 0.5 < np.nanmax(P) and len(xv) > 1 and len(yv) > 1:
        ax.contour(gx, gy, P, levels=[0.5], colors="k", linestyles="--", linewidths=1.2)
        ax.plot([], [], "k--", label="linearised boundary (net modal stiffness = 0)")
    else:
        ax.plot(
            [], [], " ", label="linearised prediction: " + ("all unstable" if np.nanmin(P) >= 0.5 else "all stable")
        )
    ax.legend(fontsize=7, loc="upper left")
    ax.set(
        xlabel=m["x"],
        ylabel=m["y"],
        title=f"{title}: failures, agreement with prediction {100 * m['agreement_cells']:.3g} % of cells",
    )
    ax2 = axes[1]
    Mm = np.ma.masked_invalid(M.T)
    pos = np.isfinite(M) & (M > 0)
    norm = None
    if pos.any() and np.nanmax(M) > 10 * np.nanmin(M[pos]):
        norm = matplotlib.colors.LogNorm(vmin=np.nanmin(M[pos]), vmax=np.nanmax(M))
    pc2 = ax2.pcolormesh(ex, ey, Mm, cmap="viridis", norm=norm, shading="flat")
    fig.colorbar(pc2, ax=ax2, label=f"median {m['metric']} (samples that did not fail)")
    ax2.set(xlabel=m["x"], ylabel=m["y"], title=f"median {m['metric']}")
    for a in axes:
        if m["x_log"]:
            a.set_xscale("log")
        if m["y_log"]:
            a.set_yscale("log")
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)
