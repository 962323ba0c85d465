"""``afsmc sweep``: chunking, compilation, failure classification, resumption (a real SIGKILL), outputs.

All sweeps are tiny (a few samples, <= 0.15 s of simulated time, float32) so the module stays well under a
minute; most of the time is XLA compiling the few distinct shapes, which the module-scoped fixtures share.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import N, write_cfg

from afsmc_jax.app import sweep as sweep_cli
from afsmc_jax.config import ConfigError
from afsmc_jax.core import batch
from afsmc_jax.studies import sampling, sweep


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The tiny sweep run through in-process with chunk 4 (3 chunks, the last one padded)."""
    root = tmp_path_factory.mktemp("sweep")
    cfg = write_cfg(root / "tiny.toml")
    spec = sampling.load_sweep(cfg)
    before = batch.simulate_batch_last._cache_size()
    res = sweep.run_sweep(spec, str(root / "ref"), progress=None)
    compiles = batch.simulate_batch_last._cache_size() - before
    return dict(root=root, cfg=cfg, spec=spec, res=res, compiles=compiles)


def test_outputs_and_summary(ref):
    out = ref["res"].out
    names = sorted(os.listdir(out))
    assert names == ["chunks", "manifest.json", "plots", "samples.csv", "samples.parquet", "summary.json"]
    assert sorted(os.listdir(os.path.join(out, "chunks"))) == [f"chunk_00000{c}.npz" for c in range(3)]
    assert {"histograms.png", "metric_vs_params.png"} <= set(os.listdir(os.path.join(out, "plots")))
    s = json.load(open(os.path.join(out, "summary.json")))
    assert s["n"] == N and s["seed"] == 7 and s["n_failed"] == 0 and s["failure_rate_wilson95"][0] == 0.0
    assert 0.25 < s["failure_rate_wilson95"][1] < 0.35  # Wilson upper bound of 0/10: 0.278
    q = s["metrics_over_ok_samples"]["max_e_theta2"]
    assert q["p0"] <= q["p50"] <= q["p100"] and q["n"] == N
    assert {"jax", "numpy", "afsmc_jax"} <= set(s["versions"])
    assert s["config"]["sample"]["plant.m"]["dist"] == "log-uniform"
    table = sweep.read_csv(os.path.join(out, "samples.csv"))
    assert list(table)[:4] == ["index", "estimate.a_B", "plant.m", "gains.lam[1]"]
    assert {"status", "t_fail", "failure_kind", "rms_e_theta2", "max_q_q11"} <= set(table)
    np.testing.assert_array_equal(table["index"], np.arange(N))
    v = sampling.draw(ref["spec"], np.arange(N))
    for k in v:  # the CSV holds the exact sampled values
        np.testing.assert_array_equal(table[k], v[k])
    assert np.all(table["status"] == "ok") and np.all(np.isinf(table["t_fail"]))
    # the settled-window count is the settle rule applied to the table's own columns (recomputed here from drift_e
    # and rms_e by the documented rule, not by core/solution.is_settled)
    sw = s["steady_window"]
    each = [(np.abs(table[f"drift_e_{a}"]) <= sw["drift"]) | (table[f"rms_e_{a}"] <= sw["e_floor_rad"])
            for a in ("theta1", "theta2")]  # fmt: skip
    assert sw["n_settled"] == int(np.sum(each[0] & each[1])) and sw["of_ok"] == s["n_ok"]
    assert sw["window_s"] == [ref["spec"].base["sim"]["transient"], pytest.approx(ref["spec"].base["sim"]["t_final"])]


def test_parquet_typed_with_metadata_and_equal_to_csv(ref):
    import pyarrow.parquet as pq

    import afsmc_jax as af

    out = ref["res"].out
    sch = pq.read_schema(os.path.join(out, "samples.parquet"))
    assert str(sch.field("index").type) == "int64" and str(sch.field("plant.m").type) == "double"
    assert str(sch.field("status").type) == "dictionary<values=string, indices=int8, ordered=0>"
    assert str(sch.field("predicted_unstable").type) == "bool"
    meta = sweep.table.metadata(os.path.join(out, "samples.parquet"))
    assert meta["config"] == ref["spec"].raw and {"jax", "afsmc_jax"} <= set(meta["versions"])
    assert meta["manifest"]["config_hash"] == ref["res"].summary["config_hash"]
    df = af.load_samples(out)
    assert df.attrs["complete"] and df.attrs["missing_chunks"] == [] and len(df) == N
    assert list(df["status"].astype(str)) == ["ok"] * N and df["failure_kind"].isna().all()
    csv_cols = sweep.read_csv(os.path.join(out, "samples.csv"))
    for k, v in csv_cols.items():  # the two files hold the same values, bit for bit
        if k in ("status", "failure_kind"):
            assert list(df[k].astype(object).fillna("")) == list(v), k
        else:
            np.testing.assert_array_equal(df[k].to_numpy(np.float64), v, err_msg=k)
    table = ref["res"].table  # the lazy table: status as codes, as the summary uses it
    np.testing.assert_array_equal(table["status"], np.zeros(N))
    np.testing.assert_array_equal(table["index"], df["index"])


