"""Options beyond the paper, gathered for the simulator: one static spec and one pytree of arrays.

* :class:`RealismSpec` (static, a field of :class:`~afsmc_jax.core.simulate.SimSetup`): which actuator model, whether
  the sensors are noisy, the measurement delay in controller samples, which disturbance.
* :class:`Realism` (arrays, the optional last field of :class:`~afsmc_jax.core.simulate.Scenario`): the parameters of
  the actuators (actuators.py), sensors (sensors.py), platform disturbance (disturbance.py), the controller
  options (``controllers.ControllerOptions``: adaptive-law modifications, deflection-rate feedback) and a
  payload step. Every leaf can be sampled, batched (leading axis for ``simulate_batch``) and vmapped.

Scenario.realism = None (the default) runs the paper's code path unchanged; a :class:`Realism` with every
value neutral reproduces it bit for bit (tests/test_realism.py). The controller-side switches (``actuated``,
``adaptation``) are in :class:`~afsmc_jax.core.controllers.ControllerSpec`; the structural damping (per-mode zeta,
Rayleigh alpha, beta) is in :class:`~afsmc_jax.core.params.BoomParams`. See docs/realism.md.

Payload step: the tip mass is m + payload_step [kg] for t >= payload_time [s] (a parameter step of the plant
only; the controller keeps its model, and the load is picked up without impulse).
"""

from __future__ import annotations

import copy
import dataclasses
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.actuators import ACTUATORS, ActuatorParams
from afsmc_jax.core.controllers import ControllerOptions
from afsmc_jax.core.disturbance import DISTURBANCES, DisturbanceParams
from afsmc_jax.core.params import BoomParams, pytree_dataclass
from afsmc_jax.core.sensors import SensorParams


@dataclasses.dataclass(frozen=True)
class RealismSpec:
    """Static choices (each off by default = the paper): actuator in ACTUATORS; saturate: apply the torque
    limit u_max; noise: draw sensor noise (else none is generated); delay: measurement delay in controller
    samples (needs a sampled controller, SimSetup.control_every >= 1); disturbance in DISTURBANCES;
    payload: apply the payload step."""

    actuator: str = "ideal"
    saturate: bool = False
    noise: bool = False
    delay: int = 0
    disturbance: str = "none"
    payload: bool = False

    def __post_init__(self):
        if self.actuator not in ACTUATORS:
            raise ValueError(f"actuator.kind must be one of {ACTUATORS}, got {self.actuator!r}")
        if self.disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance.kind must be one of {DISTURBANCES}, got {self.disturbance!r}")
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(f"sensor.delay must be an integer >= 0 (controller samples), got {self.delay!r}")

    @property
    def neutral(self) -> bool:
        return self == RealismSpec()


@pytree_dataclass
class Realism:
    """Array parameters of every option beyond the paper (defaults: all neutral)."""

    actuator: Any = dataclasses.field(default_factory=ActuatorParams)
    sensor: Any = dataclasses.field(default_factory=SensorParams)
    disturbance: Any = dataclasses.field(default_factory=DisturbanceParams)
    control: Any = dataclasses.field(default_factory=ControllerOptions)
    payload_step: Any = 0.0
    payload_time: Any = 5.0


def as_arrays(r: Realism, dtype) -> Realism:
    """Cast the float leaves to ``dtype`` and the seeds to int32 (a sweep may sample them as floats)."""
    out = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), r)
    sensor = dataclasses.replace(
        out.sensor,
        seed=jnp.asarray(r.sensor.seed).astype(jnp.int32),
        stream=jnp.asarray(r.sensor.stream).astype(jnp.int32),
    )
    return dataclasses.replace(out, sensor=sensor)


def _sample_ndims() -> Realism:
    return jax.tree_util.tree_map(lambda x: np.ndim(x), Realism())


