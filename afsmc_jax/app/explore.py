"""``afsmc explore DIR``: one offline HTML page of a study output directory, with linked views (docs/explore.md).

The page is Bokeh's standalone HTML with BokehJS inlined (``bokeh.resources.INLINE``): one file that opens from
``file://`` and loads nothing from the network. No server: linked selection is Bokeh's shared ColumnDataSource (a
selection in one scatter selects the same samples in every view drawn from it) and small CustomJS callbacks (the
histogram of the selection, the table of the selected samples).

Kinds, recognised by their files: a sweep (``manifest.json``; finished or not), a sensitivity analysis
(``sensitivity.json``), a worst case (``worstcase.json``), a tuning run (``tune.json`` + ``log.csv``), a margin
(``margin.json``), the paper run (``metrics.json`` of ``afsmc reproduce``). Anything else exits 2 naming what was
looked for; an unfinished sweep is drawn from its finished chunks, its missing chunks listed on the page.

Large sweeps: above ``CAP`` points per verdict class the page draws a seeded subsample of that class and says so;
the counts and quantiles on the page are over all samples.
"""

from __future__ import annotations

import argparse
import glob
import html
import json
import os
import sys

import numpy as np

from afsmc_jax.app.common import error
from afsmc_jax.studies.sweep.outputs import read_csv

CAP = 20_000  # points per verdict class drawn; above it a seeded subsample (counts stay over all samples)
OUT_NAME = "explore.html"
COLORS = {
    "ok": "#1f77b4",
    "failed (numerical)": "#9467bd",
    "failed (physical)": "#d62728",
    "failed (unclassified)": "#8c564b",
    "growing": "#ff7f0e",
    "unsettled": "#e377c2",
}
KINDS = {
    "sweep": "manifest.json",
    "sensitivity": "sensitivity.json",
    "worstcase": "worstcase.json",
    "tune": "tune.json",
    "margin": "margin.json",
    "paper": "metrics.json",
}


class NotAStudy(ValueError):
    pass


# the keys the kind's file must hold (a section's own summary of the same name is not a study output)
REQUIRED = {
    "sweep": ("param_names", "n"),
    "sensitivity": ("outputs", "factors"),
    "worstcase": ("worst", "box"),
    "tune": ("bounds", "tuned"),
    "margin": ("probes", "k_lo"),
    "paper": (),
}


def kind_of(d: str) -> str:
    for kind, f in KINDS.items():
        path = os.path.join(d, f)
        if not os.path.isfile(path):
            continue
        try:
            with open(path) as fh:
                data = json.load(fh)
        except (OSError, ValueError) as exc:
            raise NotAStudy(f"{path}: cannot be read as JSON ({exc})") from None
        if isinstance(data, dict) and all(k in data for k in REQUIRED[kind]):
            return kind
    looked = ", ".join(f"{f} ({k})" for k, f in KINDS.items())
    raise NotAStudy(f"{d}: not a study output directory (none of {looked} with its fields)")


def _read(d: str, name: str):
    with open(os.path.join(d, name)) as fh:
        return json.load(fh)


def _versions_near(d: str) -> dict | None:
    """The versions record of a study written without one of its own: versions.json in it or up to two levels up
    (an experiment writes one per section)."""
    for up in (d, os.path.dirname(d), os.path.dirname(os.path.dirname(d))):
        p = os.path.join(up, "versions.json")
        if os.path.isfile(p):
            return _read(up, "versions.json")
    return None


def _provenance(versions: dict | None, extra: dict | None = None) -> dict:
    v = versions or {}
    git = v.get("git") or {}
    out = {
        "commit": git.get("commit"),
        "dirty": git.get("dirty"),
        "code": git.get("code") or v.get("source"),
        "command": v.get("command"),
        "afsmc_jax": v.get("afsmc_jax"),
        "jax": v.get("jax"),
        "numpy": v.get("numpy"),
        "python": v.get("python"),
    }
    out.update(extra or {})
    return out


# --------------------------------------------------------------------------------------------------
# what a page draws, per kind (plain data: the page builder turns it into Bokeh)


