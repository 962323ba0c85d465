"""configs/paper.toml lists every key of the one schema, each at its default, as written in the file itself (loading
fills in defaults, so tests/test_schema.py's load comparison cannot see a key missing from the file)."""

import os
import tomllib

from afsmc_jax.config.schema import KEYS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_paper_toml_holds_every_schema_key_at_its_default():
    with open(os.path.join(ROOT, "configs", "paper.toml"), "rb") as fh:
        data = tomllib.load(fh)
    in_file = {(sec, key) for sec, table in data.items() for key in table}
    in_schema = {(k.section, k.key) for k in KEYS}
    assert in_file == in_schema, (sorted(in_schema - in_file), sorted(in_file - in_schema))
    for k in KEYS:
        assert data[k.section][k.key] == k.default, k.name
    for section in ("actuator", "sensor", "disturbance"):  # the tables the issue found missing
        assert section in data
