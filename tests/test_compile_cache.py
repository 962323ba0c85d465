"""The persistent compilation cache of the command-line entry points (afsmc_jax/runtime/compile_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from afsmc_jax.runtime import compile_cache


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("AFSMC_CACHE_DIR", str(tmp_path / "c"))
    assert compile_cache.cache_dir() == str(tmp_path / "c")
    for off in ("off", "0", "none", " OFF "):
        monkeypatch.setenv("AFSMC_CACHE_DIR", off)
        assert compile_cache.cache_dir() is None
        assert compile_cache.enable() is None
    monkeypatch.delenv("AFSMC_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.cache_dir() == os.path.join(str(tmp_path / "xdg"), "afsmc_jax", "xla")


@pytest.mark.slow  # ~22 s (two processes); the cache commands run by default
def test_a_simulate_run_stores_its_program_and_a_rerun_gives_the_same_result(tmp_path):
    cache = tmp_path / "xla"
    env = {**os.environ, "AFSMC_CACHE_DIR": str(cache)}
    outs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        cmd = [sys.executable, "-m", "afsmc_jax.app.cli", "simulate", "--set", "sim.t_final=0.2", "--out", str(out)]
        subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
        outs.append((out / "trajectory.npz").read_bytes())
        if i == 0:
            assert any(cache.iterdir()), "the first run stored nothing in the cache"
    assert outs[0] == outs[1]  # the cached executable computes the same trajectory, bit for bit


def test_no_cache_flag_and_cache_clear(tmp_path, capsys):
    from afsmc_jax.app import cli

    cache = tmp_path / "xla"
    # info and clear on a cache with entries (files and a sub-directory, as JAX writes them)
    (cache / "sub").mkdir(parents=True)
    (cache / "a-cache").write_bytes(b"x" * 1000)
    (cache / "sub" / "b").write_bytes(b"y" * 10)
    saved = os.environ.get("AFSMC_CACHE_DIR")
    os.environ["AFSMC_CACHE_DIR"] = str(cache)
    try:
        assert cli.main(["cache"]) == 0
        assert "2 entries" in capsys.readouterr().out
        # --no-cache before a command switches the cache off for it (and the workers it starts)
        assert cli.main(["--no-cache", "cache", "info"]) == 0
        assert "off" in capsys.readouterr().out and os.environ["AFSMC_CACHE_DIR"] == "off"
        os.environ["AFSMC_CACHE_DIR"] = str(cache)
        assert cli.main(["cache", "clear"]) == 0
        assert "cleared" in capsys.readouterr().out
        assert cache.is_dir() and not any(cache.iterdir())
    finally:
        if saved is None:
            os.environ.pop("AFSMC_CACHE_DIR", None)
        else:
            os.environ["AFSMC_CACHE_DIR"] = saved
