"""Gradient-based tuning (afsmc_jax.studies.tune, afsmc_jax.studies.objective): finite-difference checks of the
gradient through the simulation for every tunable parameter, divergence handling, the objective's aggregates, and
``afsmc tune``.

Compile time dominates (35-80 s for the reverse-mode gradient on 2 shared cores, twice that with the nested
checkpointing), so every simulation test here uses ONE tiny tune config (3 samples x 50 steps, no checkpointing):
the gradient and forward functions are module-level ``jax.jit``s with (setup, space, objective) static, so the FD
test and the CLI test share the compiled code. The checkpointed gradient and forward mode are ``slow`` tests.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import StopAfter, Stopped

from afsmc_jax import config as cfgmod
from afsmc_jax.app import tune as tune_cli
from afsmc_jax.studies import objective as om
from afsmc_jax.studies import tune
from afsmc_jax.studies.sampling import load_sweep, nominal
from afsmc_jax.studies.sampling.spec import config_hash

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
checkpoint = "off"   # the nested remat doubles the compile time; test_checkpointed_gradient_is_the_same covers it

[tune.params.lam]
share = "group"
[tune.params.A]
share = "shared"
[tune.params.widths]
share = "axis"
[tune.params.gamma]
share = "shared"
[tune.params.centers]
share = "shared"
"""


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("tune") / "tiny.toml"
    p.write_text(TINY)
    return str(p)


