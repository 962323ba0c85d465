"""The committed reports say what their data files say: numbers in results/*/REPORT.md are read from the data
file beside them (a sample of them, or the whole report regenerated from the data where the script allows)."""

from __future__ import annotations

import importlib.util
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "results")


def _read(*parts):
    with open(os.path.join(RESULTS, *parts)) as fh:
        return fh.read()


def _experiment(name):
    spec = importlib.util.spec_from_file_location(f"exp_{name}", os.path.join(ROOT, "experiments", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _need(*parts):
    if not os.path.exists(os.path.join(RESULTS, *parts)):
        pytest.skip(f"results/{'/'.join(parts)} is not committed")


def test_ablations_report_is_its_data_file_rendered():
    _need("ablations", "results.json")
    data = json.loads(_read("ablations", "results.json"))
    assert _experiment("ablations").write_report(data) == _read("ablations", "REPORT.md")


PAPER_ROWS = {"afsmc": "AFSMC", "smc": "SMC (sign)", "smc_sat": "SMC (boundary layer)", "fsmc": "fixed fuzzy SMC"}


@pytest.mark.parametrize("kind", sorted(PAPER_ROWS))
def test_paper_table_rows_hold_the_metrics_file_values(kind):
    _need("paper", "metrics.json")
    met = json.loads(_read("paper", "metrics.json"))[kind]
    rows = [ln for ln in _read("paper", "REPORT.md").splitlines() if ln.startswith(f"| {PAPER_ROWS[kind]} |")]
    assert rows, f"no table row for {PAPER_ROWS[kind]}"
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    for value in (
        met["rms_e"]["theta2"],
        met["max_e"]["theta2"],
        met["rms_platform_x"],
        met["rms_platform_y"],
        met["rms_platform_norm"],
        met["max_platform_norm"],
        met["tv_u_per_s"]["theta2"],
        met["hf_frac_u"]["theta2"],
    ):
        assert f"{value:.3g}" in cells, (kind, value, cells)


def test_boundary_report_quotes_its_data_file():
    _need("boundary", "boundary.json")
    d = json.loads(_read("boundary", "boundary.json"))
    text = _read("boundary", "REPORT.md")
    assert f"{d['prediction']['aB_star']:.6f}" in text
    # one grid per (run, window) setting (boundary.json before the settings: one grid at the top level)
    for g in d.get("grids", [d]):
        for key in ("error_by_bound", "error_by_growth"):
            assert f"{g[key]:+.2e}" in text, key
        if "grids" not in d:
            for b in ("boundary_by_bound", "boundary_by_growth"):
                assert f"{g[b]['held_max']:.6f}" in text and f"{g[b]['unstable_min']:.6f}" in text, b
        else:
            assert f"{g['misread_within']:.1e}" in text
    nz = d.get("noise_floor")
    if nz:
        for key in ("fit", "ms", "both"):
            assert f"{nz[key]['std']:.3f} | {nz[key]['above']} / {nz['n_ok_status']}" in text, key


def test_the_controller_comparison_names_no_winner_in_a_tie():
    """Every controller at the actuator's limit (peak u = u_max) is a tie, not a win of the first one; a real minimum
    is named with the AFSMC's value beside it."""
    ctl = _experiment("controllers")
    row = {m: 1.0 for m, _ in ctl.COLS}
    rows = {"afsmc": {**row, "peak_u": 3e5}, "ntsm": {**row, "peak_u": 3e5, "ise": 0.5}, "pd": {**row, "peak_u": 3e5}}
    lines = ctl._wins(rows, {})
    peak = next(label for m, label in ctl.COLS if m == "peak_u")
    assert f"- {peak}: a tie at 3e+05 between afsmc, ntsm, pd" in lines
    assert any(line.startswith("- lowest median ISE [rad^2 s]: **ntsm** (0.5; the AFSMC 1)") for line in lines)


def test_the_robustness_report_states_the_settled_fraction_from_the_summaries():
    """The sentence after each scenario's table: per controller, n_settled of of_ok with the Wilson interval, read
    from the sweeps' steady_window; none where a sweep has no ok sample or predates the measurement."""
    from types import SimpleNamespace

    from afsmc_jax.studies.robustness import report as rob

    sw = {
        "drift": 0.1,
        "e_floor_rad": 1e-6,
        "n_settled": 90,
        "of_ok": 100,
        "settled_fraction_wilson95": [0.8256, 0.9448],
    }
    results = {("s", k): {"res": SimpleNamespace(summary={"steady_window": sw})} for k in rob.KINDS}
    line = rob.settled_line(results, "s", 5.0, 8.0)
    assert line.startswith("Settled over 5-8 s") and "within 10 % between the window's halves" in line
    assert line.count("90 of 100 [") == len(rob.KINDS) and "82.6" in line and "94.5" in line
    results[("s", rob.KINDS[0])]["res"].summary = {}
    assert rob.settled_line(results, "s", 5.0, 8.0) is None


def test_the_robustness_settling_sentence_judges_the_window_by_the_settle_tests_drift():
    """e_theta2 at the window's start and end against its value SETTLING_AFTER s later: within SETTLE_DRIFT (0.1)
    for every case reads 'settled offset'; one case 15 % off names that case as still settling."""
    from afsmc_jax.studies.robustness import report as rob

    settled = {"nominal": (-2.08e-3, -2.09e-3, -2.05e-3), "a_D = 1.2": (-2.0e-3, -2.1e-3, -2.0e-3)}
    assert "within 10 % of the later value" in rob._settling_verdict(settled)
    drifting = {**settled, "m = 300 kg": (-1.7e-3, -2.0e-3, -2.0e-3)}
    words = rob._settling_verdict(drifting)
    assert words.startswith("For m = 300 kg the window's error is 15 % off") and "still settling" in words


def test_the_realism_finer_step_sentences_name_the_rows_that_change_status():
    """A row ok at 1 ms that fails at dt / 4 is named with its time of failure; none changed reads so; a sweep's
    rerun of its first samples gives the counts and the Wilson interval of those lost."""
    from afsmc_jax.studies.realism import report as real

    rows = {
        "paper": {"status": "ok", "fine": {"status": "ok", "t_fail": None}},
        "delayed": {"status": "ok", "fine": {"status": "bound exceeded", "t_fail": 0.0777}},
    }
    words = real.fine_words(rows)
    assert words.startswith("Changed status at dt / 4: delayed (ok at 1 ms, bound exceeded at t = 0.0777 s")
    assert "paper" not in words
    assert real.fine_words({"paper": rows["paper"]}).startswith("Every row has the same status at dt / 4")
    fine = {"n": 256, "dt": 2.5e-4, "ok_at_dt": 200, "ok_at_dt_failed_fine": 50, "failed_at_dt_ok_fine": 3,
            "lost_fraction_wilson95": [0.195, 0.313]}  # fmt: skip
    s = real.sweep_fine_words({"joints": {"fine": fine}, "_common": {"ok_both": 1}})
    assert "joints: of its first 256 samples, 50 of the 200 ok at dt = 1 ms fail at dt = 0.25 ms (19.5-31.3 %" in s
    assert "3 failed at 1 ms hold there" in s
