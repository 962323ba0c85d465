"""Every documented config key works in every command: generated from the key table itself (config/schema.py),
so a newly documented key is tested the moment it is added (and fails until its row gives a valid example).

Each key, at a valid value other than its default (with the keys it needs), runs through ``afsmc simulate`` (a
short run, which also makes the step-size estimate of the linearised loop) and a one-chunk ``afsmc sweep``. A
property-based test then throws random ``--set`` overrides, valid and invalid, at the CLI: it either runs, or
exits 2 with a message naming the key -- never a traceback."""

import json
import math
import os
import tomllib

import numpy as np
import pytest
from helpers import SWEEP, example_sets, toml_value
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from afsmc_jax.app import cli
from afsmc_jax.app import sweep as sweep_cli
from afsmc_jax.config import build_run, load_config
from afsmc_jax.config.schema import KEYS
from afsmc_jax.core.stability import stable_dt_estimate

SHORT = "sim.t_final=0.01"  # 10 steps: the compile is the cost


def _argv(sets):
    return [a for s in sets for a in ("--set", s)]


def _program(sets):
    """The SimSetup (what is compiled) of a run with these --set items; None if they do not build."""
    try:
        return build_run(load_config(None, [SHORT, *sets]))[0]
    except Exception:  # noqa: BLE001 - an invalid example fails in its own case below
        return None


def _merge(a: list[str], b: list[str]) -> list[str] | None:
    """The --set items of a and b together, or None where they set one key to two values (compared as TOML)."""
    out = dict(s.split("=", 1) for s in a)
    for item in b:
        key, value = item.split("=", 1)
        old = out.setdefault(key, value)
        if tomllib.loads(f"v = {old}")["v"] != tomllib.loads(f"v = {value}")["v"]:
            return None
    return [f"{k}={v}" for k, v in out.items()]


def _cases(most: int = 24, together: int = 6):
    """The keys, but set together where one compiled run serves several: the gains of one controller kind other than
    the default (their examples need only that kind); in groups of at most ``most``, the keys whose examples give the
    same SimSetup (only the scenario's arrays differ between them); then up to ``together`` such groups of other
    programs in one run, where their examples set no key to two values and build together. Every key is still set to
    its example, in simulate, sweep and the step-size estimate; a failing case names all its keys (rerun one alone
    with ``--set`` to tell which)."""
    cases: dict = {}
    groups: list = []  # [program, sets, keys]
    for k in KEYS:
        kind = (
            k.example_with[0] if len(k.example_with) == 1 and k.example_with[0].startswith("controller.kind=") else None
        )
        if kind and k.needs:
            cases.setdefault(kind, []).append(k)
            continue
        prog = None if k.name == "sim.t_final" else _program(example_sets(k))
        if prog is None:
            cases[k.name] = [k]
            continue
        for g in groups:
            merged = _merge(g[1], example_sets(k)) if g[0] == prog and len(g[2]) < most else None
            if merged is not None and _program(merged) == prog:
                g[1], g[2] = merged, [*g[2], k]
                break
        else:
            groups.append([prog, example_sets(k), [k]])
    runs: list = []  # [sets, keys, number of programs]
    for _, sets, keys in groups:
        for r in runs:
            merged = _merge(r[0], sets) if r[2] < together else None
            if merged is not None and _program(merged) is not None:
                r[0], r[1], r[2] = merged, [*r[1], *keys], r[2] + 1
                break
        else:
            runs.append([sets, keys, 1])
    return list(cases.values()) + [r[1] for r in runs]


CASES = _cases()


def _sets(keys):
    # sim.t_final's own example replaces the short default
    short = [] if any(k.name == "sim.t_final" for k in keys) else [SHORT]
    return short + list(dict.fromkeys(s for k in keys for s in example_sets(k)))


@pytest.fixture(scope="module")
def sweep_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("every_key") / "sweep.toml"
    path.write_text(SWEEP)
    return str(path)


@pytest.mark.parametrize("keys", CASES, ids=["+".join(k.name for k in c) for c in CASES])
def test_key_runs_in_simulate_and_the_step_size_estimate(keys, tmp_path, capsys):
    sets = _sets(keys)
    cfg = load_config(None, sets)
    dt_stable = stable_dt_estimate(*build_run(cfg))
    assert dt_stable > 0 and not math.isnan(dt_stable)

    out = tmp_path / "sim"
    assert cli.main(["simulate", *_argv(sets), "--out", str(out)]) == 0, capsys.readouterr().err
    with open(out / "summary.json") as fh:
        summary = json.load(fh)
    for key in keys:
        assert summary["config"][key.section][key.key] == cfg[key.section][key.key]
    assert summary["status"] == "ok"
    traj = np.load(out / "trajectory.npz")
    assert np.all(np.isfinite(traj["z"])) and np.all(np.isfinite(traj["u"]))


# the group of the most keys runs by default, the others (~5 s each: a batched program of its own) in the slow tier
_WIDEST = max(CASES, key=len)


@pytest.mark.parametrize(
    "keys",
    [c if c is _WIDEST else pytest.param(c, marks=pytest.mark.slow) for c in CASES],
    ids=["+".join(k.name for k in c) for c in CASES],
)
def test_key_runs_in_a_sweep(keys, sweep_toml, tmp_path):
    sets = _sets(keys)
    cfg = load_config(None, sets)
    sw = tmp_path / "sweep"
    assert sweep_cli.main(["--config", sweep_toml, *_argv(sets), "--out", str(sw), "--quiet"]) == 0
    with open(sw / "summary.json") as fh:
        s = json.load(fh)
    assert s["n"] == 2 and all(s["config"]["base"][k.section][k.key] == cfg[k.section][k.key] for k in keys)


# ------------------------------------------------------------------------------------------------ random --set

_GARBAGE = st.one_of(
    st.just("nonsense"),
    st.just("-1"),
    st.just("0"),
    st.just("nan"),
    st.just("[1.0, 2.0]"),
    st.just("[]"),
    st.just('"joints"'),
    st.just("true"),
    st.just("1e400"),
    st.text(alphabet="abc.=[]\"' 0123456789-", max_size=8),
)
_NAMES = st.sampled_from([k.name for k in KEYS]) | st.sampled_from(["plant.mass", "ctrl.lam", "sim", "sim.", "x.y.z"])


@st.composite
def overrides(draw):
    """1-3 --set items: documented keys at valid examples or garbage values, and unknown keys."""
    items = []
    for _ in range(draw(st.integers(1, 3))):
        name = draw(_NAMES)
        key = next((k for k in KEYS if k.name == name), None)
        if key is not None and draw(st.booleans()):
            items += [*key.example_with, f"{name}={toml_value(key.example)}"]
        else:
            items.append(f"{name}={draw(_GARBAGE)}")
    return items


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])  # ~1 s each
@given(items=overrides())
def test_random_overrides_run_or_exit_2_naming_the_key(items, tmp_path_factory, capsys):
    out = tmp_path_factory.mktemp("random") / "run"
    rc = cli.main(["simulate", "--set", SHORT, *_argv(items), "--out", str(out)])  # never raises
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc == 0:
        assert os.path.isfile(out / "summary.json")
        return
    assert rc == 2 and not out.exists()
    named = [s.split("=", 1)[0].strip() for s in items]
    assert any(n.split(".")[0] in err for n in named if n), (items, err)
