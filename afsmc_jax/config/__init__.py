"""Run configuration, read in the order data flows:

* :mod:`~afsmc_jax.config.schema` -- every documented key (defaults, units, bounds, the switch it needs);
* :mod:`~afsmc_jax.config.checks` -- the value checks and :class:`ConfigError` (names the key) all readers share;
* :mod:`~afsmc_jax.config.files` -- TOML files + ``--set key=value`` -> :func:`load_config`;
* :mod:`~afsmc_jax.config.validate` -- each key and the rules between keys;
* :mod:`~afsmc_jax.config.build` -- :func:`build_run`: the validated dict -> (SimSetup, Scenario).
"""

from afsmc_jax.config.build import build_run
from afsmc_jax.config.checks import ConfigError
from afsmc_jax.config.files import apply_sets, defaults, load_config, merge_tomls, parse_set, read_toml
from afsmc_jax.config.schema import DEFAULTS
from afsmc_jax.config.validate import validate

__all__ = [
    "DEFAULTS",
    "ConfigError",
    "apply_sets",
    "build_run",
    "defaults",
    "load_config",
    "merge_tomls",
    "parse_set",
    "read_toml",
    "validate",
]
