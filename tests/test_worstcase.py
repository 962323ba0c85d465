"""Worst-case search (afsmc_jax.studies.worstcase, ``afsmc worstcase``): the projected ascent on synthetic objectives
with a known maximiser inside the box and on a corner, skipped non-finite gradients, the box of each distribution,
the differentiable Scenario map against the sweep's, the jnp metrics against core/metrics.py, the forward-mode
gradient against finite differences, and the command line on a tiny boom run (failures included).

Compile time dominates, so every boom test uses ONE tiny config (3 starts x 50 steps); the compiled gradient and
forward runs are module-level ``jax.jit``s keyed by (setup, box, objective), shared by the tests. Reverse mode
against forward mode, and the physics of the worst point on a longer run, are ``slow``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.app import worstcase as wc_cli
from afsmc_jax.config import ConfigError
from afsmc_jax.core.batch import simulate_batch_last, to_batch_first, to_batch_last
from afsmc_jax.core.metrics import metric_columns
from afsmc_jax.studies import worstcase as wc
from afsmc_jax.studies.sampling import draw, parse_sweep, scenario_batch
from afsmc_jax.studies.worstcase.box import Box, Dim
from afsmc_jax.studies.worstcase.embed import check_gains
from afsmc_jax.studies.worstcase.objective import parse_column

TINY = """
[sim]
t_final = 0.05
dt = 1.0e-3

[sample."estimate.a_B"]
dist = "uniform"
low = 0.6
high = 1.6          # past a_B* = 1.0045 the loop is unstable: the top stratum of the starts fails at once

[sample."plant.m"]
dist = "log-uniform"
low = 100.0
high = 300.0