def _flat(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return np.concatenate([np.asarray(x).ravel() for x in leaves])


def _fd_check(f, raw, grad, h=1e-5, rtol=2e-4):
    """Central differences of the scalar f along every raw coordinate of every parameter vs ``grad``."""
    scale = np.max(np.abs(_flat(grad)))
    for name in raw:
        g = np.asarray(grad[name]).ravel()
        for j in range(g.size):

            def at(d, name=name, j=j):
                r = dict(raw)
                r[name] = (jnp.ravel(raw[name]).at[j].add(d)).reshape(raw[name].shape)
                return float(f(r))

            fd = (at(h) - at(-h)) / (2 * h)
            assert abs(fd - g[j]) <= rtol * abs(g[j]) + 1e-6 * scale, (name, j, fd, g[j])


# --------------------------------------------------------------------------------------------------
# objective (no simulation)


def test_aggregates():
    L = jnp.array([1.0, 2.0, 3.0, 10.0])
    assert float(om.cvar(L, 0.0)) == pytest.approx(4.0)
    assert float(om.cvar(L, 0.75)) == pytest.approx(10.0)
    assert float(om.cvar(L, 0.5)) == pytest.approx(6.5)
    assert float(om.cvar(L, 0.625)) == pytest.approx((10.0 + 0.5 * 3.0) / 1.5)  # fractional boundary sample
    sm = [float(om.smoothmax(L, t)) for t in (100.0, 1.0, 0.01)]
    assert 4.0 <= sm[1] <= 10.0 and sm[0] == pytest.approx(4.0, rel=0.05) and sm[2] == pytest.approx(10.0, abs=0.02)
    g = jax.grad(lambda x: om.cvar(x, 0.5))(L)
    np.testing.assert_allclose(np.asarray(g), [0, 0, 0.5, 0.5])
    # aggregate() dispatches on the objective's choice; CVaR's default level is 0.9 (the worst 10 %)
    L20 = jnp.arange(20.0)
    assert float(om.aggregate(om.Objective(), L20)) == pytest.approx(9.5)
    assert float(om.aggregate(om.Objective(aggregate="cvar"), L20)) == pytest.approx(18.5)
    assert float(om.aggregate(om.Objective(aggregate="smoothmax"), L)) == pytest.approx(sm[1])


def test_combine_weights_every_term_by_its_scale():
    # J = sum_j w_j term_j / scale_j, per-axis terms averaged over the axes, with every weight and scale distinct
    B = 2
    rng = np.random.default_rng(1)
    shape = lambda name: (6, B) if name in ("effort", "chattering") else (B,)  # noqa: E731
    terms = om.SampleTerms(*(jnp.asarray(rng.uniform(1, 2, shape(name))) for name in om.SampleTerms._fields))
    scales = om.Scales(*(jnp.asarray(rng.uniform(1, 3, np.shape(v))) for v in om.unit_scales()))
    w = dict(w_platform=0.7, w_angles=0.3, w_effort=0.11, w_chattering=0.13, w_vibration=0.17)
    w_steady = dict(w_platform_steady=0.19, w_angles_steady=0.23)
    J = np.asarray(om.combine(om.Objective(**w, **w_steady, split=True), terms, scales))
    t, sc = terms._asdict(), scales._asdict()
    expect = sum(
        ww * (np.mean(t[n] / sc[n][:, None], axis=0) if n in ("effort", "chattering") else t[n] / sc[n])
        for n, ww in ((k[2:], v) for k, v in {**w, **w_steady}.items())
    )
    np.testing.assert_allclose(J, expect, rtol=1e-12)


def test_failed_samples_never_give_nan_gradients():
    """A sample that failed at its first step (n = 0: the textbook x / n is 0 / 0) and one with huge frozen metrics:
    the loss and its gradient stay finite (the double-where of objective.sample_terms / failure_cost), and a
    failure costs penalty (1 + (T - t_fail) / T)."""
    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    B = 3
    met = metrics.init(jnp.float64, (B,))
    big = jnp.array([1.0, 1e300, 1.0])
    met = met._replace(
        n=jnp.array([10.0, 10.0, 0.0]),
        sum_pe2=jnp.stack([big, big]),
        sum_e2=jnp.ones((6, B)) * big,
        sum_u2=jnp.ones((6, B)) * big,
        tv_u=jnp.ones((6, B)) * big,
        sum_q2=jnp.ones((4, B)) * big,
    )
    plant = jax.tree_util.tree_map(lambda x: jnp.full((B,), x, jnp.float64), BoomParams())
    obj = om.Objective()

    def f(scale):
        sol = type("Sol", (), {})()
        sol.status = jnp.array([0, 2, 1])
        sol.t_fail = jnp.array([jnp.inf, 0.02, 0.001])
        sol.metrics = jax.tree_util.tree_map(lambda x: x * scale, met)._replace(n=met.n)
        L, _, _ = om.per_sample_loss(obj, sol, plant, 1e-3, 0.05, om.unit_scales())
        return om.aggregate(obj, L), L

    (v, L), g = jax.value_and_grad(f, has_aux=True)(1.0)
    assert np.all(np.isfinite(np.asarray(L))) and np.isfinite(float(g)) and float(g) != 0.0
    assert float(L[1]) == pytest.approx(obj.penalty * (1 + 0.6))
    assert float(L[2]) == pytest.approx(obj.penalty * (1 + 0.98))


# --------------------------------------------------------------------------------------------------
# parameter transforms


def test_transforms_honour_bounds_and_order():
    space = tune.ParamSpace(
        (
            tune.Tunable("lam", "axis", 10.0, 500.0),
            tune.Tunable("centers", "group", 0.01, 1.0),
            tune.Tunable("widths", "full", 0.01, 2.0),
        )
    )
    for u in (-60.0, 0.0, 60.0):
        raw = {"lam": jnp.full(6, u), "centers": jnp.full((2, 5), u), "widths": jnp.full((6, 5), u)}
        ex = tune.expanded(space, raw)
        assert np.all(np.asarray(ex["lam"]) >= 10.0) and np.all(np.asarray(ex["lam"]) <= 500.0)
        assert np.all(np.diff(np.asarray(ex["centers"]), axis=1) > 0)
        assert ex["widths"].shape == (6, 5) and np.all(np.asarray(ex["widths"]) <= 2.0)
    gains = nominal(
        tune.sample_spec(  # the paper's gains round-trip exactly
            cfgmod.defaults() | {"sample": {"estimate.a_B": {"dist": "fixed", "value": 0.7}}}, 1, 0, "x"
        )
    )[1].gains
    raw = tune.init_raw(space, gains)
    ex = tune.expanded(space, raw)
    np.testing.assert_allclose(np.asarray(ex["lam"]), np.asarray(gains.lam), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ex["centers"]), np.asarray(gains.centers), atol=1e-12)
    np.testing.assert_allclose(np.asarray(ex["widths"]), np.asarray(gains.widths), rtol=1e-12)


