"""The options beyond the paper as composable pieces of the one simulation loop (docs/realism.md).

An option is an :class:`Option`: a few pure functions over its own part of the loop's carry, in the way an
optax ``GradientTransformation`` is an ``(init, update)`` pair with its own state. :func:`chain` composes
options into one; the paper's configuration is the empty chain, whose every hook is the identity, so the loop
then computes exactly what the paper's closed loop computes. Each hook acts at one point of a step::

    measure   (z, zdot) -> what the controller sees          sensor noise, measurement delay
    actuate   u_cmd -> u applied, with an ODE state          saturation, first-order lag + rate limit
    force     extra generalised forces on the plant          platform disturbances (constant, step, wind)
    plant     the plant parameters at time t                 payload step
    update    the option's discrete state after a step       wind filter, the next step's sensor noise

State: ``init`` gives the option's discrete state (carried between steps and frozen with the sample when it
fails); ``ode_init`` its continuous state (integrated with the plant by the integrator's stages, e.g. the lag's
output u_a). Either may be ``()``. Shapes follow the loop: one sample, or a batch on the trailing axes.

:func:`options_of` builds the chain of a run from the static :class:`~afsmc_jax.core.realism.RealismSpec` and the
array :class:`~afsmc_jax.core.realism.Realism`; the order is fixed (noise before delay: the delayed measurement is the
noisy one).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from afsmc_jax.core import actuators, disturbance, sensors
from afsmc_jax.core.realism import Realism, RealismSpec, plant_at


class Context(NamedTuple):
    """What an option's ``init`` may read: the initial state, the batch shape, dtype, step and control period."""

    z0: jax.Array  # (6, *batch)
    zdot0: jax.Array  # (6, *batch)
    u0: Callable[[], jax.Array]  # the first noise-free command (6, *batch), computed only if asked for
    batch: tuple
    dtype: Any


def _none(*_):
    return ()


def _measure_id(state, i, sample, z, zdot):
    return z, zdot, state


def _actuate_id(ode, u):
    return u, ()


def _force_none(state, t, p, z):
    return None


def _plant_id(p, t):
    return p


def _update_id(state, i):
    return state


class Option(NamedTuple):
    """One option: pure functions over its own ``state`` (discrete) and ``ode`` (continuous) parts of the carry.

    init(ctx) -> state; ode_init(ctx) -> ode;
    measure(state, i, sample, z, zdot) -> (z_meas, zdot_meas, state): i the step index, sample a bool (a
    controller sample instant; always true for a continuous controller, where it is called in every stage);
    actuate(ode, u_cmd) -> (u_applied, d ode / dt); force(state, t, p, z) -> (6,) generalised force or None;
    plant(p, t) -> BoomParams; update(state, i) -> state after step i.
    """

    init: Callable = _none
    ode_init: Callable = _none
    measure: Callable = _measure_id
    actuate: Callable = _actuate_id
    force: Callable = _force_none
    plant: Callable = _plant_id
    update: Callable = _update_id


def chain(*opts: Option) -> Option:
    """Compose options in order (states are tuples, one entry per option). ``chain()`` is the paper."""
    if not opts:
        return Option()
    if len(opts) == 1:
        return opts[0]

    def init(ctx):
        return tuple(o.init(ctx) for o in opts)

    def ode_init(ctx):
        return tuple(o.ode_init(ctx) for o in opts)

    def measure(state, i, sample, z, zdot):
        new = []
        for o, st in zip(opts, state, strict=True):
            z, zdot, st = o.measure(st, i, sample, z, zdot)
            new.append(st)
        return z, zdot, tuple(new)

    def actuate(ode, u):
        dode = []
        for o, od in zip(opts, ode, strict=True):
            u, d = o.actuate(od, u)
            dode.append(d)
        return u, tuple(dode)

    def force(state, t, p, z):
        total = None
        for o, st in zip(opts, state, strict=True):
            f = o.force(st, t, p, z)
            if f is not None:
                total = f if total is None else total + f
        return total

    def plant(p, t):
        for o in opts:
            p = o.plant(p, t)
        return p

    def update(state, i):
        return tuple(o.update(st, i) for o, st in zip(opts, state, strict=True))

    return Option(init, ode_init, measure, actuate, force, plant, update)


# --------------------------------------------------------------------------------------------------
# the options


