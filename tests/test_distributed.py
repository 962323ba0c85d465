"""Sweeps on Dask (docs/distributed.md): bit-identical to the in-process run, and the faults with real processes --
a worker SIGKILLed in the middle of a chunk, the client killed, the scheduler gone -- plus the errors before any
compute (no dask installed, bad options).

The sweeps are tiny (float32, <= 0.06 s simulated) so the module's time is mostly JAX starting and compiling in
the spawned workers; a persistent compilation cache shared by every process of the module cuts the recompiles.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from afsmc_jax.app import sweep as sweep_cli  # noqa: E402
from afsmc_jax.studies import sampling, sweep  # noqa: E402

TOML = """
[sim]
t_final = {t_final}
x64 = false
transient = 0.01
[sweep]
name = "dist"
n = {n}
seed = 11
chunk_size = {chunk}
[sample."estimate.a_B"]
dist = "uniform"
low = 0.5
high = 0.95
[sample."plant.m"]
dist = "log-uniform"
low = 20.0
high = 300.0
"""


def cfg(path, n=8, chunk=2, t_final=0.05):
    path.write_text(TOML.format(n=n, chunk=chunk, t_final=t_final))
    return str(path)


def frame(out):
    import afsmc_jax as af

    return af.load_samples(out)


def summary(out):
    s = json.load(open(os.path.join(out, "summary.json")))
    s.pop("versions")  # the command line and the devices differ; nothing else may
    return s


def same(out_a, out_b):
    a, b = frame(out_a), frame(out_b)
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    for k in a.columns:  # bit for bit, nan included
        if a[k].dtype.kind == "f":
            np.testing.assert_array_equal(a[k].to_numpy(), b[k].to_numpy(), err_msg=k)
        else:
            assert a[k].astype(object).fillna("-").tolist() == b[k].astype(object).fillna("-").tolist(), k
    assert summary(out_a) == summary(out_b)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A persistent compilation cache for this process, the spawned workers and the subprocesses."""
    cache = str(tmp_path_factory.mktemp("jaxcache"))
    keys = {
        "JAX_COMPILATION_CACHE_DIR": cache,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update(keys)
    yield dict(os.environ)
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="module")
def ref(tmp_path_factory, env):
    root = tmp_path_factory.mktemp("dist")
    path = cfg(root / "dist.toml")
    res = sweep.run_sweep(sampling.load_sweep(path), str(root / "ref"), progress=None)
    return dict(root=root, cfg=path, out=res.out)


