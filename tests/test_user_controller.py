"""A user's controller (docs/controllers.md's worked example, run as written) through the Python API and a config,
without any edit to the package; and the refusals of a controller whose outputs do not fit the loop."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afsmc_jax as af
from afsmc_jax.app import sweep as sweep_cli
from afsmc_jax.config.checks import ConfigError
from afsmc_jax.core.controllers import BUILTIN, Controller

DOC = Path(__file__).resolve().parents[1] / "docs" / "controllers.md"


@pytest.fixture(scope="module")
def mine(tmp_path_factory):
    """docs/controllers.md's example module, imported from a directory on sys.path."""
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[0]
    d = tmp_path_factory.mktemp("user")
    (d / "my_controller.py").write_text(code)
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(d))
        import my_controller

        yield my_controller


def _base(*sets):
    return af.build_run(af.load_config(None, ["sim.t_final=0.3", "sim.kernel=xla", "sim.save_every=1", *sets]))[:2]


def _with(setup, sc, law, gains):
    return dataclasses.replace(setup, controller=af.ControllerSpec(kind=law)), sc._replace(gains=gains)


def test_user_controller_runs_and_its_state_is_the_integral_of_s(mine):
    law = mine.factory()
    setup, sc = _with(*_base(), law, law.gains(6))
    sol = af.simulate(setup, sc)
    assert int(sol.status) == af.STATUS_OK
    # the loop integrates the controller's state with the plant: here the integral of s (trapezoid, O(dt^2))
    t, s, integral = np.asarray(sol.t), np.asarray(sol.s), np.asarray(sol.theta_k)
    trap = np.concatenate([np.zeros((1, 6)), np.cumsum(0.5 * (s[1:] + s[:-1]) * np.diff(t)[:, None], axis=0)])
    np.testing.assert_allclose(integral, trap, rtol=0, atol=1e-3 * np.abs(trap).max())
    assert np.abs(trap).max() > 1.0


def test_user_controller_with_ki_zero_is_the_built_in_law_without_k(mine):
    # u = u_hat - A s - 0: the paper's family with K = 0 (smc_sat) computes the same numbers
    law = mine.factory()
    g = law.gains(6)
    setup, sc = _with(*_base(), law, dataclasses.replace(g, Ki=jnp.zeros(6)))
    ours = af.simulate(setup, sc)
    setup_b, sc_b = _base("controller.kind=smc_sat", "controller.K=0", f"controller.lam={float(g.lam[0])}")
    sc_b = sc_b._replace(gains=dataclasses.replace(sc_b.gains, A=jnp.asarray(g.A)))
    ref = af.simulate(setup_b, sc_b)
    np.testing.assert_allclose(np.asarray(ours.z), np.asarray(ref.z), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(ours.u), np.asarray(ref.u), rtol=1e-12, atol=1e-6)


def test_user_controller_in_a_batch_and_from_a_config(mine):
    law = mine.factory()
    setup, sc = _with(*_base(), law, law.gains(6))
    ki = jnp.array([0.0, 1.0e5, 3.0e5])
    batch = jax_tree_batch(sc, 3)._replace(
        gains=dataclasses.replace(jax_tree_batch(sc.gains, 3), Ki=ki[:, None] * jnp.ones(6))
    )
    sols = af.simulate_batch(setup, batch)
    for i in range(3):
        one = af.simulate(setup, sc._replace(gains=dataclasses.replace(sc.gains, Ki=jnp.full(6, ki[i]))))
        np.testing.assert_allclose(np.asarray(sols.metrics.sum_e2)[i], np.asarray(one.metrics.sum_e2), rtol=1e-12)
    # a config names it by import path and takes the factory's gains
    cfg_setup, cfg_sc = _base("controller.kind=my_controller:factory")
    assert type(cfg_sc.gains).__name__ == "PIGains" and cfg_setup.controller.law.name == "smc_pi"
    np.testing.assert_array_equal(np.asarray(af.simulate(cfg_setup, cfg_sc).z), np.asarray(af.simulate(setup, sc).z))
    # ... and refuses a built-in gain key, which would not reach it
    with pytest.raises(ConfigError, match="controller.lam"):
        _base("controller.kind=my_controller:factory", "controller.lam=80")