def sensor_noise(sp: sensors.SensorParams) -> Option:
    """Additive Gaussian noise on (z, zdot), one draw per integration step (held over the step's stages).

    Its state is the draw of the current step (2, N, *batch) standard normals, drawn once per step by
    ``update`` rather than in every stage of the integrator."""

    def draw(i, dtype):
        # one draw per coordinate of the plant (the noise's leaves are (N,) or (N, *batch))
        N = jnp.shape(sp.noise_z)[0]
        return sensors.standard_normals(sp.seed, sp.stream, sensors.PURPOSE_SENSOR, i, (2, N), dtype)

    def measure(n, i, sample, z, zdot):
        return z + sp.noise_z * n[0], zdot + sp.noise_zdot * n[1], n

    return Option(init=lambda ctx: draw(0, ctx.dtype), measure=measure, update=lambda n, i: draw(i + 1, n.dtype))


def sensor_delay(delay: int, control_every: int) -> Option:
    """The measurement ``delay`` controller samples old: a ring buffer of measurements in the carry (needs a
    sampled controller, ``control_every >= 1``; the config checks it)."""

    def init(ctx):
        # before t = 0 the arm rested at (z0, zdot0): the buffer starts full of that measurement
        return jnp.broadcast_to(jnp.stack([ctx.z0, ctx.zdot0]), (delay, 2, ctx.z0.shape[0], *ctx.batch))

    def measure(buf, i, sample, z, zdot):
        slot = (i // control_every) % delay
        # the slot written `delay` samples ago is read before it is overwritten
        old = jax.lax.dynamic_index_in_dim(buf, slot, 0, keepdims=False)
        new = jax.lax.dynamic_update_index_in_dim(buf, jnp.stack([z, zdot]), slot, 0)
        return old[0], old[1], jnp.where(sample, new, buf)

    return Option(init=init, measure=measure)


def actuator(spec: RealismSpec, ap: actuators.ActuatorParams) -> Option:
    """Saturation of the command (ideal actuator) or the first-order lag with rate limit (its output u_a)."""
    if spec.actuator == "lag":

        def ode_init(ctx):
            # the actuator starts in steady state with the first (noise-free) command: it holds the arm at t = 0
            u = ctx.u0()
            return actuators.saturate(ap, u) if spec.saturate else u

        def actuate(ua, u):
            return ua, actuators.lag_rate(ap, u, ua, spec.saturate)

        return Option(ode_init=ode_init, actuate=actuate)

    def saturate(ode, u):
        return actuators.saturate(ap, u), ()

    return Option(actuate=saturate)


def platform_disturbance(kind: str, dp: disturbance.DisturbanceParams, sp: sensors.SensorParams, dt) -> Option:
    """A force at the platform (constant, step or wind), as generalised forces J^T F."""

    def force(state, t, p, z):
        F = disturbance.platform_force(kind, dp, t, state if kind == "wind" else None)
        return disturbance.platform_jacobian_T(p, z, F)

    if kind != "wind":
        return Option(force=force)

    def init(ctx):
        n0 = sensors.standard_normals(sp.seed, sp.stream, sensors.PURPOSE_WIND_INIT, 0, (2,), ctx.dtype)
        return dp.wind_std * n0

    def update(wind, i):
        n = sensors.standard_normals(sp.seed, sp.stream, sensors.PURPOSE_WIND, i, (2,), wind.dtype)
        return disturbance.wind_update(dp, wind, n, dt)

    return Option(init=init, force=force, update=update)


def payload(r: Realism) -> Option:
    """The payload step: tip mass m + payload_step for t >= payload_time (the plant only)."""
    return Option(plant=lambda p, t: plant_at(p, r, t))


def options_of(spec: RealismSpec, r: Realism, control_every: int, dt) -> Option:
    """The chain of a run's options, in the fixed order of the step (the empty chain when ``spec`` is neutral).

    ``r`` holds the arrays (leaves shaped for the loop's layout); ``dt`` [s] the integration step (wind filter).
    """
    parts = []
    if spec.noise:
        parts.append(sensor_noise(r.sensor))
    if spec.delay > 0:
        parts.append(sensor_delay(spec.delay, control_every))
    if spec.actuator != "ideal" or spec.saturate:
        parts.append(actuator(spec, r.actuator))
    if spec.disturbance != "none":
        parts.append(platform_disturbance(spec.disturbance, r.disturbance, r.sensor, dt))
    if spec.payload:
        parts.append(payload(r))
    return chain(*parts)