# --------------------------------------------------------------------------------------------------
# gradients through the simulation


def test_reverse_gradient_matches_finite_differences(tiny_path):
    """lam (per group), A, widths (per axis), gamma, centres: reverse mode through the checkpointed scan vs central
    differences, at the paper's gains, on a batch whose first sample diverges (a_B = 1.3: negative net stiffness)."""
    ts = tune.load_tune(tiny_path)
    sc = tune.batch(ts.train, np.arange(3))
    sc = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B.at[0].set(1.3)))
    raw = tune.init_raw(ts.space, nominal(ts.train)[1].gains)
    _, aux = tune.evaluate(ts.setup, ts.space, ts.objective, raw, sc, om.unit_scales())
    assert list(np.asarray(aux.ok)) == [False, True, True]
    # the simulator freezes the diverged sample, so its metrics (and final state) stay finite
    from afsmc_jax.core.batch import simulate_batch_last

    sol = simulate_batch_last(ts.setup, sc)  # same compiled function as the CLI test's held-out sweeps
    assert int(sol.status[0]) != 0 and 0 < float(sol.t_fail[0]) < 0.05
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves((sol.metrics, sol.final)))
    scales = tune.calibrate(aux)
    v, aux, g = tune.value_and_grad_reverse(ts.setup, ts.space, ts.objective, raw, sc, scales)
    # every parameter gets a gradient; a coordinate whose derivative is zero to rounding (one axis's width, ~1e-17 of
    # the largest entry) comes out 0 through the fused step's adjoint and as rounding residue through the XLA step
    assert np.all(np.isfinite(_flat(g))) and all(np.any(np.asarray(a) != 0) for a in g.values())
    assert np.isfinite(float(v)) and float(aux.per_sample[0]) >= ts.objective.penalty

    def f(r):
        return tune.evaluate(ts.setup, ts.space, ts.objective, r, sc, scales)[0]

    _fd_check(f, raw, g)


def test_auto_mode_and_checkpoint_are_chosen_by_cost(tiny_path):
    """mode "auto" through the XLA loop: forward mode up to FORWARD_MAX_TANGENTS raw scalars, reverse beyond; where
    the fused step runs (its reverse mode is its own adjoint): reverse mode for any number; checkpoint "auto": every
    step rematerialised when the batch's stored steps fit the budget (3 samples x 50 steps do), nested sqrt(n)
    blocks when they do not. Nothing is compiled."""
    from afsmc_jax.core import simulate as loop
    from afsmc_jax.native import fused

    xla = 'sim.kernel="xla"'
    few = 'tune.params={lam={share="group"}, A={share="shared"}}'  # 2 + 1 raw scalars
    assert tune.load_tune(tiny_path, [few, 'tune.mode="auto"', xla]).options["mode"] == "forward"
    four = 'tune.params={lam={share="group"}, A={share="group"}}'  # 2 + 2 = FORWARD_MAX_TANGENTS raw scalars
    assert loop.FORWARD_MAX_TANGENTS == 4
    assert tune.load_tune(tiny_path, [four, 'tune.mode="auto"', xla]).options["mode"] == "forward"
    ts = tune.load_tune(tiny_path, ['tune.mode="auto"', 'tune.checkpoint="auto"', xla])  # 2 + 1 + 6 raw scalars
    assert ts.options["mode"] == "reverse" and ts.setup.checkpoint == 50
    fused_runs = fused.available()
    assert tune.load_tune(tiny_path, [few, 'tune.mode="auto"']).options["mode"] == (
        "reverse" if fused_runs else "forward"
    )
    ts = tune.load_tune(tiny_path, ['tune.mode="auto"', 'tune.checkpoint="auto"'])
    sc0 = nominal(ts.train)[1]
    per_step = 8 * (6 + 6 + 6 * 5)  # z, zdot, theta_k of one float64 sample, no option states
    assert loop.checkpoint_for(ts.setup, sc0, samples=3, budget=50 * 3 * per_step) == 50
    assert loop.checkpoint_for(ts.setup, sc0, samples=3, budget=50 * 3 * per_step - 1) == 7