[worstcase]
starts = 3
iterations = 2
report = 3          # every start: the batch shapes of the confirmation are those of the ascent (one compile)
objective = { max_e_theta2 = 1.0, rms_q_q21 = 0.5 }
"""

OPT = {"name": "adam", "learning_rate": 0.05, "schedule": "cosine", "final_fraction": 0.01, "max_consecutive_errors": 5}


def _tiny_spec(sets=None):
    import tomllib

    return wc.parse_worstcase(tomllib.loads(TINY), sets)


# --------------------------------------------------------------------------------------------------
# the ascent on synthetic objectives (the same code as the boom's)

BOX = Box((Dim("a", 0.5, 2.0, False, "uniform"), Dim("b", 1.0, 100.0, True, "log-uniform")), 0.99)


def _vg(f):
    vg = jax.jit(jax.vmap(jax.value_and_grad(f)))

    def fn(u):
        J, g = vg(u)
        return J, {"J_true": J}, g

    return fn


def test_ascent_finds_an_interior_maximiser():
    x_star = np.array([1.3, 7.0])  # inside the box; b on a log scale
    u_star = BOX.unit(x_star)

    def f(u):
        x = BOX.physical(u)
        return -((x[0] - x_star[0]) ** 2) - (jnp.log(x[1]) - math.log(x_star[1])) ** 2

    u0 = wc.lhs_starts(0, BOX.names, 8)
    asc = wc.ascend(_vg(f), u0, OPT, 300)
    assert asc.u.shape == (301, 8, 2) and asc.J.shape == (301, 8)
    np.testing.assert_allclose(asc.best_u, np.broadcast_to(u_star, (8, 2)), atol=2e-3)
    np.testing.assert_allclose(np.asarray(BOX.physical(jnp.asarray(asc.best_u[0]))), x_star, rtol=1e-2)
    assert np.all(asc.best_J <= 0) and np.all(asc.best_J > -1e-4)
    # the best of a start never gets worse than its first point
    assert np.all(asc.best_J >= asc.J[0])


def test_ascent_ends_exactly_on_a_corner():
    # increasing in a, decreasing in b: the maximiser is the corner (a = high, b = low); the projection is exact
    def f(u):
        x = BOX.physical(u)
        return x[0] - 0.1 * jnp.log(x[1])

    asc = wc.ascend(_vg(f), wc.lhs_starts(1, BOX.names, 6), OPT, 60)
    np.testing.assert_array_equal(asc.best_u, np.broadcast_to([1.0, 0.0], (6, 2)))
    np.testing.assert_array_equal(asc.u[-1], np.broadcast_to([1.0, 0.0], (6, 2)))
    assert np.all((asc.u >= 0) & (asc.u <= 1))
    np.testing.assert_allclose(np.asarray(BOX.physical(jnp.asarray(asc.best_u[0]))), [2.0, 1.0])


def test_nonfinite_gradient_skips_only_that_start():
    # a "diverged" region a < 1 costs a finite penalty with a NaN gradient: those starts are skipped, the others move
    def fn(u):
        J = jnp.where(u[:, 0] < 0.3, 5.0, u[:, 0])
        g = jnp.stack([jnp.where(u[:, 0] < 0.3, jnp.nan, 1.0), jnp.zeros(u.shape[0])], axis=-1)
        return J, {}, g

    u0 = np.array([[0.1, 0.5], [0.6, 0.5]])
    asc = wc.ascend(fn, u0, {**OPT, "max_consecutive_errors": 100}, 5)
    assert np.all(asc.skipped[:-1, 0]) and not np.any(asc.skipped[:, 1])
    np.testing.assert_array_equal(asc.u[:, 0], np.broadcast_to(u0[0], (6, 2)))  # never moved, never NaN
    assert asc.u[-1, 1, 0] > 0.6 and np.all(np.isfinite(asc.u))
    picked = wc.distinct_best(asc, 2, 0.05)
    assert picked == [0, 1]  # J = 5 (the penalty) ranks first


def test_a_start_past_its_error_budget_stays_in_place_and_is_never_nan():
    """optax.apply_if_finite applies the update anyway once max_consecutive_errors non-finite gradients follow each
    other, so a start stuck where the gradient is nan would move to nan (ntsm's terminal surface gave this in afsmc
    margin: a nan point reported as the critical one). The step keeps that start where it is and counts it skipped:
    no nan point is ever evaluated or reported."""

    def fn(u):
        g = jnp.stack([jnp.where(u[:, 0] < 0.3, jnp.nan, 1.0), jnp.zeros(u.shape[0])], axis=-1)
        return jnp.where(u[:, 0] < 0.3, 5.0, u[:, 0]), {}, g

    u0 = np.array([[0.1, 0.5], [0.6, 0.5]])
    asc = wc.ascend(fn, u0, {**OPT, "max_consecutive_errors": 2}, 6)
    assert np.all(np.isfinite(asc.u)) and np.all(np.isfinite(asc.best_u))
    assert np.all(asc.skipped[:-1, 0]) and not np.any(asc.skipped[:, 1])
    np.testing.assert_array_equal(asc.u[:, 0], np.broadcast_to(u0[0], (7, 2)))


def test_corners_are_every_vertex_up_to_ten_dimensions_then_a_seeded_sample():
    from afsmc_jax.studies.worstcase.search import corners, is_corner

    u, exhaustive = corners(3)
    assert exhaustive and u.shape == (8, 3) and len(np.unique(u, axis=0)) == 8 and np.all(is_corner(u))
    u, exhaustive = corners(12, seed=1)
    assert not exhaustive and u.shape == (1024, 12) and len(np.unique(u, axis=0)) == 1024
    assert np.array_equal(u, corners(12, seed=1)[0]) and np.all(is_corner(u))
    assert not is_corner(np.array([[0.0, 0.5]]))[0] and is_corner(np.array([[1e-4, 1.0 - 1e-4]]))[0]


def test_distinct_best_drops_duplicates():
    asc = wc.Ascent(
        u=None,
        J=None,
        grad=None,
        skipped=None,
        aux={},
        best_u=np.array([[1.0, 0.0], [1.0, 0.01], [0.2, 0.2]]),
        best_J=np.array([3.0, 2.9, 1.0]),
        best_iteration=np.zeros(3, int),
        timings={},
    )
    assert wc.distinct_best(asc, 3, 0.05) == [0, 2]
    assert wc.distinct_best(asc, 3, 0.0) == [0, 1, 2]
    assert wc.distinct_best(asc, 3, 0.05, failed=np.array([False, False, True])) == [2, 0]


def test_lhs_starts_are_the_sweeps_lhs_design():
    spec = parse_sweep(
        {
            "sweep": {"n": 16, "seed": 3, "design": "lhs"},
            "sample": {"estimate.a_B": {"dist": "uniform", "low": 0.0, "high": 1.0}},
        }
    )
    u = wc.lhs_starts(3, ("estimate.a_B",), 16)
    np.testing.assert_allclose(u[:, 0], draw(spec, np.arange(16))["estimate.a_B"], rtol=0, atol=1e-15)
    assert sorted(np.floor(u[:, 0] * 16).astype(int)) == list(range(16))


# --------------------------------------------------------------------------------------------------
# the box and the scenario map


def _sweep(sample, **sweep):
    return parse_sweep({"sweep": {"n": 4, **sweep}, "sample": sample})


def test_box_of_each_distribution():
    spec = _sweep(
        {
            "initial.z0[0]": {"dist": "normal", "mean": 1.0, "sigma": 0.1},  # an angle: unbounded is physical
            "estimate.a_C": {"dist": "normal", "mean": 1.0, "sigma": 0.1, "low": 0.95, "high": 2.0},
            "plant.EI1": {"dist": "log-normal", "median": 6e8, "sigma": 0.2},
            "plant.m": {"dist": "grid", "low": 100.0, "high": 300.0, "num": 4, "log": True},
            "plant.g": {"dist": "fixed", "value": 9.8},
            "estimate.a_B": {"dist": "log-uniform", "low": 0.5, "high": 1.0},
        }
    )
    box = wc.box_of(spec, 0.99)
    d = {x.target: x for x in box.dims}
    assert "plant.g" not in d and box.size == 5
    z = 2.5758293035489004  # Phi^-1(0.995)
    assert d["initial.z0[0]"].lo == pytest.approx(1 - z * 0.1) and d["initial.z0[0]"].hi == pytest.approx(1 + z * 0.1)
    # truncated below at 0.95: the 0.5 % and 99.5 % quantiles of the truncated law
    from statistics import NormalDist

    N = NormalDist()
    ca = N.cdf(-0.5)
    assert d["estimate.a_C"].lo == pytest.approx(1 + 0.1 * N.inv_cdf(ca + (1 - ca) * 0.005))
    assert d["estimate.a_C"].hi == pytest.approx(1 + 0.1 * N.inv_cdf(ca + (1 - ca) * 0.995))
    assert d["plant.EI1"].log and d["plant.EI1"].lo == pytest.approx(6e8 * math.exp(-z * 0.2))
    assert (d["plant.m"].lo, d["plant.m"].hi, d["plant.m"].log) == (100.0, 300.0, True)
    assert d["estimate.a_B"].log
    u = np.array([[0.0] * 5, [1.0] * 5, [0.5] * 5])
    x = np.asarray(box.physical(jnp.asarray(u)))
    np.testing.assert_allclose(x[0], [b.lo for b in box.dims])
    np.testing.assert_allclose(x[1], [b.hi for b in box.dims])
    np.testing.assert_allclose(box.unit(x), u, atol=1e-12)
    assert x[2, 3] == pytest.approx(math.sqrt(100.0 * 300.0))  # log scale: the geometric mean


def test_box_rejects_choice_and_a_point():
    with pytest.raises(ConfigError, match=r'sample."plant.m".dist: "choice"'):
        wc.box_of(_sweep({"plant.m": {"dist": "choice", "values": [100.0, 200.0]}}))
    with pytest.raises(ConfigError, match=r"^sample: the box is a single point"):
        wc.box_of(_sweep({"plant.m": {"dist": "fixed", "value": 100.0}}))


def test_scenario_at_is_the_sweeps_scenario():
    spec = _sweep(
        {
            "plant.m": {"dist": "uniform", "low": 100.0, "high": 300.0, "feed": "both"},
            "plant.EI2": {"dist": "uniform", "low": 4e8, "high": 6e8},  # feed plant: the model keeps 5e8
            "plant.zeta[1]": {"dist": "uniform", "low": 0.0, "high": 0.05},
            "gains.lam": {"dist": "uniform", "low": 50.0, "high": 150.0},
            "gains.lam[1]": {"dist": "uniform", "low": 10.0, "high": 20.0},
            "initial.z0[2]": {"dist": "uniform", "low": -0.01, "high": 0.01},
            "estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.0},
            "plant.g": {"dist": "fixed", "value": 9.7},
        }
    )
    box = wc.box_of(spec)
    _, smap = wc.scenario_map(spec, box)
    rng = np.random.default_rng(0)
    x = np.asarray(box.physical(jnp.asarray(rng.uniform(size=(5, box.size)))))
    got = wc.scenario_at(smap, x)
    values = {n: x[:, j] for j, n in enumerate(box.names)}
    values["plant.g"] = np.full(5, 9.7)
    values["index"] = np.zeros(5, np.int64)
    _, want = scenario_batch(spec, values)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15), got, want)
    assert float(got.gains.lam[0, 1]) == pytest.approx(x[0, box.names.index("gains.lam[1]")])
    # differentiable: d(sum of plant.m over the batch)/dx is 1 on the plant.m column
    g = jax.grad(lambda xx: jnp.sum(wc.scenario_at(smap, xx).plant.m))(jnp.asarray(x))
    np.testing.assert_array_equal(np.asarray(g)[:, box.names.index("plant.m")], 1.0)


def test_scenario_map_with_a_realism_option_on():
    # an option's leaves include theta_max = inf (no projection): the same everywhere, no mask (inf - inf was nan)
    spec = parse_sweep(
        {
            "sweep": {"n": 4},
            "sensor": {"noise_z": 1e-5},
            "sample": {"estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.0}},
        }
    )
    box = wc.box_of(spec)
    _, smap = wc.scenario_map(spec, box)
    got = wc.scenario_at(smap, np.array([[0.7], [0.9]]))
    np.testing.assert_array_equal(np.asarray(got.estimate.a_B), [0.7, 0.9])
    assert np.all(np.isinf(np.asarray(got.realism.control.theta_max)))


def test_parse_column_names_and_rejects():
    assert parse_column("k", "max_e_theta2") == ("max_e", 1)
    assert parse_column("k", "max_q_end_q22") == ("max_q_end", 3)
    assert parse_column("k", "max_q_q11") == ("max_q", 0)
    assert parse_column("k", "rms_platform_norm") == ("rms_platform_norm", None)
    with pytest.raises(ConfigError, match="piecewise constant"):
        parse_column("k", "t_reach_theta2")
    with pytest.raises(ConfigError, match="did you mean 'max_e_theta2'"):
        parse_column("k", "max_e_theta9")


@pytest.mark.parametrize(
    "sets, key",
    [
        (["worstcase.starts=0"], "worstcase.starts"),
        (["worstcase.coverage=1.0"], "worstcase.coverage"),
        (["worstcase.mode='sideways'"], "worstcase.mode"),
        (["worstcase.objective.max_e_theta2=-1"], "worstcase.objective.max_e_theta2"),
        (["worstcase.scales={max_u_theta1=1.0}"], "worstcase.scales.max_u_theta1"),
        (["worstcase.optimizer.schedule='wobbly'"], "worstcase.optimizer.schedule"),
        (["worstcase.stats=3"], "worstcase.stats"),
        (["sample.plant.m.low=-1"], 'sample."plant.m".low'),
    ],
)
def test_bad_config_names_the_key(sets, key):
    with pytest.raises(ConfigError) as exc:
        _tiny_spec(sets)
    assert str(exc.value).startswith(key)


# --------------------------------------------------------------------------------------------------
# the boom (one tiny config, compiled once)


U3 = [[0.2, 0.7], [0.35, 0.3], [0.9, 0.5]]  # a_B = 0.8, 0.95 survive; a_B = 1.5 fails


@pytest.fixture(scope="module")
def tiny():
    ws = _tiny_spec()
    return ws, wc.problem(ws)


def test_jnp_metrics_are_core_metrics(tiny):
    ws, pb = tiny
    x = np.asarray(pb.box.physical(jnp.asarray(U3)))
    setup = pb.setup
    sol = simulate_batch_last(setup, to_batch_last(wc.scenario(pb, x)))
    cols = metric_columns(to_batch_first(sol.metrics), setup.dt, setup.transient)
    use = sol.status == 0
    assert list(np.asarray(use)) == [True, True, False]
    for name in wc.columns():
        arr, idx = parse_column("t", name)
        got = np.asarray(wc.metric(sol.metrics, arr, idx, setup.dt, use))
        np.testing.assert_allclose(got[:2], cols[name][:2], rtol=1e-12, err_msg=name)
        assert np.isfinite(got[2])


def test_forward_gradient_matches_finite_differences(tiny):
    ws, pb = tiny
    u = jnp.asarray(U3)
    J, aux, g = wc.gradient_fn(pb)(u)
    assert list(np.asarray(aux["ok"])) == [True, True, False]
    h = 1e-5
    fd = np.zeros((3, 2))
    for j in range(2):
        e = np.zeros((3, 2))
        e[:, j] = h
        xp = np.asarray(pb.box.physical(u + e))
        xm = np.asarray(pb.box.physical(u - e))
        fd[:, j] = (wc.evaluate_points(pb, xp)["J"] - wc.evaluate_points(pb, xm)["J"]) / (2 * h)
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-8 * np.abs(fd).max())
    np.testing.assert_array_equal(np.asarray(g)[2], 0.0)  # the failed point: a constant cost, a zero gradient
    assert float(J[2]) >= ws.options["penalty"]
    # the ascent's J is the plain forward run's
    np.testing.assert_allclose(np.asarray(J), wc.evaluate_points(pb, np.asarray(pb.box.physical(u)))["J"], rtol=1e-12)


def test_cli_writes_the_search_and_failures_rank_first(tmp_path, capsys, tiny):
    out = tmp_path / "wc"
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    assert wc_cli.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    files = set(os.listdir(out))
    assert {"worst.csv", "history.csv", "history.npz", "ascent.png", "worst.toml", "worstcase.json"} <= files
    s = json.loads((out / "worstcase.json").read_text())
    # mode "auto" with 2 dimensions: reverse mode where the fused step runs (its own adjoint), else forward mode
    from afsmc_jax.native import fused

    assert s["simulations"] == 3 * 3 and s["mode"] == ("reverse" if fused.available() else "forward")
    assert s["nominal"]["J"] == pytest.approx(1.5, rel=1e-9)  # J = sum of weights at the nominal config
    w = s["worst"]
    # the Latin hypercube puts one start in a_B > 1.27: that run fails, costs a finite penalty and ranks first
    assert w[0]["status"] != "ok" and w[0]["status_fine"] != "ok"
    assert 10.0 <= w[0]["J"] <= 20.0 and w[0]["estimate.a_B"] > 1.0045
    ok = [r for r in w if r["status"] == "ok"]
    assert ok and all(r["J_rel_diff_fine"] < 0.02 for r in ok)  # confirmed at dt / 4 (q21 moves 0.5 % at a_B ~ 1)
    assert all(r["J_ascent"] == pytest.approx(r["J"], rel=1e-9) for r in w)
    # the 2^2 corners beside the search: the worst is a failing one at a_B = 1.6, which the search cannot exceed by
    # more than the penalty's dependence on the failure time
    c = s["corners"]
    assert c["n"] == 4 and c["exhaustive"] and c["simulations"] == 4
    assert c["worst"]["estimate.a_B"] == pytest.approx(1.6) and c["worst_J"] >= 10.0
    assert c["search_minus_worst_corner"] == pytest.approx(c["search_J"] - c["worst_J"])
    h = np.load(out / "history.npz")
    assert h["u"].shape == (3, 3, 2) and h["values"].shape == (3, 2, 3)
    assert np.all(np.isfinite(h["J"])) and np.all(np.isfinite(h["u"]))
    assert "[sweep]" in (out / "worst.toml").read_text()
    # the worst point as a sweep config of one fixed sample
    import tomllib

    wt = tomllib.loads((out / "worst.toml").read_text())
    spec = parse_sweep(wt)
    assert spec.n == 1 and spec.params[0].args["value"] == pytest.approx(w[0]["estimate.a_B"])
    # the ascent's checkpoint is gone once the output is published; the summary names the one code version
    assert "checkpoint.npz" not in files and len(s["code_versions"]) == 1
    # a second run into its own output directory replaces it; a checkpoint of another code version is refused
    # (naming both) unless --fresh or --allow-mixed; a foreign non-empty directory is refused before compute
    from afsmc_jax.runtime.checkpoint import Checkpoint
    from afsmc_jax.studies.worstcase import config_hash, load_worstcase

    other = {"commit": "c" * 40, "dirty": False, "source": "0" * 64}
    Checkpoint(str(out), "worstcase", config_hash(load_worstcase(str(cfg))), code=other).save({"iteration": 0})
    capsys.readouterr()
    assert wc_cli.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("afsmc: error: --out") and "cccccccccccc" in err and "--allow-mixed" in err
    (out / "worst.csv").unlink()
    assert wc_cli.main(["--config", str(cfg), "--out", str(out), "--quiet", "--fresh"]) == 0
    assert (out / "worst.csv").exists() and not (out / "checkpoint.npz").exists()
    assert json.loads((out / "worstcase.json").read_text())["code_versions"] == s["code_versions"]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("x")
    capsys.readouterr()
    assert wc_cli.main(["--config", str(cfg), "--out", str(foreign)]) == 2
    assert "--out" in capsys.readouterr().err and os.listdir(foreign) == ["mine.txt"]
    assert wc_cli.main(["--config", str(cfg), "--out", str(tmp_path / "x"), "--set", "worstcase.report=0"]) == 2
    assert capsys.readouterr().err.startswith("afsmc: error: worstcase.report")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_reverse_gradient_is_the_forward_one(tiny):
    ws, pb = tiny
    rv = pb._replace(mode="reverse", setup=dataclasses.replace(pb.setup, checkpoint=7))
    u = jnp.asarray(U3)
    Jf, af, gf = wc.gradient_fn(pb)(u)
    Jr, ar, gr = wc.gradient_fn(rv)(u)
    assert not bool(af["ok"][2])
    np.testing.assert_allclose(np.asarray(Jr), np.asarray(Jf), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(gr), np.asarray(gf), rtol=1e-8, atol=1e-14)
    assert np.all(np.asarray(gf)[2] == 0)  # a failed point: constant cost, zero gradient


@pytest.mark.slow
def test_worst_steady_error_is_at_low_a_B_and_high_payload(tmp_path):
    # After reaching, the AFSMC's theta2 error settles towards (B_2(plant) - a_B B_2(model)) / (A lam): largest at low
    # a_B and a heavy payload. The window must start after every point has reached: over 2.0-2.5 s the slow reaching
    # of a_B ~ 1 with a light payload is worse (measured: the search ends at a_B = 1, m = 100 there).
    cfg = tmp_path / "phys.toml"
    cfg.write_text(
        TINY.replace("t_final = 0.05", "t_final = 5.0\ntransient = 4.5")
        .replace("high = 1.6 ", "high = 1.0 ")
        .replace("starts = 3\niterations = 2", "starts = 4\niterations = 10")
        .replace("objective = { max_e_theta2 = 1.0, rms_q_q21 = 0.5 }", "")
    )
    out = tmp_path / "o"
    assert wc_cli.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    w = json.loads((out / "worstcase.json").read_text())["worst"][0]
    assert w["status"] == "ok"
    assert w["u_estimate.a_B"] < 0.02 and w["u_plant.m"] > 0.98


def test_scenario_with_a_callers_gains(tiny):
    # the API a min-max tuner uses: the box's points at gains of its own
    ws, pb = tiny
    from afsmc_jax.studies.sampling import nominal

    x = np.asarray(pb.box.physical(jnp.asarray(U3)))
    g0 = nominal(ws.sweep)[1].gains
    same = wc.scenario(pb, x, g0)
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), same, wc.scenario(pb, x)
    )
    g1 = dataclasses.replace(g0, lam=2.0 * g0.lam)
    other = wc.scenario(pb, x, g1)
    np.testing.assert_array_equal(np.asarray(other.gains.lam), np.broadcast_to(2.0 * np.asarray(g0.lam), (3, 6)))
    np.testing.assert_array_equal(np.asarray(other.estimate.a_B), x[:, 0])
    spec = _sweep({"gains.lam": {"dist": "uniform", "low": 50.0, "high": 150.0}})
    _, smap = wc.scenario_map(spec, wc.box_of(spec))
    with pytest.raises(ValueError, match="gains"):
        check_gains(smap)