def _verdicts(df, t_end, window) -> np.ndarray:
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    from afsmc_jax.core.solution import FAILURE_KINDS, column_verdicts

    status = df["status"].astype(str).to_numpy() if "status" in df else np.array(["ok"] * len(df))
    code = np.where(status == "ok", 0, 1)
    out = np.array(["ok"] * len(df), dtype=object)
    kinds = df["failure_kind"].astype(str).to_numpy() if "failure_kind" in df else np.array([""] * len(df))
    for i in np.nonzero(code != 0)[0]:
        k = kinds[i] if kinds[i] in FAILURE_KINDS.values() and kinds[i] not in ("", "nan", "None") else "unclassified"
        out[i] = f"failed ({k})"
    if "growth_rate_q" in df:
        g, u = column_verdicts(code, df, t_end or 0.0, window)
        out[g] = "growing"
        if t_end:
            out[u] = "unsettled"
    return out


def _chunk_versions(man: dict) -> dict | None:
    """An unfinished sweep has no summary: the code its chunks were made with (the manifest's record)."""
    codes = man.get("codes") or []
    if not codes:
        return None
    c = codes[-1]
    return {"git": {"commit": c.get("commit"), "dirty": c.get("dirty"), "code": c.get("source")}}


def sweep_data(d: str) -> dict:
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import warnings

    import afsmc_jax as af

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = af.load_samples(d)
    man = _read(d, "manifest.json")
    params = [p for p in man.get("param_names", []) if p in df.columns]
    base = (man.get("spec") or {}).get("base") or {}
    sim = base.get("sim", {})
    t_end, window = sim.get("t_final"), sim.get("residual_window", 1.0)
    verdict = _verdicts(df, t_end, window)
    summ = _read(d, "summary.json") if os.path.isfile(os.path.join(d, "summary.json")) else {}
    metric = summ.get("worst_by") or ("max_e_theta2" if "max_e_theta2" in df else None)
    metrics = [m for m in (metric, "rms_e_theta2", "max_q_q21", "growth_rate_q") if m and m in df.columns]
    metrics = list(dict.fromkeys(metrics))
    counts = {v: int(np.sum(verdict == v)) for v in COLORS if np.any(verdict == v)}
    absent = bool(summ) and len(df) == 0  # finished, its per-sample files not here (results/ commits summaries)
    if absent:
        counts = {"ok": summ.get("n_ok"), "failed": summ.get("n_failed"), "growing": summ.get("n_unstable_growing"),
                  "unsettled": summ.get("n_unsettled")}  # fmt: skip
    rng = np.random.default_rng(0)
    keep = []
    sub = {}
    for v in counts:
        idx = np.nonzero(verdict == v)[0]
        if len(idx) > CAP:
            idx = np.sort(rng.choice(idx, CAP, replace=False))
            sub[v] = CAP
        keep.append(idx)
    keep = np.sort(np.concatenate(keep)) if keep else np.zeros(0, int)
    ok = verdict == "ok"
    quant = {}
    for m in metrics:
        x = df[m].to_numpy(np.float64)[ok]
        x = x[np.isfinite(x)]
        if x.size:
            quant[m] = {q: float(np.quantile(x, q)) for q in (0.05, 0.5, 0.95)}
    cols = {"index": df["index"].to_numpy()[keep] if "index" in df else keep}
    for c in [*params, *metrics]:
        cols[c] = df[c].to_numpy(np.float64)[keep]
    cols["verdict"] = verdict[keep].astype(str)
    cols["color"] = np.array([COLORS[v] for v in verdict[keep]], dtype=object)
    traj = None
    tp = os.path.join(d, "trajectories.npz")
    if os.path.isfile(tp):
        with np.load(tp) as f:
            if "t" in f and "z" in f:
                t = np.asarray(f["t"], np.float64)
                traj = {"index": np.asarray(f["index"]).tolist(), "t": t.reshape(-1, t.shape[-1])[0].tolist(),
                        "z": np.asarray(f["z"], np.float64).tolist()}  # fmt: skip
    return {
        "kind": "sweep",
        "trajectories": traj,
        "title": f"sweep {man.get('name', '')}",
        "n": int(man.get("n", len(df))),
        "done": len(df),
        "missing": [] if absent else list(df.attrs.get("missing_chunks", [])),
        "absent": absent,
        "counts": counts,
        "subsampled": sub,
        "quantiles": quant,
        "params": params,
        "metrics": metrics,
        "columns": cols,
        "provenance": _provenance(
            summ.get("versions") or _chunk_versions(man),
            {"config_hash": man.get("config_hash"), "seed": summ.get("seed", (man.get("spec") or {}).get("seed"))},
        ),
    }


