"""The sample targets of a sweep: which scalars a ``[sample."<target>"]`` table can name, where each one goes and
its physical range (checked by :mod:`afsmc_jax.studies.sampling.spec`, applied by
:mod:`afsmc_jax.studies.sampling.scenario`). Targets::

    plant.<m1|m2|m|l1|l2|g|EI1|EI2|zeta>   feed = "plant" (default: the controller keeps the nominal model),
                                           "model" (only the controller's model) or "both"
    estimate.<a_D|a_C|a_B>                  model-error factors D_hat = a_D D, C_hat = a_C C, B_hat = a_B B
    gains.<lam|A|K|phi|gamma|widths>        shared by the six axes; gains.lam[i] for axis i (i = 0..5), which
                                           wins over the shared one; gains.widths[i] sets all five sets of axis i;
                                           a controller with its own gains pytree: its per-axis fields (gains.Ki)
    initial.<z0|zdot0>[i]                   one coordinate of the initial state
    plant.zeta[j]                           the damping ratio of mode j = 0..3 only (plant.zeta: all four)

Options beyond the paper (docs/realism.md), scalar or per axis ([i]; without an index: every axis)::

    actuator.<u_max|tau|rate_max>           u_max > 0 switches saturation on; tau, rate_max need actuator.kind = "lag"
    sensor.<noise_z|noise_zdot>             noise std >= 0; switches the sensor noise on
    disturbance.<force|wind_std>[j], disturbance.<t_on|wind_cutoff>     need the matching disturbance.kind
    controller.<sigma|theta_max|deadzone>   need the modification in controller.adaptation
    controller.qdot_feedback                needs controller.actuated = "joints"
    plant.<payload_step|payload_time>       a payload_step switches the payload step on
"""

from __future__ import annotations

import dataclasses
import re

from afsmc_jax.config import schema
from afsmc_jax.config.checks import ConfigError, did_you_mean
from afsmc_jax.core.controllers import per_axis_fields, resolve
from afsmc_jax.core.params import GAIN_VECTORS, N_DOF, BoomParams

# Physical range of each target: (lower bound, lower bound allowed?) -- upper bounds are +inf except z0/zdot0.
PLANT_FIELDS = tuple(f.name for f in dataclasses.fields(BoomParams))
ESTIMATE_FIELDS = ("a_D", "a_C", "a_B")
LOWER_BOUNDS = {
    **{f"plant.{k}": schema.BY_NAME[f"plant.{k}"].lower for k in PLANT_FIELDS},
    "estimate.a_D": (0.0, False),
    "estimate.a_C": (0.0, True),
    "estimate.a_B": (0.0, True),
    **{f"gains.{k}": schema.BY_NAME[f"controller.{k}"].lower for k in (*GAIN_VECTORS, "widths")},
}
# Options beyond the paper: target -> (path of the leaf in realism.Realism, entries (0: scalar), lower bound or None),
# from the documented keys (config/schema.py). plant.payload_step is checked against the tip mass: m + step > 0.
REALISM_TARGETS = {k.name: (k.leaf, k.size, k.lower) for k in schema.KEYS if k.leaf is not None}
LOWER_BOUNDS.update({k: v[2] for k, v in REALISM_TARGETS.items() if v[2] is not None})
_TARGET_RE = re.compile(
    r"^(plant|estimate|gains|initial|actuator|sensor|disturbance|controller)\.([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$"
)


def axes(section: str, base: dict | None) -> int:
    """The number of axes of a per-axis target of ``section`` in the nominal config ``base`` (config.validate's
    output; None: the paper's 6): the controller's (gains, controller.*) are 2 + 2 controller.modes, the plant's
    (initial.*, actuator.*, sensor.*) 2 + 2 plant.modes (as config/validate.py checks the lists)."""
    if base is None:
        return N_DOF
    which = "controller" if section in ("gains", "controller") else "plant"
    return 2 + 2 * int(base[which]["modes"])


def gain_targets(base: dict | None) -> tuple[str, ...]:
    """The gains a sample may set: the built-in Gains' vectors and widths, or, for a controller.kind with its own
    gains pytree (Controller.gains), its fields of one value per axis."""
    if base is None:
        return (*GAIN_VECTORS, "widths")
    law = resolve(base["controller"]["kind"])
    if law.gains is None:
        return (*GAIN_VECTORS, "widths")
    n = axes("gains", base)
    return per_axis_fields(law.gains(n), n)


def parse_target(key: str, name: str, base: dict | None = None) -> tuple[str, str, int | None]:
    """Check a target name against the nominal config ``base`` (its numbers of modes and its controller; None: the
    paper's 2 and the built-in gains); returns (section, field, index)."""
    m = _TARGET_RE.match(name)
    gains = gain_targets(base)
    known = (
        [f"plant.{k}" for k in PLANT_FIELDS]
        + [f"estimate.{k}" for k in ESTIMATE_FIELDS]
        + [f"gains.{k}" for k in gains]
        + ["initial.z0[i]", "initial.zdot0[i]"]
        + list(REALISM_TARGETS)
    )

    def unknown():
        tip = did_you_mean(name if not m else f"{m.group(1)}.{m.group(2)}", known)
        return ConfigError(key, f"{key}: unknown sample target {name!r}; allowed: {', '.join(known)}{tip}")

    if not m:
        raise unknown()
    section, field, idx = m.group(1), m.group(2), m.group(3)
    index = None if idx is None else int(idx)
    fields = {
        "plant": PLANT_FIELDS,
        "estimate": ESTIMATE_FIELDS,
        "gains": gains,
        "initial": ("z0", "zdot0"),
    }
    base_name = f"{section}.{field}"
    if base_name in REALISM_TARGETS:
        size = REALISM_TARGETS[base_name][1]
        size = axes(section, base) if size == N_DOF else size
        if index is not None and size == 0:
            raise ConfigError(key, f"{key}: {base_name} is a scalar and takes no [index]")
        if index is not None and index >= size:
            raise ConfigError(key, f"{key}: {base_name} index must be 0..{size - 1}, got {index}")
        return section, field, index
    if field not in fields.get(section, ()):
        raise unknown()
    if section == "plant" and field == "zeta" and index is not None:
        n_modes = axes("plant", base) - 2
        if index >= n_modes:
            raise ConfigError(
                key, f"{key}: plant.zeta[j] is one of the {n_modes} modes, j = 0..{n_modes - 1}, got {index}"
            )
        return section, field, index
    if section in ("plant", "estimate") and index is not None:
        raise ConfigError(key, f"{key}: {section}.{field} is a scalar and takes no [index]")
    n_axes = axes(section, base)
    if section == "gains" and index is not None and index >= n_axes:
        raise ConfigError(key, f"{key}: axis index must be 0..{n_axes - 1}, got {index}")
    if section == "initial":
        if index is None or index >= n_axes:
            raise ConfigError(key, f"{key}: initial.{field} needs a coordinate index [0..{n_axes - 1}]")
    return section, field, index


def is_realism(p) -> bool:
    return f"{p.section}.{p.field}" in REALISM_TARGETS