def broadcast_batch(r: Realism, B: int) -> Realism:
    """Give every leaf that has no batch axis yet (its ndim is that of one sample) a leading axis of B.

    Used by ``simulate_batch`` so a nominal Realism can sit beside batched plant and gain leaves (as a sweep
    builds them). A broadcast sensor stream becomes the sample's position in the batch, so samples get
    different noise; a sweep that wants noise independent of chunking sets stream = sample index itself.
    """
    nd = jax.tree_util.tree_leaves(_sample_ndims())
    leaves, treedef = jax.tree_util.tree_flatten(r)
    unbatched = [np.ndim(x) == n for x, n in zip(leaves, nd, strict=True)]
    out = [
        jnp.broadcast_to(jnp.asarray(x), (B, *np.shape(x))) if u else x for x, u in zip(leaves, unbatched, strict=True)
    ]
    r2 = jax.tree_util.tree_unflatten(treedef, out)
    if np.ndim(r.sensor.stream) == 0:
        r2 = dataclasses.replace(
            r2,
            sensor=dataclasses.replace(
                r2.sensor, stream=jnp.asarray(r.sensor.stream, jnp.int32) + jnp.arange(B, dtype=jnp.int32)
            ),
        )
    return r2


def plant_at(p: BoomParams, r: Realism, t) -> BoomParams:
    """The plant at time t: the payload step added to the tip mass m (exactly m while payload_step = 0)."""
    return dataclasses.replace(p, m=p.m + jnp.where(t >= r.payload_time, r.payload_step, 0.0))


# --------------------------------------------------------------------------------------------------
# config overrides of the realism settings (the hook for sweeps and tuning built on config)

SETTINGS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "joints": {"controller": {"actuated": "joints"}},
    "joints_qdot": {"controller": {"actuated": "joints", "qdot_feedback": 300.0}},
    "actuators": {
        "actuator": {"kind": "lag", "u_max": [1.2e5, 6.0e4, 0.0, 0.0, 0.0, 0.0], "tau": 0.01, "rate_max": 0.0}
    },
    "sensors": {
        "sim": {"control_period": 1.0e-3},
        "sensor": {
            "noise_z": [1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5],
            "noise_zdot": [1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3],
            "delay": 1,
            "seed": 0,
        },
    },
}
SETTINGS["realistic"] = {
    "controller": {"actuated": "joints", "qdot_feedback": 300.0},
    "actuator": SETTINGS["actuators"]["actuator"],
    "sim": SETTINGS["sensors"]["sim"],
    "sensor": SETTINGS["sensors"]["sensor"],
}
# The same with a 1 ms actuator lag: with the 10 ms lag of "realistic" the joint-only loop with the one-sample
# measurement delay loses the first beam mode (~75-80 Hz) and limit-cycles against the torque limits; a 1 ms lag
# restores the paper's tracking (results/realism/REPORT.md, "Why the combined case fails").
SETTINGS["realistic_1ms"] = {
    **SETTINGS["realistic"],
    "actuator": {**SETTINGS["actuators"]["actuator"], "tau": 0.001},
}


def overrides(name: str) -> dict:
    """Config overrides (nested dict, merge over any config) of a named realism setting in :data:`SETTINGS`.

    ``afsmc_jax.config.build_run(merge(cfg, overrides("joints")))`` gives the setting's run; a sweep config gets
    the same by writing these tables into its nominal sections (e.g. the robustness sweep with joint-only
    actuation: ``[controller] actuated = "joints"``).
    """
    if name not in SETTINGS:
        raise ValueError(f"realism setting must be one of {sorted(SETTINGS)}, got {name!r}")
    return copy.deepcopy(SETTINGS[name])


def as_sets(name: str) -> list[str]:
    """The same overrides as ``--set section.key=value`` strings (for ``afsmc simulate|sweep|tune``)."""
    return [f"{sec}.{k}={json.dumps(v)}" for sec, table in overrides(name).items() for k, v in table.items()]
