"""The value checks every config reader shares (run config, sweeps, tuning): each error is a :class:`ConfigError`
whose message starts with the dotted key it is about, and an unknown name gets one close-match hint."""

from __future__ import annotations

import difflib
import math
from typing import Any, Iterable

from afsmc_jax.core.params import N_DOF


class ConfigError(ValueError):
    """A configuration problem; the message starts with the dotted key (``key`` holds it, without any
    ``[i]`` element index the message may add, e.g. key 'controller.lam' for 'controller.lam[2] must be ...')."""

    def __init__(self, key: str, message: str):
        self.key = key.split("[", 1)[0]
        text = message if message.startswith(key) else f"{key}: {message}"
        super().__init__(text)


def did_you_mean(name: str, allowed: Iterable[str], prefix: str = "") -> str:
    """`` (did you mean 'prefix.x'?)`` for the closest allowed name, or ``""``."""
    hint = difflib.get_close_matches(str(name), [str(a) for a in allowed], n=1)
    return f" (did you mean '{prefix}{hint[0]}'?)" if hint else ""


def check_keys(prefix: str, table: Any, allowed: Iterable[str]) -> None:
    """``table`` is a dict whose keys are all in ``allowed`` (else: the unknown key, the allowed ones, a hint)."""
    allowed = list(allowed)
    if not isinstance(table, dict):
        raise ConfigError(prefix, f"{prefix} must be a table, got {table!r}")
    for k in table:
        if k not in allowed:
            tip = did_you_mean(k, allowed, f"{prefix}.")
            raise ConfigError(f"{prefix}.{k}", f"unknown config key '{prefix}.{k}'; allowed: {', '.join(allowed)}{tip}")


def describe(v: Any) -> str:
    if isinstance(v, list):
        return f"a list of {len(v)}"
    return f"{v!r} ({type(v).__name__})"


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(
    key: str, v: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False
) -> float:
    """A finite number, optionally within [lo, hi] (open ends with lo_open / hi_open)."""
    if not is_number(v):
        raise ConfigError(key, f"{key} must be a number, got {describe(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(key, f"{key} must be finite, got {v!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ConfigError(key, f"{key} must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ConfigError(key, f"{key} must be {'<' if hi_open else '<='} {hi:g}, got {v!r}")
    return x


def positive(key: str, v: Any, *, allow_zero: bool = False) -> float:
    x = number(key, v)
    if allow_zero and x < 0:
        raise ConfigError(key, f"{key} must be >= 0, got {v!r}")
    if not allow_zero and x <= 0:
        raise ConfigError(key, f"{key} must be > 0, got {v!r}")
    return x


def numbers(key: str, v: Any, n: int) -> list[float]:
    """A list of exactly n finite numbers."""
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(key, f"{key} must be a list of {n} numbers, got {describe(v)}")
    return [number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def scalar_or_vector(key: str, v: Any, n: int = N_DOF) -> float | list[float]:
    if isinstance(v, list):
        if len(v) != n:
            raise ConfigError(key, f"{key} must be a number or a list of {n} numbers (one per axis), got {describe(v)}")
        return [number(f"{key}[{i}]", x) for i, x in enumerate(v)]
    if not is_number(v):
        raise ConfigError(key, f"{key} must be a number or a list of {n} numbers, got {describe(v)}")
    return number(key, v)


def enum(key: str, v: Any, choices) -> str:
    if not isinstance(v, str) or v not in choices:
        tip = did_you_mean(v, choices) if isinstance(v, str) else ""
        raise ConfigError(key, f"{key} must be one of {', '.join(map(repr, choices))}, got {describe(v)}{tip}")
    return v


def integer(key: str, v: Any, lo: int) -> int:
    """An integer (not a bool) >= lo."""
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(key, f"{key} must be an integer >= {lo}, got {describe(v)}")
    return int(v)
