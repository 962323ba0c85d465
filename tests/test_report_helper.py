"""The experiments' report helper (afsmc_jax.runtime.report): numbers, tables, and the directory beside a report."""

from __future__ import annotations

import json
import os

import pytest

from afsmc_jax.runtime.quoted import Quoted
from afsmc_jax.runtime.report import (
    checked_out,
    figure,
    num,
    pct,
    publishing,
    row,
    save_data,
    save_json,
    save_report,
    table,
)


def test_num_formats_with_its_spec_and_names_a_missing_number():
    assert num(0.0019482) == "0.001948"
    assert num(2.5e6, ".3g") == "2.5e+06"
    assert num(12.3456, ".2f") == "12.35"
    assert num(-0.00209, "+.1e") == "-2.1e-03"
    assert num(3, "g") == "3"
    assert num(None) == "n/a" and num(float("nan"), ".3g") == "n/a" and num(float("inf")) == "n/a"
    assert num(None, ".7f", "–") == "–"


def test_pct_never_rounds_to_a_whole_or_to_nothing():
    assert pct(0.125) == "12.5 %"
    assert pct(0.9997) == "99.97 %"
    assert pct(0.999999) == "99.9999 %"
    assert pct(1e-5) == "0.001 %"
    assert pct(1.0) == "100 %" and pct(0.0) == "0 %"
    assert pct(None) == "n/a" and pct(float("nan")) == "n/a"


def test_a_markdown_table_is_its_header_its_rule_and_a_line_per_row():
    assert table(["case", "value [m]"], [["AFSMC", "0.25"], [2, 1.5]]) == [
        "| case | value [m] |",
        "|---|---|",
        "| AFSMC | 0.25 |",
        "| 2 | 1.5 |",
    ]
    assert table(("a", "b", "c"), []) == ["| a | b | c |", "|---|---|---|"]
    assert row(["", "paper", ""]) == "| | paper | |"


def test_the_data_file_is_strict_json_and_the_report_reads_it_back(tmp_path):
    data = save_data(str(tmp_path), "results.json", {"x": 0.1, "bad": float("nan"), "rows": (1, 2)})
    assert data == {"x": 0.1, "bad": None, "rows": [1, 2]}
    assert json.loads((tmp_path / "results.json").read_text()) == data
    save_json(str(tmp_path / "config.json"), {"n": 3})
    assert (tmp_path / "config.json").read_text() == '{\n "n": 3\n}'


def test_publishing_moves_the_staged_outputs_into_place_report_and_quoted_numbers(tmp_path):
    out = str(tmp_path / "study")
    q = Quoted()
    with publishing(out, "python experiments/x.py") as tmp:
        assert tmp != out and not os.path.exists(out)
        save_json(os.path.join(tmp, "versions.json"), {"git": None})  # what the data files are stamped with
        save_report(tmp, f"ratio {q('ratio', 1.2345, '.3g')}\n", q)
    assert (tmp_path / "study" / "REPORT.md").read_text() == "ratio 1.23\n"
    assert json.loads((tmp_path / "study" / "quoted.json").read_text()) == {
        "quoted": {"ratio": 1.2345},
        "versions": {"git": None},
    }
    owned = json.loads((tmp_path / "study" / ".afsmc-outputs.json").read_text())
    assert owned["command"] == "python experiments/x.py" and "REPORT.md" in owned["entries"]


def test_a_failed_block_publishes_nothing(tmp_path):
    out = str(tmp_path / "study")
    with pytest.raises(RuntimeError), publishing(out, "cmd") as tmp:
        save_report(tmp, "half a report")
        raise RuntimeError("late failure")
    assert not os.path.exists(out)


def test_checked_out_refuses_a_directory_it_did_not_write(tmp_path):
    (tmp_path / "mine.txt").write_text("a user's file")
    errors = []
    checked_out(str(tmp_path), errors.append)
    assert errors and "--out" in errors[0]
    assert checked_out(str(tmp_path / "new"), errors.append) == str(tmp_path / "new") and len(errors) == 1


def test_figure_saves_on_leaving_the_block(tmp_path):
    path = str(tmp_path / "fig.png")
    with figure(path, 1, 2, figsize=(4, 2)) as (fig, axes):
        axes[0].plot([0, 1], [1, 0])
        assert len(axes) == 2
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
