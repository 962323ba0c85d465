"""Run configuration: TOML file + ``--set key=value`` overrides -> validated dict -> (SimSetup, Scenario).

The configuration is a nested dict with four sections (see ``configs/paper.toml`` for a commented copy of
:data:`DEFAULTS`, the scenario of the seed paper, Section IV)::

    [plant]       physical parameters of the arm and the plant model variant
    [controller]  controller kind, its model variant, model-error factors and gains
    [sim]         integrator, step, duration, what to save, divergence bounds
    [initial]     initial state z0, zdot0
    [actuator] [sensor] [disturbance]   options beyond the paper (docs/realism.md), all off by default;
                  the paper-extending keys of [plant] and [controller] are documented there too

:func:`load_config` merges a file and overrides over :data:`DEFAULTS` and validates everything before
returning. Every problem raises :class:`ConfigError` whose message starts with the dotted key it is about
(``controller.lam must be ...``). The returned dict is complete (every key present) and JSON-serialisable,
so it can be stored next to the results it produced and loaded again.

:func:`build_run` turns a resolved config into the static :class:`~afsmc_jax.core.simulate.SimSetup` and the
array :class:`~afsmc_jax.core.simulate.Scenario` of :func:`~afsmc_jax.core.simulate.simulate`.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from typing import Any

import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import integrators, model, params
from afsmc_jax.core.actuators import ACTUATORS, ActuatorParams
from afsmc_jax.core.controllers import ACTUATED, ADAPTATION_MODS, KINDS, ControllerOptions, ControllerSpec
from afsmc_jax.core.disturbance import DISTURBANCES, DisturbanceParams
from afsmc_jax.core.params import N_DOF, N_RULES, BoomParams, Estimate, Gains
from afsmc_jax.core.sensors import SensorParams

DEFAULTS: dict[str, dict[str, Any]] = {
    "plant": {
        "model": "consistent",
        "m1": 650.0,
        "m2": 550.0,
        "m": 150.0,
        "l1": 7.5,
        "l2": 8.5,
        "g": 9.8,
        "EI1": 6.0e8,
        "EI2": 5.0e8,
        "zeta": 0.0,
        "rayleigh_alpha": 0.0,
        "rayleigh_beta": 0.0,
        "payload_step": 0.0,
        "payload_time": 5.0,
    },
    "controller": {
        "kind": "afsmc",
        "model": "consistent",
        "estimate": [0.9, 0.8, 0.7],
        "lam": 100.0,
        "A": 5.0e4,
        "K": params.DEFAULT_K,
        "phi": params.DEFAULT_PHI,
        "gamma": 1.0,
        "centers": list(params.PAPER_CENTERS),
        "widths": params.PAPER_WIDTH,
        "actuated": "all",
        "qdot_feedback": 0.0,
        "adaptation": [],
        "sigma": 0.0,
        "theta_max": 0.0,
        "deadzone": 0.0,
    },
    "sim": {
        "dt": 1.0e-3,
        "t_final": 10.0,
        "save_every": 10,
        "method": "rk4",
        "x64": True,
        "control_period": 0.0,
        "max_deflection": 1.0,
        "max_rate": 1.0e3,
        "transient": 0.0,
    },
    "initial": {
        "z0": [2 * math.pi / 3, 0.52, 0.0, 0.0, 0.0, 0.0],
        "zdot0": [0.0] * N_DOF,
    },
    # options beyond the paper (docs/realism.md); every default is the paper's idealisation
    "actuator": {
        "kind": "ideal",
        "u_max": 0.0,
        "tau": 0.0,
        "rate_max": 0.0,
    },
    "sensor": {
        "noise_z": 0.0,
        "noise_zdot": 0.0,
        "seed": 0,
        "delay": 0,
    },
    "disturbance": {
        "kind": "none",
        "force": [0.0, 0.0],
        "t_on": 0.0,
        "wind_std": [0.0, 0.0],
        "wind_cutoff": 1.0,
    },
}

# Relative tolerance of "control_period is a multiple of dt".
_MULTIPLE_RTOL = 1.0e-9
_PLANT_FIELDS = ("m1", "m2", "m", "l1", "l2", "g", "EI1", "EI2", "zeta", "rayleigh_alpha", "rayleigh_beta")
_GAIN_VECTORS = ("lam", "A", "K", "phi", "gamma")


class ConfigError(ValueError):
    """A configuration problem; the message starts with the dotted key (``key`` holds it, without any
    ``[i]`` element index the message may add, e.g. key 'controller.lam' for 'controller.lam[2] must be ...')."""

    def __init__(self, key: str, message: str):
        self.key = key.split("[", 1)[0]
        text = message if message.startswith(key) else f"{key}: {message}"
        super().__init__(text)


# --------------------------------------------------------------------------------------------------
# loading and merging


def defaults() -> dict:
    """A fresh deep copy of :data:`DEFAULTS`."""
    return copy.deepcopy(DEFAULTS)


def _allowed(section: str) -> str:
    return ", ".join(DEFAULTS[section])


def _check_known(section: str, key: str | None = None) -> None:
    if section not in DEFAULTS:
        hint = difflib.get_close_matches(section, list(DEFAULTS), n=1)
        tip = f" (did you mean '{hint[0]}'?)" if hint else ""
        raise ConfigError(section, f"unknown config section '{section}'; allowed: {', '.join(DEFAULTS)}{tip}")
    if key is not None and key not in DEFAULTS[section]:
        dotted = f"{section}.{key}"
        hint = difflib.get_close_matches(key, list(DEFAULTS[section]), n=1)
        tip = f" (did you mean '{section}.{hint[0]}'?)" if hint else ""
        raise ConfigError(dotted, f"unknown config key '{dotted}'; allowed: {_allowed(section)}{tip}")


def _overlay(base: dict, update: dict, origin: str) -> None:
    """Check the keys of a nested ``update`` and write its values into ``base`` (in place)."""
    if not isinstance(update, dict):
        raise ConfigError(origin, f"{origin} must be a table of sections, got {type(update).__name__}")
    for section, table in update.items():
        _check_known(section)
        if not isinstance(table, dict):
            raise ConfigError(section, f"{section} must be a table ([{section}]) of keys, got {type(table).__name__}")
        for key, value in table.items():
            _check_known(section, key)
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
            _check_known(parts[0])  # an unknown section is the more useful message
        raise ConfigError(dotted or "--set", f"--set key must be section.key (e.g. controller.lam), got {dotted!r}")
    section, key = parts
    _check_known(section, key)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare string, e.g. plant.model=full
    return section, key, value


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
        _overlay(cfg, merge_tomls(path), "--config")
    for item in sets or []:
        section, key, value = parse_set(item)
        cfg[section][key] = value
    return validate(cfg)


# --------------------------------------------------------------------------------------------------
# validation


def _describe(v: Any) -> str:
    if isinstance(v, list):
        return f"a list of {len(v)}"
    return f"{v!r} ({type(v).__name__})"


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(key: str, v: Any) -> float:
    if not _is_number(v):
        raise ConfigError(key, f"{key} must be a number, got {_describe(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(key, f"{key} must be finite, got {v!r}")
    return x


def _positive(key: str, v: Any, *, allow_zero: bool = False) -> float:
    x = _number(key, v)
    if allow_zero and x < 0:
        raise ConfigError(key, f"{key} must be >= 0, got {v!r}")
    if not allow_zero and x <= 0:
        raise ConfigError(key, f"{key} must be > 0, got {v!r}")
    return x


def _numbers(key: str, v: Any, n: int) -> list[float]:
    """A list of exactly n finite numbers."""
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(key, f"{key} must be a list of {n} numbers, got {_describe(v)}")
    return [_number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def _scalar_or_vector(key: str, v: Any, n: int = N_DOF) -> float | list[float]:
    if isinstance(v, list):
        if len(v) != n:
            raise ConfigError(
                key, f"{key} must be a number or a list of {n} numbers (one per axis), got {_describe(v)}"
            )
        return [_number(f"{key}[{i}]", x) for i, x in enumerate(v)]
    if not _is_number(v):
        raise ConfigError(key, f"{key} must be a number or a list of {n} numbers, got {_describe(v)}")
    return _number(key, v)


def _matrix(key: str, v: list) -> list[list[float]]:
    """A 6x5 nested list of numbers (v is already a list of 6)."""
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, list) or len(row) != N_RULES:
            raise ConfigError(key, f"{key}[{i}] must be a list of {N_RULES} numbers, got {_describe(row)}")
        rows.append([_number(f"{key}[{i}][{j}]", x) for j, x in enumerate(row)])
    return rows


def _centers(key: str, v: Any) -> list[float] | list[list[float]]:
    shape_msg = f"{key} must be a list of {N_RULES} increasing numbers (NB..PB) or {N_DOF} such lists"
    if not isinstance(v, list) or len(v) not in (N_RULES, N_DOF):
        raise ConfigError(key, f"{shape_msg}, got {_describe(v)}")
    if len(v) == N_DOF and all(isinstance(r, list) for r in v):
        return _matrix(key, v)
    if len(v) != N_RULES:
        raise ConfigError(key, f"{shape_msg}, got {_describe(v)}")
    return [_number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def _widths(key: str, v: Any) -> float | list[float] | list[list[float]]:
    shape_msg = (
        f"{key} must be a number, a list of {N_DOF} (one per axis), a list of {N_RULES} (one per set) "
        f"or {N_DOF} lists of {N_RULES}"
    )
    if _is_number(v):
        return _number(key, v)
    if not isinstance(v, list) or len(v) not in (N_RULES, N_DOF):
        raise ConfigError(key, f"{shape_msg}, got {_describe(v)}")
    if len(v) == N_DOF and all(isinstance(r, list) for r in v):
        return _matrix(key, v)
    return [_number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def _enum(key: str, v: Any, choices) -> str:
    if not isinstance(v, str) or v not in choices:
        raise ConfigError(key, f"{key} must be one of {', '.join(map(repr, choices))}, got {_describe(v)}")
    return v


def _reraise(section: str, exc: ValueError) -> ConfigError:
    """A ValueError of the params validators (their messages start with 'section.field') as a ConfigError."""
    msg = str(exc)
    key = msg.split(" ", 1)[0] if msg.startswith(section + ".") else section
    return ConfigError(key, msg)


def validate(cfg: dict) -> dict:
    """Check a complete config (all sections and keys) and return a normalised deep copy.

    Numbers become floats (``sim.save_every`` stays an int), so the result is JSON-serialisable and
    ``validate(validate(cfg)) == validate(cfg)``.
    """
    if not isinstance(cfg, dict):
        raise ConfigError("config", f"config must be a dict of sections, got {type(cfg).__name__}")
    for section, table in cfg.items():
        _check_known(section)
        if not isinstance(table, dict):
            raise ConfigError(section, f"{section} must be a table of keys, got {type(table).__name__}")
        for key in table:
            _check_known(section, key)
    for section, table in DEFAULTS.items():
        for key in table:
            if key not in cfg.get(section, {}):
                raise ConfigError(f"{section}.{key}", f"{section}.{key} is missing")

    out: dict[str, dict[str, Any]] = {s: {} for s in DEFAULTS}

    # [plant]
    p, po = cfg["plant"], out["plant"]
    po["model"] = _enum("plant.model", p["model"], model.VARIANTS)
    for name in _PLANT_FIELDS:
        if name == "zeta" and isinstance(p[name], list):
            po[name] = [
                _positive(f"plant.zeta[{j}]", x, allow_zero=True)
                for j, x in enumerate(_numbers("plant.zeta", p[name], 4))
            ]
        else:
            po[name] = _positive(f"plant.{name}", p[name], allow_zero=name in params.DAMPING_FIELDS)
    try:
        BoomParams.create(**{k: po[k] for k in _PLANT_FIELDS})
    except ValueError as exc:
        raise _reraise("plant", exc) from None

    po["payload_step"] = _number("plant.payload_step", p["payload_step"])
    if po["m"] + po["payload_step"] <= 0:
        raise ConfigError(
            "plant.payload_step",
            f"plant.payload_step must leave a positive tip mass m + payload_step, got {po['payload_step']!r}",
        )
    po["payload_time"] = _positive("plant.payload_time", p["payload_time"], allow_zero=True)

    # [controller]
    c, co = cfg["controller"], out["controller"]
    co["kind"] = _enum("controller.kind", c["kind"], KINDS)
    co["model"] = _enum("controller.model", c["model"], model.VARIANTS)
    co["estimate"] = _numbers("controller.estimate", c["estimate"], 3)
    try:
        Estimate.create(*co["estimate"])
    except ValueError as exc:
        raise _reraise("controller", exc) from None
    for name in _GAIN_VECTORS:
        co[name] = _scalar_or_vector(f"controller.{name}", c[name])
    co["centers"] = _centers("controller.centers", c["centers"])
    co["widths"] = _widths("controller.widths", c["widths"])
    try:
        Gains.create(**{k: co[k] for k in (*_GAIN_VECTORS, "centers", "widths")})
    except ValueError as exc:
        raise _reraise("controller", exc) from None

    co["actuated"] = _enum("controller.actuated", c["actuated"], ACTUATED)
    co["qdot_feedback"] = _positive("controller.qdot_feedback", c["qdot_feedback"], allow_zero=True)
    if co["qdot_feedback"] > 0 and co["actuated"] != "joints":
        raise ConfigError("controller.qdot_feedback", 'controller.qdot_feedback needs controller.actuated = "joints"')
    ad = c["adaptation"]
    if (
        not isinstance(ad, list)
        or any(not isinstance(x, str) or x not in ADAPTATION_MODS for x in ad)
        or len(set(ad)) != len(ad)
    ):
        raise ConfigError(
            "controller.adaptation",
            f"controller.adaptation must be a list of distinct names from {list(ADAPTATION_MODS)}, got {ad!r}",
        )
    co["adaptation"] = list(ad)
    for name in ("sigma", "theta_max", "deadzone"):
        v = _scalar_or_vector(f"controller.{name}", c[name])
        for j, x in enumerate(v if isinstance(v, list) else [v]):
            _positive(f"controller.{name}" + (f"[{j}]" if isinstance(v, list) else ""), x, allow_zero=True)
        co[name] = v
    if "projection" in ad and min(co["theta_max"] if isinstance(co["theta_max"], list) else [co["theta_max"]]) <= 0:
        raise ConfigError(
            "controller.theta_max", "controller.theta_max must be > 0 with the projection in controller.adaptation"
        )

    # [sim]
    s, so = cfg["sim"], out["sim"]
    so["dt"] = _positive("sim.dt", s["dt"])
    so["t_final"] = _positive("sim.t_final", s["t_final"])
    if so["t_final"] < so["dt"]:
        raise ConfigError("sim.t_final", f"sim.t_final must be >= sim.dt = {so['dt']!r}, got {so['t_final']!r}")
    se = s["save_every"]
    if isinstance(se, bool) or not isinstance(se, int):
        raise ConfigError("sim.save_every", f"sim.save_every must be an integer >= 1, got {_describe(se)}")
    if se < 1:
        raise ConfigError("sim.save_every", f"sim.save_every must be an integer >= 1, got {se!r}")
    so["save_every"] = int(se)
    so["method"] = _enum("sim.method", s["method"], tuple(integrators.METHODS))
    if not isinstance(s["x64"], bool):
        raise ConfigError("sim.x64", f"sim.x64 must be true or false, got {_describe(s['x64'])}")
    so["x64"] = s["x64"]
    cp = _positive("sim.control_period", s["control_period"], allow_zero=True)
    if cp > 0:
        m = round(cp / so["dt"])
        if m < 1 or abs(cp - m * so["dt"]) > _MULTIPLE_RTOL * cp:
            raise ConfigError(
                "sim.control_period",
                f"sim.control_period must be 0 (continuous) or a multiple of sim.dt = {so['dt']!r}, "
                f"got {cp!r} = {cp / so['dt']:.9g} dt",
            )
    so["control_period"] = cp
    so["max_deflection"] = _positive("sim.max_deflection", s["max_deflection"])
    so["max_rate"] = _positive("sim.max_rate", s["max_rate"])
    so["transient"] = _positive("sim.transient", s["transient"], allow_zero=True)
    if so["transient"] >= so["t_final"]:
        raise ConfigError(
            "sim.transient", f"sim.transient must be < sim.t_final = {so['t_final']!r}, got {so['transient']!r}"
        )

    # [initial]
    i, io = cfg["initial"], out["initial"]
    io["z0"] = _numbers("initial.z0", i["z0"], N_DOF)
    io["zdot0"] = _numbers("initial.zdot0", i["zdot0"], N_DOF)
    if max(abs(q) for q in io["z0"][2:]) > so["max_deflection"]:
        raise ConfigError(
            "initial.z0", f"initial.z0 deflections z0[2:] exceed sim.max_deflection = {so['max_deflection']!r}"
        )
    if max(abs(v) for v in io["zdot0"]) > so["max_rate"]:
        raise ConfigError("initial.zdot0", f"initial.zdot0 exceeds sim.max_rate = {so['max_rate']!r}")

    # [actuator] [sensor] [disturbance]: options beyond the paper
    a, ao = cfg["actuator"], out["actuator"]
    ao["kind"] = _enum("actuator.kind", a["kind"], ACTUATORS)
    for name in ("u_max", "tau", "rate_max"):
        ao[name] = _nonneg_vector(f"actuator.{name}", a[name])
    if ao["kind"] == "lag" and min(_as_list(ao["tau"])) < so["dt"]:
        raise ConfigError(
            "actuator.tau",
            f"actuator.tau must be >= sim.dt = {so['dt']!r} for the lag actuator (explicit step), got {ao['tau']!r}",
        )
    se_, seo = cfg["sensor"], out["sensor"]
    seo["noise_z"] = _nonneg_vector("sensor.noise_z", se_["noise_z"])
    seo["noise_zdot"] = _nonneg_vector("sensor.noise_zdot", se_["noise_zdot"])
    for name in ("seed", "delay"):
        v = se_[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name == "seed" and v >= 2**31):
            raise ConfigError(f"sensor.{name}", f"sensor.{name} must be an integer >= 0, got {_describe(v)}")
        seo[name] = int(v)
    if seo["delay"] > 0 and so["control_period"] == 0:
        raise ConfigError(
            "sensor.delay",
            "sensor.delay (in controller samples) needs a sampled controller: set sim.control_period > 0",
        )
    d, do = cfg["disturbance"], out["disturbance"]
    do["kind"] = _enum("disturbance.kind", d["kind"], DISTURBANCES)
    do["force"] = _numbers("disturbance.force", d["force"], 2)
    do["t_on"] = _positive("disturbance.t_on", d["t_on"], allow_zero=True)
    do["wind_std"] = [
        _positive(f"disturbance.wind_std[{j}]", x, allow_zero=True)
        for j, x in enumerate(_numbers("disturbance.wind_std", d["wind_std"], 2))
    ]
    do["wind_cutoff"] = _positive("disturbance.wind_cutoff", d["wind_cutoff"])
    return out


def _as_list(v) -> list:
    return v if isinstance(v, list) else [v]


def _nonneg_vector(key: str, v: Any) -> float | list[float]:
    """A number or a list of 6 numbers (one per axis), each >= 0."""
    out = _scalar_or_vector(key, v)
    for j, x in enumerate(_as_list(out)):
        _positive(key + (f"[{j}]" if isinstance(out, list) else ""), x, allow_zero=True)
    return out


# --------------------------------------------------------------------------------------------------
# config -> simulation inputs


def build_run(cfg: dict):
    """(SimSetup, Scenario) of a config (validated again here; partial dicts are merged over DEFAULTS).

    The controller's model parameters are the plant parameters (the nominal model); its model error is
    the estimate factors. Scenario leaves are float64 if ``sim.x64`` else float32.
    """
    from afsmc_jax.core.realism import Realism, RealismSpec, as_arrays
    from afsmc_jax.core.simulate import Scenario, SimSetup

    merged = defaults()
    _overlay(merged, cfg, "config")
    cfg = validate(merged)
    p, c, s, i = cfg["plant"], cfg["controller"], cfg["sim"], cfg["initial"]
    a, se, d = cfg["actuator"], cfg["sensor"], cfg["disturbance"]
    vec = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (N_DOF,)).copy()  # noqa: E731
    off_inf = lambda v: np.where(vec(v) > 0, vec(v), np.inf)  # 0 = no limit  # noqa: E731
    spec = RealismSpec(
        actuator=a["kind"],
        saturate=bool(np.any(vec(a["u_max"]) > 0)),
        noise=bool(np.any(vec(se["noise_z"]) > 0) or np.any(vec(se["noise_zdot"]) > 0)),
        delay=se["delay"],
        disturbance=d["kind"],
        payload=p["payload_step"] != 0,
    )
    realism = Realism(
        actuator=ActuatorParams(u_max=off_inf(a["u_max"]), tau=vec(a["tau"]), rate_max=off_inf(a["rate_max"])),
        sensor=SensorParams(noise_z=vec(se["noise_z"]), noise_zdot=vec(se["noise_zdot"]), seed=se["seed"], stream=0),
        disturbance=DisturbanceParams(
            force=np.asarray(d["force"]),
            t_on=d["t_on"],
            wind_std=np.asarray(d["wind_std"]),
            wind_cutoff=d["wind_cutoff"],
        ),
        control=ControllerOptions(
            sigma=vec(c["sigma"]),
            theta_max=off_inf(c["theta_max"]),
            deadzone=vec(c["deadzone"]),
            qdot_gain=c["qdot_feedback"],
        ),
        payload_step=p["payload_step"],
        payload_time=p["payload_time"],
    )
    try:
        setup = SimSetup(
            plant_model=p["model"],
            controller=ControllerSpec(
                kind=c["kind"], model=c["model"], actuated=c["actuated"], adaptation=tuple(c["adaptation"])
            ),
            realism=spec,
            method=s["method"],
            dt=s["dt"],
            n_steps=round(s["t_final"] / s["dt"]),
            save_every=s["save_every"],
            control_every=round(s["control_period"] / s["dt"]),
            max_deflection=s["max_deflection"],
            max_rate=s["max_rate"],
            transient=s["transient"],
        )
    except ValueError as exc:  # already checked above; kept so that any slip still names its key
        raise _reraise(str(exc).split(".", 1)[0], exc) from None
    plant = BoomParams.create(**{k: (np.asarray(p[k]) if isinstance(p[k], list) else p[k]) for k in _PLANT_FIELDS})
    gains = Gains.create(**{k: c[k] for k in (*_GAIN_VECTORS, "centers", "widths")})
    estimate = Estimate.create(*c["estimate"])
    dtype = jnp.float64 if s["x64"] else jnp.float32
    scenario = Scenario(
        plant=plant,
        model=plant,
        gains=gains,
        estimate=estimate,
        z0=np.asarray(i["z0"]),
        zdot0=np.asarray(i["zdot0"]),
    )
    scenario = params.as_dtype(scenario, dtype)
    # None when every option is off, so the Scenario of the paper's config is exactly what it always was
    return setup, scenario._replace(realism=None if _all_off(cfg) else as_arrays(realism, dtype))


def _all_off(cfg: dict) -> bool:
    return all(cfg[sec][k] == DEFAULTS[sec][k] for sec, keys in _REALISM_KEYS.items() for k in keys)


_REALISM_KEYS = {
    "plant": ("payload_step", "payload_time"),
    "controller": ("actuated", "qdot_feedback", "adaptation", "sigma", "theta_max", "deadzone"),
    "actuator": tuple(DEFAULTS["actuator"]),
    "sensor": tuple(DEFAULTS["sensor"]),
    "disturbance": tuple(DEFAULTS["disturbance"]),
}
