"""Global sensitivity analysis: the Sobol' / Morris designs of the sweep and the SALib analysis on them.

Verification against functions with known indices, through the same code a sweep uses (spec -> draw -> analyze):
Ishigami (a = 7, b = 0.1: S1 = 0.3139, 0.4424, 0; ST = 0.5576, 0.4424, 0.2437; S13 = 0.2437) and a linear function
of normal, uniform and dummy inputs (S1 = ST = c_i^2 var_i / sum, S2 = 0). Tolerances are for the N used, set from
8 seeds of the same design (largest error seen, x ~2): Ishigami N = 1024, S1/ST within 0.05 (seen <= 0.021); linear
N = 512 within 0.04 (seen <= 0.017); Ishigami S2 at N = 1024 within 0.08 (seen <= 0.036). Morris on a linear
function is exact (mu* = |c| (high - low), sigma = 0). No simulation except in the test marked slow.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import LINEAR_C, LINEAR_INPUTS, RESAMPLES, data_of, sweep_spec, values

from afsmc_jax.config import ConfigError
from afsmc_jax.studies import sampling
from afsmc_jax.studies.sensitivity import analyze, load_sweep_data, write_outputs
from afsmc_jax.studies.sensitivity.estimators import morris_delta

PI = math.pi
ISHIGAMI_S1 = np.array([0.3139, 0.4424, 0.0])
ISHIGAMI_ST = np.array([0.5576, 0.4424, 0.2437])


def ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


ISHIGAMI_INPUTS = {
    "initial.z0[0]": {"dist": "uniform", "low": -PI, "high": PI},
    "initial.z0[1]": {"dist": "uniform", "low": -PI, "high": PI},
    "initial.zdot0[0]": {"dist": "uniform", "low": -PI, "high": PI},
}
BOUNDED_INPUTS = {  # for Morris: bounded distributions of every kind
    "initial.z0[0]": {"dist": "normal", "mean": 0.0, "sigma": 1.0, "low": -2.0, "high": 2.0},
    "gains.A": {"dist": "log-uniform", "low": 1e4, "high": 1e5},
    "estimate.a_C": {"dist": "uniform", "low": 0.2, "high": 1.2},
    "plant.zeta": {"dist": "choice", "values": [0.0, 0.01, 0.02]},
}
LINEAR_S = np.array([1.0, 4 * 0.25, 9 / 12, 0.0]) / (1.0 + 1.0 + 0.75)


# --------------------------------------------------------------------------------------------------
# verification: known indices


def test_ishigami_first_total_and_second_order():
    spec = sweep_spec(ISHIGAMI_INPUTS, 1024, seed=0, second_order=True)
    assert spec.n == 1024 * (2 * 3 + 2)
    res = analyze(data_of(spec, {"y": ishigami(values(spec))}), num_resamples=RESAMPLES, convergence=False)
    ind = res["outputs"]["y"]["indices"]
    s1, st = np.array(ind["S1"]), np.array(ind["ST"])
    np.testing.assert_allclose(s1, ISHIGAMI_S1, atol=0.05)
    np.testing.assert_allclose(st, ISHIGAMI_ST, atol=0.05)
    # the one interaction is x1 x3: S13 = ST1 - S1_1 = 0.2437; S12 = S23 = 0 (Saltelli 2002's estimator is noisier)
    s2 = np.array(ind["S2"], dtype=float)
    assert s2[0, 2] == pytest.approx(0.2437, abs=0.08)
    assert abs(s2[0, 1]) < 0.08 and abs(s2[1, 2]) < 0.08
    # the analytic values lie inside the bootstrap intervals (with a little slack for the bootstrap's own noise)
    assert np.all(np.abs(s1 - ISHIGAMI_S1) <= np.array(ind["S1_conf"]) + 0.01)
    assert np.all(np.abs(st - ISHIGAMI_ST) <= np.array(ind["ST_conf"]) + 0.01)


def test_linear_function_of_non_uniform_inputs():
    spec = sweep_spec(LINEAR_INPUTS, 512, seed=0)
    assert spec.n == 512 * (4 + 2)
    res = analyze(data_of(spec, {"y": values(spec) @ LINEAR_C}), num_resamples=RESAMPLES, convergence=False)
    ind = res["outputs"]["y"]["indices"]
    np.testing.assert_allclose(ind["S1"], LINEAR_S, atol=0.04)
    np.testing.assert_allclose(ind["ST"], LINEAR_S, atol=0.04)
    assert ind["ST"][3] == 0.0  # the dummy: y does not change when it alone is resampled


def test_morris_of_a_linear_function_is_exact():
    inputs = {
        "estimate.a_C": {"dist": "uniform", "low": 0.2, "high": 1.2},
        "plant.zeta": {"dist": "uniform", "low": 0.0, "high": 0.5},
        "gains.lam": {"dist": "uniform", "low": 50.0, "high": 150.0},
    }
    p = 6
    spec = sweep_spec(inputs, 20, design="morris", seed=3, levels=p)
    c = np.array([2.0, -4.0, 0.01])
    res = analyze(data_of(spec, {"y": values(spec) @ c}), num_resamples=RESAMPLES, convergence=False)
    ind = res["outputs"]["y"]["indices"]
    width = np.array([1.0, 0.5, 100.0])
    # a step Delta of the grid moves a uniform factor by Delta (high - low): the effect is c (high - low)
    np.testing.assert_allclose(ind["mu_star"], np.abs(c) * width, rtol=1e-9)
    np.testing.assert_allclose(ind["mu"], c * width, rtol=1e-9)
    np.testing.assert_allclose(ind["sigma"], 0.0, atol=1e-9)


def test_morris_ranks_ishigami_and_sees_the_interaction():
    spec = sweep_spec(ISHIGAMI_INPUTS, 64, design="morris", seed=1)
    res = analyze(data_of(spec, {"y": ishigami(values(spec))}), num_resamples=RESAMPLES, convergence=False)
    ind = res["outputs"]["y"]["indices"]
    mu_star, sigma = np.array(ind["mu_star"]), np.array(ind["sigma"])
    assert np.all(mu_star > 0.5)  # x3 matters only through x1 x3^4, but matters
    assert abs(ind["mu"][2]) < 0.5 * mu_star[2]  # its effect changes sign with sin(x1): mu cancels, mu* does not
    assert sigma[2] > 0.5 * mu_star[2]  # ... and the interaction spreads its effects


# --------------------------------------------------------------------------------------------------
# the designs


def test_saltelli_rows_have_the_structure_salib_reads():
    spec = sweep_spec(LINEAR_INPUTS, 8, seed=5, second_order=True)
    d = 4
    u = sampling.design_units(spec, np.arange(spec.n)).reshape(8, 2 * d + 2, d)
    A, B = u[:, 0], u[:, -1]
    for k in range(d):
        ab, ba = u[:, 1 + k], u[:, 1 + d + k]
        other = np.arange(d) != k
        np.testing.assert_array_equal(ab[:, k], B[:, k])
        np.testing.assert_array_equal(ab[:, other], A[:, other])
        np.testing.assert_array_equal(ba[:, k], A[:, k])
        np.testing.assert_array_equal(ba[:, other], B[:, other])
    assert np.all((u > 0) & (u < 1))
    # a Sobol' net: the 8 rows of each coordinate fall one in each eighth of (0, 1)
    for col in np.concatenate([A, B], axis=1).T:
        assert sorted(np.floor(col * 8).astype(int)) == list(range(8))


def test_morris_trajectories_move_one_factor_at_a_time():
    p = 4
    spec = sweep_spec(BOUNDED_INPUTS, 30, design="morris", seed=2, levels=p)
    d = 4
    x = sampling.design_units(spec, np.arange(spec.n)).reshape(30, d + 1, d)
    grid = x * (p - 1)
    np.testing.assert_allclose(grid, np.round(grid), atol=1e-12)
    assert x.min() >= 0 and x.max() <= 1
    step = np.diff(x, axis=1)
    moved = np.abs(step) > 1e-12
    assert np.all(moved.sum(axis=2) == 1)  # one factor per step
    assert np.all(moved.sum(axis=1) == 1)  # every factor once per trajectory
    np.testing.assert_allclose(np.abs(step[moved]), morris_delta(p))
    assert 0.3 < np.mean(step[moved] > 0) < 0.7  # up and down both occur


def test_sizes_and_fixed_axes():
    fixed = {"gains.lam": {"dist": "fixed", "value": 80.0}}
    spec = sweep_spec({**LINEAR_INPUTS, **fixed}, 16, seed=0)
    assert len(spec.factors) == 4 and spec.n == 16 * 6 and spec.options["n"] == 16
    assert np.all(sampling.draw(spec, np.arange(spec.n))["gains.lam"] == 80.0)
    assert sweep_spec(LINEAR_INPUTS, 16, second_order=True).n == 16 * 10
    assert sweep_spec(BOUNDED_INPUTS, 7, design="morris").n == 7 * 5
    # sobol / morris keys join the config hash only for their own design (random sweeps keep their hashes)
    assert "second_order" not in sweep_spec(LINEAR_INPUTS, 16, design="random").raw["sweep"]
    assert sweep_spec(LINEAR_INPUTS, 16).raw["sweep"]["second_order"] is False


def test_design_values_depend_only_on_seed_and_index():
    for design, n in (("sobol", 32), ("morris", 20)):
        spec = sweep_spec(BOUNDED_INPUTS, n, design=design, seed=9)
        whole = sampling.draw(spec, np.arange(spec.n))
        rng = np.random.default_rng(0)
        for chunk in (1, 5, 7, 64):
            parts = [sampling.draw(spec, np.arange(lo, min(lo + chunk, spec.n))) for lo in range(0, spec.n, chunk)]
            for name in spec.names:
                np.testing.assert_array_equal(np.concatenate([p[name] for p in parts]), whole[name])
        perm = rng.permutation(spec.n)  # any subset, any order
        some = sampling.draw(spec, perm[:17])
        for name in spec.names:
            np.testing.assert_array_equal(some[name], whole[name][perm[:17]])
        other_seed = sampling.draw(sweep_spec(BOUNDED_INPUTS, n, design=design, seed=10), np.arange(spec.n))
        assert not np.array_equal(other_seed["gains.A"], whole["gains.A"])


def test_indices_do_not_depend_on_the_chunk_size():
    spec = sweep_spec(ISHIGAMI_INPUTS, 64, seed=4)
    y_whole = ishigami(values(spec))
    y_chunked = np.concatenate(
        [ishigami(values(spec, np.arange(lo, min(lo + 50, spec.n)))) for lo in range(0, spec.n, 50)]
    )
    np.testing.assert_array_equal(y_chunked, y_whole)
    a = analyze(data_of(spec, {"y": y_whole}), num_resamples=RESAMPLES)
    b = analyze(data_of(spec, {"y": y_chunked}), num_resamples=RESAMPLES)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_design_values_do_not_depend_on_the_device_count():
    code = (
        "import sys, json, numpy as np; sys.path.insert(0, sys.argv[1]);"
        "import jax; from afsmc_jax.studies import sampling;"
        "spec = sampling.parse_sweep(json.loads(sys.argv[2]));"
        "v = sampling.draw(spec, np.arange(spec.n));"
        "print(len(jax.devices()), np.concatenate([v[k] for k in spec.names]).tobytes().hex())"
    )
    cfg = {"sim": {"t_final": 0.1}, "sweep": {"n": 16, "design": "sobol", "seed": 3}, "sample": LINEAR_INPUTS}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run(
        [sys.executable, "-c", code, root, json.dumps(cfg)], env=env, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    ndev, hexed = r.stdout.split()
    assert ndev == "2"
    spec = sampling.parse_sweep(json.loads(json.dumps(cfg)))
    v = sampling.draw(spec, np.arange(spec.n))  # this process: however many devices it has
    assert np.concatenate([v[k] for k in spec.names]).tobytes().hex() == hexed


BAD = [
    ({"design": "random", "second_order": True}, "sweep.second_order", 'applies to design = "sobol"'),
    ({"second_order": "yes"}, "sweep.second_order", "true or false"),
    ({"design": "morris", "levels": 5}, "sweep.levels", "even"),
    ({"levels": 4}, "sweep.levels", 'applies to design = "morris"'),
    ({"n": 100}, "sweep.n", "power of 2"),
    ({"n": None}, "sweep.n", "base sample size"),
    ({"secnd_order": True}, "sweep.secnd_order", "did you mean"),
    ({"design": "sobl"}, "sweep.design", "sobol"),
]


@pytest.mark.parametrize("sweep, key, text", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_design_keys_name_the_field(sweep, key, text):
    table = {"n": 16, "design": "sobol", **sweep}
    if table["n"] is None:
        del table["n"]
    with pytest.raises(ConfigError) as exc:
        sampling.parse_sweep({"sweep": table, "sample": LINEAR_INPUTS})
    msg = str(exc.value)
    assert msg.startswith(key), msg
    assert text in msg, msg


def test_morris_needs_bounded_distributions():
    unbounded = {**LINEAR_INPUTS}  # z0[0], z0[1]: normal without low / high
    with pytest.raises(ConfigError, match=r'^sample\."initial.z0\[0\]"\.dist: design = "morris" needs a bounded'):
        sweep_spec(unbounded, 8, design="morris")
    x = sampling.draw(sweep_spec(ISHIGAMI_INPUTS, 8, design="morris"), np.arange(32))["initial.z0[0]"]
    assert set(np.round(x / PI * 3)) <= {-3.0, -1.0, 1.0, 3.0}  # p = 4 levels: -pi, -pi/3, pi/3, pi


def test_grid_axes_and_designs_without_factors_are_refused():
    grid = {**LINEAR_INPUTS, "gains.lam": {"dist": "grid", "values": [50.0, 100.0]}}
    with pytest.raises(ConfigError, match=r'^sample\."gains.lam"\.dist: grid axes'):
        sweep_spec(grid, 16)
    with pytest.raises(ConfigError, match=r'^sweep.design = "sobol" needs at least one random'):
        sweep_spec({"gains.lam": {"dist": "fixed", "value": 80.0}}, 16)
    with pytest.raises(ConfigError, match=r"^sweep.second_order needs at least two random"):
        sweep_spec({"gains.lam": {"dist": "uniform", "low": 50.0, "high": 100.0}}, 16, second_order=True)


# --------------------------------------------------------------------------------------------------
# the failure policy


def test_failure_policy_complete_rows_and_the_indicator():
    spec = sweep_spec(LINEAR_INPUTS, 256, seed=1)
    x = values(spec)
    u = sampling.design_units(spec, np.arange(spec.n))
    failed = u[:, 2] > 0.9  # failure decided by factor 2 alone (a product set: a_C above a threshold)
    y = np.where(failed, np.nan, x @ LINEAR_C)
    res = analyze(data_of(spec, {"y": y}, failed), num_resamples=RESAMPLES, convergence=False)
    block = spec.n // 256
    complete = ~failed.reshape(256, block).any(axis=1)
    out = res["outputs"]["y"]
    assert out["n_blocks_used"] == int(complete.sum()) < 256
    assert out["failure_policy"] == "complete" and res["failure_policy"]["name"] == "complete"
    assert "survive" in res["failure_policy"]["text"]
    # the indicator, on all samples: only factor 2 decides failure -- S1 = ST = 1 for it, 0 for the others
    ind = res["outputs"]["failed"]
    assert ind["kind"] == "indicator" and ind["n_blocks_used"] == 256
    assert ind["fraction"] == pytest.approx(failed.mean())
    for stat in ("S1", "ST"):
        np.testing.assert_allclose(np.delete(ind["indices"][stat], 2), 0.0, atol=1e-12)
        assert ind["indices"][stat][2] == pytest.approx(1.0, abs=0.05)
    # among the survivors a_C is uniform on [0.2, 1.1]: its share of the variance shrinks to 9 * 0.9^2/12 / ...
    var = np.array([1.0, 1.0, 9 * 0.9**2 / 12, 0.0])
    np.testing.assert_allclose(out["indices"]["ST"], var / var.sum(), atol=0.05)

    pen = analyze(data_of(spec, {"y": y}, failed), policy="penalty", num_resamples=RESAMPLES, convergence=False)
    p = pen["outputs"]["y"]
    assert p["n_blocks_used"] == 256 and p["n_replaced"] == int(failed.sum())
    assert p["penalty"] == pytest.approx(np.nanmax(y))


def test_no_usable_rows_and_constant_outputs_give_no_indices():
    spec = sweep_spec(LINEAR_INPUTS, 16, seed=1)
    res = analyze(
        data_of(spec, {"all_failed": np.zeros(spec.n), "const": np.ones(spec.n)}, np.ones(spec.n, bool)),
        num_resamples=RESAMPLES,
    )
    assert res["outputs"]["all_failed"]["indices"] is None
    res = analyze(data_of(spec, {"const": np.ones(spec.n)}), num_resamples=RESAMPLES)
    assert res["outputs"]["const"]["constant"] is True
    assert all(v is None for v in res["outputs"]["const"]["indices"]["ST"])
    assert res["outputs"]["failed"]["constant"] is True  # nothing failed: nothing to apportion


def test_convergence_uses_prefixes_of_the_same_design():
    spec = sweep_spec(ISHIGAMI_INPUTS, 128, seed=2)
    y = ishigami(values(spec))
    res = analyze(data_of(spec, {"y": y}), num_resamples=RESAMPLES)
    conv = res["outputs"]["y"]["convergence"]
    assert conv["n_base"] == [16, 32, 64, 128]
    assert conv["ST"][-1] == res["outputs"]["y"]["indices"]["ST"]
    # the prefix of 32 rows is the design of N = 32 with the same seed
    small = sweep_spec(ISHIGAMI_INPUTS, 32, seed=2)
    r32 = analyze(data_of(small, {"y": ishigami(values(small))}), num_resamples=RESAMPLES, convergence=False)
    assert conv["ST"][1] == r32["outputs"]["y"]["indices"]["ST"]


# --------------------------------------------------------------------------------------------------
# the files and the command line


def fake_sweep_dir(path, spec, metrics: dict, failed) -> None:
    """The files the loader reads, as a finished sweep writes them (manifest.json, samples.csv)."""
    import pandas as pd

    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "manifest.json"), "w") as fh:
        json.dump({"spec": spec.raw, "n": spec.n, "param_names": list(spec.names), "metric_names": list(metrics)}, fh)
    v = sampling.draw(spec, np.arange(spec.n))
    df = pd.DataFrame({"index": np.arange(spec.n), **{k: v[k] for k in spec.names}, **metrics})
    df["status"] = np.where(failed, "bound exceeded", "ok")
    df.to_csv(os.path.join(path, "samples.csv"), index=False)  # pandas writes the shortest round-trip repr


def test_cli_writes_the_outputs_into_the_sweep_dir(tmp_path, capsys):
    from afsmc_jax.app import cli

    spec = sweep_spec(ISHIGAMI_INPUTS, 64, seed=0)
    x = values(spec)
    failed = x[:, 0] > 2.5
    fake_sweep_dir(tmp_path / "s", spec, {"ishigami": ishigami(x), "max_e_theta2": x[:, 1] ** 2}, failed)
    rc = cli.main(["sensitivity", str(tmp_path / "s"), "--metrics", "ishigami,max_e_theta2", "--resamples", "50"])
    assert rc == 0, capsys.readouterr().err
    for name in ("sensitivity.json", "sensitivity.csv", "sensitivity_indices.png", "sensitivity_convergence.png"):
        assert (tmp_path / "s" / name).stat().st_size > 0
    with open(tmp_path / "s" / "sensitivity.json") as fh:
        res = json.load(fh)  # strict JSON (no NaN literals)
    assert set(res["outputs"]) == {"failed", "ishigami", "max_e_theta2"}
    assert res["failure_policy"]["name"] == "complete" and res["n_failed"] == int(failed.sum())
    assert res["info"]["config_hash"] == sampling.config_hash(spec)
    import pandas as pd

    tab = pd.read_csv(tmp_path / "s" / "sensitivity.csv")
    st = tab[(tab.output == "ishigami") & (tab.statistic == "ST")]
    assert list(st.factor) == list(spec.names)
    np.testing.assert_allclose(st.value, res["outputs"]["ishigami"]["indices"]["ST"])
    np.testing.assert_allclose(st.high - st.low, 2 * st.conf_half_width)
    # default metrics: the headline ones the sweep has (here max_e_theta2)
    assert cli.main(["sensitivity", str(tmp_path / "s"), "--resamples", "20", "--no-convergence"]) == 0
    with open(tmp_path / "s" / "sensitivity.json") as fh:
        assert set(json.load(fh)["outputs"]) == {"failed", "max_e_theta2"}


def test_cli_errors_exit_2_and_write_nothing(tmp_path, capsys):
    from afsmc_jax.app import cli

    assert cli.main(["sensitivity", str(tmp_path)]) == 2
    assert "holds no sweep" in capsys.readouterr().err
    rnd = sweep_spec(LINEAR_INPUTS, 8, design="random")
    fake_sweep_dir(tmp_path / "r", rnd, {"y": np.zeros(8)}, np.zeros(8, bool))
    assert cli.main(["sensitivity", str(tmp_path / "r")]) == 2
    assert 'design = "random"' in capsys.readouterr().err
    spec = sweep_spec(LINEAR_INPUTS, 16)
    fake_sweep_dir(tmp_path / "s", spec, {"max_e_theta2": np.arange(spec.n, dtype=float)}, np.zeros(spec.n, bool))
    assert cli.main(["sensitivity", str(tmp_path / "s"), "--metrics", "max_e_theta"]) == 2
    assert "did you mean 'max_e_theta2'" in capsys.readouterr().err
    assert not (tmp_path / "s" / "sensitivity.json").exists()


def test_loader_refuses_values_that_are_not_the_design(tmp_path):
    from afsmc_jax.studies.sensitivity import SweepDataError

    spec = sweep_spec(LINEAR_INPUTS, 16, seed=0)
    fake_sweep_dir(tmp_path, spec, {"y": np.zeros(spec.n)}, np.zeros(spec.n, bool))
    assert load_sweep_data(str(tmp_path)).n_base == 16
    other = sweep_spec(LINEAR_INPUTS, 16, seed=1)
    with open(tmp_path / "manifest.json", "w") as fh:
        json.dump({"spec": other.raw, "metric_names": ["y"]}, fh)
    with pytest.raises(SweepDataError, match="differ from the design"):
        load_sweep_data(str(tmp_path))


def test_write_outputs_of_a_morris_analysis(tmp_path):
    spec = sweep_spec(ISHIGAMI_INPUTS, 16, design="morris", seed=0)
    res = analyze(data_of(spec, {"y": ishigami(values(spec))}), num_resamples=RESAMPLES)
    paths = write_outputs(res, str(tmp_path))
    assert all(os.path.getsize(p) > 0 for p in paths)
    import pandas as pd

    tab = pd.read_csv(tmp_path / "sensitivity.csv")
    assert set(tab.statistic) == {"mu_star", "mu", "sigma"}


# --------------------------------------------------------------------------------------------------
# through the sweep machinery


@pytest.mark.slow
def test_real_sweep_indices_do_not_depend_on_the_chunk_size(tmp_path):
    from afsmc_jax.studies.sensitivity import analyze_sweep
    from afsmc_jax.studies.sweep import run_sweep

    data = {
        "sim": {"t_final": 0.2},
        "sweep": {"n": 8, "design": "sobol", "seed": 0, "classify": "none"},
        "sample": {
            "estimate.a_B": {"dist": "uniform", "low": 0.5, "high": 1.0},
            "plant.m": {"dist": "uniform", "low": 100.0, "high": 200.0},
        },
    }
    results = []
    for chunk in (5, 32):
        spec = sampling.parse_sweep(json.loads(json.dumps(data)))
        run_sweep(spec, str(tmp_path / str(chunk)), chunk_size=chunk, progress=None)
        res = analyze_sweep(str(tmp_path / str(chunk)), ["max_q_q11", "max_e_theta2"], num_resamples=50)
        results.append({k: res["outputs"][k]["indices"] for k in ("max_q_q11", "max_e_theta2")})
    assert results[0] == results[1]
    assert results[0]["max_q_q11"]["ST"][0] > results[0]["max_q_q11"]["ST"][1]  # a_B acts on the elastic forces