def sensitivity_data(d: str) -> dict:
    s = _read(d, "sensitivity.json")
    outs = {}
    for name, o in s["outputs"].items():
        ind = o.get("indices") or {}
        if not ind:
            continue
        outs[name] = {"indices": {k: [float(x) if x is not None else float("nan") for x in v] for k, v in ind.items()},
                      "convergence": o.get("convergence")}  # fmt: skip
    return {"kind": "sensitivity", "title": f"sensitivity ({s.get('method')})", "factors": s["factors"],
            "outputs": outs, "provenance": _provenance(s.get("versions") or _versions_near(d))}  # fmt: skip


def worstcase_data(d: str) -> dict:
    w = _read(d, "worstcase.json")
    names = [b["target"] for b in w["box"]] if isinstance(w.get("box"), list) else []
    hist = read_csv(os.path.join(d, "history.csv")) if os.path.isfile(os.path.join(d, "history.csv")) else {}
    return {"kind": "worstcase", "title": "worst case", "names": names, "history": hist, "worst": w["worst"],
            "provenance": _provenance(w.get("versions"))}  # fmt: skip


def tune_data(d: str) -> dict:
    t = _read(d, "tune.json")
    log = read_csv(os.path.join(d, "log.csv")) if os.path.isfile(os.path.join(d, "log.csv")) else {}
    return {"kind": "tune", "title": "tuning", "log": log, "bounds": t.get("bounds", {}),
            "provenance": _provenance(t.get("versions"))}  # fmt: skip


def margin_data(d: str) -> dict:
    m = _read(d, "margin.json")
    return {"kind": "margin", "title": "robustness margin", "m": m, "provenance": _provenance(m.get("versions"))}


def paper_data(d: str) -> dict:
    m = _read(d, "metrics.json")
    return {"kind": "paper", "title": "the paper's run", "metrics": m, "provenance": _provenance(_versions_near(d))}


LOADERS = {"sweep": sweep_data, "sensitivity": sensitivity_data, "worstcase": worstcase_data, "tune": tune_data,
           "margin": margin_data, "paper": paper_data}  # fmt: skip


# --------------------------------------------------------------------------------------------------
# the page


def _table(src, keys, height: int, name: str):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.models import DataTable, TableColumn

    cols = [TableColumn(field=k, title=k) for k in keys]
    return DataTable(source=src, columns=cols, width=900, height=height, name=name, reorderable=False)


def _prov_div(p: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.models import Div

    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in p.items())
    return Div(text=f"<b>Provenance</b><table>{rows}</table>", name="provenance", width=900)


