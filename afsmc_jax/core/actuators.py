"""Actuators between the controller's command and the generalised forces on the plant.

Two models, chosen by a static name (``RealismSpec.actuator``):

* ``"ideal"`` (the paper) -- u_applied = sat(u_cmd) (sat only when ``RealismSpec.saturate``, else u_cmd);
* ``"lag"``   -- a first-order actuator with a slew-rate limit, its output u_a part of the simulated state::

      du_a/dt = clip((sat(u_cmd) - u_a) / tau, -rate_max, rate_max)

  With rate_max = inf it is a pure lag of time constant tau; with a small tau it is a pure rate limiter.

sat(u) = clip(u, -u_max, u_max) per axis (u_max = inf: no limit). The lag acts on the saturated command, so u_a
is a running convex combination of values inside [-u_max, u_max] and never leaves it either. Shapes: (6,) or
(6, B) with a batch on the last axis; units those of u [N m, N m, N, N, N, N], tau [s], rate_max [u / s].
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core.params import N_DOF, pytree_dataclass

ACTUATORS = ("ideal", "lag")


@pytree_dataclass
class ActuatorParams:
    """u_max (6,) torque / force limit (inf: none); tau (6,) lag time constant [s] (only for "lag");
    rate_max (6,) slew-rate limit [u / s] (inf: none; only for "lag")."""

    u_max: Any = dataclasses.field(default_factory=lambda: np.full(N_DOF, np.inf))
    tau: Any = dataclasses.field(default_factory=lambda: np.full(N_DOF, 0.0))
    rate_max: Any = dataclasses.field(default_factory=lambda: np.full(N_DOF, np.inf))


def saturate(ap: ActuatorParams, u: jax.Array) -> jax.Array:
    """clip(u, -u_max, u_max): exactly u where u_max = inf."""
    return jnp.clip(u, -ap.u_max, ap.u_max)


def lag_rate(ap: ActuatorParams, u_cmd: jax.Array, u_a: jax.Array, saturated: bool = True) -> jax.Array:
    """du_a/dt of the "lag" actuator for the (unsaturated) command u_cmd (``saturated``: apply u_max first)."""
    target = saturate(ap, u_cmd) if saturated else u_cmd
    return jnp.clip((target - u_a) / ap.tau, -ap.rate_max, ap.rate_max)
