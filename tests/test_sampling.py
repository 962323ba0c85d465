"""Sample designs of ``afsmc sweep``: distributions, Latin hypercube, grid, reproducibility, bad specs, feeds.

No simulation here (scenario_batch only builds inputs), so these are fast.
"""

from __future__ import annotations

import math
import os
import statistics

import numpy as np
import pytest

from afsmc_jax.config import ConfigError
from afsmc_jax.core.model import modal_stiffness
from afsmc_jax.studies import sampling
from afsmc_jax.studies.sweep import net_modal_stiffness

N = 20_000


def spec_of(samples: dict, n: int | None = N, **sweep):
    table = {"n": n, **sweep} if n is not None else dict(sweep)
    return sampling.parse_sweep({"sim": {"t_final": 0.1}, "sweep": table, "sample": samples})


def one(dist: dict, n: int = N, target: str = "gains.lam", **sweep) -> np.ndarray:
    spec = spec_of({target: dist}, n, **sweep)
    return sampling.draw(spec, np.arange(spec.n))[target]


def test_uniform_moments_and_bounds():
    x = one({"dist": "uniform", "low": 50.0, "high": 150.0})
    assert x.min() >= 50 and x.max() <= 150
    se = 100 / math.sqrt(12) / math.sqrt(N)
    assert abs(x.mean() - 100) < 5 * se
    assert x.std() == pytest.approx(100 / math.sqrt(12), rel=0.03)


def test_normal_moments():
    x = one({"dist": "normal", "mean": 0.3, "sigma": 0.05}, target="initial.z0[1]")
    assert abs(x.mean() - 0.3) < 5 * 0.05 / math.sqrt(N)
    assert x.std() == pytest.approx(0.05, rel=0.03)
    # tails: fraction beyond 2 sigma ~ 4.55 %
    assert np.mean(np.abs(x - 0.3) > 0.1) == pytest.approx(0.0455, abs=0.006)


def test_truncated_normal_stays_in_bounds_and_matches_its_mean():
    x = one({"dist": "normal", "mean": 100.0, "sigma": 30.0, "low": 80.0, "high": 200.0})
    assert x.min() >= 80 and x.max() <= 200
    nd = statistics.NormalDist()
    a, b = (80 - 100) / 30, (200 - 100) / 30
    z = nd.cdf(b) - nd.cdf(a)
    mean = 100 + 30 * (nd.pdf(a) - nd.pdf(b)) / z
    assert x.mean() == pytest.approx(mean, rel=0.01)


def test_log_uniform_and_log_normal():
    x = one({"dist": "log-uniform", "low": 1e4, "high": 1e6}, target="gains.A")
    assert x.min() >= 1e4 and x.max() <= 1e6
    lx = np.log10(x)
    assert lx.mean() == pytest.approx(5.0, abs=0.02) and lx.std() == pytest.approx(2 / math.sqrt(12), rel=0.03)
    y = one({"dist": "log-normal", "median": 150.0, "sigma": 0.2}, target="plant.m")
    assert np.all(y > 0)
    assert np.median(y) == pytest.approx(150.0, rel=0.01)
    assert np.log(y).std() == pytest.approx(0.2, rel=0.03)


def test_choice_frequencies_and_fixed():
    x = one({"dist": "choice", "values": [1.0, 2.0, 3.0], "weights": [1.0, 1.0, 2.0]})
    assert set(np.unique(x)) == {1.0, 2.0, 3.0}
    for v, p in ((1.0, 0.25), (2.0, 0.25), (3.0, 0.5)):
        assert np.mean(x == v) == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / N))
    assert np.all(one({"dist": "fixed", "value": 7.0}, n=5) == 7.0)