def _sweep_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.layouts import column, row
    from bokeh.models import ColumnDataSource, CustomJS, Div
    from bokeh.plotting import figure

    cols = data["columns"]
    src = ColumnDataSource({k: list(v) for k, v in cols.items()}, name="samples")
    params, metrics = data["params"], data["metrics"]
    metric = metrics[0] if metrics else None
    tools = "box_select,lasso_select,tap,reset,pan,wheel_zoom"
    views = []
    counts = ", ".join(f"{k}: {v}" for k, v in data["counts"].items())
    note = f"<b>{data['done']} of {data['n']} samples</b> ({counts})."
    if data["absent"]:
        note = (
            f"<b>{data['n']} samples, finished</b> ({counts}, from summary.json). The per-sample files "
            "(samples.parquet, chunks/) are not in this directory (results/ keeps the summaries): rerun the sweep's "
            "command to draw the samples."
        )
    if data["missing"]:
        note += f" <b>Unfinished</b>: chunks {data['missing']} are missing."
    if data["subsampled"]:
        note += (
            f" Drawn: a seeded subsample of {CAP} per class above {CAP} ({data['subsampled']}); counts and "
            "quantiles are over all samples."
        )
    for m, q in data["quantiles"].items():
        note += f"<br>{m} over the ok samples: 5 % {q[0.05]:.4g}, median {q[0.5]:.4g}, 95 % {q[0.95]:.4g}"
    views.append(Div(text=note, name="counts", width=900))
    if len(params) >= 2:
        f = figure(title=f"{params[1]} against {params[0]}, by verdict", tools=tools, width=450, height=380,
                   name="scatter")  # fmt: skip
        f.scatter(params[0], params[1], source=src, color="color", legend_field="verdict", size=5)
        f.xaxis.axis_label, f.yaxis.axis_label = params[0], params[1]
        views.append(f)
    per = []
    if metric:
        for p in params:
            f = figure(title=f"{metric} against {p}", tools=tools, width=360, height=300, name=f"vs_{p}")
            f.scatter(p, metric, source=src, color="color", size=4)
            f.xaxis.axis_label, f.yaxis.axis_label = p, metric
            per.append(f)
        x = np.asarray(cols[metric], np.float64)
        x = x[np.isfinite(x)]
        edges = (
            np.linspace(x.min(), x.max() if x.max() > x.min() else x.min() + 1, 31) if x.size else np.linspace(0, 1, 31)
        )
        hist, _ = np.histogram(x, edges)
        hall = ColumnDataSource({"l": edges[:-1], "r": edges[1:], "c": hist}, name="hist_all")
        hsel = ColumnDataSource({"l": edges[:-1], "r": edges[1:], "c": np.zeros_like(hist)}, name="hist_selected")
        h = figure(title=f"histogram of {metric} (grey: all drawn; blue: the selection)", width=450, height=300,
                   name="histogram", tools="reset")  # fmt: skip
        h.quad(left="l", right="r", top="c", bottom=0, source=hall, color="#cccccc")
        h.quad(left="l", right="r", top="c", bottom=0, source=hsel, color="#1f77b4", alpha=0.7)
        views.append(h)
    tcols = ["index", *params, *metrics, "verdict"]
    tsrc = ColumnDataSource({c: [] for c in tcols}, name="selected_table")
    table = _table(tsrc, tcols, 240, "table")
    cb = CustomJS(args=dict(src=src, tsrc=tsrc, hsel=hsel if metric else None, metric=metric, cols=tcols), code="""
        const idx = src.selected.indices;
        const t = {};
        for (const c of cols) t[c] = idx.map(i => src.data[c][i]);
        tsrc.data = t;
        if (hsel !== null) {
            const l = hsel.data.l, r = hsel.data.r, c = new Array(l.length).fill(0);
            for (const i of idx) {
                const v = src.data[metric][i];
                for (let k = 0; k < l.length; k++) {
                    if (v >= l[k] && (v < r[k] || (k === l.length - 1 && v <= r[k]))) { c[k] += 1; break; }
                }
            }
            hsel.data = {l: l, r: r, c: c};
        }
    """)  # fmt: skip
    src.selected.js_on_change("indices", cb)
    grid = [row(*per[i : i + 3]) for i in range(0, len(per), 3)]
    tr = data.get("trajectories")
    if tr:
        figs = []
        for j, label in ((1, "theta2 [rad]"), (4, "q21 [m]")):
            f = figure(title=f"{label} of the saved samples (the worst and the chosen)", width=450, height=280,
                       name=f"trajectory_{j}")  # fmt: skip
            for k, idx in enumerate(tr["index"]):
                z = np.asarray(tr["z"][k])
                f.line(tr["t"][: len(z)], z[:, j], legend_label=f"sample {idx}")
            f.xaxis.axis_label = "t [s]"
            figs.append(f)
        grid.append(row(*figs))
    return column(*views, *grid, Div(text="<b>Selected samples</b> (box or lasso select in any view)"), table)


def _sensitivity_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.layouts import column
    from bokeh.models import ColumnDataSource, Whisker
    from bokeh.plotting import figure

    figs = []
    f_names = data["factors"]
    for name, o in data["outputs"].items():
        ind = o["indices"]
        for stat in [s for s in ("S1", "ST", "mu_star", "sigma") if s in ind]:
            v = np.asarray(ind[stat], np.float64)
            conf = np.asarray(ind.get(f"{stat}_conf", [0.0] * len(v)), np.float64)
            src = ColumnDataSource({"f": f_names, "v": v, "lo": v - conf, "hi": v + conf})
            f = figure(x_range=f_names, title=f"{name}: {stat} with its interval", width=600, height=260,
                       name=f"idx_{name}_{stat}")  # fmt: skip
            f.vbar(x="f", top="v", width=0.6, source=src)
            f.add_layout(Whisker(source=src, base="f", upper="hi", lower="lo"))
            f.xaxis.major_label_orientation = 0.8
            figs.append(f)
        conv = o.get("convergence") or {}
        if conv.get("n_base") and conv.get("ST"):
            f = figure(title=f"{name}: ST against N", width=600, height=260, x_axis_type="log", name=f"conv_{name}")
            for j, fn in enumerate(f_names):
                y = [row[j] if row is not None else float("nan") for row in conv["ST"]]
                f.line(conv["n_base"], y, legend_label=fn)
            figs.append(f)
    return column(*figs)


