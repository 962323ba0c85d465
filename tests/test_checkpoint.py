"""Resumable units (afsmc_jax.runtime.checkpoint): a checkpoint names its config and code, a resume at another
config or code version refuses unless allowed (and then records the mix), the output it is written into lists it as
the command's own entry, and the published output replaces it; the worst-case ascent resumed from a checkpoint is the
ascent an uninterrupted run makes, bit for bit."""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import StopAfter, Stopped

from afsmc_jax.runtime import fileio
from afsmc_jax.runtime.checkpoint import NAME, Checkpoint, CheckpointError, fingerprint
from afsmc_jax.studies.worstcase.ascent import ascend

CODE_A = {"commit": "a" * 40, "dirty": False, "source": "1" * 64}
CODE_B = {"commit": "b" * 40, "dirty": True, "source": "2" * 64}
HASH = fingerprint({"config": 1})


def _saved(out, code=CODE_A, config_hash=HASH):
    ck = Checkpoint(out, "tune", config_hash, code=code, every_s=0)
    tree = {"x": jnp.arange(3.0), "n": jnp.asarray(2, jnp.int32)}
    assert ck.save({"iteration": 4, "best": float("inf"), "row": [float("nan"), 1.5]}, {"state": tree})
    return tree


def test_a_checkpoint_round_trips_its_state_exactly(tmp_path):
    tree = _saved(str(tmp_path))
    ck = Checkpoint(str(tmp_path), "tune", HASH, code=CODE_A)
    assert ck.resumed and ck.meta["iteration"] == 4 and ck.meta["best"] == float("inf")
    assert np.isnan(ck.meta["row"][0]) and ck.meta["row"][1] == 1.5
    back = ck.tree("state", {"x": 0.0, "n": 0})
    assert back["n"].dtype == tree["n"].dtype and np.array_equal(back["x"], tree["x"])
    assert ck.codes == [CODE_A]


def test_another_code_version_is_refused_naming_both_unless_allowed(tmp_path):
    _saved(str(tmp_path))
    with pytest.raises(CheckpointError) as exc:
        Checkpoint(str(tmp_path), "tune", HASH, code=CODE_B)
    msg = str(exc.value)
    assert msg.startswith("--out:") and "aaaaaaaaaaaa" in msg and "bbbbbbbbbbbb (+ uncommitted changes)" in msg
    assert "--fresh" in msg and "--allow-mixed" in msg
    ck = Checkpoint(str(tmp_path), "tune", HASH, code=CODE_B, allow_mixed=True)
    assert ck.resumed and ck.codes == [CODE_A, CODE_B]
    ck.save({"iteration": 5}, force=True)  # the mix stays recorded in the file
    assert Checkpoint(str(tmp_path), "tune", HASH, code=CODE_B).codes == [CODE_A, CODE_B]


def test_another_config_or_kind_is_refused_and_fresh_ignores_the_file(tmp_path):
    _saved(str(tmp_path))
    with pytest.raises(CheckpointError, match="different config"):
        Checkpoint(str(tmp_path), "tune", fingerprint({"config": 2}), code=CODE_A)
    with pytest.raises(CheckpointError, match="not a checkpoint of afsmc worstcase"):
        Checkpoint(str(tmp_path), "worstcase", HASH, code=CODE_A)
    assert not Checkpoint(str(tmp_path), "tune", fingerprint({"config": 2}), code=CODE_B, fresh=True).resumed
    (tmp_path / NAME).write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="unreadable"):
        Checkpoint(str(tmp_path), "tune", HASH, code=CODE_A)


def test_the_checkpoint_is_the_commands_entry_and_the_published_output_removes_it(tmp_path):
    out = tmp_path / "out"
    _saved(str(out))
    fileio.check_out(str(out))  # the directory is afsmc's own: a rerun may write there
    assert NAME in fileio.owned(str(out))
    with fileio.staging_dir(str(out)) as tmp:
        fileio.write_json(os.path.join(tmp, "tune.json"), {"done": True})
        fileio.write_json(os.path.join(tmp, "versions.json"), {"git": None})
        fileio.publish_dir(tmp, str(out), last="tune.json", command="afsmc tune")
    assert sorted(os.listdir(out)) == [fileio.OWNED, "tune.json", "versions.json"]
    # a user's directory is never written into
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(fileio.OutputError):
        Checkpoint(str(mine), "tune", HASH, code=CODE_A, every_s=0).save({"iteration": 0})
    assert os.listdir(mine) == ["notes.txt"]


def test_saves_are_throttled(tmp_path):
    ck = Checkpoint(str(tmp_path), "tune", HASH, code=CODE_A, every_s=3600)
    assert ck.save({"iteration": 0})  # the first save is due
    assert not ck.save({"iteration": 1}) and ck.save({"iteration": 2}, force=True)
    assert json.loads(str(np.load(tmp_path / NAME)["__meta__"]))["iteration"] == 2


def _bowl(u):
    """A synthetic objective with a non-finite gradient at some points (the apply_if_finite path)."""
    J = -jnp.sum((u - 0.3) ** 2, axis=-1)
    g = -2 * (u - 0.3)
    g = jnp.where(u[:, :1] > 0.95, jnp.nan, g)
    return J, {"ok": J > -0.5}, g


def test_a_resumed_ascent_is_the_uninterrupted_one(tmp_path):
    op = {"name": "adam", "learning_rate": 0.05, "schedule": "cosine", "final_fraction": 0.1,
          "max_consecutive_errors": 3}  # fmt: skip
    u0 = np.random.default_rng(0).uniform(size=(5, 2))
    u0[0, 0] = 0.97
    whole = ascend(_bowl, u0, op, 12)
    ck = Checkpoint(str(tmp_path), "worstcase", HASH, code=CODE_A, every_s=0)
    with pytest.raises(Stopped):
        ascend(_bowl, u0, op, 12, progress=StopAfter(7), checkpoint=ck)
    ck = Checkpoint(str(tmp_path), "worstcase", HASH, code=CODE_A, every_s=0)
    assert ck.meta["iteration"] == 7  # the state before the iteration that was stopped
    resumed = ascend(_bowl, u0, op, 12, checkpoint=ck)
    assert resumed.timings["resumed_at"] == 7
    for name in ("u", "J", "grad", "skipped", "best_u", "best_J", "best_iteration"):
        assert np.array_equal(getattr(resumed, name), getattr(whole, name), equal_nan=True), name
    assert np.array_equal(resumed.aux["ok"], whole.aux["ok"])
    # the finished ascent is in the file: a rerun that stopped after it (in the confirmation) does not ascend again
    done = ascend(lambda u: pytest.fail("evaluated again"), u0, op, 12,
                  checkpoint=Checkpoint(str(tmp_path), "worstcase", HASH, code=CODE_A))  # fmt: skip
    assert np.array_equal(done.J, whole.J) and done.timings["resumed_at"] == 13
