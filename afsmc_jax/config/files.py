"""Reading a run config: TOML files merged in order, ``--set key=value`` overrides (the one parser every command
uses), the names checked against the schema with a close-match hint, then validated."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.config.schema import DEFAULTS, check_known
from afsmc_jax.config.validate import validate


def defaults() -> dict:
    """A fresh deep copy of :data:`DEFAULTS`."""
    return copy.deepcopy(DEFAULTS)


def overlay(base: dict, update: dict, origin: str) -> None:
    """Check the keys of a nested ``update`` and write its values into ``base`` (in place)."""
    if not isinstance(update, dict):
        raise ConfigError(origin, f"{origin} must be a table of sections, got {type(update).__name__}")
    for section, table in update.items():
        check_known(section)
        if not isinstance(table, dict):
            raise ConfigError(section, f"{section} must be a table ([{section}]) of keys, got {type(table).__name__}")
        for key, value in table.items():
            check_known(section, key)
            base[section][key] = value


def parse_set(item: str) -> tuple[str, str, Any]:
    """``"section.key=value"`` -> (section, key, value); value parsed as TOML, else kept as a bare string."""
    if "=" not in item:
        raise ConfigError("--set", f"--set expects key=value (e.g. controller.lam=100), got {item!r}")
    dotted, raw = item.split("=", 1)
    dotted, raw = dotted.strip(), raw.strip()
    parts = dotted.split(".")
    if len(parts) != 2 or not all(parts):
        if len(parts) == 1 and parts[0]:
            check_known(parts[0])  # an unknown section is the more useful message
        raise ConfigError(dotted or "--set", f"--set key must be section.key (e.g. controller.lam), got {dotted!r}")
    section, key = parts
    check_known(section, key)
    return section, key, parse_value(raw)


def parse_value(raw: str) -> Any:
    """A ``--set`` value: parsed as TOML (numbers, booleans, lists, quoted strings), else kept as a bare string
    (e.g. ``plant.model=full``)."""
    try:
        return tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return raw.strip()


def split_set(item: str) -> tuple[str, Any]:
    """``"a.b.c=value"`` -> ("a.b.c", parsed value); a ConfigError on ``--set`` without '='."""
    if "=" not in item:
        raise ConfigError("--set", f"--set expects key=value (e.g. controller.lam=100), got {item!r}")
    dotted, raw = item.split("=", 1)
    return dotted.strip(), parse_value(raw)


def _set_nested(d: dict, path: list[str], value) -> None:
    for k in path[:-1]:
        nxt = d.setdefault(k, {})
        if not isinstance(nxt, dict):
            raise ConfigError(".".join(path), f"--set {'.'.join(path)}: {k} is not a table")
        d = nxt
    d[path[-1]] = value


def apply_sets(data: dict, sets: list[str] | None, tables: tuple[str, ...] = ()) -> dict:
    """A copy of a config file's tables with every ``--set`` applied: ``section.key=v`` of the run config (the
    names checked here), and for each study table in ``tables`` (e.g. "sweep", "tune"): ``<table>.<key>[.<sub>]=v``
    -- except "sample", whose targets contain dots: ``sample.<target>.<key>=v``. The study reader checks its own
    keys. The one ``--set`` parser of every command."""
    data = copy.deepcopy(data)
    for item in sets or []:
        dotted, value = split_set(item)
        head = dotted.split(".", 1)[0]
        if head == "sample" and "sample" in tables:
            target, _, field = dotted[len("sample.") :].rpartition(".")
            if not target or not field:
                raise ConfigError(
                    dotted, f"--set {dotted}: expected sample.<target>.<key>=value, e.g. sample.plant.m.high=300"
                )
            _set_nested(data, ["sample", target, field], value)
        elif head in tables:
            parts = dotted.split(".")
            if len(parts) < 2 or not all(parts):
                raise ConfigError(dotted, f"--set {dotted}: expected {head}.<key>=value")
            _set_nested(data, parts, value)
        else:
            section, key, value = parse_set(item)
            if not isinstance(data.setdefault(section, {}), dict):
                raise ConfigError(section, f"{section} must be a table")
            data[section][key] = value
    return data


def read_toml(path: str) -> dict:
    """The tables of one TOML file; a missing or malformed file is a ConfigError on ``--config``."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("--config", f"--config: file not found: {path}") from None
    except OSError as exc:
        raise ConfigError("--config", f"--config: cannot read {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--config", f"--config: {path} is not valid TOML: {exc}") from None


def merge_tomls(paths: str | list[str] | None) -> dict:
    """Several config files read in order, each table merged key by key over the previous ones.

    So a fragment (e.g. the ``[controller]`` table that ``afsmc tune`` writes) can be given after a full
    config: ``--config configs/sweeps/paper_uncertainty.toml --config runs/tune/tuned.toml``.
    """
    if paths is None:
        return {}
    merged: dict = {}
    for path in [paths] if isinstance(paths, str) else list(paths):
        for section, table in read_toml(path).items():
            if isinstance(table, dict) and isinstance(merged.get(section), dict):
                merged[section] = {**merged[section], **table}
            else:
                merged[section] = table
    return merged


def load_config(path: str | list[str] | None = None, sets: list[str] | None = None) -> dict:
    """Resolved, validated config: DEFAULTS <- TOML file(s) at ``path`` (in order) <- each ``--set key=value``."""
    cfg = defaults()
    if path:
        overlay(cfg, merge_tomls(path), "--config")
    for item in sets or []:
        section, key, value = parse_set(item)
        cfg[section][key] = value
    return validate(cfg)