def _worstcase_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.layouts import column
    from bokeh.models import ColumnDataSource
    from bokeh.plotting import figure

    h = data["history"]
    figs = []
    if h:
        f = figure(title="J of every start against the iteration", width=600, height=300, name="ascent")
        starts = np.asarray(h["start"], int)
        for s in np.unique(starts):
            m = starts == s
            f.line(h["iteration"][m], h["J_true"][m] if "J_true" in h else h["J"][m])
        figs.append(f)
        names = data["names"]
        if len(names) >= 2:
            f = figure(title=f"ascent paths: {names[1]} against {names[0]}", width=450, height=380, name="paths")
            for s in np.unique(starts):
                m = starts == s
                f.line(h[names[0]][m], h[names[1]][m], alpha=0.6)
            wx = [w[names[0]] for w in data["worst"]]
            wy = [w[names[1]] for w in data["worst"]]
            f.scatter(wx, wy, size=10, color="red", marker="x", legend_label="confirmed worst points")
            figs.append(f)
    keys = list(dict.fromkeys(k for w in data["worst"] for k in w if not k.startswith("u_")))
    src = ColumnDataSource({k: [w.get(k) for w in data["worst"]] for k in keys})
    figs.append(_table(src, keys, 200, "worst_table"))
    return column(*figs)


def _tune_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.layouts import column
    from bokeh.models import ColumnDataSource
    from bokeh.plotting import figure

    log = data["log"]
    figs = []
    if log:
        f = figure(title="training and validation loss", width=600, height=300, y_axis_type="log", name="loss")
        f.line(log["iteration"], log["loss"], legend_label="training")
        if "val_loss" in log:
            f.line(log["iteration"], log["val_loss"], color="orange", legend_label="validation")
        figs.append(f)
    tuned = (data["bounds"] or {}).get("tuned") or []
    if tuned:
        names = [t["name"] for t in tuned]
        src = ColumnDataSource({"n": names, "pos": [t["position"] for t in tuned]})
        f = figure(x_range=names, y_range=(0, 1), title="tuned gains: position between their bounds (log scale)",
                   width=600, height=260, name="gains")  # fmt: skip
        f.vbar(x="n", top="pos", width=0.6, source=src)
        figs.append(f)
    return column(*figs)


def _margin_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.layouts import column
    from bokeh.models import Div
    from bokeh.plotting import figure

    m = data["m"]
    figs = [Div(text=html.escape(m.get("verdict", "")), name="verdict", width=900)]
    probes = sorted((p for p in m["probes"] if p["kind"] != "certificate"), key=lambda p: p["k"])
    for spec in m["specs"]:
        f = figure(title=f"worst found of {spec} against k", width=600, height=300, name=f"curve_{spec}")
        k = [p["k"] for p in probes]
        v = [p["worst"].get(spec) for p in probes]
        v = [float("nan") if x is None else x for x in v]
        f.line(k, v)
        f.scatter(k, v, size=6)
        figs.append(f)
    return column(*figs)


def _paper_views(data: dict):
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.models import ColumnDataSource

    m = data["metrics"]
    rows = (
        m
        if isinstance(m, list)
        else [{"name": k, **(v if isinstance(v, dict) else {"value": v})} for k, v in m.items()]
    )
    keys = list(dict.fromkeys(k for r in rows for k in r if not isinstance(r[k], (dict, list))))
    src = ColumnDataSource({k: [str(r.get(k, "")) for r in rows] for k in keys})
    return _table(src, keys, 300, "metrics_table")


VIEWS = {"sweep": _sweep_views, "sensitivity": _sensitivity_views, "worstcase": _worstcase_views,
         "tune": _tune_views, "margin": _margin_views, "paper": _paper_views}  # fmt: skip


_CDN_ROOT = "https://cdn.bokeh.org/bokeh/release/"


def _bokeh_js(js_dir: str) -> str:
    """Copy BokehJS (the files the CDN resources name) into js_dir once; returns js_dir."""
    # deferred: loaded once the arguments parse, so --help and usage errors answer without JAX
    import shutil

    import bokeh
    from bokeh.resources import CDN

    os.makedirs(js_dir, exist_ok=True)
    static = os.path.join(os.path.dirname(bokeh.__file__), "server", "static", "js")
    for url in CDN.js_files:
        name = url.rsplit("/", 1)[-1]
        src = os.path.join(static, name.replace(f"-{bokeh.__version__}", ""))
        dst = os.path.join(js_dir, name)
        if not os.path.exists(dst):
            shutil.copyfile(src, dst)
    return js_dir