def jax_tree_batch(tree, B):
    """``tree`` with a leading batch axis of B copies."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), tree)


def _broken(**wrong):
    base = BUILTIN["ctc"]

    def control(gains, model, t, z, zdot, reference, state):
        out = base.control(gains, model, t, z, zdot, reference, state)
        return out._replace(**{k: f(out) for k, f in wrong.items()})

    return Controller("broken", base.init, control, base.reads, base.bounds)


@pytest.mark.parametrize(
    "wrong, shown",
    [
        (dict(u=lambda o: o.u[:5]), "u of shape (5,)"),
        (dict(s=lambda o: o.s.astype(jnp.float32)), "s of shape (6,) and dtype float32"),
        (dict(state_dot=lambda o: jnp.zeros(3)), "state_dot"),
    ],
)
def test_outputs_of_the_wrong_shape_are_refused_by_name(wrong, shown):
    setup, sc = _base()
    setup = dataclasses.replace(setup, controller=af.ControllerSpec(kind=_broken(**wrong)))
    with pytest.raises(ValueError, match="controller 'broken'") as exc:
        af.simulate(setup, sc)
    assert shown in str(exc.value)


def test_user_controller_in_a_sweep(mine, tmp_path):
    # a config names it by import path; the sweep batches its own gains pytree and runs the samples, and
    # sample."gains.<field>" (and [i]) set the fields of that pytree per sample
    import tomllib

    from afsmc_jax.studies import sampling

    text = (
        '[controller]\nkind = "my_controller:factory"\n[sim]\nt_final = 0.05\n[sweep]\nn = 3\nchunk_size = 3\n'
        '[sample."estimate.a_B"]\ndist = "uniform"\nlow = 0.7\nhigh = 0.9\n'
        '[sample."gains.Ki"]\ndist = "uniform"\nlow = 0.0\nhigh = 3.0e5\n'
        '[sample."gains.lam[1]"]\ndist = "uniform"\nlow = 50.0\nhigh = 150.0\n'
    )
    toml = tmp_path / "sweep.toml"
    toml.write_text(text)
    out = tmp_path / "sweep"
    assert sweep_cli.main(["--config", str(toml), "--out", str(out), "--quiet"]) == 0
    df = af.load_samples(str(out))
    assert len(df) == 3 and (df["status"] == "ok").all() and df["gains.Ki"].nunique() == 3
    # each sample is the single run at its a_B, with its gains replaced by hand
    setup, sc = _base("controller.kind=my_controller:factory", "sim.t_final=0.05")
    cols = ("estimate.a_B", "gains.Ki", "gains.lam[1]", "rms_e_theta2")
    for a_b, ki, lam1, rms in zip(*(df[c] for c in cols), strict=True):
        g = dataclasses.replace(sc.gains, Ki=jnp.full(6, ki), lam=sc.gains.lam.at[1].set(lam1))
        est = dataclasses.replace(sc.estimate, a_B=jnp.asarray(a_b))
        one = af.simulate(setup, sc._replace(estimate=est, gains=g))
        assert rms == pytest.approx(float(np.sqrt(one.metrics.sum_e2[1] / one.metrics.n)), rel=1e-9)
    # a field its pytree does not have is refused, naming the ones it has
    with pytest.raises(ConfigError, match=r"unknown sample target 'gains\.K'.*gains\.Ki"):
        sampling.parse_sweep(tomllib.loads(text.replace('"gains.Ki"', '"gains.K"')))


def test_the_shipped_example_is_the_docs_code_and_controller_gains_sets_its_fields():
    import afsmc_jax.examples.smc_pi as shipped

    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[0]
    assert Path(shipped.__file__).read_text().endswith("\n" + code)  # one copy of the example: the docs'
    kind = 'controller.kind="afsmc_jax.examples.smc_pi:factory"'
    lam = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    setup, sc = _base(kind, f"controller.gains={{Ki = 2.0e5, lam = {lam}}}")
    g = shipped.factory().gains(6)
    np.testing.assert_array_equal(np.asarray(sc.gains.Ki), np.full(6, 2.0e5))
    np.testing.assert_array_equal(np.asarray(sc.gains.lam), lam)
    np.testing.assert_array_equal(np.asarray(sc.gains.A), np.asarray(g.A))  # the factory's default stays
    # the config's gains are the API's gains replaced by hand: the same run, bit for bit
    by_hand = sc._replace(gains=dataclasses.replace(g, Ki=jnp.full(6, 2.0e5), lam=jnp.asarray(lam)))
    np.testing.assert_array_equal(np.asarray(af.simulate(setup, sc).z), np.asarray(af.simulate(setup, by_hand).z))
    with pytest.raises(ConfigError, match=r"controller\.gains\.Kj: 'smc_pi' has no gain 'Kj'; its gains: lam, A, Ki"):
        _base(kind, "controller.gains={Kj = 1.0}")
    with pytest.raises(ConfigError, match=r"controller\.gains\.Ki must be a number or a list of 6"):
        _base(kind, "controller.gains={Ki = [1.0, 2.0]}")
    with pytest.raises(ConfigError, match=r"controller\.gains .* needs a controller\.kind with its own gains"):
        _base("controller.gains={Ki = 1.0}")  # the built-ins take controller.lam, controller.A, ...


TUNE_PI = """
[controller]
kind = "afsmc_jax.examples.smc_pi:factory"

