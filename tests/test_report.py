"""afsmc report: experiment lookup, assembly order and links, bad --only."""

import os

import pytest

from afsmc_jax.app import report


def test_assemble_orders_sections_and_rewrites_links(tmp_path):
    for name, body in [("zeta", "# Z\n![f](a.png)"), ("paper", "# Paper\ntext\n## sub"), ("bench", "# Bench\nx")]:
        os.makedirs(tmp_path / name)
        (tmp_path / name / "REPORT.md").write_text(body)
    # these sections record no commit: assembled only when told to
    text = report.assemble(str(tmp_path), allow_mixed=True)
    assert text.index("## Paper") < text.index("## Bench") < text.index("## Z")
    assert "](zeta/a.png)" in text and "### sub" in text
    assert report.main(["--results", str(tmp_path), "--assemble-only", "--allow-mixed"]) == 0
    assert (tmp_path / "REPORT.md").read_text() == text


def test_unknown_experiment_is_rejected_before_running(tmp_path, capsys):
    assert report.main(["--results", str(tmp_path), "--only", "paper,nope"]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "REPORT.md").exists()


def test_every_experiment_script_exists_with_a_main():
    for name in report.EXPERIMENTS:
        path = os.path.join(report.ROOT, "experiments", f"{name}.py")
        assert os.path.isfile(path), path
        assert "def main(" in open(path).read() or "import main" in open(path).read()


def _section(root, name, commit, dirty=False, code=None):
    import json

    os.makedirs(root / name)
    (root / name / "REPORT.md").write_text(f"# {name}\ntext")
    git = {"commit": commit, "dirty": dirty, **({"code": code} if code else {})}
    (root / name / "versions.json").write_text(json.dumps({"git": git}))


def test_sections_made_at_different_commits_are_not_assembled_unless_told(tmp_path, capsys):
    _section(tmp_path, "paper", "a" * 40)
    _section(tmp_path, "bench", "a" * 40)
    text = report.assemble(str(tmp_path))
    assert f"`{'a' * 12}`" in text
    _section(tmp_path, "zeta", "b" * 40, dirty=True)
    assert report.main(["--results", str(tmp_path), "--assemble-only"]) == 2
    err = capsys.readouterr().err
    assert "different commits" in err and "zeta: bbbbbbbbbbbb+dirty" in err
    assert not (tmp_path / "REPORT.md").exists()
    assert report.main(["--results", str(tmp_path), "--assemble-only", "--allow-mixed"]) == 0
    assert "Made at different commits" in (tmp_path / "REPORT.md").read_text()


def test_a_run_that_could_not_be_assembled_is_refused_before_running(tmp_path, capsys):
    _section(tmp_path, "bench", "c" * 40)  # a section this run does not redo, made at another commit
    assert report.main(["--results", str(tmp_path), "--only", "paper"]) == 2
    assert "bench: cccccccccccc" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["bench"]  # nothing ran, nothing written


def test_commits_that_differ_in_results_only_are_one_code_version(tmp_path, capsys):
    # committing a result makes a new commit but not new code: sections with the same code hash are assembled
    _section(tmp_path, "paper", "a" * 40, code="c" * 64)
    _section(tmp_path, "tuning", "b" * 40, code="c" * 64)
    text = report.assemble(str(tmp_path))
    assert "one version of the code" in text and f"code {'c' * 12}" in text
    # another code version, or uncommitted changes, is mixed
    _section(tmp_path, "realism", "b" * 40, code="d" * 64)
    assert report.main(["--results", str(tmp_path), "--assemble-only"]) == 2
    capsys.readouterr()
    os.rename(tmp_path / "realism", tmp_path / "old")
    import shutil

    shutil.rmtree(tmp_path / "old")
    _section(tmp_path, "realism", "b" * 40, dirty=True, code="c" * 64)
    assert report.main(["--results", str(tmp_path), "--assemble-only"]) == 2


def test_git_state_records_the_code_trees():
    from afsmc_jax.runtime.provenance import git_state

    g = git_state()
    if g["commit"] is None:
        pytest.skip("not a git checkout")
    assert len(g["code"]) == 64 and isinstance(g["dirty"], bool)


def test_the_bench_section_is_judged_by_the_code_version_in_bench_json(tmp_path):
    import json

    _section(tmp_path, "paper", "a" * 40, code="c" * 64)
    os.makedirs(tmp_path / "bench")
    (tmp_path / "bench" / "REPORT.md").write_text("# bench\nx")
    (tmp_path / "bench" / "bench.json").write_text(
        json.dumps({"machine": {"git": {"commit": "b" * 40, "dirty": False, "code": "c" * 64}}})
    )
    assert report.code_of(str(tmp_path / "bench")) == f"code {'c' * 12}"
    assert "one version of the code" in report.assemble(str(tmp_path))
