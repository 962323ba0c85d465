"""What results/ holds was made by committed code, and one version of it: every section's versions record names a
commit with a clean tree, every versions record inside a section agrees with the section's, and the top-level report
was assembled without --allow-mixed. Reads the committed files only (no compute)."""

from __future__ import annotations

import glob
import json
import os

import pytest

from afsmc_jax.app import report

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")


def _git_records():
    """(path, git record) of every versions record under results/: versions.json files, the ``versions`` entry of
    summary / tune / worstcase JSON files, and bench.json's machine entry."""
    out = []
    for path in sorted(glob.glob(os.path.join(RESULTS, "**", "*.json"), recursive=True)):
        try:
            with open(path) as fh:
                data = json.load(fh)
        except (OSError, ValueError):
            continue
        if not isinstance(data, dict):
            continue
        if os.path.basename(path) == "versions.json":
            out.append((path, data.get("git")))
        elif isinstance(data.get("versions"), dict) and "git" in data["versions"]:
            out.append((path, data["versions"]["git"]))
        elif os.path.basename(path) == "bench.json":
            out.append((path, data.get("machine", {}).get("git")))
    return out


def test_no_result_comes_from_a_dirty_tree():
    recs = _git_records()
    assert len(recs) >= 11  # one per section at least
    bad = [os.path.relpath(p, RESULTS) for p, g in recs if not g or not g.get("commit") or g.get("dirty")]
    assert not bad, f"made without a commit or from uncommitted code: {bad}"
    for path in glob.glob(os.path.join(RESULTS, "bench", "shipped_before_after*.json")):
        with open(path) as fh:
            d = json.load(fh)
        assert "uncommitted" not in d["after_rev"] and "uncommitted" not in d["before_rev"], path


def test_every_section_is_one_version_of_the_code():
    codes = report.code_versions(RESULTS)
    assert len(set(codes.values())) == 1, codes
    with open(os.path.join(RESULTS, "REPORT.md")) as fh:
        head = fh.read(2000)
    assert "Made at different commits" not in head and "one version of the code" in head


@pytest.mark.parametrize("section", ["robustness", "realism", "tuning"])
def test_the_records_inside_a_section_are_the_sections(section):
    """A sweep's summary.json inside a section names the section's code (no chunk of another version)."""
    code = report.code_of(os.path.join(RESULTS, section))
    inner = [(p, g) for p, g in _git_records() if p.startswith(os.path.join(RESULTS, section) + os.sep)]
    assert inner
    for p, g in inner:
        assert code == "code " + g["code"][:12], os.path.relpath(p, RESULTS)