def write_page(d: str, out: str | None = None, js_dir: str | None = None) -> str:
    """Write the explorer page of study directory ``d`` (default ``d/explore.html``); returns its path. Raises
    NotAStudy for a directory of no known kind. ``js_dir``: BokehJS is copied there once and the page refers to it
    (the pages of one report share it); None: inlined, the page stands alone."""
    # deferred: an optional or heavy dependency, loaded on use
    from bokeh.embed import file_html
    from bokeh.layouts import column
    from bokeh.models import Div
    from bokeh.resources import INLINE

    kind = kind_of(d)
    data = LOADERS[kind](d)
    head = Div(text=f"<h2>afsmc explore: {html.escape(data['title'])}</h2><p>{html.escape(os.path.abspath(d))}</p>")
    page = column(head, VIEWS[kind](data), _prov_div(data["provenance"]))
    out = out or os.path.join(d, OUT_NAME)
    if js_dir is None:
        text = file_html(page, INLINE, title=f"afsmc explore: {data['title']}")
    else:  # BokehJS beside the pages, shared: the CDN's addresses rewritten to the copies in js_dir
        from bokeh.resources import CDN

        text = file_html(page, CDN, title=f"afsmc explore: {data['title']}")
        rel = os.path.relpath(_bokeh_js(js_dir), os.path.dirname(os.path.abspath(out)))
        text = text.replace(_CDN_ROOT, rel.replace(os.sep, "/") + "/")
        if "https://" in "".join(line for line in text.splitlines() if "<script" in line and "src=" in line):
            raise RuntimeError("a script of the page is not local")  # pragma: no cover - bokeh changed its CDN
    tmp = out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, out)
    return out


def study_dirs(root: str) -> list[str]:
    """Every study output directory under ``root`` (itself included), outermost first, not inside another."""
    found = []
    for d in sorted(
        {os.path.dirname(p) for k, f in KINDS.items() for p in glob.glob(os.path.join(root, "**", f), recursive=True)}
    ):
        try:
            kind_of(d)
        except NotAStudy:
            continue
        if not any(d.startswith(f + os.sep) and kind_of(f) == "sweep" for f in found):
            found.append(d)
    return found


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="afsmc explore", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "dir", metavar="DIR", help="a study output directory (sweep, sensitivity, worstcase, tune, margin, paper)"
    )
    ap.add_argument("--out", metavar="FILE.html", help=f"the page (default DIR/{OUT_NAME})")
    args = ap.parse_args(argv)
    if not os.path.isdir(args.dir):
        return error(f"DIR: {args.dir} is not a directory")
    try:
        path = write_page(args.dir, args.out)
    except NotAStudy as exc:
        return error(str(exc))
    except ImportError as exc:
        return error(f"afsmc explore needs bokeh: pip install -e '.[explore]' ({exc})")
    print(f"afsmc explore: -> {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


def write_index(results: str, sections: list[str]) -> str:
    """results/index.html: every section's REPORT.md and the explorer page of each study directory in it (written
    here, BokehJS shared in results/_bokeh). Returns the index's path."""
    js = os.path.join(results, "_bokeh")
    items = []
    for name in sections:
        sec = os.path.join(results, name)
        if not os.path.isdir(sec):
            continue
        links = []
        for d in study_dirs(sec):
            page = write_page(d, js_dir=js)
            rel = os.path.relpath(page, results).replace(os.sep, "/")
            links.append(f'<li><a href="{html.escape(rel)}">{html.escape(os.path.relpath(d, results))}</a> '
                         f"({kind_of(d)})</li>")  # fmt: skip
        report = f'<a href="{name}/REPORT.md">REPORT.md</a>' if os.path.isfile(os.path.join(sec, "REPORT.md")) else ""
        items.append(
            f"<h3>{html.escape(name)}</h3><p>{report}</p><ul>{''.join(links) or '<li>no study pages</li>'}</ul>"
        )
    text = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>afsmc_jax results</title></head><body>"
        "<h1>afsmc_jax results</h1><p>Every section's report and the explorer of each study in it (offline pages; "
        "<code>afsmc report --html</code> writes them).</p>" + "".join(items) + "</body></html>\n"
    )
    path = os.path.join(results, "index.html")
    with open(path, "w") as fh:
        fh.write(text)
    return path
