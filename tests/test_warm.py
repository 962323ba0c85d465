"""The warm start of one run (afsmc_jax.core.warm): a kept compiled run and a kept step-size estimate give exactly the
numbers of a run traced afresh; the key follows every static choice and the shapes (and the values, for the
estimate); a file that does not load is rebuilt; nothing is kept with the cache off or for a setup that cannot be
keyed across processes."""

from __future__ import annotations

import dataclasses
import os
import warnings

import jax
import numpy as np
import pytest

import afsmc_jax as af
from afsmc_jax.core import backends, warm
from afsmc_jax.core.stability import stable_dt_estimate

SETS = ["sim.t_final=0.05", "sim.save_every=5"]


def _run(*sets):
    return af.build_run(af.load_config(None, [*SETS, *sets]))[:2]


def _same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AFSMC_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / warm.SUBDIR


def test_the_kept_run_is_the_run_and_a_second_call_traces_nothing(cache, monkeypatch):
    setup, sc = _run()
    ref = af.simulate(setup, sc)
    first = warm.simulate_warm(setup, sc)  # compiles, keeps, calls
    _same(first, ref)
    assert [p.suffix for p in cache.iterdir()] == [".exe"]
    monkeypatch.setattr(warm, "_compiled", lambda *a: pytest.fail("compiled again"))
    _same(warm.simulate_warm(setup, sc), ref)  # deserialised: bit for bit the same
    # another scenario of the same shapes (values do not enter the program): the same file, its own numbers
    other = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B * 0.9))
    _same(warm.simulate_warm(setup, other), af.simulate(setup, other))
    assert len(list(cache.iterdir())) == 1


def test_the_key_follows_the_static_choices_and_the_shapes(cache):
    setup, sc = _run()
    k = warm.key(setup, sc)
    assert warm.key(*_run("sim.dt=5e-4")) != k and warm.key(*_run("controller.kind=smc_sat")) != k
    assert warm.key(setup, sc._replace(z0=sc.z0.astype(np.float32))) != k  # a dtype
    other = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B * 0.9))
    assert warm.key(setup, other) == k and warm.key(setup, other, values=True) != warm.key(setup, sc, values=True)
    # a controller object of this session (its functions' addresses in the repr): no key, nothing kept
    law = af.Controller("mine", lambda g, z, zd: (), lambda *a: None)
    assert warm.key(dataclasses.replace(setup, controller=af.ControllerSpec(kind=law)), sc) is None


def test_a_file_that_does_not_load_is_rebuilt_and_the_cache_off_keeps_nothing(cache, monkeypatch):
    setup, sc = _run()
    ref = af.simulate(setup, sc)
    cache.mkdir(parents=True)
    bad = cache / f"{warm.key(setup, sc)}.exe"
    bad.write_bytes(b"not a kept run")
    _same(warm.simulate_warm(setup, sc), ref)
    assert bad.read_bytes() != b"not a kept run"
    monkeypatch.setattr(warm, "_compiled", lambda *a: pytest.fail("compiled with the cache off"))
    for p in cache.iterdir():
        p.unlink()
    monkeypatch.setenv("AFSMC_WARM", "off")  # the XLA cache alone (the bench's baseline): nothing compiled or kept
    _same(warm.simulate_warm(setup, sc), ref)
    assert not list(cache.iterdir())
    monkeypatch.delenv("AFSMC_WARM")
    monkeypatch.setenv("AFSMC_CACHE_DIR", "off")
    _same(warm.simulate_warm(setup, sc), ref)


def test_the_kept_estimate_is_the_estimate_by_the_values(cache, monkeypatch):
    setup, sc = _run()
    dt = float(stable_dt_estimate(setup, sc))
    assert warm.stable_dt_warm(setup, sc) == dt
    monkeypatch.setattr(warm, "stable_dt_estimate", lambda *a: pytest.fail("estimated again"))
    assert warm.stable_dt_warm(setup, sc) == dt
    other = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B * 0.9))
    with pytest.raises(pytest.fail.Exception):  # other values: estimated afresh, not read
        warm.stable_dt_warm(setup, other)


def test_a_fallback_is_recorded_on_a_warm_run_too(cache):
    """The backend is chosen as for any run: the reason the fused step cannot run smc_sat is in the process's
    record (versions.json) after a kept run as after a traced one."""
    setup, sc = _run("controller.kind=smc_sat")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", backends.KernelFallbackWarning)  # warned once per process: maybe before
        warm.simulate_warm(setup, sc)
        backends._FALLBACKS.clear()  # as in a new process
        warm.simulate_warm(setup, sc)  # deserialised
    assert any("smc_sat" in r for r in backends.fallbacks()) and os.listdir(cache)


