"""Run configuration: the documented keys (schema), loading a TOML file and ``--set`` overrides, validation, and
the typed (SimSetup, Scenario) a run is built from."""

from afsmc_jax.config.run import (
    DEFAULTS,
    ConfigError,
    build_run,
    defaults,
    load_config,
    merge_tomls,
    parse_set,
    read_toml,
    validate,
)

__all__ = [
    "DEFAULTS",
    "ConfigError",
    "build_run",
    "defaults",
    "load_config",
    "merge_tomls",
    "parse_set",
    "read_toml",
    "validate",
]
