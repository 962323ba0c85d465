"""Min-max tuning (``[tune.minmax]``, studies/tune/minmax.py): the config's checks, the worst points entering the
training set (their loss computed by the search's route and by the training batch's route agree), and the before /
after report of ``afsmc tune``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from afsmc_jax.app import tune as tune_cli
from afsmc_jax.studies import tune
from afsmc_jax.studies.tune import minmax

TINY = """
[sim]
t_final = 0.05
dt = 1.0e-3
reach_tol = 1.0e3  # 50 ms runs are still reaching: the held-out statistics are not the settle test's subject

[sweep]
classify = "none"

[sample."estimate.a_D"]
dist = "uniform"
low = 0.8
high = 1.0

[sample."estimate.a_B"]
dist = "uniform"
low = 0.6
high = 0.8

[tune]
train = 3
validation = 3
heldout = 3
iterations = 2
patience = 5
mode = "forward"

[tune.minmax]
every = 1
points = 2
starts = 4
iterations = 2
"""


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("minmax") / "tiny.toml"
    p.write_text(TINY)
    return str(p)


@pytest.mark.parametrize(
    "sets, key",
    [
        (["tune.minmax.points=5"], "tune.minmax.points"),  # more points than starts
        (["tune.minmax.every=-1"], "tune.minmax.every"),
        (["tune.minmax.evry=3"], "tune.minmax.evry"),
        (["tune.minmax.every=0", "tune.minmax.report=false"], "tune.minmax.every"),
        (['tune.minmax.optimizer.name="lbfgs"'], "tune.minmax.optimizer.name"),
        (["tune.minmax.coverage=1.0"], "tune.minmax.coverage"),
    ],
)
def test_bad_minmax_config_names_the_key(tiny_path, sets, key):
    with pytest.raises(tune.spec.ConfigError) as ei:
        tune.load_tune(tiny_path, sets)
    assert ei.value.key == key, ei.value


def test_a_choice_table_has_no_box_to_search(tmp_path):
    p = tmp_path / "choice.toml"
    p.write_text(TINY.replace('dist = "uniform"\nlow = 0.8\nhigh = 1.0', 'dist = "choice"\nvalues = [0.8, 1.0]'))
    with pytest.raises(tune.spec.ConfigError) as ei:
        tune.load_tune(str(p))
    assert ei.value.key == 'sample."estimate.a_D".dist', ei.value


@pytest.mark.slow
def test_worst_points_change_the_training_loss(tiny_path):
    ts = tune.load_tune(tiny_path)
    res = tune.optimise(ts, progress=None)
    # without [tune.minmax] iteration 0 sees the training samples only: same gains, same validation, other loss
    plain = tune.optimise(tune.load_tune(tiny_path, ["tune.minmax.every=0"]), progress=None)
    assert plain.searches == [] and "worst_loss" not in plain.rows[0]
    assert plain.rows[0]["val_loss"] == pytest.approx(res.rows[0]["val_loss"], rel=1e-12)
    assert plain.rows[0]["loss"] != pytest.approx(res.rows[0]["loss"], rel=1e-6)
    # the mean over train + worst points: (3 L_train + 2 L_worst) / 5 with L_worst >= the mean of the training set
    assert res.rows[0]["loss"] >= plain.rows[0]["loss"]


@pytest.mark.slow  # ~70 s on 2 cores: the command end to end; the searches' pieces are tested above, fast
def test_afsmc_tune_reports_the_worst_case_before_and_after(tiny_path, tmp_path, capsys):
    out = tmp_path / "run"
    assert tune_cli.main(["--config", tiny_path, "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "worst case before" in err and "worst case after" in err
    wc = json.loads((out / "worstcase.json").read_text())
    assert len(wc["searches"]) == 3
    for label, own in (("before", "at_initial_gains"), ("after", "at_tuned_gains")):
        # the worst point's loss, re-evaluated by a plain forward pass at its own gains, is what the search found
        assert wc[label][own]["loss"] == pytest.approx(wc[label]["worst_loss"], rel=1e-9)
        assert set(wc[label]["worst_point"]) == {"estimate.a_D", "estimate.a_B"}
    # the search is a maximisation: at each gains its worst point is no better than the other search's point
    assert wc["before"]["worst_loss"] >= wc["after"]["at_initial_gains"]["loss"] - 1e-9
    assert wc["after"]["worst_loss"] >= wc["before"]["at_tuned_gains"]["loss"] - 1e-9
    summary = json.loads((out / "tune.json").read_text())
    searches = summary["minmax_searches"]
    # a search at every iteration (every = 1), each keeping 2 points inside the box, worst first
    assert [s["iteration"] for s in searches] == [0, 1, 2]
    lo, hi = np.array([[0.8, 0.6]]), np.array([[1.0, 0.8]])
    for s in searches:
        x = np.asarray(s["points"])
        assert x.shape == (2, 2) and np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        assert s["losses"][0] == max(s["losses"])
    # the same loss by two routes: the ascent's (scenario_at over the box, at the search) and the training batch's
    # (the joined Scenario through loss_fn, log.csv's worst_loss at the same iteration and gains)
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    for s, row in zip(searches, rows, strict=True):
        assert float(row["worst_loss"]) == pytest.approx(s["worst_loss"], rel=1e-9)
        assert float(row["worst_loss"]) >= float(row["loss"])  # worse than the set's mean, which includes them
    ts = tune.load_tune(tiny_path)
    mm = minmax.prepare(ts)
    assert mm.box.names == ("estimate.a_D", "estimate.a_B")


@pytest.mark.slow  # ~22 s; the L-BFGS run of tests/test_tune.py runs by default
def test_lbfgs_never_raises_the_training_loss(tiny_path):
    """tune.optimizer.name = "lbfgs": the backtracking line search accepts a step only if the (deterministic, fixed
    set) training loss decreases, and a step it cannot find stops the run ("stalled") rather than being taken; so
    the loss in the log is non-increasing, and the first step improves it. ``polish``: the same after Adam."""
    ts = tune.load_tune(
        tiny_path, ['tune.optimizer.name="lbfgs"', "tune.minmax.every=0", "tune.iterations=3", "tune.patience=10"]
    )
    res = tune.optimise(ts, progress=None)
    losses = [r["loss"] for r in res.rows]
    assert 2 <= len(losses) <= 4 and res.timings["stopped"] in ("budget", "stalled")
    assert len(losses) == 4 or res.timings["stopped"] == "stalled"
    assert all(b <= a * (1 + 1e-12) for a, b in zip(losses, losses[1:], strict=False)), losses
    assert losses[1] < losses[0]
    assert {r["phase"] for r in res.rows} == {"lbfgs"}
    # adam for 2 iterations, then L-BFGS from the adam iterate (the switch happens before iteration 2's update)
    ts = tune.load_tune(
        tiny_path, ["tune.optimizer.polish=2", "tune.minmax.every=0", "tune.iterations=2", "tune.patience=10"]
    )
    res = tune.optimise(ts, progress=None)
    phases = [r["phase"] for r in res.rows]
    assert phases[:2] == ["adam", "adam"] and set(phases[2:]) == {"lbfgs"} and res.timings["lbfgs_from"] == 2
    polished = [r["loss"] for r in res.rows[2:]]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(polished, polished[1:], strict=False)), polished
    for sets, key in (
        (["tune.optimizer.memory=0"], "tune.optimizer.memory"),
        (['tune.optimizer.name="lbfgs"', "tune.resample=true"], "tune.optimizer.name"),
        (["tune.optimizer.polish=3", "tune.resample=true"], "tune.optimizer.polish"),
    ):
        with pytest.raises(tune.spec.ConfigError) as ei:
            tune.load_tune(tiny_path, sets)
        assert ei.value.key == key