def test_load_samples_of_an_unfinished_sweep_names_the_missing_chunks(ref, tmp_path):
    import afsmc_jax as af

    out = str(tmp_path / "part")
    sweep.run_sweep(ref["spec"], out, worker=(1, 2), progress=None)  # chunk 1 only (of 0, 1, 2)
    with pytest.warns(UserWarning, match=r"2 of 3 chunks missing \(0, 2\)"):
        df = af.load_samples(out)
    assert not df.attrs["complete"] and df.attrs["missing_chunks"] == [0, 2]
    assert df.attrs["missing_samples"] == [[0, 4], [8, 10]]
    full = af.load_samples(ref["res"].out)
    assert list(df["index"]) == [4, 5, 6, 7]
    np.testing.assert_array_equal(df["max_e_theta2"], full["max_e_theta2"][4:8])
    assert list(df.columns) == list(full.columns) and (df.dtypes == full.dtypes).all()


def test_csv_only_on_request_above_the_threshold(ref, tmp_path, monkeypatch):
    monkeypatch.setattr(sweep.table, "CSV_AUTO_MAX", 5)
    big = sweep.run_sweep(ref["spec"], str(tmp_path / "big"), progress=None)  # n = 10 > 5: Parquet only
    assert not os.path.exists(os.path.join(big.out, "samples.csv"))
    forced = sweep.run_sweep(ref["spec"], str(tmp_path / "forced"), progress=None, csv=True)
    assert (
        open(os.path.join(forced.out, "samples.csv")).read() == open(os.path.join(ref["res"].out, "samples.csv")).read()
    )
    assert big.summary["metrics_over_ok_samples"] == ref["res"].summary["metrics_over_ok_samples"]


def test_one_compilation_for_all_chunks(ref):
    # 3 chunks of 4 (the last padded from 2): exactly one compiled shape for the whole sweep
    assert ref["compiles"] == 1


def test_chunk_size_does_not_change_samples_or_metrics(ref, tmp_path):
    spec8 = sampling.load_sweep(ref["cfg"], ["sweep.chunk_size=8"])
    res8 = sweep.run_sweep(spec8, str(tmp_path / "c8"), progress=None)
    a, b = ref["res"].table, res8.table
    for k in ("index", *ref["spec"].names, "status", "t_fail"):
        np.testing.assert_array_equal(a[k], b[k])
    mnames = json.load(open(os.path.join(ref["res"].out, "manifest.json")))["metric_names"]
    with np.errstate(invalid="ignore"):
        diffs = {
            m: float(np.max(np.where(a[m] == b[m], 0.0, np.abs(a[m] - b[m]) / np.maximum(np.abs(a[m]), 1e-30))))
            for m in mnames
        }
    worst = max(diffs.values())
    # bit-identical in practice on XLA:CPU; allow float32 rounding noise should the vector layout change it
    assert worst <= 1e-5, {k: v for k, v in diffs.items() if v > 1e-5}
    print(f"chunk sizes 4 vs 8: largest relative difference of any metric {worst:.3g}")


def test_rerun_skips_finished_chunks_and_other_config_is_refused(ref, capsys):
    out = ref["res"].out
    mtimes = {p: os.stat(os.path.join(out, "chunks", p)).st_mtime_ns for p in os.listdir(os.path.join(out, "chunks"))}
    before = batch.simulate_batch_last._cache_size()
    assert sweep_cli.main(["--config", ref["cfg"], "--out", out, "--quiet"]) == 0
    assert batch.simulate_batch_last._cache_size() == before  # nothing simulated
    assert mtimes == {p: os.stat(os.path.join(out, "chunks", p)).st_mtime_ns for p in mtimes}
    # a different config into the same directory: exit 2 naming --out, nothing touched
    csv_before = open(os.path.join(out, "samples.csv")).read()
    rc = sweep_cli.main(["--config", ref["cfg"], "--set", "sweep.seed=8", "--out", out, "--quiet"])
    assert rc == 2
    assert capsys.readouterr().err.startswith("afsmc: error: --out")
    assert open(os.path.join(out, "samples.csv")).read() == csv_before
    # resuming with another chunk size is refused (the manifest fixes the chunking)
    assert sweep_cli.main(["--config", ref["cfg"], "--out", out, "--chunk-size", "8", "--quiet"]) == 2
    assert "--chunk-size" in capsys.readouterr().err