@pytest.mark.slow
@pytest.mark.parametrize("ck", ["auto", "7"])
def test_checkpointed_gradient_is_the_same(tiny_path, ck):
    """The production paths (auto: every step rematerialised, 50 = n_steps; 7: nested jax.checkpoint, blocks of 7
    steps + a tail of 1) give the same gradient as the plain scan, to rounding."""
    ts = tune.load_tune(tiny_path, ['tune.checkpoint="auto"' if ck == "auto" else f"tune.checkpoint={ck}"])
    plain = dataclasses.replace(ts.setup, checkpoint=0)  # = the FD test's setup: its compiled gradient is reused
    assert ts.setup.checkpoint == (50 if ck == "auto" else 7)
    sc = tune.batch(ts.train, np.arange(3))
    sc = sc._replace(estimate=dataclasses.replace(sc.estimate, a_B=sc.estimate.a_B.at[0].set(1.3)))
    raw = tune.init_raw(ts.space, nominal(ts.train)[1].gains)
    _, _, g1 = tune.value_and_grad_reverse(ts.setup, ts.space, ts.objective, raw, sc, om.unit_scales())
    _, _, g0 = tune.value_and_grad_reverse(plain, ts.space, ts.objective, raw, sc, om.unit_scales())
    # unit scales leave components from 1e-7 to 6e10: compare to rounding of the largest (remat fuses differently)
    np.testing.assert_allclose(_flat(g1), _flat(g0), rtol=1e-9, atol=1e-13 * np.max(np.abs(_flat(g0))))
    assert np.all(np.isfinite(_flat(g1)))


@pytest.mark.slow
def test_forward_mode_gradient_of_K_matches_finite_differences(tiny_path):
    """K (used by the fsmc kind; the afsmc kind adapts its gain instead) and lam, by jax.jacfwd."""
    ts = tune.load_tune(
        tiny_path,
        ['controller.kind="fsmc"', 'tune.mode="forward"', 'tune.params={K={share="group"}, lam={share="shared"}}'],
    )
    assert ts.setup.checkpoint == 0
    sc = tune.batch(ts.train, np.arange(3))
    raw = tune.init_raw(ts.space, nominal(ts.train)[1].gains)
    _, aux = tune.evaluate(ts.setup, ts.space, ts.objective, raw, sc, om.unit_scales())
    scales = tune.calibrate(aux)
    v, aux, g = tune.value_and_grad_forward(ts.setup, ts.space, ts.objective, raw, sc, scales)
    assert np.all(np.isfinite(_flat(g))) and np.all(np.abs(np.asarray(g["K"])) > 0)
    _fd_check(lambda r: tune.evaluate(ts.setup, ts.space, ts.objective, r, sc, scales)[0], raw, g)


# --------------------------------------------------------------------------------------------------
# the command


