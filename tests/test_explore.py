"""``afsmc explore``: one offline page per study directory, opened in a real browser (Chromium from the system's
packages, driven by Playwright) with the network blocked: no console errors, every view rendered, a selection in one
view changes what another shows, and the provenance panel holds the study's commit. Pages of the committed results
(tuning, worst case, sensitivity, the paper run, a margin) and of small studies made here (a sweep, an unfinished
sweep). Without a browser the browser tests skip, naming the install step; CI installs one (.ci/run)."""

from __future__ import annotations

import json
import os
import re
import shutil

import pytest

from afsmc_jax.app import explore

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "results")
CHROMIUM = next(
    (p for p in ("/usr/lib/chromium/chromium", shutil.which("chromium") or "") if p and os.path.isfile(p)), None
)
COMMITTED = {
    "tune": os.path.join(RESULTS, "tuning", "run"),
    "worstcase": os.path.join(RESULTS, "worstcase", "afsmc_paper"),
    "sensitivity": os.path.join(RESULTS, "sensitivity", "afsmc"),
    "paper": os.path.join(RESULTS, "paper"),
    "margin": os.path.join(RESULTS, "margin", "afsmc", "defaults", "performance"),
}
with open(os.path.join(COMMITTED["margin"], "margin.json")) as _fh:
    MARGIN_SPECS = json.load(_fh)["specs"]
SWEEP = """
[sim]
t_final = 0.2
x64 = false
[sweep]
name = "explore"
n = 24
chunk_size = 8
save_trajectories = { worst = 2 }
[sample."estimate.a_B"]
dist = "uniform"
low = 0.5
high = 1.3
[sample."estimate.a_D"]
dist = "uniform"
low = 0.7
high = 1.1
"""


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    from afsmc_jax.studies import sampling, sweep

    root = tmp_path_factory.mktemp("studies")
    cfg = root / "sweep.toml"
    cfg.write_text(SWEEP)
    sweep.run_sweep(sampling.load_sweep(str(cfg)), str(root / "sweep"), progress=None)
    part = root / "unfinished"
    shutil.copytree(root / "sweep", part)
    for f in ("samples.parquet", "samples.csv", "summary.json"):
        (part / f).unlink()
    chunks = sorted((part / "chunks").iterdir())
    chunks[1].unlink()  # chunk 1 of 3 never finished
    dirs = {"sweep": str(root / "sweep"), "unfinished": str(part), **COMMITTED}
    pages = {k: explore.write_page(d, str(root / f"{k}.html")) for k, d in dirs.items()}
    return dirs, pages


def _commit(d: str) -> str:
    with open(
        os.path.join(d, "manifest.json") if os.path.isfile(os.path.join(d, "manifest.json")) else os.devnull
    ) as fh:
        man = json.loads(fh.read() or "{}")
    for name in ("summary.json", "margin.json", "tune.json", "worstcase.json", "sensitivity.json", "versions.json"):
        p = os.path.join(d, name)
        if os.path.isfile(p):
            with open(p) as fh:
                v = json.load(fh)
            v = v.get("versions", v)
            if isinstance(v, dict) and (v.get("git") or {}).get("commit"):
                return v["git"]["commit"]
    if man.get("codes"):
        return man["codes"][-1]["commit"]
    for up in (os.path.dirname(d), os.path.dirname(os.path.dirname(d))):
        p = os.path.join(up, "versions.json")
        if os.path.isfile(p):
            with open(p) as fh:
                return json.load(fh)["git"]["commit"]
    raise AssertionError(f"no commit recorded in {d}")


def test_every_kind_is_recognised_and_a_non_study_is_refused(studies, tmp_path, capsys):
    dirs, pages = studies
    assert {k: explore.kind_of(d) for k, d in dirs.items()} == {
        "sweep": "sweep", "unfinished": "sweep", "margin": "margin", "tune": "tune", "worstcase": "worstcase",
        "sensitivity": "sensitivity", "paper": "paper"}  # fmt: skip
    for p in pages.values():
        with open(p) as fh:
            text = fh.read()
        assert "<script" in text and not re.search(r"<script[^>]*src=", text)  # BokehJS inlined, nothing fetched
    assert explore.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a study output directory" in err and "Traceback" not in err
    assert explore.main([str(tmp_path / "nope")]) == 2
    assert not os.listdir(tmp_path)