@pytest.fixture(scope="module")
def client(env):
    """A LocalCluster of 2 spawned worker processes, one thread and one XLA host device each (as --workers 2)."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        cluster = LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            env=sweep.worker_env(),
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_workers_are_one_device_one_thread_spawned(client):
    def probe():
        import multiprocessing

        import jax

        return len(jax.local_devices()), os.environ["XLA_FLAGS"], multiprocessing.get_start_method()

    for ndev, flags, method in client.run(probe).values():
        assert ndev == 1 and "--xla_cpu_multi_thread_eigen=false" in flags and method == "spawn"


def test_dask_run_is_bit_identical_to_the_in_process_run(ref, client, tmp_path):
    res = sweep.run_sweep(
        sampling.load_sweep(ref["cfg"]), str(tmp_path / "dask"), progress=None, engine=sweep.DaskEngine(client=client)
    )
    same(ref["out"], res.out)
    # samples.csv too, byte for byte
    assert open(os.path.join(res.out, "samples.csv")).read() == open(os.path.join(ref["out"], "samples.csv")).read()


def test_worker_killed_mid_chunk_reruns_it_and_nothing_changes(client, tmp_path, env):
    """A new shape (t_final 0.06): every worker's first chunk compiles for seconds, so the kill lands inside a
    running chunk; the scheduler gives that chunk to a live worker and the results equal the in-process run."""
    path = cfg(tmp_path / "kill.toml", n=8, chunk=2, t_final=0.06)
    spec = sampling.load_sweep(path)
    pids = client.run(os.getpid)
    box = {}

    def run():
        try:
            box["res"] = sweep.run_sweep(
                spec, str(tmp_path / "dask"), progress=None, engine=sweep.DaskEngine(client=client)
            )
        except BaseException as exc:  # pragma: no cover - reported below
            box["exc"] = exc

    th = threading.Thread(target=run)
    th.start()
    deadline, victim = time.time() + 60, None
    while victim is None and time.time() < deadline:
        busy = {w: ks for w, ks in client.processing().items() if any("afsmc-chunk" in str(k) for k in ks)}
        victim = next(iter(busy), None)
        time.sleep(0.02)
    assert victim is not None, "no chunk ever started"
    os.kill(pids[victim], signal.SIGKILL)
    th.join(180)
    assert not th.is_alive() and "exc" not in box, box.get("exc")
    assert victim not in client.scheduler_info()["workers"] or pids[victim] not in client.run(os.getpid).values()
    through = sweep.run_sweep(spec, str(tmp_path / "ref"), progress=None)
    same(through.out, box["res"].out)


def _cli(*args):
    return [sys.executable, "-m", "afsmc_jax.app.sweep", *args]


def _wait_for(path, proc, seconds=120):
    deadline = time.time() + seconds
    while not os.path.exists(path) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    return os.path.exists(path)


@pytest.mark.slow  # ~12 s; a killed worker and a lost scheduler run by default
def test_client_killed_then_the_same_command_resumes(ref, tmp_path, env):
    """`afsmc sweep --workers 1` killed (client, its scheduler and its worker: the whole process group) after its
    first chunk; rerunning the command (here without Dask) keeps the finished chunks and ends with the same results."""
    out = str(tmp_path / "killed")
    path = cfg(tmp_path / "c.toml", n=40)  # the reference's first 8 samples, same chunking
    proc = subprocess.Popen(
        _cli("--config", path, "--out", out, "--workers", "1", "--quiet"),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        assert _wait_for(os.path.join(out, "chunks", "chunk_000000.npz"), proc), proc.stderr.read().decode()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    kept = {p: os.stat(os.path.join(out, "chunks", p)).st_mtime_ns for p in os.listdir(os.path.join(out, "chunks"))}
    kept = {p: t for p, t in kept.items() if p.endswith(".npz")}
    assert 1 <= len(kept) < 20 and not os.path.exists(os.path.join(out, "summary.json"))
    assert sweep_cli.main(["--config", path, "--out", out, "--quiet"]) == 0
    assert all(os.stat(os.path.join(out, "chunks", p)).st_mtime_ns == t for p, t in kept.items())
    full = frame(out)
    first = frame(ref["out"])
    for k in first.columns:
        if first[k].dtype.kind == "f":
            np.testing.assert_array_equal(full[k].to_numpy()[:8], first[k].to_numpy(), err_msg=k)


def test_scheduler_gone_is_a_clear_error_and_finished_chunks_stay(tmp_path, env):
    """A real `dask scheduler` and `dask worker`; the scheduler SIGKILLed once chunks arrive: the client exits 1
    naming the scheduler, the chunks written so far are complete files, and the same command resumes later."""
    sched_file = str(tmp_path / "scheduler.json")
    dask_cli = os.path.join(os.path.dirname(sys.executable), "dask")
    procs = []
    try:
        sched = subprocess.Popen(
            [dask_cli, "scheduler", "--scheduler-file", sched_file, "--port", "0", "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        procs.append(sched)
        assert _wait_for(sched_file, sched, 60)
        time.sleep(0.2)
        addr = json.load(open(sched_file))["address"]
        worker = subprocess.Popen(
            [dask_cli, "worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
            env={**env, **sweep.worker_env(env)},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        procs.append(worker)
        out = str(tmp_path / "out")
        path = cfg(tmp_path / "s.toml", n=2000, chunk=2)
        client = subprocess.Popen(
            _cli("--config", path, "--out", out, "--scheduler", addr, "--quiet"),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        procs.append(client)
        assert _wait_for(os.path.join(out, "chunks", "chunk_000000.npz"), client), client.stderr.read().decode()
        os.killpg(sched.pid, signal.SIGKILL)
        err = client.communicate(timeout=120)[1].decode()
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert client.returncode == 1, err
    assert f"afsmc: error: the Dask scheduler at {addr} is gone" in err and "rerun the same command" in err
    names = os.listdir(os.path.join(out, "chunks"))
    assert names and not [n for n in names if n.startswith(".")]  # only complete chunk files
    man = json.load(open(os.path.join(out, "manifest.json")))
    assert all(
        sweep.chunk_done(os.path.join(out, "chunks", n), int(n[6:12]) * 2, int(n[6:12]) * 2 + 2, man["metric_names"])
        for n in names
    )
    assert len(names) < 1000 and not os.path.exists(os.path.join(out, "summary.json"))


def test_without_dask_the_command_says_what_to_install(ref, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    for opt in (["--workers", "2"], ["--scheduler", "tcp://nowhere:8786"]):
        out = tmp_path / "none"
        assert sweep_cli.main(["--config", ref["cfg"], "--out", str(out), *opt]) == 2
        err = capsys.readouterr().err
        assert (
            err.startswith(f"afsmc: error: {opt[0]} needs dask.distributed")
            and "pip install -e '.[distributed]'" in err
        )
        assert not out.exists()


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--workers", "0"], "--workers"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),  # nothing listens there
    ],
)
def test_bad_engine_options_exit_2_before_compute(ref, tmp_path, capsys, monkeypatch, argv, option):
    monkeypatch.setattr(sweep.engine, "CONNECT_TIMEOUT", 2.0)
    out = tmp_path / "bad"
    assert sweep_cli.main(["--config", ref["cfg"], "--out", str(out), *argv, "--quiet"]) == 2
    assert capsys.readouterr().err.startswith(f"afsmc: error: {option}")
    assert not out.exists()


def test_engine_options_exclude_each_other(ref, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep_cli.main(["--config", ref["cfg"], "--workers", "2", "--worker", "0/2"])
    assert exc.value.code == 2 and "--worker" in capsys.readouterr().err
