"""The documented key table (config/schema.py) is the one source: paper.toml, the defaults, the docs and the rules."""

import os

import pytest
from helpers import example_sets, toml_value

from afsmc_jax.config import DEFAULTS, ConfigError, load_config
from afsmc_jax.config.schema import KEYS, paper_toml
from afsmc_jax.core.controllers import KINDS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_paper_toml_is_generated_from_the_schema():
    with open(os.path.join(ROOT, "configs", "paper.toml")) as fh:
        assert fh.read() == paper_toml(), "regenerate it: afsmc config > configs/paper.toml"


def test_paper_toml_loads_to_the_defaults():
    assert load_config(os.path.join(ROOT, "configs", "paper.toml")) == load_config(None) == DEFAULTS


def test_every_option_key_is_in_the_realism_docs():
    with open(os.path.join(ROOT, "docs", "realism.md")) as fh:
        doc = fh.read()
    missing = [k.name for k in KEYS if not k.paper and f"`{k.name}`" not in doc]
    assert not missing, f"keys beyond the paper not documented in docs/realism.md: {missing}"


@pytest.mark.parametrize("key", KEYS, ids=[k.name for k in KEYS])
def test_example_is_valid_and_not_the_default(key):
    assert key.example != key.default
    cfg = load_config(None, example_sets(key))
    assert cfg[key.section][key.key] != DEFAULTS[key.section][key.key]


@pytest.mark.parametrize("key", [k for k in KEYS if k.needs], ids=[k.name for k in KEYS if k.needs])
def test_a_value_its_switch_ignores_is_an_error_naming_the_key(key):
    with pytest.raises(ConfigError) as exc:
        load_config(None, [*_switch_off(key), f"{key.name}={toml_value(key.example)}"])
    assert exc.value.key == key.name and key.needs[0] in str(exc.value)


def _switch_off(key) -> list[str]:
    """--set strings that turn the switch of ``key`` off: none where the defaults have it off; a controller kind that
    does not read it for a gain the default kind reads."""
    if not key.needs[1](DEFAULTS):
        return []
    for kind in KINDS:
        if not key.needs[1]({**DEFAULTS, "controller": {**DEFAULTS["controller"], "kind": kind}}):
            return [f'controller.kind="{kind}"']
    raise AssertionError(f"no kind turns the switch of {key.name} off")