def test_the_bench_reports_both_start_ups_from_its_data():
    from afsmc_jax.bench.report import _startup_text

    st = {"command": "afsmc simulate --out DIR", "repeats": 2,
          "warm_start": {"cold_s": 11.1, "warm_s": [1.85, 1.86], "warm_median_s": 1.855},
          "xla_cache_only": {"cold_s": 12.0, "warm_s": [2.56, 2.62], "warm_median_s": 2.59}}  # fmt: skip
    text = _startup_text({"startup": st})
    assert "| with the warm start (core/warm.py) | 11.1 s | 1.85 s (1.85, 1.86) |" in text
    assert "| XLA cache only | 12 s | 2.59 s (2.56, 2.62) |" in text
    assert _startup_text({}) == "Not measured in this run."
    assert "environment" not in text  # an older record: where it ran is not known
    mine = _startup_text({"startup": {**st, "xla_flags": ""}})
    assert "warm start), in the user's environment (no XLA_FLAGS), not the bench's own host device per core:" in mine


def test_the_bench_times_the_start_up_in_the_users_environment_not_its_own_device_count():
    """use_all_cores (the bench, sweep and tune set one host device per core) adds the device count to XLA_FLAGS;
    user_environment, which the bench's start-up rows run ``afsmc simulate`` in, is the environment without it:
    unset where the user set nothing, the user's flags where they set some."""
    import json
    import subprocess
    import sys

    code = ("import os, json; from afsmc_jax.runtime import hostdevices as h; h.use_all_cores(); "
            "print(json.dumps([os.environ.get('XLA_FLAGS'), h.user_environment().get('XLA_FLAGS')]))")  # fmt: skip
    for user, expect in ((None, None), ("--xla_cpu_use_thunk_runtime=true", "--xla_cpu_use_thunk_runtime=true")):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "AFSMC_DEVICES")}
        if user is not None:
            env["XLA_FLAGS"] = user
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        inside, theirs = json.loads(out.stdout)
        assert "--xla_force_host_platform_device_count=" in inside and theirs == expect


def test_with_several_host_devices_the_run_is_kept_and_loads(tmp_path):
    """``afsmc simulate`` where XLA_FLAGS asks for two host devices (as the sweep and the bench set for themselves, or
    a user for every command): the run is kept -- only once its copy, loaded back, has run -- and a second process
    loads it and gives the same metrics. (The copy was once loaded for both devices and refused its one-device
    arguments, so nothing was kept and every run compiled twice.)"""
    import json
    import subprocess
    import sys

    env = dict(os.environ, AFSMC_CACHE_DIR=str(tmp_path / "cache"),
               XLA_FLAGS="--xla_force_host_platform_device_count=2")  # fmt: skip
    argv = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", "simulate",
            "--set", "sim.t_final=0.05", "--set", "sim.kernel=xla", "--out", str(tmp_path / "run")]  # fmt: skip
    metrics = []
    for _ in range(2):
        p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        assert len(list((tmp_path / "cache" / warm.SUBDIR).glob("*.exe"))) == 1
        metrics.append(json.loads((tmp_path / "run" / "summary.json").read_text())["metrics"])
    assert metrics[0] == metrics[1]


@pytest.mark.slow  # three processes, four compiles (~35 s); the kept run itself: test_the_kept_run_is_the_run_...
def test_a_run_read_from_jaxs_cache_is_kept_whole_and_a_new_process_runs_it(tmp_path):
    """Three ``afsmc simulate`` processes on one cache directory: the first compiles and keeps the run; with the
    kept run deleted, the second finds the program in JAX's persistent cache, whose executable does not serialise
    whole (its copy fails: "Function ... not found"), so it compiles afresh and keeps that; the third loads the kept
    run. Each exits 0 with its output flushed (the command line ends the process at once: cli._exit_now), and all
    three give the same metrics."""
    import json
    import shutil
    import subprocess
    import sys

    env = dict(os.environ, AFSMC_CACHE_DIR=str(tmp_path / "cache"))
    argv = [sys.executable, "-c", "import sys; from afsmc_jax.app.cli import main; sys.exit(main())", "simulate",
            "--set", "sim.t_final=0.05", "--set", "sim.kernel=xla", "--out", str(tmp_path / "run")]  # fmt: skip
    metrics = []
    for k in range(3):
        if k == 1:
            shutil.rmtree(tmp_path / "cache" / warm.SUBDIR)
        p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        assert "status=ok" in p.stdout and p.stdout.endswith("\n")
        assert [q.suffix for q in (tmp_path / "cache" / warm.SUBDIR).glob("*.exe")] == [".exe"]
        metrics.append(json.loads((tmp_path / "run" / "summary.json").read_text())["metrics"])
    assert metrics[0] == metrics[1] == metrics[2]