def test_an_unfinished_sweep_lists_its_missing_chunks(studies):
    dirs, _ = studies
    data = explore.sweep_data(dirs["unfinished"])
    assert data["missing"] == [1] and data["done"] == 16 and data["n"] == 24
    full = explore.sweep_data(dirs["sweep"])
    assert full["missing"] == [] and full["done"] == 24 and sum(full["counts"].values()) == 24


def test_report_html_writes_an_index_and_a_page_per_study(studies, tmp_path):
    dirs, _ = studies
    res = tmp_path / "results"
    shutil.copytree(dirs["sweep"], res / "robustness" / "one")
    (res / "robustness" / "REPORT.md").write_text("# robustness\n")
    shutil.copytree(dirs["margin"], res / "margin" / "m")
    (res / "margin" / "REPORT.md").write_text("# margin\n")
    index = explore.write_index(str(res), ["robustness", "margin"])
    with open(index) as fh:
        text = fh.read()
    assert 'href="robustness/one/explore.html"' in text and 'href="margin/m/explore.html"' in text
    assert 'href="robustness/REPORT.md"' in text
    with open(res / "robustness" / "one" / "explore.html") as fh:
        page = fh.read()
    assert "../../_bokeh/bokeh-" in page and "https://cdn" not in page  # BokehJS shared beside the pages
    assert os.path.isfile(res / "_bokeh" / os.path.basename(page.split("../../_bokeh/")[1].split('"')[0]))


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("no Chromium: apt-get update && apt-get install -y chromium (.ci/run does)")
    sync = pytest.importorskip("playwright.sync_api", reason="pip install -e '.[test]' installs playwright")
    with sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        ctx = b.new_context(offline=True)
        ctx.route("**/*", lambda r: r.continue_() if r.request.url.startswith("file:") else r.abort())
        yield ctx
        b.close()


def _open(ctx, path):
    page = ctx.new_page()
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto("file://" + path)
    page.wait_for_function("window.Bokeh && Bokeh.documents.length > 0 && Object.keys(Bokeh.index).length > 0")
    return page, errors


VIEWS_JS = """() => { let n = 0; const walk = v => { n += 1; for (const c of (v.child_views || [])) walk(c); };
    Object.values(Bokeh.index).forEach(walk); return n; }"""
EXPECT = {  # named models each page must hold
    "sweep": ["scatter", "histogram", "table", "vs_estimate.a_B", "vs_estimate.a_D", "counts", "trajectory_1"],
    "unfinished": ["scatter", "histogram", "table", "counts"],
    "margin": ["verdict"] + [f"curve_{spec}" for spec in MARGIN_SPECS],
    "tune": ["loss", "gains"],
    "worstcase": ["ascent", "paths", "worst_table"],
    "sensitivity": ["idx_max_e_theta2_S1", "idx_max_e_theta2_ST", "conv_max_e_theta2"],
    "paper": ["metrics_table"],
}


@pytest.mark.parametrize("kind", list(EXPECT))
def test_each_page_renders_offline_without_errors_and_names_its_commit(studies, browser, kind):
    dirs, pages = studies
    page, errors = _open(browser, pages[kind])
    names = set(page.evaluate("() => [...Bokeh.documents[0].all_models].map(m => m.name).filter(x => x)"))
    assert set(EXPECT[kind]) <= names, (kind, sorted(names))
    assert page.evaluate(VIEWS_JS) >= len(EXPECT[kind]) + 2  # the page's layout, its views, the panels
    prov = page.evaluate("() => Bokeh.documents[0].get_model_by_name('provenance').text")
    assert _commit(dirs[kind]) in prov
    if kind == "unfinished":
        text = page.evaluate("() => Bokeh.documents[0].get_model_by_name('counts').text")
        assert "Unfinished" in text and "[1]" in text
    page.close()
    assert not errors, errors


def test_a_selection_in_one_view_shows_in_the_table_and_the_histogram(studies, browser):
    _, pages = studies
    page, errors = _open(browser, pages["sweep"])
    page.evaluate("() => { Bokeh.documents[0].get_model_by_name('samples').selected.indices = [0, 3, 5]; }")
    page.wait_for_function("Bokeh.documents[0].get_model_by_name('selected_table').data.index.length === 3")
    got = page.evaluate("""() => { const d = Bokeh.documents[0];
        return [d.get_model_by_name('selected_table').data.index, d.get_model_by_name('samples').data.index,
                d.get_model_by_name('hist_selected').data.c.reduce((a, b) => a + b, 0)]; }""")
    table, src, in_hist = got
    assert table == [src[0], src[3], src[5]]
    assert in_hist <= 3 and in_hist >= 1  # the selection's finite metric values, binned
    page.close()
    assert not errors, errors
