"""The steady window (sim.steady_start) and the tuning objective's separately weighted reaching and steady phases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import afsmc_jax as af
from afsmc_jax.config import ConfigError
from afsmc_jax.studies import objective as om

SHORT = ["sim.t_final=0.06", "sim.transient=0.01"]


def _run(sets):
    cfg = af.load_config(None, SHORT + list(sets))
    setup, sc = af.build_run(cfg)
    return setup, af.simulate(dataclasses.replace(setup, save_every=0), sc)


def test_steady_sums_equal_a_run_whose_window_starts_there():
    # independent route: the same run with the metrics' transient moved to steady_start reduces exactly the steps
    # of the steady window, so its sums are the steady sums of the split run
    _, split = _run(["sim.steady_start=0.03"])
    _, late = _run(["sim.transient=0.03"])
    m, ref = split.metrics, late.metrics
    assert float(m.n_steady) == float(ref.n) == 30
    np.testing.assert_allclose(np.asarray(m.sum_e2_steady), np.asarray(ref.sum_e2), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m.sum_pe2_steady), np.asarray(ref.sum_pe2), rtol=1e-12)
    # the whole window is untouched by the split
    _, plain = _run([])
    np.testing.assert_array_equal(np.asarray(m.sum_e2), np.asarray(plain.metrics.sum_e2))
    assert float(plain.metrics.n_steady) == 0.0 and not np.any(np.asarray(plain.metrics.sum_e2_steady))


def test_reaching_and_steady_terms_partition_the_window():
    setup, sol = _run(["sim.steady_start=0.03"])
    met = sol.metrics
    batch = lambda x: np.asarray(x)[..., None]  # noqa: E731  (one sample, batch on the last axis)
    met_b = type(met)(*(batch(x) for x in met))
    _, sc = af.build_run(af.load_config(None, SHORT))
    terms = om.sample_terms(met_b, _batched(sc.plant), setup.dt, np.array([True]), split=True)
    n, n_s = float(met.n), float(met.n_steady)
    e2 = float(np.asarray(met.sum_e2)[:2].sum())
    np.testing.assert_allclose(float(terms.angles[0]) * (n - n_s) + float(terms.angles_steady[0]) * n_s, e2, rtol=1e-12)
    pe2 = float(np.asarray(met.sum_pe2).sum())
    np.testing.assert_allclose(
        float(terms.platform[0]) * (n - n_s) + float(terms.platform_steady[0]) * n_s, pe2, rtol=1e-12
    )
    # the reaching phase is where the error is: the steady phase's mean squared angle error is the smaller
    assert float(terms.angles_steady[0]) < float(terms.angles[0])


def _batched(p):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[..., None], p)


@pytest.mark.parametrize(
    "sets, field",
    [
        (["sim.steady_start=-1"], "sim.steady_start"),
        (["sim.transient=0.02", "sim.steady_start=0.01"], "sim.steady_start"),
        (["sim.steady_start=0.06"], "sim.steady_start"),
    ],
)
def test_bad_steady_start_names_the_key(sets, field):
    with pytest.raises(ConfigError) as exc:
        af.load_config(None, SHORT + sets)
    assert exc.value.key == field


def test_steady_weight_without_steady_window_is_refused(tmp_path):
    from afsmc_jax.studies import tune

    with pytest.raises(ConfigError) as exc:
        tune.load_tune(
            "configs/tune/robust.toml",
            ["sim.steady_start=0", "tune.weights.platform_steady=0", "tune.weights.angles_steady=1"],
        )
    assert exc.value.key == "tune.weights.angles_steady"
    with pytest.raises(ValueError, match="steady_start"):
        om.Objective(w_angles_steady=1.0)
