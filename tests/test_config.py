"""Config loading, --set parsing, validation (every error names its key) and build_run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.config import DEFAULTS, ConfigError, build_run, load_config, parse_set, validate
from afsmc_jax.core import params

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "configs" / "paper.toml"


def _raises(sets, key, path=None):
    with pytest.raises(ConfigError) as info:
        load_config(path, sets)
    msg = str(info.value)
    assert msg.startswith(key), msg
    assert info.value.key == key
    return msg


# ------------------------------------------------------------------------------------------------ defaults


def test_defaults_resolve_complete_and_json():
    cfg = load_config(None, [])
    assert set(cfg) == set(DEFAULTS)
    for section, table in DEFAULTS.items():
        assert set(cfg[section]) == set(table)
    assert json.loads(json.dumps(cfg)) == cfg
    assert validate(cfg) == cfg  # idempotent
    assert cfg["plant"]["m1"] == 650.0 and cfg["controller"]["A"] == 5.0e4
    assert cfg["controller"]["K"] == params.DEFAULT_K
    assert cfg["controller"]["centers"] == list(params.PAPER_CENTERS)
    assert cfg["initial"]["z0"][0] == pytest.approx(2 * math.pi / 3)
    assert cfg["sim"]["save_every"] == 10 and isinstance(cfg["sim"]["save_every"], int)


def test_load_config_does_not_mutate_defaults():
    before = json.dumps(DEFAULTS)
    load_config(None, ["controller.lam=[1,2,3,4,5,6]", "plant.m1=700"])
    assert json.dumps(DEFAULTS) == before


def test_paper_toml_equals_defaults():
    assert load_config(str(PAPER_TOML), []) == load_config(None, [])


def test_config_file_partial_and_set_order(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[controller]\nkind = "smc_sat"\nlam = 50\n[sim]\nmethod = "heun"\n')
    cfg = load_config(str(f), ["controller.lam=70"])
    assert cfg["controller"]["kind"] == "smc_sat"
    assert cfg["controller"]["lam"] == 70.0  # --set applied after the file
    assert cfg["sim"]["method"] == "heun"
    assert cfg["plant"] == DEFAULTS["plant"]


# ------------------------------------------------------------------------------------------------ --set


@pytest.mark.parametrize(
    "item, expected",
    [
        ("controller.lam=[100,100,100,100,100,100]", ("controller", "lam", [100] * 6)),
        ('plant.model="full"', ("plant", "model", "full")),
        ("plant.model=full", ("plant", "model", "full")),
        ("sim.x64=false", ("sim", "x64", False)),
        ("sim.dt=5e-4", ("sim", "dt", 5e-4)),
        (" sim.save_every = 3 ", ("sim", "save_every", 3)),
        ("controller.centers=[[-2,-1,0,1,2]]", ("controller", "centers", [[-2, -1, 0, 1, 2]])),
    ],
)
def test_parse_set(item, expected):
    assert parse_set(item) == expected


def test_set_values_are_normalised():
    cfg = load_config(None, ["controller.lam=[1,2,3,4,5,6]", "plant.model=full", "controller.kind='fsmc'"])
    assert cfg["controller"]["lam"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert all(isinstance(x, float) for x in cfg["controller"]["lam"])
    assert cfg["plant"]["model"] == "full"
    assert cfg["controller"]["kind"] == "fsmc"


def test_set_syntax_errors():
    assert "key=value" in _raises(["controller.lam"], "--set")
    _raises(["plant=1"], "plant")
    _raises(["nosuch=1"], "nosuch")


# ------------------------------------------------------------------------------------------------ bad input


def test_unknown_key_names_key_and_suggests():
    msg = _raises(["controller.lamda=1"], "controller.lamda")
    assert "unknown config key 'controller.lamda'" in msg
    assert "allowed:" in msg and "lam" in msg and "controller.lam'" in msg


def test_unknown_section():
    msg = _raises(["solver.dt=1"], "solver")
    assert "unknown config section" in msg and "sim" in msg


def test_unknown_key_and_section_in_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[sim]\ndtt = 1e-3\n")
    _raises([], "sim.dtt", path=str(f))
    f.write_text("[simulation]\ndt = 1e-3\n")
    _raises([], "simulation", path=str(f))
    f.write_text("dt = 1e-3\n")  # a key outside any section
    _raises([], "dt", path=str(f))
    f.write_text("[sim\n")
    assert "not valid TOML" in _raises([], "--config", path=str(f))
    _raises([], "--config", path=str(tmp_path / "missing.toml"))


@pytest.mark.parametrize(
    "item, key",
    [
        ("plant.m1=true", "plant.m1"),  # bool is not a number
        ("plant.m1='heavy'", "plant.m1"),  # string is not a number
        ("plant.g=[9.8]", "plant.g"),
        ("sim.x64=1", "sim.x64"),  # number is not a bool
        ("sim.save_every=2.5", "sim.save_every"),
        ("sim.save_every=true", "sim.save_every"),
        ("plant.model=3", "plant.model"),
        ("controller.lam=[1,2,'x',4,5,6]", "controller.lam"),
        ("controller.estimate=[0.9,0.8,true]", "controller.estimate"),
        ("plant.EI1=nan", "plant.EI1"),
        ("sim.max_rate=inf", "sim.max_rate"),
    ],
)
def test_wrong_type(item, key):
    _raises([item], key)


@pytest.mark.parametrize(
    "item, key",
    [
        ("controller.lam=[100,100]", "controller.lam"),
        ("controller.A=[1,2,3,4,5,6,7]", "controller.A"),
        ("controller.K=[]", "controller.K"),
        ("controller.phi=[1,1,1,1,1]", "controller.phi"),
        ("controller.gamma=[[1,1,1,1,1,1]]", "controller.gamma"),
        ("controller.centers=[-1,0,1]", "controller.centers"),
        ("controller.centers=[[-2,-1,0,1,2]]", "controller.centers"),
        (
            "controller.centers=[[-2,-1,0,1,2],[-2,-1,0,1,2],[-2,-1,0,1,2],[-2,-1,0,1,2],[-2,-1,0,1,2],[-2,-1,0,1]]",
            "controller.centers",
        ),
        ("controller.widths=[1,1,1]", "controller.widths"),
        ("controller.widths=[[1,1,1,1,1]]", "controller.widths"),
        ("controller.estimate=[0.9,0.8]", "controller.estimate"),
        ("initial.z0=[0,0,0,0,0]", "initial.z0"),
        ("initial.zdot0=0", "initial.zdot0"),
    ],
)
def test_bad_length(item, key):
    _raises([item], key)


def test_good_shapes_accepted():
    row = [-2.0, -1.0, 0.0, 1.0, 2.0]
    cfg = load_config(
        None,
        [
            "controller.kind=fsmc",
            "controller.lam=[100,100,100,50,50,50]",
            f"controller.centers={[row] * 6}",
            "controller.widths=[0.1,0.1,0.1,0.2,0.2,0.2]",
            "controller.K=0",
        ],
    )
    assert cfg["controller"]["centers"] == [row] * 6
    setup, sc = build_run(cfg)
    assert sc.gains.centers.shape == (6, 5) and sc.gains.widths.shape == (6, 5)
    np.testing.assert_allclose(sc.gains.widths[3], 0.2)


@pytest.mark.parametrize(
    "item, key",
    [
        ("plant.m1=-650", "plant.m1"),
        ("plant.m=0", "plant.m"),
        ("plant.l2=-1", "plant.l2"),
        ("plant.zeta=-0.1", "plant.zeta"),
        ("controller.lam=0", "controller.lam"),
        ("controller.A=[1,1,1,1,1,-1]", "controller.A"),
        ("controller.K=-1", "controller.K"),
        ("controller.estimate=[0,0.8,0.7]", "controller.estimate"),
        ("controller.centers=[0,-1,1,2,3]", "controller.centers"),
        ("controller.widths=0", "controller.widths"),
        ("sim.dt=0", "sim.dt"),
        ("sim.dt=-1e-3", "sim.dt"),
        ("sim.t_final=0", "sim.t_final"),
        ("sim.t_final=1e-4", "sim.t_final"),  # shorter than dt
        ("sim.save_every=0", "sim.save_every"),
        ("sim.max_deflection=0", "sim.max_deflection"),
        ("sim.transient=-1", "sim.transient"),
        ("sim.transient=10", "sim.transient"),  # leaves nothing to measure
        ("sim.control_period=-1e-3", "sim.control_period"),
        ("initial.z0=[0,0,2,0,0,0]", "initial.z0"),  # beyond max_deflection
    ],
)
def test_out_of_range(item, key):
    _raises([item], key)


@pytest.mark.parametrize("cp", ["0.0015", "5e-4", "0.00100001"])
def test_control_period_not_a_multiple(cp):
    msg = _raises([f"sim.control_period={cp}"], "sim.control_period")
    assert "multiple of sim.dt" in msg


def test_control_period_multiple_ok():
    cfg = load_config(None, ["sim.control_period=0.005", "sim.dt=1e-3"])
    setup, _ = build_run(cfg)
    assert setup.control_every == 5
    # 3e-4 / 1e-4 = 2.9999999999999996 in floating point: still a multiple
    setup, _ = build_run(load_config(None, ["sim.dt=1e-4", "sim.control_period=3e-4"]))
    assert setup.control_every == 3


@pytest.mark.parametrize(
    "item, key",
    [
        ("plant.model=exact", "plant.model"),
        ("controller.kind=pid", "controller.kind"),
        ("controller.model=Full", "controller.model"),
        ("sim.method=rk45", "sim.method"),
    ],
)
def test_bad_enum(item, key):
    msg = _raises([item], key)
    assert "must be one of" in msg


# ------------------------------------------------------------------------------------------------ build_run


def test_build_run_defaults():
    setup, sc = build_run(load_config(None, []))
    assert setup.n_steps == 10_000 and setup.dt == 1e-3 and setup.save_every == 10
    assert setup.control_every == 0 and setup.method == "rk4" and setup.plant_model == "consistent"
    assert setup.controller.kind == "afsmc" and setup.controller.model == "consistent"
    assert sc.model == sc.plant  # nominal controller model
    leaves = jax.tree_util.tree_leaves(sc)
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)
    assert sc.z0.shape == (6,) and sc.zdot0.shape == (6,)
    assert sc.gains.lam.shape == (6,) and sc.gains.centers.shape == (6, 5)
    np.testing.assert_allclose(sc.z0, [2 * math.pi / 3, 0.52, 0, 0, 0, 0])
    assert float(sc.estimate.a_B) == 0.7
    hash(setup)  # static argument of simulate


def test_build_run_float32():
    setup, sc = build_run(load_config(None, ["sim.x64=false"]))
    leaves = jax.tree_util.tree_leaves(sc)
    assert leaves and all(leaf.dtype == jnp.float32 for leaf in leaves)


@pytest.mark.parametrize("x64", [True, False])
def test_build_run_scenario_is_the_configs_values_cast_leaf_by_leaf(x64):
    # build_run casts on the host and puts the tree on the device at once: the arrays params.as_dtype gives
    cfg = load_config(None, [f"sim.x64={str(x64).lower()}", "plant.m=123.25", "sensor.noise_z=1e-4"])
    _, sc = build_run(cfg)
    dtype = jnp.float64 if x64 else jnp.float32
    base = sc._replace(realism=None)
    got = jax.tree_util.tree_leaves_with_path(base)
    want = jax.tree_util.tree_leaves(params.as_dtype(base, dtype))
    assert len(got) == len(want) > 30
    for (path, a), b in zip(got, want, strict=True):
        name = jax.tree_util.keystr(path)
        assert isinstance(a, jax.Array) and a.dtype == dtype and not a.weak_type, name
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert np.asarray(sc.plant.m) == np.asarray(123.25, dtype) and sc.realism is not None


def test_build_run_maps_sim_keys():
    cfg = load_config(
        None,
        [
            "sim.t_final=0.5",
            "sim.dt=2e-4",
            "sim.method=euler",
            "controller.kind=smc",
            "plant.model=full",
            "sim.transient=0.1",
            "sim.max_rate=50",
        ],
    )
    setup, _ = build_run(cfg)
    assert setup.n_steps == 2500 and setup.method == "euler" and setup.controller.kind == "smc"
    assert setup.plant_model == "full" and setup.transient == 0.1 and setup.max_rate == 50.0


def test_build_run_validates_partial_and_bad():
    setup, _ = build_run({"sim": {"t_final": 1.0}})
    assert setup.n_steps == 1000
    with pytest.raises(ConfigError, match=r"^sim\.dt"):
        build_run({"sim": {"dt": -1.0}})


def test_several_config_files_merge_table_by_table(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('[controller]\nlam = 80.0\nkind = "smc_sat"\n[sim]\nt_final = 2.0\n')
    frag = tmp_path / "tuned.toml"
    frag.write_text("[controller]\nlam = 120.0\nA = 6.0e4\n")
    cfg = load_config([str(base), str(frag)])
    assert cfg["controller"]["lam"] == 120.0 and cfg["controller"]["A"] == 6.0e4
    assert cfg["controller"]["kind"] == "smc_sat" and cfg["sim"]["t_final"] == 2.0  # kept from the first file
    assert load_config(str(base))["controller"]["lam"] == 80.0  # a single path still works
    with pytest.raises(ConfigError, match="file not found"):
        load_config([str(base), str(tmp_path / "missing.toml")])
