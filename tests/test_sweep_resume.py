"""Resuming a sweep past damaged state: a truncated or corrupt chunk file is rerun, an unreadable manifest is refused
naming --out (nothing touched), and --fresh starts over. Uses the tiny sweep of test_sweep.py."""

from __future__ import annotations

import os
import shutil

import pandas as pd
from helpers import write_cfg  # the tiny sweep of tests/test_sweep.py

from afsmc_jax.app import sweep as sweep_cli
from afsmc_jax.core import batch
from afsmc_jax.studies import sampling, sweep


def _samples(out):
    return pd.read_parquet(os.path.join(out, "samples.parquet"))


def test_damaged_chunks_are_rerun_and_give_the_same_samples(tmp_path):
    cfg = write_cfg(tmp_path / "tiny.toml")
    out = str(tmp_path / "s")
    sweep.run_sweep(sampling.load_sweep(cfg), out, progress=None)
    ref = _samples(out)
    chunks = sorted(os.listdir(os.path.join(out, "chunks")))
    assert len(chunks) == 3
    truncated, corrupt = (os.path.join(out, "chunks", c) for c in chunks[:2])
    with open(truncated, "r+b") as fh:  # a write cut short
        fh.truncate(os.path.getsize(truncated) // 2)
    with open(corrupt, "wb") as fh:  # garbage where the chunk was
        fh.write(b"not a chunk")
    untouched = os.path.join(out, "chunks", chunks[2])
    mtime = os.stat(untouched).st_mtime_ns
    before = batch.simulate_batch_last._cache_size()
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet"]) == 0
    assert batch.simulate_batch_last._cache_size() == before  # the same compiled chunk, rerun twice
    assert os.stat(untouched).st_mtime_ns == mtime  # the intact chunk was kept, not recomputed
    pd.testing.assert_frame_equal(_samples(out), ref)


def test_unreadable_manifest_is_refused_and_fresh_starts_over(tmp_path, capsys):
    cfg = write_cfg(tmp_path / "tiny.toml")
    out = str(tmp_path / "s")
    sweep.run_sweep(sampling.load_sweep(cfg), out, progress=None)
    ref = _samples(out)
    with open(os.path.join(out, "manifest.json"), "w") as fh:
        fh.write("{ not json")
    listing = sorted(os.listdir(out))
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("afsmc: error: --out") and "unreadable" in err and "--fresh" in err
    assert sorted(os.listdir(out)) == listing  # nothing written or deleted
    # --fresh discards the sweep and reruns it from scratch: the same samples again
    shutil.copy(os.path.join(out, "samples.parquet"), tmp_path / "old.parquet")
    assert sweep_cli.main(["--config", cfg, "--out", out, "--fresh", "--quiet"]) == 0
    pd.testing.assert_frame_equal(_samples(out), ref)


def test_a_resume_at_another_code_version_is_refused_unless_mixed_is_allowed(tmp_path, capsys, monkeypatch):
    """Each chunk records the code that made it. A resume at another code version names both versions and offers
    --fresh and --allow-mixed, writing nothing; --allow-mixed continues and summary.json counts each version's
    chunks. The code version is faked (two source hashes); the real one is provenance.code_version()."""
    import json

    import numpy as np

    from afsmc_jax.runtime import provenance

    old = {"commit": "a" * 40, "dirty": False, "source": "1" * 64}
    new = {"commit": "b" * 40, "dirty": True, "source": "2" * 64}
    cfg = write_cfg(tmp_path / "tiny.toml")
    out = str(tmp_path / "s")
    spec = sampling.load_sweep(cfg)
    # the old code makes one chunk in three (worker 0 of 3), then stops
    sweep.run_sweep(spec, out, progress=None, worker=(0, 3), code=old)
    with np.load(os.path.join(out, "chunks", sorted(os.listdir(os.path.join(out, "chunks")))[0])) as d:
        assert str(d["code_source"]) == old["source"] and str(d["code_commit"]) == old["commit"]
    monkeypatch.setattr(provenance, "code_version", lambda: new)
    listing = sorted(os.listdir(out)), sorted(os.listdir(os.path.join(out, "chunks")))
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("afsmc: error: --out") and "--fresh" in err and "--allow-mixed" in err
    assert "commit aaaaaaaaaaaa, source 111111111111" in err
    assert "commit bbbbbbbbbbbb (+ uncommitted changes), source 222222222222" in err
    assert (sorted(os.listdir(out)), sorted(os.listdir(os.path.join(out, "chunks")))) == listing  # nothing written
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet", "--allow-mixed"]) == 0
    with open(os.path.join(out, "summary.json")) as fh:
        code = json.load(fh)["code"]
    assert code["mixed"] and code["chunks_by_source"] == {old["source"]: 1, new["source"]: 2}
    assert [v["source"] for v in code["versions"]] == [old["source"], new["source"]]
    # once the mix is recorded, resuming at either recorded version needs no flag; a third version is refused again
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet"]) == 0
    monkeypatch.setattr(provenance, "code_version", lambda: {**new, "source": "3" * 64})
    assert sweep_cli.main(["--config", cfg, "--out", out, "--quiet"]) == 2