def test_latin_hypercube_has_one_point_per_stratum():
    n = 500
    spec = spec_of(
        {
            "estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.1},
            "gains.A": {"dist": "log-uniform", "low": 1e4, "high": 1e6},
            "initial.z0[1]": {"dist": "normal", "mean": 0.5, "sigma": 0.1},
        },
        n,
        design="lhs",
    )
    v = sampling.draw(spec, np.arange(n))
    nd = statistics.NormalDist(0.5, 0.1)
    u = {
        "estimate.a_B": (v["estimate.a_B"] - 0.5) / 0.6,
        "gains.A": np.log(v["gains.A"] / 1e4) / np.log(100),
        "initial.z0[1]": np.array([nd.cdf(x) for x in v["initial.z0[1]"]]),
    }
    for name, uu in u.items():
        strata = np.floor(uu * n + 1e-9 * (uu < 0.5) - 1e-9 * (uu >= 0.5)).astype(int)
        assert sorted(strata) == list(range(n)), name
    # the axes are permuted independently (not the same stratum order)
    assert abs(np.corrcoef(u["estimate.a_B"], u["gains.A"])[0, 1]) < 0.2
    # and LHS values do not depend on chunking either
    w = sampling.draw(spec, np.arange(100, 140))
    assert all(np.array_equal(w[k], v[k][100:140]) for k in v)


def test_grid_is_full_factorial_with_repeats():
    spec = spec_of(
        {
            "estimate.a_B": {"dist": "grid", "values": [0.6, 0.8, 1.0]},
            "gains.A": {"dist": "grid", "low": 1e4, "high": 1e6, "num": 3, "log": True},
            "plant.m": {"dist": "uniform", "low": 10.0, "high": 300.0},
        },
        n=18,
    )
    assert spec.grid_shape == (3, 3)
    v = sampling.draw(spec, np.arange(18))
    cells = list(zip(v["estimate.a_B"], v["gains.A"], strict=True))
    assert len(set(cells)) == 9 and all(cells.count(c) == 2 for c in set(cells))
    np.testing.assert_allclose(sorted(set(v["gains.A"])), [1e4, 1e5, 1e6])
    assert cells[:9] == cells[9:]  # cell = i mod G: the first G samples cover the grid
    assert len(set(v["plant.m"])) == 18  # the random axis is drawn per sample
    # n defaults to the grid size; a non-multiple is rejected
    assert spec_of({"estimate.a_B": {"dist": "grid", "values": [0.6, 0.8]}}, n=None).n == 2
    with pytest.raises(ConfigError, match=r"^sweep\.n"):
        spec_of({"estimate.a_B": {"dist": "grid", "values": [0.6, 0.8]}}, n=3)


def test_values_depend_only_on_seed_name_index():
    samples = {
        "estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.1},
        "plant.m": {"dist": "uniform", "low": 1, "high": 300},
    }
    a = sampling.draw(spec_of(samples, 1000), np.arange(1000))
    b = sampling.draw(spec_of(samples, 50), np.arange(50))  # fewer samples after it
    c = sampling.draw(spec_of(samples, 1000), np.array([999, 3, 500]))  # any subset, any order
    for k in samples:
        assert np.array_equal(a[k][:50], b[k])
        assert np.array_equal(a[k][[999, 3, 500]], c[k])
    d = sampling.draw(spec_of(samples, 50, seed=1), np.arange(50))
    assert not np.array_equal(d["plant.m"], b["plant.m"])
    # different targets use different streams
    assert not np.allclose((a["plant.m"] - 1) / 299, (a["estimate.a_B"] - 0.5) / 0.6)
    # same seed + same name -> same numbers in another sweep (common random numbers across controllers)
    e = sampling.draw(
        sampling.parse_sweep({"controller": {"kind": "smc"}, "sweep": {"n": 1000}, "sample": samples}), np.arange(10)
    )
    assert np.array_equal(e["plant.m"], a["plant.m"][:10])


