"""Numbers in sentences come from the data (issue: conclusions that hold): every number of a results/ report is one
its data files hold, at the precision it is printed with (tools/report_numbers.py, which says what counts). The
tool is tested on reports written here; then every committed section is held to it."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
import report_numbers as rn  # noqa: E402

RESULTS = os.path.join(ROOT, "results")

# Numbers of the committed reports that their data do not hold, per section; a new unsupported number fails the test.
# worstcase (rerun at d3611b3): the tuned / paper ratio of the Monte-Carlo means (1.203), printed in its sentence and
# its table but written to no data file (at a1fa305 the printed value happened to be a number of the data). The
# generator now writes every ratio it prints to worstcase.json ("cross" / "ratios_tuned_over_paper"); the entry goes
# with the next rerun of that section.
KNOWN: dict[str, set[str]] = {}


def _section(tmp_path, report: str, data: dict) -> str:
    d = tmp_path / "sec"
    d.mkdir()
    (d / "REPORT.md").write_text(report)
    (d / "results.json").write_text(json.dumps(data))
    return str(d)


def test_a_number_from_the_data_passes_and_one_typed_into_the_sentence_fails(tmp_path):
    sec = _section(
        tmp_path,
        "The error is 0.00195 rad (1.95 mrad), 12.5 % of the bound, 70x gravity.\n",
        {"rms_e": 0.0019482, "share": 0.125, "gravity_ratio": 83.2},
    )
    assert [t for t, _ in rn.unsupported(sec)] == ["70"]


def test_precision_code_spans_small_integers_and_versions(tmp_path):
    sec = _section(
        tmp_path,
        "Rerun `afsmc sweep --set sweep.n=4096` with jax 0.4.30; 3 runs; value 2.0 and 2.00 against 1.96; 1.96\n"
        "![a figure](fig_2024.png) and [a link](x_99.md).\n",
        {"v": 1.96},
    )
    # 2.0 is 1.96 at its printed precision, 2.00 is not; the command, the version, the count 3 and link targets are
    # not claims
    assert [t for t, _ in rn.unsupported(sec)] == ["2.00"]


def test_unit_prefixes_and_signs(tmp_path):
    sec = _section(
        tmp_path,
        "7.61 mrad, 2.84 ms, 42.2 GFLOP/s, 3.5e+04, -0.00209 and 0.00209.\n",
        {"a": 0.0076099, "b": 0.002841, "c": 4.22e10, "d": 35012.0, "e": -0.0020899},
    )
    assert rn.unsupported(sec) == []


def test_the_fast_reading_of_a_csv_finds_the_numbers_of_the_cell_by_cell_reading(tmp_path):
    # quoted thousands, a Unicode minus, booleans, empty cells, text, numbers in the header, exponents, integers
    good = tmp_path / "good.csv"
    good.write_text(
        'name,0.25,ok,x,n\na,"1,234.5",True,\u22120.125,3\nb,,False,1e-07,12345678901234567\nc,2.5,True,nan,7\n'
    )
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("a,b\n1.5,2.5,3.5\n4.5\n")
    for path in (good, ragged):
        fast, slow = np.asarray(rn._csv_numbers(str(path))), np.asarray(rn._csv_numbers_slow(str(path)))
        assert np.array_equal(np.unique(fast[np.isfinite(fast)]), np.unique(slow[np.isfinite(slow)])), path.name
    assert {0.25, 1234.5, -0.125, 1e-07, 3.0, 7.0, 2.5} <= set(rn._csv_numbers(str(good)))


@pytest.mark.parametrize("section", rn.sections(RESULTS))
def test_every_number_of_a_committed_report_is_in_its_data(section):
    found = {t for t, _ in rn.unsupported(os.path.join(RESULTS, section))}
    new = found - KNOWN.get(section, set())
    assert not new, f"{section}: numbers the data do not hold (python tools/report_numbers.py --show): {sorted(new)}"
