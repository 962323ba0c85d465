"""Outputs appear whole or not at all; strict JSON."""

import json
import math
import os

import numpy as np
import pytest

from afsmc_jax.runtime.fileio import (
    OWNED,
    OutputError,
    check_out,
    json_safe,
    owned,
    publish_dir,
    staging_dir,
    write_json,
)


def test_json_safe_maps_non_finite_and_numpy_scalars():
    obj = {"a": float("inf"), 1: [np.float32(2.5), -math.inf, float("nan")], "n": np.int64(3)}
    assert json_safe(obj) == {"a": None, "1": [2.5, None, None], "n": 3}
    assert json_safe(obj, "string") == {"a": "inf", "1": [2.5, "-inf", "nan"], "n": 3}
    with pytest.raises(ValueError, match="nonfinite"):
        json_safe(obj, "zero")


def test_write_json_is_strict_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "x.json"
    write_json(str(path), {"v": float("nan")})
    assert json.loads(path.read_text()) == {"v": None}
    assert os.listdir(tmp_path) == ["x.json"]


def _stage(out, files):
    with staging_dir(str(out)) as tmp:
        for name, text in files.items():
            os.makedirs(os.path.dirname(os.path.join(tmp, name)), exist_ok=True)
            with open(os.path.join(tmp, name), "w") as fh:
                fh.write(text)
        publish_dir(tmp, str(out), last="summary.json")


def _listing(out):
    return sorted(n for n in os.listdir(out) if n != OWNED)


def test_publish_new_then_replace_and_remove_only_its_own_stale_entries(tmp_path):
    out = tmp_path / "run"
    _stage(out, {"a.txt": "1", "summary.json": "{}", "sub/b.txt": "2"})
    assert _listing(out) == ["a.txt", "sub", "summary.json"]
    assert owned(str(out)) == {"a.txt", "sub", "summary.json"}
    # replacing: entries updated; a file the user put there is not ours and stays
    (out / "notes.txt").write_text("mine")
    _stage(out, {"a.txt": "new", "summary.json": '{"v": 1}', "sub/b.txt": "3"})
    assert (out / "a.txt").read_text() == "new" and (out / "sub" / "b.txt").read_text() == "3"
    # an entry the previous run wrote and this one does not is stale: removed; the user's file survives
    _stage(out, {"a.txt": "x", "summary.json": "{}"})
    assert _listing(out) == ["a.txt", "notes.txt", "summary.json"]
    assert (out / "notes.txt").read_text() == "mine"
    # nothing staged is left beside the output
    assert sorted(os.listdir(tmp_path)) == ["run"]


def test_a_non_empty_directory_afsmc_did_not_write_is_refused(tmp_path):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "data.csv").write_text("keep")
    with pytest.raises(OutputError, match="--out.*not written by afsmc"):
        check_out(str(out))
    with pytest.raises(OutputError):
        _stage(out, {"summary.json": "{}"})
    assert sorted(os.listdir(out)) == ["data.csv"] and sorted(os.listdir(tmp_path)) == ["theirs"]
    check_out(str(tmp_path / "new"))  # a new or empty directory is fine
    (tmp_path / "empty").mkdir()
    check_out(str(tmp_path / "empty"))


def test_failure_while_staging_leaves_previous_output(tmp_path):
    out = tmp_path / "run"
    _stage(out, {"summary.json": '{"ok": true}'})
    with pytest.raises(RuntimeError):
        with staging_dir(str(out)) as tmp:
            with open(os.path.join(tmp, "summary.json"), "w") as fh:
                fh.write("half")
            raise RuntimeError("late bad input")
    kept = json.loads((out / "summary.json").read_text())
    assert kept["ok"] is True and "versions" in kept  # the first run's file, as it published it
    assert sorted(os.listdir(tmp_path)) == ["run"]


def test_every_published_data_file_names_the_code_that_wrote_it(tmp_path):
    """publish_dir gives each JSON data file (a dict) the versions record of the command -- its versions.json where
    it wrote one -- and leaves configs, manifests, chunks, non-dicts and files that carry their own record alone."""
    out = tmp_path / "out"
    rec = {"git": {"commit": "abc", "dirty": False, "code": "c0de"}}
    with staging_dir(str(out)) as tmp:
        files = {
            "versions.json": rec,
            "results.json": {"x": 1.5},
            "config.json": {"sim": {"dt": 1e-3}},
            "rows.json": [1, 2],
            "own.json": {"versions": {"git": {"commit": "other"}}},
            "sub/worstcase.json": {"worst": 2.0},
            "sub/chunks/c0.json": {"n": 3},
            "sub/manifest.json": {"n": 3},
        }
        for name, data in files.items():
            os.makedirs(os.path.dirname(os.path.join(tmp, name)), exist_ok=True)
            with open(os.path.join(tmp, name), "w") as fh:
                json.dump(data, fh)
        publish_dir(tmp, str(out))
    read = {name: json.loads((out / name).read_text()) for name in files}
    assert read["results.json"] == {"x": 1.5, "versions": rec}
    assert read["sub/worstcase.json"] == {"worst": 2.0, "versions": rec}
    for name in ("config.json", "rows.json", "own.json", "sub/chunks/c0.json", "sub/manifest.json", "versions.json"):
        assert read[name] == files[name], name