[sim]
t_final = 0.05
dt = 1.0e-3
reach_tol = 1.0e3  # 50 ms runs are still reaching

[sweep]
classify = "none"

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
checkpoint = "off"

[tune.params.Ki]
share = "group"
[tune.params.A]
share = "shared"
"""


@pytest.mark.slow  # ~17 s; in a sweep and in a batch by default
def test_a_user_controllers_own_gains_are_tuned(tmp_path):
    """afsmc tune moves the fields of a user's gains pytree within its Controller.bounds: the gradient through its
    law against central differences, the tuned gains written to controller.gains, which a config run then takes."""
    import tomllib

    from afsmc_jax.studies import objective as om
    from afsmc_jax.studies import tune

    cfg = tmp_path / "pi.toml"
    cfg.write_text(TUNE_PI)
    ts = tune.load_tune(str(cfg))
    assert [(p.name, p.share, p.low, p.high) for p in ts.space.params] == [
        ("Ki", "group", 1.0, 1.0e8), ("A", "shared", 1.0e2, 1.0e7)]  # fmt: skip
    sc = tune.batch(ts.train, np.arange(3))
    from afsmc_jax.studies.sampling import nominal

    raw = tune.init_raw(ts.space, nominal(ts.train)[1].gains)
    np.testing.assert_allclose(np.asarray(tune.physical(ts.space, raw)["Ki"]), [1.0e5, 1.0e5], rtol=1e-12)
    scales = om.unit_scales()
    vg = tune.value_and_grad_forward if ts.options["mode"] == "forward" else tune.value_and_grad_reverse
    v, _, g = vg(ts.setup, ts.space, ts.objective, raw, sc, scales)

    def loss(r):
        return float(tune.evaluate(ts.setup, ts.space, ts.objective, r, sc, scales)[0])

    for name, j in (("Ki", 0), ("Ki", 1), ("A", 0)):
        h = 1e-4
        up = {**raw, name: raw[name].at[j].add(h)}
        dn = {**raw, name: raw[name].at[j].add(-h)}
        fd = (loss(up) - loss(dn)) / (2 * h)
        assert float(g[name][j]) == pytest.approx(fd, rel=1e-5, abs=1e-9), (name, j)
    assert abs(float(g["Ki"][0])) > 0 and abs(float(g["Ki"][1])) > 0
    # the tuned gains go to [controller.gains] of tuned.toml (what afsmc tune writes), which a config run takes as
    # is: the optimisation's best gains, every other gain the factory's default (the held-out comparison of the
    # command is the built-ins' path, tests/test_tune.py)
    res = tune.optimise(ts, None)
    ctrl = tune.controller_table(ts, res.raw_best)
    path = tmp_path / "tuned.toml"
    path.write_text(tune.tuned_toml(ts, res, ctrl))
    tuned = tomllib.loads(path.read_text())["controller"]["gains"]
    best = tune.columns(ts.space, res.raw_best)
    assert tuned["A"] == pytest.approx(best["A"], rel=1e-12) and res.best_iteration > 0
    assert tuned["Ki"] == pytest.approx([best["Ki_angles"]] * 2 + [best["Ki_modes"]] * 4, rel=1e-12)
    setup, sc1 = af.build_run(af.load_config(str(path)))[:2]
    np.testing.assert_allclose(np.asarray(sc1.gains.Ki), tuned["Ki"], rtol=1e-15)
    assert float(sc1.gains.lam[0]) == 100.0  # not tuned: the factory's default
    # a gain the controller does not declare tunable is refused, naming the key and what it has
    with pytest.raises(ConfigError, match=r"tune\.params.*lam, A, Ki"):
        tune.load_tune(str(cfg), ['tune.params={K = {share = "shared"}}'])