BAD = [
    ({"plant.mass": {"dist": "uniform", "low": 1, "high": 2}}, 'sample."plant.mass"', "unknown sample target"),
    ({"gains.lam": {"dist": "gauss", "mean": 1, "sigma": 1}}, 'sample."gains.lam".dist', "must be one of"),
    ({"gains.lam": {"dist": "uniform", "low": 200, "high": 50}}, 'sample."gains.lam".low', "low"),
    ({"gains.lam": {"dist": "normal", "mean": 100, "sigma": -1}}, 'sample."gains.lam".sigma', "> 0"),
    ({"plant.m": {"dist": "normal", "mean": 150, "sigma": 10}}, 'sample."plant.m"', "non-physical"),
    ({"plant.EI1": {"dist": "uniform", "low": -1e8, "high": 6e8}}, 'sample."plant.EI1"', "non-physical"),
    ({"plant.m": {"dist": "uniform", "low": 0.0, "high": 300}}, 'sample."plant.m"', "must be > 0"),
    ({"gains.A": {"dist": "log-uniform", "low": 0.0, "high": 1e6}}, 'sample."gains.A".low', "> 0"),
    ({"estimate.a_B": {"dist": "uniform", "low": 0.5, "hi": 1}}, 'sample."estimate.a_B".hi', "unknown key"),
    (
        {"estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1, "feed": "both"}},
        'sample."estimate.a_B".feed',
        "plant",
    ),
    (
        {"plant.m": {"dist": "uniform", "low": 1, "high": 2, "feed": "controller"}},
        'sample."plant.m".feed',
        "must be one of",
    ),
    ({"gains.lam[6]": {"dist": "fixed", "value": 1}}, 'sample."gains.lam[6]"', "axis index"),
    ({"initial.z0[2]": {"dist": "uniform", "low": -2, "high": 2}}, 'sample."initial.z0[2]"', "max_deflection"),
    ({"estimate.a_D": {"dist": "choice", "values": [0.5, 0.0]}}, 'sample."estimate.a_D"', "must be > 0"),
    ({"gains.lam": {"dist": "uniform", "low": 50}}, 'sample."gains.lam".high', "missing"),
]


@pytest.mark.parametrize("samples, key, text", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_specs_name_the_key(samples, key, text):
    with pytest.raises(ConfigError) as exc:
        spec_of(samples, 10)
    msg = str(exc.value)
    assert msg.startswith(key), msg
    assert text in msg, msg


@pytest.mark.parametrize(
    "data, key",
    [
        ({"sweep": {"n": 10, "sed": 1}, "sample": {"gains.lam": {"dist": "fixed", "value": 1}}}, "sweep.sed"),
        ({"sweep": {"n": 0}, "sample": {"gains.lam": {"dist": "fixed", "value": 1}}}, "sweep.n"),
        (
            {"sweep": {"n": 10, "design": "sobol"}, "sample": {"gains.lam": {"dist": "fixed", "value": 1}}},
            "sweep.design",
        ),
        ({"sweep": {"n": 10}, "sample": {}}, "sample"),
        ({"sweep": {"n": 10}, "plant": {"m": -1.0}, "sample": {"gains.lam": {"dist": "fixed", "value": 1}}}, "plant.m"),
        ({"sweep": {"n": 10}, "plnt": {}, "sample": {"gains.lam": {"dist": "fixed", "value": 1}}}, "plnt"),
        (
            {
                "sweep": {"n": 10, "save_trajectories": {"indices": [10]}},
                "sample": {"gains.lam": {"dist": "fixed", "value": 1}},
            },
            "sweep.save_trajectories.indices",
        ),
    ],
)
def test_bad_sweep_sections_name_the_key(data, key):
    with pytest.raises(ConfigError) as exc:
        sampling.parse_sweep(data)
    assert str(exc.value).startswith(key), str(exc.value)


def test_set_overrides():
    data = {"sweep": {"n": 10}, "sample": {"plant.m": {"dist": "uniform", "low": 1.0, "high": 300.0}}}
    spec = sampling.parse_sweep(data, ["sweep.n=20", "sample.plant.m.high=200", "controller.kind=smc", "sim.x64=false"])
    assert spec.n == 20 and spec.params[0].args["high"] == 200 and spec.base["controller"]["kind"] == "smc"
    with pytest.raises(ConfigError, match=r"^sample\.\"plant\.m\"\.low"):
        sampling.parse_sweep(data, ["sample.plant.m.low=400"])
    assert sampling.config_hash(spec) != sampling.config_hash(sampling.parse_sweep(data))
    # chunk size, plots and trajectories do not change the hash (they change speed / extras, not results)
    assert sampling.config_hash(
        sampling.parse_sweep(data, ["sweep.chunk_size=7", "sweep.save_trajectories={worst=2}"])
    ) == sampling.config_hash(sampling.parse_sweep(data))


def test_scenario_batch_feeds_and_axes():
    spec = spec_of(
        {
            "plant.m": {"dist": "grid", "values": [50.0, 250.0]},
            "plant.EI2": {"dist": "fixed", "value": 4.0e8, "feed": "both"},
            "plant.EI1": {"dist": "fixed", "value": 5.0e8, "feed": "model"},
            "gains.lam[1]": {"dist": "fixed", "value": 42.0},
            "gains.lam": {"dist": "fixed", "value": 80.0},
            "gains.widths[3]": {"dist": "fixed", "value": 0.2},
            "estimate.a_B": {"dist": "fixed", "value": 0.95},
            "initial.z0[1]": {"dist": "fixed", "value": 0.4},
        },
        n=4,
        **{},
    )
    setup, sc = sampling.scenario_batch(spec, sampling.draw(spec, np.arange(4)))
    assert setup.save_every == 0
    np.testing.assert_array_equal(sc.plant.m, [50, 250, 50, 250])
    np.testing.assert_array_equal(sc.model.m, [150.0] * 4)  # feed = "plant" (default): the controller keeps nominal
    np.testing.assert_array_equal(sc.plant.EI2, [4e8] * 4)
    np.testing.assert_array_equal(sc.model.EI2, [4e8] * 4)
    np.testing.assert_array_equal(sc.plant.EI1, [6e8] * 4)
    np.testing.assert_array_equal(sc.model.EI1, [5e8] * 4)
    np.testing.assert_array_equal(sc.gains.lam[0], [80, 42, 80, 80, 80, 80])  # axis override wins over shared
    np.testing.assert_array_equal(sc.gains.widths[0, 3], [0.2] * 5)
    assert sc.gains.widths[0, 2, 0] == pytest.approx(math.pi / 24)
    np.testing.assert_array_equal(sc.estimate.a_B, [0.95] * 4)
    np.testing.assert_array_equal(sc.estimate.a_D, [0.9] * 4)
    assert sc.z0.shape == (4, 6) and np.all(sc.z0[:, 1] == 0.4)
    # truth vs model enters the linearised prediction: k_plant - a_B k_model + A lam
    net = net_modal_stiffness(sc)
    kp, km = np.asarray(modal_stiffness(sc.plant)).T, np.asarray(modal_stiffness(sc.model)).T
    np.testing.assert_allclose(net, kp - 0.95 * km + 5e4 * 80.0)
    assert net[0, 1] == pytest.approx(8 * math.pi**4 / 7.5**3 * (6e8 - 0.95 * 5e8) + 4e6)


def test_float32_config_gives_float32_leaves():
    spec = sampling.parse_sweep(
        {"sim": {"x64": False}, "sweep": {"n": 3}, "sample": {"gains.A": {"dist": "uniform", "low": 1e4, "high": 1e5}}}
    )
    _, sc = sampling.scenario_batch(spec, sampling.draw(spec, np.arange(3)))
    assert sc.z0.dtype == np.float32 and sc.gains.A.dtype == np.float32 and sc.gains.A.shape == (3, 6)


def test_sweep_config_accepts_a_tuned_controller_fragment_after_it(tmp_path):
    from afsmc_jax.studies.sampling import load_sweep, nominal

    frag = tmp_path / "tuned.toml"
    frag.write_text("[controller]\nlam = 42.0\nA = 7.0e4\n")
    base = os.path.join(os.path.dirname(os.path.dirname(__file__)), "configs", "sweeps", "paper_uncertainty.toml")
    spec = load_sweep([base, str(frag)])
    _, sc = nominal(spec)
    assert np.allclose(np.asarray(sc.gains.lam), 42.0) and np.allclose(np.asarray(sc.gains.A), 7.0e4)
    assert spec.n == load_sweep(base).n  # the [sweep] table of the first file is kept


BOUNDED = {
    "estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.1},
    "gains.A": {"dist": "log-uniform", "low": 1e4, "high": 1e6},
}


@pytest.mark.parametrize("design", ["random", "lhs"])
def test_design_units_are_the_uniforms_the_draw_uses(design):
    from afsmc_jax.studies.sampling import design as dz

    n = 200
    spec = spec_of(BOUNDED, n, design=design)
    units = dz.design_units(spec, np.arange(n))
    assert units.shape == (n, 2) and np.all((units > 0) & (units < 1))
    v = sampling.draw(spec, np.arange(n))
    np.testing.assert_allclose(units[:, 0], (v["estimate.a_B"] - 0.5) / 0.6, rtol=1e-12)
    np.testing.assert_allclose(units[:, 1], np.log(v["gains.A"] / 1e4) / np.log(100), rtol=1e-9)
    if design == "lhs":
        assert all(sorted(np.floor(units[:, j] * n).astype(int)) == list(range(n)) for j in range(2))
    for f in (dz.design_units, sampling.draw):
        with pytest.raises(IndexError, match=rf"must be in 0\.\.{n - 1}$"):
            f(spec, [0, n])


@pytest.mark.parametrize("side", ["low", "high"])
def test_one_sided_truncated_normal_stays_on_its_side_and_matches_its_mean(side):
    bound = {"low": 80.0} if side == "low" else {"high": 120.0}
    x = one({"dist": "normal", "mean": 100.0, "sigma": 30.0, **bound}, target="initial.z0[1]")  # any sign allowed
    nd = statistics.NormalDist()
    if side == "low":
        assert x.min() >= 80
        a = (80 - 100) / 30
        mean = 100 + 30 * nd.pdf(a) / (1 - nd.cdf(a))
    else:
        assert x.max() <= 120
        b = (120 - 100) / 30
        mean = 100 - 30 * nd.pdf(b) / nd.cdf(b)
    assert x.mean() == pytest.approx(mean, rel=0.01)


def test_sobol_units_keep_one_point_per_stratum_in_every_column():
    # the first 2^m rows of a scrambled (LMS + digital shift) Sobol' sequence: each 1-D projection has one point in
    # each interval [j / 2^m, (j + 1) / 2^m), in A and in B alike
    from afsmc_jax.studies.sampling import design as dz

    spec = spec_of({**BOUNDED, "gains.lam": {"dist": "uniform", "low": 1.0, "high": 2.0}}, 256, design="sobol")
    for m in (4, 8):
        A, B = dz.sobol_rows(spec, np.arange(2**m))
        for M in (A, B):
            assert np.all((M > 0) & (M < 1))
            for j in range(M.shape[1]):
                assert sorted(np.floor(M[:, j] * 2**m).astype(int)) == list(range(2**m)), (m, j)


def test_sobol_scramble_is_a_random_unit_lower_triangular_binary_matrix_and_a_shift():
    from afsmc_jax.studies.sampling import design as dz

    mats = [dz._scramble(seed, "factor", which) for seed in (0, 1) for which in (2, 3)]
    for L, shift in mats:
        assert set(np.unique(L)) <= {0, 1} and np.all(np.diag(L) == 1) and not np.triu(L, 1).any()
        below = L[np.tril_indices(dz.SOBOL_BITS, -1)]
        assert 0.3 < below.mean() < 0.7  # random bits: about half of the 435 are ones
        assert 0 <= shift < 2**dz.SOBOL_BITS
    assert len({L.tobytes() for L, _ in mats}) == len(mats) and len({s for _, s in mats}) == len(mats)
    # the shift's 30 bits are all random: its top bit is set in about half of many draws
    tops = [dz._scramble(seed, "factor", 2)[1] >> (dz.SOBOL_BITS - 1) for seed in range(32)]
    assert 8 <= sum(tops) <= 24


def test_no_morris_trajectories_are_empty_arrays():
    from afsmc_jax.studies.sampling import design as dz

    spec = spec_of(BOUNDED, 6, design="morris")
    order, up, start = dz.morris_trajectories(spec, np.array([], np.int64))
    assert order.shape == up.shape == start.shape == (0, 2) and up.dtype == bool
