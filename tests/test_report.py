"""afsmc report: experiment lookup, assembly order and links, bad --only."""

import os

from afsmc_jax.app import report


def test_assemble_orders_sections_and_rewrites_links(tmp_path):
    for name, body in [("zeta", "# Z\n![f](a.png)"), ("paper", "# Paper\ntext\n## sub"), ("bench", "# Bench\nx")]:
        os.makedirs(tmp_path / name)
        (tmp_path / name / "REPORT.md").write_text(body)
    text = report.assemble(str(tmp_path))
    assert text.index("## Paper") < text.index("## Bench") < text.index("## Z")
    assert "](zeta/a.png)" in text and "### sub" in text
    assert report.main(["--results", str(tmp_path), "--assemble-only"]) == 0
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
