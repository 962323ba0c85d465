"""The tuning loop's bookkeeping (afsmc_jax.studies.tune), without compiling a simulation: the training, validation
and held-out samples are disjoint, ``resample`` draws fresh disjoint training batches, the tuned gains are the
best-validation iterate of log.csv, and ``patience`` stops the loop.

The loop's gradient and validation loss are replaced by scripted stand-ins (monkeypatch): what is tested is
:func:`afsmc_jax.studies.tune.training.optimise` and the report's files, not the simulation (tests/test_tune.py has
the gradient checks and the command).
"""

from __future__ import annotations

import csv
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.studies import objective as om
from afsmc_jax.studies import tune
from afsmc_jax.studies.sampling import draw
from afsmc_jax.studies.tune import training

CONFIG = """
[sim]
t_final = 0.05

[sample."estimate.a_D"]
dist = "uniform"
low = 0.8
high = 1.0

[sample."plant.m"]
dist = "uniform"
low = 100.0
high = 200.0

[tune]
train = 4
validation = 5
heldout = 6
iterations = 12
patience = 3
checkpoint = "off"
"""

# validation losses of iterations 0, 1, ...: best at iteration 4, then three without improvement
VAL = [5.0, 4.0, 3.0, 3.5, 2.5, 2.6, 2.55, 2.7, 1.0, 0.5]


@pytest.fixture
def cfg_path(tmp_path):
    p = tmp_path / "tune.toml"
    p.write_text(CONFIG)
    return str(p)


def _rows(spec, n):
    d = draw(spec, np.arange(n))
    return {tuple(np.round([d[p.target][i] for p in spec.params], 12)) for i in range(n)}


@pytest.mark.parametrize("resample", [False, True])
def test_train_validation_heldout_samples_are_disjoint(cfg_path, resample):
    ts = tune.load_tune(cfg_path, [f"tune.resample={'true' if resample else 'false'}"])
    o = ts.options
    n_train = o["train"] * (o["iterations"] + 1 if resample else 1)
    assert ts.train.n == n_train
    seeds = {ts.train.seed, ts.validation.seed, ts.heldout.seed}
    assert len(seeds) == 3
    tr, va, ho = _rows(ts.train, n_train), _rows(ts.validation, o["validation"]), _rows(ts.heldout, o["heldout"])
    assert len(tr) == n_train and len(va) == o["validation"] and len(ho) == o["heldout"]  # no repeats inside a set
    assert not (tr & va) and not (tr & ho) and not (va & ho)


class _Script:
    """Stand-ins for the compiled gradient and validation loss; records the training batches it is given."""

    def __init__(self, ts):
        self.ts, self.it, self.train_indices = ts, 0, []

    def batch(self, spec, indices):
        if spec is self.ts.train:
            self.train_indices.append(np.asarray(indices).tolist())
        return ("batch", spec.name, tuple(np.asarray(indices).tolist()))

    def aux(self, n):
        ok = jnp.ones(n, bool)
        return training.Aux(jnp.zeros(n), None, ok, jnp.full(n, jnp.inf))

    def grad(self, setup, space, obj, raw, sc, scales):
        g = jax.tree_util.tree_map(jnp.ones_like, raw)  # every raw coordinate moves each iteration
        return jnp.asarray(1.0), self.aux(4), g

    def evaluate(self, setup, space, obj, raw, sc, scales):
        if sc[1] != self.ts.validation.name:  # the scale calibration on the first training batch
            return jnp.asarray(1.0), self.aux(4)
        v = VAL[self.it] if self.it < len(VAL) else 0.0
        self.it += 1
        return jnp.asarray(v), self.aux(5)


def _optimise(monkeypatch, ts):
    s = _Script(ts)
    monkeypatch.setattr(training, "batch", s.batch)
    monkeypatch.setattr(training, "grad_fn", lambda mode: s.grad)
    monkeypatch.setattr(training, "evaluate", s.evaluate)
    monkeypatch.setattr(training, "calibrate", lambda aux: om.unit_scales())
    return training.optimise(ts, progress=None), s


def test_patience_stops_and_the_best_validation_iterate_is_kept_in_log_and_tuned_toml(cfg_path, tmp_path, monkeypatch):
    ts = tune.load_tune(cfg_path)
    res, s = _optimise(monkeypatch, ts)
    assert [r["iteration"] for r in res.rows] == list(range(8))  # best at 4, patience 3: stops after iteration 7
    assert [r["val_loss"] for r in res.rows] == VAL[:8]
    assert res.best_iteration == 4
    cols = tune.columns(ts.space, res.raw_best)
    best_row = res.rows[4]
    assert cols == {k: best_row[k] for k in cols}
    assert cols != {k: res.rows[-1][k] for k in cols}  # not the last iterate
    assert all(cols != {k: r[k] for k in cols} for j, r in enumerate(res.rows) if j != 4)

    tune.write_log(str(tmp_path / "log.csv"), res.rows)
    with open(tmp_path / "log.csv") as fh:
        log = list(csv.DictReader(fh))
    best = min(log, key=lambda r: float(r["val_loss"]))
    assert int(best["iteration"]) == res.best_iteration
    ctrl = tune.controller_table(ts, res.raw_best)
    tuned = tomllib.loads(tune.tuned_toml(ts, res, ctrl))["controller"]
    for name in ("lam", "A"):  # shared gains: one number each in tuned.toml and one column in log.csv
        assert tuned[name] == pytest.approx(float(best[name]), rel=1e-12)


def test_resample_draws_a_fresh_disjoint_training_batch_each_iteration(cfg_path, monkeypatch):
    ts = tune.load_tune(cfg_path, ["tune.resample=true", "tune.patience=100", "tune.iterations=4"])
    res, s = _optimise(monkeypatch, ts)
    B = ts.options["train"]
    assert len(res.rows) == 5
    assert s.train_indices == [list(range(it * B, (it + 1) * B)) for it in range(5)]
    flat = [i for b in s.train_indices for i in b]
    assert len(set(flat)) == len(flat) and max(flat) < ts.train.n

    ts = tune.load_tune(cfg_path, ["tune.patience=100", "tune.iterations=4"])
    _, s = _optimise(monkeypatch, ts)
    assert s.train_indices == [list(range(B))]  # the fixed training set: drawn once, reused every iteration
