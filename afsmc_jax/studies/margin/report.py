"""The outputs of ``afsmc margin`` and :func:`run`, the whole pipeline writing them (into a staging directory moved
into place at the end, ``margin.json`` last):

* ``margin.json``: k_lo, k_hi, whether the nominal point already violates, the critical point (the violating values
  of least radius, confirmed at dt and dt / dt_check), the certificate of k_lo, every k searched, the budget, the
  k-box rule, the resolved config and the versions;
* ``probes.csv``: one row per k searched: its points, failures, and per specification the worst value found in the
  k-box (by the whole search: :func:`afsmc_jax.studies.margin.search.worst_within`);
* ``margin.png``: that worst value of each specification's metric against k, with its bound and the bracket (the
  performance-degradation curve, non-decreasing in k);
* ``margin.md``: the verdict in words, every number read from margin.json.
"""

from __future__ import annotations

import csv
import math
import os
import sys

import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.runtime import fileio, provenance
from afsmc_jax.studies.margin.search import find_margin, kbox_of
from afsmc_jax.studies.margin.spec import STABLE


def summary(ms, m, kb) -> dict:
    o = ms.options
    return {
        "specs": [c.text for c in ms.conditions],
        "k_lo": m.k_lo,
        "k_hi": m.k_hi,
        "tolerance": o["tolerance"],
        "k_max": o["k_max"],
        "nominal_violated": m.nominal_violated,
        "verdict": verdict(ms, m),
        "critical": m.violation,
        "certificate": m.certificate,
        "box": [
            {
                "target": d.target,
                "source": d.source,
                "log": d.log,
                "k1_low": d.lo,
                "k1_high": d.hi,
                "centre": float(np.exp(c) if d.log else c),
                "half_range": float(h),
                "lower_clip": None if not math.isfinite(lo) else float(lo),
            }
            for d, c, h, lo in zip(ms.box.dims, kb.c, kb.h, kb.lower, strict=True)
        ],
        "box_rule": "k-box: centre +- k x half-range of the k = 1 box on every dimension, in ln x for a log-scaled "
        "factor (normal laws: the worstcase.coverage quantile range); clipped at the target's physical lower bound",
        "probes": [p.__dict__ for p in m.probes],
        "budget": m.budget,
        "options": o,
        "config": ms.worst.data,
    }


def verdict(ms, m) -> str:
    specs = " and ".join(f"`{c.text}`" for c in ms.conditions)
    if m.nominal_violated:
        return f"{specs} is violated at the nominal point (k = 0): the margin is 0."
    if m.k_hi is None:
        return (
            f"No violation of {specs} found up to k_max = {m.k_lo:.6g}: the margin is at least {m.k_lo:.6g} "
            "(searched, not proved)."
        )
    if m.k_lo == 0.0:
        return f"{specs}: a violation at k = {m.k_hi:.6g}; no k > 0 was cleared, so 0 <= k* <= {m.k_hi:.6g}."
    return f"{specs}: {m.k_lo:.6g} <= k* <= {m.k_hi:.6g}."


def write_probes(path: str, ms, m) -> None:
    keys = ["k", "kind", "points", "failed", "violation_radius", "unconfirmed", "wall_s"]
    keys += [f"worst[{c.text}]" for c in ms.conditions]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for p in m.probes:
            r = p.violation["radius"] if p.violation else ""
            w.writerow([repr(p.k), p.kind, p.points, p.failed, repr(r) if r != "" else "", p.unconfirmed,
                        f"{p.wall_s:.3f}", *(repr(p.worst[c.text]) for c in ms.conditions)])  # fmt: skip


def plot(path: str, ms, m) -> None:
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    n = len(ms.conditions)
    fig, axes = plt.subplots(n, 1, figsize=(6.4, 2.8 * n), squeeze=False)
    ps = sorted((p for p in m.probes if p.kind != "certificate"), key=lambda p: p.k)
    for ax, c in zip(axes[:, 0], ms.conditions, strict=True):
        k = np.array([p.k for p in ps])
        v = np.array([p.worst[c.text] for p in ps])
        bad = np.array([p.violation is not None for p in ps])
        ax.plot(k, v, "-", color="0.6")
        ax.plot(k[~bad], v[~bad], "o", color="tab:blue", label="no violation found")
        ax.plot(k[bad], v[bad], "x", color="tab:red", label="violation found")
        if c.metric != STABLE:
            ax.axhline(c.bound, color="k", lw=0.8, ls="--", label=f"bound {c.bound:g}")
        for kk, ls in ((m.k_lo, ":"), (m.k_hi, "-.")):
            if kk is not None:
                ax.axvline(kk, color="tab:green", lw=0.8, ls=ls)
        ax.set_xlabel("k (box scale; k = 1: the configured box)")
        ax.set_ylabel("growth_rate_q [1/s]" if c.metric == STABLE else c.metric)
        ax.set_title(f"worst found in the k-box of `{c.text}` (every point run of radius <= k that did not fail)",
                     fontsize=9)  # fmt: skip
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(summ: dict) -> str:
    lines = ["# Robustness margin", "", summ["verdict"], ""]
    if summ["critical"]:
        c = summ["critical"]
        pt = ", ".join(f"{k} = {v:.6g}" for k, v in c["point"].items())
        lines += [
            f"Critical point (radius {c['radius']:.6g}): {pt}; it violates {', '.join(c['violates'])} "
            f"({c['status']}), and at dt / {summ['options']['dt_check']}: {', '.join(c['violates_fine'])} "
            f"({c['status_fine']}). Values: {c['values']}; at the finer step: {c['values_fine']}.",
            "",
        ]
    if summ["certificate"]:
        lines += ["Lower bound: " + summ["certificate"]["statement"], ""]
    b = summ["budget"]
    lines += [
        f"Budget: {b['probes']} probes, {b['forward_points']} forward runs at dt, {b['forward_points_fine']} at the "
        f"finer step, {b['gradient_points']} gradient evaluations; {b['wall_s']:.0f} s.",
        "",
        "The box: " + summ["box_rule"] + ".",
        "",
    ]
    return "\n".join(lines) + "\n"


def run(ms, out: str, progress=sys.stderr):
    """Bracket the margin and write every output into ``out`` atomically; returns (Margin, summary)."""
    out = os.path.abspath(out)
    try:
        fileio.check_out(out)
    except fileio.OutputError as exc:
        raise ConfigError("--out", str(exc)) from None
    m = find_margin(ms, progress)
    summ = summary(ms, m, kbox_of(ms))
    summ["versions"] = provenance.versions()
    with fileio.staging_dir(out) as tmp:
        write_probes(os.path.join(tmp, "probes.csv"), ms, m)
        plot(os.path.join(tmp, "margin.png"), ms, m)
        with open(os.path.join(tmp, "margin.md"), "w") as fh:
            fh.write(markdown(summ))
        fileio.write_json(os.path.join(tmp, "margin.json"), summ)
        fileio.publish_dir(tmp, out, last="margin.json", command="afsmc margin")
    return m, summ
