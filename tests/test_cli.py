"""``afsmc`` command line, run in-process: outputs, exit codes, atomic writes, dispatch."""

from __future__ import annotations

import json
import os
import sys
import types

import numpy as np
import pytest

from afsmc_jax.app import cli

T_FINAL = 0.05  # 50 steps of 1 ms: 5 saved blocks + the final state
N_SAVED = 6
SUMMARY_KEYS = {"metrics", "status", "t_fail", "config", "versions", "dt_stable_estimate", "failure_kind"}


def _run(argv):
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse errors
        return exc.code


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """One real simulation (compiles simulate once for this module)."""
    root = tmp_path_factory.mktemp("cli")
    out = root / "run"
    rc = cli.main(["simulate", "--set", f"sim.t_final={T_FINAL}", "--set", "controller.kind=afsmc", "--out", str(out)])
    return rc, out


def test_simulate_writes_outputs(first_run, capsys):
    rc, out = first_run
    assert rc == 0
    # the two outputs, and the list of what afsmc wrote there (so a rerun replaces only its own files)
    assert sorted(p.name for p in out.iterdir()) == [".afsmc-outputs.json", "summary.json", "trajectory.npz"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # temporary directory gone
    with np.load(out / "trajectory.npz") as d:
        shapes = {k: d[k].shape for k in d.files}
        assert d["t"][0] == 0.0 and d["t"][-1] == pytest.approx(T_FINAL)
        assert np.all(np.isfinite(d["z"]))
    assert shapes == {
        "t": (N_SAVED,),
        "z": (N_SAVED, 6),
        "zdot": (N_SAVED, 6),
        "u": (N_SAVED, 6),
        "s": (N_SAVED, 6),
        "k": (N_SAVED, 6),
        "theta_k": (N_SAVED, 6, 5),
        "platform": (N_SAVED, 2),
    }
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["status"] == "ok" and summary["t_fail"] is None and summary["failure_kind"] is None
    assert summary["dt_stable_estimate"] > 0
    assert summary["config"]["sim"]["t_final"] == T_FINAL
    from afsmc_jax.config import DEFAULTS

    assert set(summary["config"]) == set(DEFAULTS) >= {"plant", "controller", "sim", "initial"}
    assert {"afsmc_jax", "jax", "numpy", "python"} <= set(summary["versions"])
    assert summary["metrics"]["max_e"]["theta2"] == pytest.approx(0.52)  # initial error of theta2


def test_config_file_and_replace_existing(first_run, tmp_path, monkeypatch, capsys):
    """--config works; an existing DIR gets both files replaced; dt beyond the stable estimate warns."""

    _, out = first_run
    (out / "keep.txt").write_text("unrelated")
    old_summary = (out / "summary.json").read_text()
    f = tmp_path / "short.toml"
    f.write_text(f"# short run\n[sim]\nt_final = {T_FINAL}\n[controller]\nlam = 100.0\n")
    # a pretend stability limit below dt: the warning path without compiling a second setup
    from afsmc_jax.core import warm

    monkeypatch.setattr(warm, "stable_dt_warm", lambda setup, sc: 1.0e-4)  # what afsmc simulate reads (kept or not)
    capsys.readouterr()
    rc = cli.main(["simulate", "--config", str(f), "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0
    assert "warning" in captured.err and "sim.dt" in captured.err
    assert "status=ok" in captured.out and "theta2" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "summary.json").read_text() != old_summary
    assert summary["dt_stable_estimate"] == 1.0e-4 and summary["failure_kind"] is None
    assert (out / "keep.txt").read_text() == "unrelated"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(
    "sets, key",
    [
        (["controller.lamda=1"], "controller.lamda"),
        (["plant.m1=-1"], "plant.m1"),
        (["sim.control_period=0.0015"], "sim.control_period"),
        (["plant.model=exact"], "plant.model"),
        (["controller.k1=3"], "controller.k1"),  # a gain of another kind (sta), refused with afsmc
        (["controller.kind=no_such_module:factory"], "controller.kind"),
    ],
)
def test_bad_set_exits_2_and_writes_nothing(tmp_path, capsys, sets, key):
    out = tmp_path / "nested" / "run"
    argv = ["simulate", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert _run(argv) == 2
    err = capsys.readouterr().err
    assert key in err
    assert not (tmp_path / "nested").exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_config_file_exits_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("[sim]\ndt = 'fast'\n")
    out = tmp_path / "run"
    assert _run(["simulate", "--config", str(f), "--out", str(out)]) == 2
    assert "sim.dt" in capsys.readouterr().err
    assert not out.exists()
    assert _run(["simulate", "--config", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert not out.exists()


def test_out_is_a_file_exits_2(tmp_path, capsys):
    out = tmp_path / "afile"
    out.write_text("x")
    assert _run(["simulate", "--set", f"sim.t_final={T_FINAL}", "--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err
    assert out.read_text() == "x"


def test_missing_out_is_a_usage_error(capsys):
    assert _run(["simulate"]) == 2


@pytest.mark.parametrize("name", ["reproduce", "report", "bench", "sweep", "tune"])
def test_passthrough_dispatch(monkeypatch, name):
    seen = {}
    module = cli.PASSTHROUGH[name][0]
    fake = types.ModuleType(module)

    def fake_main(argv):
        seen["argv"] = argv
        return 3

    fake.main = fake_main
    monkeypatch.setitem(sys.modules, module, fake)
    argv = ["--out", "somewhere", "positional", "--help"]
    assert cli.main([name, *argv]) == 3
    assert seen["argv"] == argv


@pytest.mark.parametrize(
    "args, field",
    [
        (["--batches", "abc"], "--batches"),
        (["--batches", "64,0"], "--batches"),
        (["--chunk", "0"], "--chunk"),
        (["--steps", "-1"], "--steps"),
        (["--repeats", "0"], "--repeats"),
        (["--max-sample-steps", "nan"], "--max-sample-steps"),
    ],
)
def test_bench_rejects_bad_options_before_any_work(tmp_path, capsys, args, field):
    from afsmc_jax.bench import cli as bench

    out = tmp_path / "bench"
    with pytest.raises(SystemExit) as exc:
        bench.main([*args, "--out", str(out)])
    assert exc.value.code == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


_NO_JAX = """
import sys
from afsmc_jax.app.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:
    rc = exc.code
print("RESULT", rc, "jax" in sys.modules)
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        *([c, "--help"] for c in ("simulate", "sweep", "tune", "worstcase", "sensitivity", "reproduce", "report")),
        *([c, "--help"] for c in ("bench", "cache")),
        ["sweep", "--no-such-option"],
        ["simulate"],  # --out is required
        ["no-such-command"],
    ],
    ids=lambda a: "_".join(a),
)
def test_help_and_usage_errors_answer_without_importing_jax(argv):
    """``afsmc --help``, ``afsmc COMMAND --help`` and usage errors never import JAX (its import is most of a cold
    start: afsmc bench measures the time)."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    p = subprocess.run([sys.executable, "-c", _NO_JAX, *argv], capture_output=True, text=True, env=env, timeout=60)
    rc, jax_loaded = p.stdout.split("RESULT")[-1].split()
    assert rc == ("0" if argv[-1] == "--help" else "2"), p.stdout + p.stderr
    assert jax_loaded == "False", argv


def test_unknown_controller_kind_names_a_close_match(tmp_path, capsys):
    assert _run(["simulate", "--set", "controller.kind=afsm", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "controller.kind" in err and "did you mean 'afsmc'" in err
    assert list(tmp_path.iterdir()) == []


def test_a_config_error_on_the_command_line_exits_2_with_its_message_flushed(tmp_path):
    """From the command line (``main()`` without argv) ``afsmc simulate`` ends the process at once (cli._exit_now):
    the exit code and stderr (a pipe, block-buffered) are there, and nothing is written (a run's exit:
    tests/test_warm.py)."""
    import subprocess
    import sys

    argv = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", "simulate"]
    bad = subprocess.run([*argv, "--set", "plant.m1=-1", "--out", str(tmp_path / "bad")], capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert bad.returncode == 2 and "plant.m1" in bad.stderr and not (tmp_path / "bad").exists()
