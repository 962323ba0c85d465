"""Plots of an analysis (matplotlib, Agg), one panel per output:

* :func:`plot_indices`: Sobol' S1 and ST per factor as bars with their bootstrap intervals (Morris: mu* and
  sigma, mu* with its interval);
* :func:`plot_convergence`: ST (solid, with its interval as a band) and S1 (dashed) of each factor against the
  base size N' of the design prefix (Morris: mu* against the number of trajectories r').
"""

from __future__ import annotations

import math

import numpy as np


def short(name: str) -> str:
    """``estimate.a_B`` -> ``a_B``, ``initial.z0[1]`` -> ``z0[1]``."""
    return name.split(".", 1)[1] if "." in name else name


def _arr(x) -> np.ndarray:
    return np.asarray([np.nan if v is None else v for v in x], np.float64)


def _grid(n: int):
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    cols = min(3, max(n, 1))
    rows = math.ceil(max(n, 1) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return plt, fig, axes.ravel()


def _title(name: str, out: dict) -> str:
    if out["kind"] == "indicator":
        return f"{name} (fraction {out['fraction']:.3g}, all samples)"
    return f"{name} ({out['n_blocks_used']} blocks used)"


def plot_indices(result: dict, fh) -> None:
    """The bar chart into the binary file ``fh`` (PNG)."""
    outs = result["outputs"]
    labels = [short(f) for f in result["factors"]]
    x = np.arange(len(labels))
    sobol = result["method"] == "sobol"
    plt, fig, axes = _grid(len(outs))
    for ax, (name, out) in zip(axes, outs.items(), strict=False):
        ax.set_title(_title(name, out), fontsize=9)
        ind = out.get("indices")
        if not ind:
            ax.text(
                0.5, 0.5, out.get("note", "no indices"), ha="center", va="center", transform=ax.transAxes, fontsize=8
            )
            continue
        pairs = (
            (("S1", "S1_conf", "S1"), ("ST", "ST_conf", "ST"))
            if sobol
            else (
                ("mu_star", "mu_star_conf", "mu*"),
                ("sigma", None, "sigma"),
            )
        )
        w = 0.38
        for j, (k, kc, lab) in enumerate(pairs):
            v = _arr(ind[k])
            err = _arr(ind[kc]) if kc else None
            ax.bar(
                x + (j - 0.5) * w,
                np.nan_to_num(v),
                w,
                yerr=None if err is None else np.nan_to_num(err),
                capsize=2,
                label=lab,
                color=f"C{j}",
            )
        if sobol:
            ax.axhline(0, color="k", lw=0.6)
            ax.set_ylim(min(-0.05, ax.get_ylim()[0]), max(1.05, ax.get_ylim()[1]))
        ax.set_xticks(x, labels, rotation=45, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7)
    iv = result["interval"]
    fig.suptitle(
        f"{result['method']}: N = {result['n_base']}, {result['n_samples']} samples; bars: "
        f"{int(round(iv['conf_level'] * 100))} % bootstrap intervals ({iv['num_resamples']} resamples)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)


def plot_convergence(result: dict, fh) -> None:
    """The convergence plot into the binary file ``fh`` (PNG)."""
    outs = {k: v for k, v in result["outputs"].items() if v.get("convergence") and v["convergence"]["n_base"]}
    labels = [short(f) for f in result["factors"]]
    sobol = result["method"] == "sobol"
    plt, fig, axes = _grid(len(outs))
    for ax, (name, out) in zip(axes, outs.items(), strict=False):
        c = out["convergence"]
        n = np.asarray(c["n_base"], np.float64)
        main, conf = ("ST", "ST_conf") if sobol else ("mu_star", "mu_star_conf")
        v = np.array([_arr(r) for r in c[main]])
        e = np.array([_arr(r) for r in c[conf]])
        s1 = np.array([_arr(r) for r in c["S1"]]) if sobol else None
        for j, lab in enumerate(labels):
            col = f"C{j % 10}"
            ax.plot(n, v[:, j], "-o", ms=2.5, color=col, label=lab, lw=1.2 if j < 10 else 0.8)
            ax.fill_between(n, v[:, j] - e[:, j], v[:, j] + e[:, j], color=col, alpha=0.12, lw=0)
            if s1 is not None:
                ax.plot(n, s1[:, j], "--", color=col, lw=0.8)
        ax.set_xscale("log", base=2)
        ax.set_xlim(n.min() / 1.3, n.max() * 1.3)  # explicit: an all-nan panel (constant output) has no data limits
        ax.set_title(_title(name, out), fontsize=9)
        ax.set_xlabel("N (Saltelli rows)" if sobol else "r (trajectories)", fontsize=8)
        ax.set_ylabel("ST (solid), S1 (dashed)" if sobol else "mu*", fontsize=8)
        ax.grid(alpha=0.3)
    if outs:
        axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"{result['method']}: indices against the design size (bands: bootstrap intervals)", fontsize=10)
    fig.tight_layout()
    fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
