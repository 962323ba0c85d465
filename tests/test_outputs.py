"""Every command writes only under its --out and deletes only what it wrote there: sentinel files beside the output
directory and inside it survive every run; a non-empty --out that afsmc did not write is refused (exit 2) before any
compute; the top-level results/REPORT.md is written only beside a command's default output."""

import os

import pytest
from helpers import SWEEP  # the one-chunk sweep of 2 samples

from afsmc_jax.app import cli
from afsmc_jax.app import sweep as sweep_cli
from afsmc_jax.app import tune as tune_cli
from afsmc_jax.runtime.fileio import OWNED

SHORT = ["--set", "sim.t_final=0.01"]


@pytest.fixture
def place(tmp_path):
    """A folder with sentinels, among them a REPORT.md where a careless command would assemble its report."""
    for name in ("REPORT.md", "notes.txt"):
        (tmp_path / name).write_text(f"user's {name}")
    return tmp_path


def _sentinels_intact(place):
    for name in ("REPORT.md", "notes.txt"):
        assert (place / name).read_text() == f"user's {name}", name


def _foreign(place):
    d = place / "theirs"
    d.mkdir()
    (d / "data.csv").write_text("keep")
    return d


def _untouched(d):
    assert sorted(os.listdir(d)) == ["data.csv"] and (d / "data.csv").read_text() == "keep"


def test_simulate_keeps_sentinels_and_refuses_a_foreign_directory(place, capsys):
    out = place / "run"
    assert cli.main(["simulate", *SHORT, "--out", str(out)]) == 0
    (out / "mine.txt").write_text("inside")
    assert cli.main(["simulate", *SHORT, "--set", "controller.kind=smc", "--out", str(out)]) == 0
    assert (out / "mine.txt").read_text() == "inside" and (out / OWNED).is_file()
    _sentinels_intact(place)
    theirs = _foreign(place)
    capsys.readouterr()
    assert cli.main(["simulate", *SHORT, "--out", str(theirs)]) == 2
    assert "--out" in capsys.readouterr().err
    _untouched(theirs)


def test_sweep_keeps_sentinels_and_refuses_a_foreign_directory(place, capsys):
    cfg = place / "sweep.toml"
    cfg.write_text(SWEEP)
    out = place / "sw"
    argv = ["--config", str(cfg), *SHORT, "--out", str(out), "--quiet"]
    assert sweep_cli.main(argv) == 0
    (out / "mine.txt").write_text("inside")
    assert sweep_cli.main([*argv, "--fresh"]) == 0
    assert (out / "mine.txt").read_text() == "inside"
    _sentinels_intact(place)
    theirs = _foreign(place)
    for extra in ([], ["--fresh"]):
        assert sweep_cli.main(["--config", str(cfg), *SHORT, "--out", str(theirs), "--quiet", *extra]) == 2
        _untouched(theirs)


@pytest.mark.slow  # ~45 s, the whole reproduce command; the other commands' refusals of a foreign directory run fast
def test_reproduce_writes_no_report_beside_a_non_default_out(place, capsys, monkeypatch):
    from afsmc_jax import config
    from afsmc_jax.app import reproduce

    # the whole command on 5 s runs instead of the paper's 10 s (reaching takes ~2-3 s; the steady window follows):
    # what is tested here is where it writes
    load = config.load_config
    monkeypatch.setattr(config, "load_config", lambda path, sets=None: load(path, [*(sets or []), "sim.t_final=5"]))

    out = place / "paper"
    out.mkdir()
    assert reproduce.main(["--out", str(out)]) == 0
    assert (out / "metrics.json").is_file() and (out / OWNED).is_file()
    _sentinels_intact(place)
    theirs = _foreign(place)
    with pytest.raises(SystemExit) as exc:
        reproduce.main(["--out", str(theirs)])
    assert exc.value.code == 2
    _untouched(theirs)


def test_tune_and_bench_refuse_a_foreign_directory_before_any_compute(place, capsys):
    from afsmc_jax.bench import cli as bench

    cfg = place / "tune.toml"
    cfg.write_text(SWEEP.replace("n = 2\nchunk_size = 2\n", "") + "[tune]\ntrain = 2\nvalidation = 2\nheldout = 2\n")
    theirs = _foreign(place)
    assert tune_cli.main(["--config", str(cfg), "--out", str(theirs), "--quiet"]) == 2
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        bench.main(["--out", str(theirs)])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err
    _untouched(theirs)
    _sentinels_intact(place)
