"""Validation of a complete run config: each key's type, shape and range, and the rules between keys; every
error is a :class:`~afsmc_jax.config.checks.ConfigError` naming its key. The per-key defaults, bounds and switches
come from :mod:`afsmc_jax.config.schema`."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import jax.numpy as jnp
import numpy as np

from afsmc_jax.config import schema
from afsmc_jax.config.checks import (
    ConfigError,
    describe,
    did_you_mean,
    enum,
    integer,
    is_number,
    number,
    numbers,
    positive,
    scalar_or_vector,
)
from afsmc_jax.config.schema import DEFAULTS, check_known
from afsmc_jax.core import backends, integrators, model, nmode
from afsmc_jax.core.actuators import ACTUATORS
from afsmc_jax.core.controllers import (
    ACTUATED,
    ADAPTATION_MODS,
    KINDS,
    gain_fields,
    per_axis_fields,
    replace_gains,
    resolve,
)
from afsmc_jax.core.disturbance import DISTURBANCES
from afsmc_jax.core.params import GAIN_VECTORS, N_DOF, N_RULES, BoomParams, Estimate, Gains

# Relative tolerance of "control_period is a multiple of dt".
_MULTIPLE_RTOL = 1.0e-9
PLANT_FIELDS = tuple(f.name for f in dataclasses.fields(BoomParams))


def _matrix(key: str, v: list) -> list[list[float]]:
    """A 6x5 nested list of numbers (v is already a list of 6)."""
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, list) or len(row) != N_RULES:
            raise ConfigError(key, f"{key}[{i}] must be a list of {N_RULES} numbers, got {describe(row)}")
        rows.append([number(f"{key}[{i}][{j}]", x) for j, x in enumerate(row)])
    return rows


def _centers(key: str, v: Any, n_dof: int = N_DOF) -> list[float] | list[list[float]]:
    shape_msg = f"{key} must be a list of {N_RULES} increasing numbers (NB..PB) or {n_dof} such lists"
    if not isinstance(v, list) or len(v) not in (N_RULES, n_dof):
        raise ConfigError(key, f"{shape_msg}, got {describe(v)}")
    if len(v) == n_dof and all(isinstance(r, list) for r in v):
        return _matrix(key, v)
    if len(v) != N_RULES:
        raise ConfigError(key, f"{shape_msg}, got {describe(v)}")
    return [number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def _widths(key: str, v: Any, n_dof: int = N_DOF) -> float | list[float] | list[list[float]]:
    shape_msg = (
        f"{key} must be a number, a list of {n_dof} (one per axis), a list of {N_RULES} (one per set) "
        f"or {n_dof} lists of {N_RULES}"
    )
    if is_number(v):
        return number(key, v)
    if not isinstance(v, list) or len(v) not in (N_RULES, n_dof):
        raise ConfigError(key, f"{shape_msg}, got {describe(v)}")
    if len(v) == n_dof and all(isinstance(r, list) for r in v):
        return _matrix(key, v)
    return [number(f"{key}[{i}]", x) for i, x in enumerate(v)]


def as_config_error(section: str, exc: ValueError) -> ConfigError:
    """A ValueError of the params validators (their messages start with 'section.field') as a ConfigError."""
    msg = str(exc)
    key = msg.split(" ", 1)[0] if msg.startswith(section + ".") else section
    return ConfigError(key, msg)


class Validated(dict):
    """A validated config: a plain dict of sections (JSON-serialisable, equal to the same dict), which also keeps the
    typed parameters built while validating it (``typed``: plant, gains, estimate), so that
    :func:`~afsmc_jax.config.build.build_run` does not validate or build them again -- unless the dict was changed
    since (then it is validated afresh)."""

    def __init__(self, sections: dict, typed: dict):
        super().__init__(sections)
        self.typed = typed
        self.stamp = json.dumps(sections, sort_keys=True)

    def unchanged(self) -> bool:
        return json.dumps(self, sort_keys=True) == self.stamp


def validate(cfg: dict) -> Validated:
    """Check a complete config (all sections and keys) and return a normalised deep copy.

    Numbers become floats (``sim.save_every`` stays an int), so the result is JSON-serialisable and
    ``validate(validate(cfg)) == validate(cfg)``.
    """
    if not isinstance(cfg, dict):
        raise ConfigError("config", f"config must be a dict of sections, got {type(cfg).__name__}")
    for section, table in cfg.items():
        check_known(section)
        if not isinstance(table, dict):
            raise ConfigError(section, f"{section} must be a table of keys, got {type(table).__name__}")
        for key in table:
            check_known(section, key)
    for section, table in DEFAULTS.items():
        for key in table:
            if key not in cfg.get(section, {}):
                raise ConfigError(f"{section}.{key}", f"{section}.{key} is missing")

    out: dict[str, dict[str, Any]] = {s: {} for s in DEFAULTS}

    # [plant]
    p, po = cfg["plant"], out["plant"]
    po["model"] = enum("plant.model", p["model"], model.VARIANTS)
    po["modes"] = integer("plant.modes", p["modes"], 1)
    n_p = po["modes"]
    if n_p > nmode.MAX_MODES:
        raise ConfigError("plant.modes", f"plant.modes must be in 1..{nmode.MAX_MODES}, got {n_p}")
    if po["model"] == "paper" and n_p != 2:
        raise ConfigError(
            "plant.model",
            f'plant.model = "paper" is the printed 2-mode model; with plant.modes = {n_p} use "consistent" or "full"',
        )
    N_p = 2 + 2 * n_p
    # types and shapes here; the ranges are the typed constructor's rule (BoomParams.create), checked once, there
    for name in PLANT_FIELDS:
        if name == "zeta" and isinstance(p[name], list):
            po[name] = numbers("plant.zeta", p[name], 2 * n_p)
        else:
            po[name] = number(f"plant.{name}", p[name])
    try:
        plant = BoomParams.create(
            **{k: (np.asarray(po[k]) if isinstance(po[k], list) else po[k]) for k in PLANT_FIELDS}
        )
    except ValueError as exc:
        raise as_config_error("plant", exc) from None

    po["payload_step"] = number("plant.payload_step", p["payload_step"])
    if po["m"] + po["payload_step"] <= 0:
        raise ConfigError(
            "plant.payload_step",
            f"plant.payload_step must leave a positive tip mass m + payload_step, got {po['payload_step']!r}",
        )
    po["payload_time"] = positive("plant.payload_time", p["payload_time"], allow_zero=True)

    # [controller]
    c, co = cfg["controller"], out["controller"]
    co["kind"] = _kind(c["kind"])
    co["model"] = enum("controller.model", c["model"], model.VARIANTS)
    co["modes"] = integer("controller.modes", c["modes"], 1)
    n_c = co["modes"]
    if n_c > n_p:
        raise ConfigError(
            "controller.modes",
            f"controller.modes = {n_c} exceeds plant.modes = {n_p}: a controller models at most the plant's modes",
        )
    if co["model"] == "paper" and n_c != 2:
        raise ConfigError(
            "controller.model",
            f'controller.model = "paper" is the printed 2-mode model; with controller.modes = '
            f'{n_c} use "consistent" or "full"',
        )
    N_c = 2 + 2 * n_c
    co["estimate"] = numbers("controller.estimate", c["estimate"], 3)
    try:
        estimate = Estimate.create(*co["estimate"])
    except ValueError as exc:
        raise as_config_error("controller", exc) from None
    for name in GAIN_VECTORS:
        co[name] = scalar_or_vector(f"controller.{name}", c[name], N_c)
    co["centers"] = _centers("controller.centers", c["centers"], N_c)
    co["widths"] = _widths("controller.widths", c["widths"], N_c)
    try:
        gains = Gains.create(**{k: co[k] for k in (*GAIN_VECTORS, "centers", "widths")}, n_dof=N_c)
    except ValueError as exc:
        raise as_config_error("controller", exc) from None
    law = resolve(co["kind"])
    co["gains"] = c["gains"]
    if law.gains is not None:  # a user's controller with its own gains pytree: its defaults for N_c axes
        gains, co["gains"] = own_gains(law, c["gains"], N_c)

    co["actuated"] = enum("controller.actuated", c["actuated"], ACTUATED)
    co["qdot_feedback"] = positive("controller.qdot_feedback", c["qdot_feedback"], allow_zero=True)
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
        v = scalar_or_vector(f"controller.{name}", c[name], N_c)
        for j, x in enumerate(v if isinstance(v, list) else [v]):
            positive(f"controller.{name}" + (f"[{j}]" if isinstance(v, list) else ""), x, allow_zero=True)
        co[name] = v
    if "projection" in ad and min(co["theta_max"] if isinstance(co["theta_max"], list) else [co["theta_max"]]) <= 0:
        raise ConfigError(
            "controller.theta_max", "controller.theta_max must be > 0 with the projection in controller.adaptation"
        )

    # [sim]
    s, so = cfg["sim"], out["sim"]
    so["dt"] = positive("sim.dt", s["dt"])
    so["t_final"] = positive("sim.t_final", s["t_final"])
    if so["t_final"] < so["dt"]:
        raise ConfigError("sim.t_final", f"sim.t_final must be >= sim.dt = {so['dt']!r}, got {so['t_final']!r}")
    se = s["save_every"]
    if isinstance(se, bool) or not isinstance(se, int):
        raise ConfigError("sim.save_every", f"sim.save_every must be an integer >= 1, got {describe(se)}")
    if se < 1:
        raise ConfigError("sim.save_every", f"sim.save_every must be an integer >= 1, got {se!r}")
    so["save_every"] = int(se)
    so["method"] = enum("sim.method", s["method"], tuple(integrators.METHODS))
    so["kernel"] = enum("sim.kernel", s["kernel"], backends.KERNELS)
    if not isinstance(s["x64"], bool):
        raise ConfigError("sim.x64", f"sim.x64 must be true or false, got {describe(s['x64'])}")
    so["x64"] = s["x64"]
    cp = positive("sim.control_period", s["control_period"], allow_zero=True)
    if cp > 0:
        m = round(cp / so["dt"])
        if m < 1 or abs(cp - m * so["dt"]) > _MULTIPLE_RTOL * cp:
            raise ConfigError(
                "sim.control_period",
                f"sim.control_period must be 0 (continuous) or a multiple of sim.dt = {so['dt']!r}, "
                f"got {cp!r} = {cp / so['dt']:.9g} dt",
            )
    so["control_period"] = cp
    so["max_deflection"] = positive("sim.max_deflection", s["max_deflection"])
    so["max_rate"] = positive("sim.max_rate", s["max_rate"])
    so["transient"] = positive("sim.transient", s["transient"], allow_zero=True)
    so["residual_window"] = positive("sim.residual_window", s["residual_window"])
    so["reach_tol"] = positive("sim.reach_tol", s["reach_tol"])
    so["steady_start"] = positive("sim.steady_start", s["steady_start"], allow_zero=True)
    if so["steady_start"] > 0 and not (so["transient"] <= so["steady_start"] < so["t_final"]):
        raise ConfigError(
            "sim.steady_start",
            f"sim.steady_start must be 0 or in [sim.transient, sim.t_final) = [{so['transient']!r}, "
            f"{so['t_final']!r}), got {so['steady_start']!r}",
        )
    if so["transient"] >= so["t_final"]:
        raise ConfigError(
            "sim.transient", f"sim.transient must be < sim.t_final = {so['t_final']!r}, got {so['transient']!r}"
        )

    # [initial]
    i, io = cfg["initial"], out["initial"]
    io["z0"] = _state("initial.z0", i["z0"], n_p)
    io["zdot0"] = _state("initial.zdot0", i["zdot0"], n_p)
    if max(abs(q) for q in io["z0"][2:]) > so["max_deflection"]:
        raise ConfigError(
            "initial.z0", f"initial.z0 deflections z0[2:] exceed sim.max_deflection = {so['max_deflection']!r}"
        )
    if max(abs(v) for v in io["zdot0"]) > so["max_rate"]:
        raise ConfigError("initial.zdot0", f"initial.zdot0 exceeds sim.max_rate = {so['max_rate']!r}")

    # [actuator] [sensor] [disturbance]: options beyond the paper
    a, ao = cfg["actuator"], out["actuator"]
    ao["kind"] = enum("actuator.kind", a["kind"], ACTUATORS)
    for name in ("u_max", "tau", "rate_max"):
        ao[name] = _nonneg_vector(f"actuator.{name}", a[name], N_p)
    if ao["kind"] == "lag" and min(_as_list(ao["tau"])) < so["dt"]:
        raise ConfigError(
            "actuator.tau",
            f"actuator.tau must be >= sim.dt = {so['dt']!r} for the lag actuator (explicit step), got {ao['tau']!r}",
        )
    se_, seo = cfg["sensor"], out["sensor"]
    seo["noise_z"] = _nonneg_vector("sensor.noise_z", se_["noise_z"], N_p)
    seo["noise_zdot"] = _nonneg_vector("sensor.noise_zdot", se_["noise_zdot"], N_p)
    for name in ("seed", "delay"):
        v = se_[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name == "seed" and v >= 2**31):
            raise ConfigError(f"sensor.{name}", f"sensor.{name} must be an integer >= 0, got {describe(v)}")
        seo[name] = int(v)
    if seo["delay"] > 0 and so["control_period"] == 0:
        raise ConfigError(
            "sensor.delay",
            "sensor.delay (in controller samples) needs a sampled controller: set sim.control_period > 0",
        )
    d, do = cfg["disturbance"], out["disturbance"]
    do["kind"] = enum("disturbance.kind", d["kind"], DISTURBANCES)
    do["force"] = numbers("disturbance.force", d["force"], 2)
    do["t_on"] = positive("disturbance.t_on", d["t_on"], allow_zero=True)
    do["wind_std"] = [
        positive(f"disturbance.wind_std[{j}]", x, allow_zero=True)
        for j, x in enumerate(numbers("disturbance.wind_std", d["wind_std"], 2))
    ]
    do["wind_cutoff"] = positive("disturbance.wind_cutoff", d["wind_cutoff"])
    # a value that its static switch would ignore is an error, not a silent no-op (rule in the schema)
    for key, need in schema.unused_values(out):
        raise ConfigError(key.name, f"{key.name} = {out[key.section][key.key]!r} needs {need} (else it has no effect)")
    return Validated(out, {"plant": plant, "gains": gains, "estimate": estimate})


def own_gains(law, table, n: int):
    """(gains pytree, normalised table) of a controller with its own gains: ``law.gains(n)`` with the fields
    controller.gains sets replaced (a number for every axis, or one per axis); unknown fields and fields that are not
    one value per axis are refused, naming the key."""
    if not isinstance(table, dict):
        raise ConfigError("controller.gains", f"controller.gains must be a table {{field = value}}, got {table!r}")
    gains = law.gains(n)
    fields, settable = gain_fields(gains), per_axis_fields(gains, n)
    norm, new = {}, {}
    for name, v in table.items():
        key = f"controller.gains.{name}"
        if name not in fields:
            tip = did_you_mean(name, fields, "controller.gains.")
            raise ConfigError(key, f"{key}: {law.name!r} has no gain {name!r}; its gains: {', '.join(fields)}{tip}")
        if name not in settable:
            shape = np.shape(getattr(gains, name))
            raise ConfigError(key, f"{key}: {name} has shape {shape}; only one value per axis ({n},) is set here")
        norm[name] = scalar_or_vector(key, v, n)
        new[name] = jnp.broadcast_to(jnp.asarray(norm[name], np.asarray(getattr(gains, name)).dtype), (n,))
    return (replace_gains(gains, **new) if new else gains), norm


def _kind(kind) -> str:
    """controller.kind: a built-in's name, or "package.module:factory" (imported here, so that a wrong path or a
    factory that gives no Controller is refused before any compute)."""
    if isinstance(kind, str) and ":" in kind:
        try:
            resolve(kind)
        except ValueError as exc:
            raise ConfigError("controller.kind", str(exc)) from None
        return kind
    return enum("controller.kind", kind, KINDS)


def _as_list(v) -> list:
    return v if isinstance(v, list) else [v]


def _state(key: str, v: Any, n: int) -> list[float]:
    """A list of 2 + 2n numbers (the angles, then beam 1's and beam 2's modes). A list for another number of modes
    is taken when every deflection in it is zero (the paper's start from rest): its angles, every mode at 0."""
    if isinstance(v, list) and len(v) >= 4 and len(v) % 2 == 0 and len(v) != 2 + 2 * n:
        vals = numbers(key, v, len(v))
        if all(x == 0 for x in vals[2:]):
            return vals[:2] + [0.0] * (2 * n)
        raise ConfigError(
            key,
            f"{key} has {len(v)} entries with non-zero deflections, but plant.modes = {n} needs {2 + 2 * n} "
            "(theta1, theta2, beam 1's modes, beam 2's modes)",
        )
    return numbers(key, v, 2 + 2 * n)


def _nonneg_vector(key: str, v: Any, n: int = N_DOF) -> float | list[float]:
    """A number or a list of n numbers (one per axis), each >= 0."""
    out = scalar_or_vector(key, v, n)
    for j, x in enumerate(_as_list(out)):
        positive(key + (f"[{j}]" if isinstance(out, list) else ""), x, allow_zero=True)
    return out