def test_afsmc_tune_writes_everything(tiny_path, tmp_path, capsys):
    from afsmc_jax.app import cli
    from afsmc_jax.runtime.checkpoint import Checkpoint

    out = tmp_path / "run"
    # an interrupted run of another code version in DIR: refused, naming both versions; --fresh starts over
    other = {"commit": "c" * 40, "dirty": False, "source": "0" * 64}
    Checkpoint(str(out), "tune", tune.config_hash(tune.load_tune(tiny_path)), code=other).save({"iteration": 0})
    assert cli.main(["tune", "--config", tiny_path, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("afsmc: error: --out") and "cccccccccccc" in err and "--allow-mixed" in err
    assert set(os.listdir(out)) == {"checkpoint.npz", ".afsmc-outputs.json"}
    assert cli.main(["tune", "--config", tiny_path, "--out", str(out), "--fresh"]) == 0
    err = capsys.readouterr().err
    assert "afsmc tune: it 0/2" in err
    assert not (out / "checkpoint.npz").exists()  # the published output replaced it
    assert len(json.loads((out / "tune.json").read_text())["code_versions"]) == 1
    names = set(os.listdir(out))
    assert {
        "tuned.toml",
        "heldout.toml",
        "log.csv",
        "loss.png",
        "comparison.json",
        "comparison.png",
        "tune.json",
        "heldout",
    } <= names
    assert not [n for n in os.listdir(tmp_path) if ".tmp-" in n]
    cfg = cfgmod.load_config(str(out / "tuned.toml"))  # what afsmc simulate --config does
    cfgmod.build_run(cfg)
    summary = json.loads((out / "tune.json").read_text())
    assert cfg["controller"]["A"] == pytest.approx(summary["tuned"]["A"])
    assert len(cfg["controller"]["widths"]) == 6 and len(cfg["controller"]["lam"]) == 6
    spec = load_sweep(str(out / "heldout.toml"))  # what afsmc sweep --config does
    assert spec.n == 3 and spec.base["controller"]["A"] == pytest.approx(summary["tuned"]["A"])
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert {
        "loss",
        "val_loss",
        "grad_norm",
        "lr",
        "skipped",
        "lam_angles",
        "A",
        "widths_q11",
        "gamma",
        "centers_PB",
    } <= set(rows[0])
    assert all(np.isfinite(float(r["grad_norm"])) for r in rows)
    comp = json.loads((out / "comparison.json").read_text())
    assert set(comp["runs"]) == set(tune.HELDOUT_RUNS)
    assert comp["runs"]["after_dt4"]["dt"] == pytest.approx(comp["runs"]["after"]["dt"] / 4)
    assert "rms_platform_x" in comp["change"] and "failure_rate" in comp["dt_check"]["after"]
    for lab in tune.HELDOUT_RUNS:
        assert (out / "heldout" / lab / "summary.json").is_file()


def test_an_interrupted_tuning_run_resumes_to_the_uninterrupted_result(tiny_path, tmp_path):
    """Killed after iteration 1 (its state saved before iteration 2), the rerun continues there: its log (timings
    aside) and its gains equal those of a run that went through; the finished optimisation is kept for a rerun that
    stops in the held-out part. Adam with the cosine schedule, so the optimiser's state and step count matter."""
    from afsmc_jax.runtime.checkpoint import Checkpoint

    ts = tune.load_tune(tiny_path, ["tune.iterations=3", "tune.patience=9"])
    whole = tune.optimise(ts, None)

    def ck():
        return Checkpoint(str(tmp_path), "tune", tune.config_hash(ts), every_s=0)

    with pytest.raises(Stopped):
        tune.optimise(ts, StopAfter(2), checkpoint=ck())
    assert ck().meta["iteration"] == 2 and not ck().meta.get("finished")
    resumed = tune.optimise(ts, None, checkpoint=ck())
    assert resumed.timings["resumed_at"] == 2
    drop = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert drop(resumed.rows) == drop(whole.rows) and len(whole.rows) == 4
    for name in ("raw_best", "raw_last"):
        assert np.array_equal(_flat(getattr(resumed, name)), _flat(getattr(whole, name))), name
    assert resumed.best_iteration == whole.best_iteration
    assert np.array_equal(_flat(resumed.scales), _flat(whole.scales))
    again = tune.optimise(ts, StopAfter(0), checkpoint=ck())  # finished: nothing runs, nothing is printed
    assert drop(again.rows) == drop(whole.rows) and np.array_equal(_flat(again.raw_best), _flat(whole.raw_best))
    with pytest.raises(Exception, match="different config"):
        Checkpoint(str(tmp_path), "tune", tune.config_hash(tune.load_tune(tiny_path, ["tune.iterations=4"])))


@pytest.mark.parametrize(
    "sets, key",
    [
        (["tune.iterations=-1"], "tune.iterations"),
        (["tune.itterations=3"], "tune.itterations"),
        (['tune.params={K={share="shared"}}'], "tune.params.K"),
        (["tune.params.lam.low=200"], "tune.params.lam.low"),
        (['tune.params.widths.share="rows"'], "tune.params.widths.share"),
        (['tune.aggregate="median"'], "tune.aggregate"),
        (
            ['sample.gains.lam.dist="uniform"', "sample.gains.lam.low=50", "sample.gains.lam.high=60"],
            'sample."gains.lam"',
        ),
        (["sweep.n=10"], "sweep.n"),
        (["controller.lam=-1"], "controller.lam"),
    ],
)
def test_bad_config_exits_2_and_writes_nothing(tiny_path, tmp_path, capsys, sets, key):
    out = tmp_path / "bad"
    argv = ["--config", tiny_path, "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert tune_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"afsmc: error: {key}"), err
    assert not out.exists() and os.listdir(tmp_path) == []


@pytest.mark.parametrize("split", [False, True])
def test_sample_terms_are_the_documented_means(split):
    """Each term from metrics of distinct values, by hand: per-step means over the reduced window (the reaching
    part and the steady part apart when split), the beams' potential energy from the textbook stiffness
    EI (j pi)^4 / (2 l^3) of mode j, and zeros for a failed sample."""
    from afsmc_jax.core import metrics
    from afsmc_jax.core.params import BoomParams

    B, dt = 4, 1e-3
    rng = np.random.default_rng(0)
    met = metrics.init(jnp.float64, (B,))
    fields = {k: rng.uniform(0.5, 2.0, np.shape(v)) for k, v in met._asdict().items()}
    fields["n"] = np.array([400.0, 250.0, 31.0, 100.0])  # the third: a reaching phase of one step
    fields["n_steady"] = np.array([150.0, 0.0, 30.0, 30.0])
    met = met._replace(**{k: jnp.asarray(v) for k, v in fields.items()})
    ok = jnp.array([True, True, True, False])
    p = BoomParams()
    plant = jax.tree.map(lambda x: jnp.full((B,), x, jnp.float64), p)  # the batch on the last axis, as in a run
    terms = om.sample_terms(met, plant, dt, ok, split=split)
    f, n = fields, fields["n"]
    j4 = np.array([1.0, 16.0, 1.0, 16.0])
    k = np.pi**4 * j4 * np.repeat([p.EI1 / (2 * p.l1**3), p.EI2 / (2 * p.l2**3)], 2)
    pe2, e2 = f["sum_pe2"].sum(0), f["sum_e2"][0] + f["sum_e2"][1]
    pe2_s, e2_s, n_s = f["sum_pe2_steady"].sum(0), f["sum_e2_steady"][0] + f["sum_e2_steady"][1], f["n_steady"]
    expect = {
        "effort": f["sum_u2"] / n,
        "chattering": f["tv_u"] / (n * dt),
        "vibration": (0.5 * k[:, None] * f["sum_q2"]).sum(0) / n,
        "platform": (pe2 - pe2_s) / np.maximum(n - n_s, 1) if split else pe2 / n,
        "angles": (e2 - e2_s) / np.maximum(n - n_s, 1) if split else e2 / n,
        "platform_steady": pe2_s / np.maximum(n_s, 1) if split else 0 * n,
        "angles_steady": e2_s / np.maximum(n_s, 1) if split else 0 * n,
    }
    for name, want in expect.items():
        got = np.asarray(getattr(terms, name))
        np.testing.assert_allclose(got[..., :3], want[..., :3], rtol=1e-12, err_msg=name)
        np.testing.assert_array_equal(got[..., 3], 0.0, err_msg=name)  # the failed sample
    if not split:  # split's default is off (the whole window)
        default = om.sample_terms(met, plant, dt, ok)
        assert all(np.array_equal(a, b) for a, b in zip(default, terms, strict=True))


def test_the_objectives_defaults_are_the_configs():
    # an Objective built in Python and one built from a [tune] table that sets nothing weigh the same terms alike
    from afsmc_jax.studies.tune.spec import _options

    opts, obj = _options({}), om.Objective()
    for k, v in opts["weights"].items():
        assert getattr(obj, f"w_{k}") == v, k
    assert (obj.aggregate, obj.alpha, obj.temperature, obj.penalty) == tuple(
        opts[k] for k in ("aggregate", "alpha", "temperature", "penalty")
    )
    from afsmc_jax.config.schema import DEFAULTS

    assert obj.split == (DEFAULTS["sim"]["steady_start"] > 0)  # no steady window by default: the whole window


def test_heldout_toml_reruns_the_same_sweep_realism_options_included(tmp_path):
    """heldout.toml is "the complete held-out sweep config": loaded back by afsmc sweep it is the same sweep (same
    config hash), the sensor, actuator and disturbance sections included (they were once left out, so that the
    rerun ran a noiseless loop)."""
    src = tmp_path / "box.toml"
    src.write_text(
        "[sim]\nt_final = 0.05\ncontrol_period = 1.0e-3\n\n[sensor]\nnoise_z = 1.0e-5\n\n"
        '[actuator]\nkind = "lag"\ntau = 0.002\nu_max = 3.0e5\n\n[disturbance]\nkind = "step"\nforce = [500.0, 0.0]\n\n'
        '[sweep]\nname = "box"\nn = 4\n\n[sample."estimate.a_B"]\ndist = "uniform"\nlow = 0.4\nhigh = 1.0\n'
    )
    spec = load_sweep(str(src))
    out = tmp_path / "heldout.toml"
    out.write_text(tune.sweep_toml(spec))
    back = load_sweep(str(out))
    assert back.base == spec.base
    assert back.base["sensor"]["noise_z"] == 1.0e-5 and back.base["actuator"]["kind"] == "lag"
    assert config_hash(back) == config_hash(spec)


def test_the_heldout_phases_are_rms_errors_of_each_window_over_samples_that_survived_both():
    """The held-out comparison's reaching / steady split: the square root of the objective's mean-square terms, and
    medians over the samples that survived both gain sets only (a sample failed under either is out of both)."""
    from afsmc_jax.studies.tune.report import phase_change, phase_errors
    from afsmc_jax.studies.tune.training import Aux

    def aux(platform, angles, platform_s, angles_s, ok):
        z = np.zeros(len(ok))
        terms = om.SampleTerms(
            platform=np.asarray(platform),
            angles=np.asarray(angles),
            effort=np.zeros((6, len(ok))),
            chattering=np.zeros((6, len(ok))),
            vibration=z,
            platform_steady=np.asarray(platform_s),
            angles_steady=np.asarray(angles_s),
        )
        return Aux(z, terms, np.asarray(ok), z)

    before = phase_errors(aux([4.0, 9.0, 16.0], [1.0, 4.0, 9.0], [0.25, 1.0, 4.0], [1e-4, 4e-4, 9e-4], [1, 1, 1]), True)
    after = phase_errors(aux([1.0, 4.0, 1e6], [1.0, 1.0, 1.0], [0.01, 0.04, 0.09], [1e-6, 1e-6, 1e-6], [1, 1, 0]), True)
    np.testing.assert_allclose(before["platform_reaching"], [2.0, 3.0, 4.0])
    assert np.isnan(after["platform_reaching"][2])  # failed: no error of its own
    setup = dataclasses.replace(cfgmod.build_run(cfgmod.load_config(None, ["sim.steady_start=2.5"]))[0], n_steps=4000)
    ch = phase_change({"before": before, "after": after}, setup)
    assert ch["n_both_ok"] == 2  # the third sample failed after tuning: out of both medians
    assert ch["platform_reaching"]["before_median"] == pytest.approx(2.5)  # median of 2, 3 (not 2, 3, 4)
    assert ch["platform_reaching"]["after_median"] == pytest.approx(1.5)
    assert ch["angles_steady"]["before_median"] == pytest.approx(0.015)
    assert ch["platform_steady"]["ratio"] == pytest.approx(0.15 / 0.75)
    assert ch["platform_steady"]["window_s"] == [2.5, 4.0] and ch["angles_reaching"]["window_s"] == [0.0, 2.5]
    # without the split the terms are the whole run's
    whole = phase_errors(aux([4.0], [1.0], [0.0], [0.0], [1]), False)
    assert set(whole) == {"platform_whole", "angles_whole"}