@pytest.mark.parametrize(
    "sets, key",
    [
        (["sample.plant.m.low=0.0"], 'sample."plant.m"'),
        (["sample.gains.lam[1].sigma=-1"], 'sample."gains.lam[1]".sigma'),
        (['sample.plant.mass.dist="fixed"'], 'sample."plant.mass"'),
        (['sweep.worst_by="max_e_theta9"'], "sweep.worst_by"),
        (["controller.lam=-1"], "controller.lam"),
    ],
)
def test_bad_config_exit_2_and_nothing_written(ref, tmp_path, capsys, sets, key):
    out = tmp_path / "bad"
    argv = ["--config", ref["cfg"], "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert sweep_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"afsmc: error: {key}"), err
    assert not out.exists() and os.listdir(tmp_path) == []


def test_failure_classification_and_trajectories(tmp_path):
    """a_B = 1.2: the elastic force is over-cancelled, negative net stiffness -> physical (fails at dt/4 too).
    a_B = 0.7 at dt = 3 ms: beyond RK4's stable step (2.8 ms) -> numerical (dt/4 survives)."""
    cfg = tmp_path / "cls.toml"
    cfg.write_text(
        "[sim]\nt_final = 0.15\ndt = 0.003\nx64 = false\nsave_every = 5\n"
        '[sweep]\nname = "cls"\nchunk_size = 2\nsave_trajectories = { worst = 1, indices = [1] }\n'
        '[sample."estimate.a_B"]\ndist = "grid"\nvalues = [0.7, 1.2]\n'
    )
    res = sweep.run_sweep(sampling.load_sweep(str(cfg)), str(tmp_path / "o"), progress=None)
    t = res.table
    np.testing.assert_array_equal(t["estimate.a_B"], [0.7, 1.2])
    assert np.all(t["status"] != 0)
    assert list(t["failure_kind"]) == [1, 2]  # numerical, physical
    assert np.isinf(t["t_fail_fine"][0]) and np.isfinite(t["t_fail_fine"][1])
    np.testing.assert_array_equal(t["predicted_unstable"], [0, 1])
    s = res.summary
    assert s["failure_kinds"] == {"numerical": 1, "physical": 1, "unclassified": 0}
    assert s["linear_prediction"]["agreement_samples"] == 1.0
    rows = sweep.read_csv(os.path.join(res.out, "samples.csv"))
    assert list(rows["failure_kind"]) == ["numerical", "physical"]
    # trajectories: only the chosen sample (index 1; no sample is "ok", so worst-by adds none), saved every 5 steps
    with np.load(os.path.join(res.out, "trajectories.npz")) as d:
        assert list(d["index"]) == [1]
        assert d["z"].shape == (1, 11, 6) and d["theta_k"].shape == (1, 11, 6, 5)
        assert d["status"][0] != 0


def _cli(*args):
    return [sys.executable, "-m", "afsmc_jax.app.sweep", *args]


def test_sigkill_and_resume_gives_identical_results(ref, tmp_path):
    """Kill a real sweep process after its first chunk file appears, resume it, compare with the reference.
    The reference (in-process) has n = 10 in chunks of 4; here n = 80 so that chunks remain at the kill, and
    the first 10 samples of both are the same samples (values depend on (seed, name, index) only)."""
    cfg = write_cfg(tmp_path / "long.toml", n=80)
    out = tmp_path / "killed"
    env = dict(
        os.environ,
        JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jaxcache"),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
    )
    proc = subprocess.Popen(
        _cli("--config", cfg, "--out", str(out), "--quiet"), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    first = out / "chunks" / "chunk_000000.npz"
    deadline = time.time() + 120
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert first.exists(), proc.stderr.read().decode()
    done = len([p for p in os.listdir(out / "chunks") if p.endswith(".npz")])
    assert not (out / "summary.json").exists() and 1 <= done < 20, done
    r = subprocess.run(_cli("--config", cfg, "--out", str(out), "--quiet"), env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not [p for p in os.listdir(out / "chunks") if p.startswith(".")]  # no temporary files left behind
    resumed = (out / "samples.csv").read_text().splitlines()
    assert len(resumed) == 81
    # an uninterrupted run (in-process: same compiled shape as the reference, no compile) gives the same file
    through = sweep.run_sweep(sampling.load_sweep(cfg), str(tmp_path / "through"), progress=None)
    assert (tmp_path / "through" / "samples.csv").read_text().splitlines() == resumed
    assert through.summary["n"] == 80
    # and its first 10 rows equal the reference's (n = 10, same chunking of those samples), so the subprocess and
    # this process agree bit for bit
    ref_rows = open(os.path.join(ref["res"].out, "samples.csv")).read().splitlines()
    assert resumed[:11] == ref_rows


def test_worker_split_assembles_once_all_chunks_exist(ref, tmp_path):
    spec = ref["spec"]
    out = str(tmp_path / "w")
    r0 = sweep.run_sweep(spec, out, worker=(0, 2), progress=None)
    assert r0.summary is None and sorted(os.listdir(os.path.join(out, "chunks"))) == [
        "chunk_000000.npz",
        "chunk_000002.npz",
    ]
    r1 = sweep.run_sweep(spec, out, worker=(1, 2), progress=None)
    assert r1.summary is not None
    assert open(os.path.join(out, "samples.csv")).read() == open(os.path.join(ref["res"].out, "samples.csv")).read()


def test_wilson_interval():
    lo, hi = sweep.wilson_interval(10, 100)
    assert lo == pytest.approx(0.0552, abs=1e-3) and hi == pytest.approx(0.1744, abs=1e-3)
    assert sweep.wilson_interval(0, 10)[0] == 0.0


def test_prepare_rejects_unknown_plot_metric(ref):
    spec = sampling.load_sweep(ref["cfg"], ['sweep.plot_metrics=["nope"]'])
    with pytest.raises(ConfigError, match=r"^sweep\.plot_metrics"):
        sweep.prepare(spec, "/nonexistent/never-created")


class _Stream:
    def __init__(self, tty):
        self.tty, self.parts = tty, []

    def isatty(self):
        return self.tty

    def write(self, s):
        self.parts.append(s)

    def flush(self):
        pass


def test_progress_bar_on_a_terminal_plain_lines_otherwise(monkeypatch):
    from afsmc_jax.studies.sweep import progress

    tty = _Stream(True)
    p = progress.Progress(tty, "t", total_chunks=3, done_chunks=1, todo_samples=8)
    p.update(4, 1)
    p.update(4, 2)
    p.close()
    text = "".join(tty.parts)
    assert "samples/s" in text and "failures 3" in text and "chunks 3/3" in text and "8/8" in text
    monkeypatch.setattr(progress, "LINE_EVERY", 0.0)
    log = _Stream(False)
    p = progress.Progress(log, "t", total_chunks=2, done_chunks=0, todo_samples=8)
    p.update(4, 0)
    p.update(4, 1)
    lines = "".join(log.parts).splitlines()
    assert len(lines) == 2 and lines[-1].startswith("afsmc sweep t: chunk 2/2,") and "failures 1/8" in lines[-1]
    assert "\r" not in "".join(log.parts)


def test_unsettled_samples_are_counted_apart_with_their_interval(ref, tmp_path):
    """The same tiny sweep with the default band |s| <= 0.5: its 50 ms runs are still reaching (s ~ 50), so every
    sample is bounded but unsettled, counted apart with a Wilson interval and kept out of the ok statistics."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(open(ref["cfg"]).read().replace("reach_tol = 1.0e3", "reach_tol = 0.5"))
    res = sweep.run_sweep(sampling.load_sweep(str(cfg)), str(tmp_path / "s"), progress=None)
    s = res.summary
    assert s["n_failed"] == 0 and s["n_unsettled"] == N and s["n_ok"] == 0
    lo, hi = s["unsettled_rate_wilson95"]
    assert lo > 0.7 and hi == pytest.approx(1.0)  # Wilson interval of 10 / 10
    assert s["settle_test"]["reach_tol"] == 0.5 and s["settle_test"]["window_s"] == 1.0
    assert ref["res"].summary["n_unsettled"] == 0 and ref["res"].summary["n_ok"] == N
