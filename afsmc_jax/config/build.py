"""A validated run config -> the static :class:`~afsmc_jax.core.simulate.SimSetup` and the array
:class:`~afsmc_jax.core.simulate.Scenario` of :func:`~afsmc_jax.core.simulate.simulate`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.config.checks import ConfigError
from afsmc_jax.config.files import defaults, overlay
from afsmc_jax.config.schema import DEFAULTS
from afsmc_jax.config.validate import Validated, as_config_error, validate
from afsmc_jax.core import backends
from afsmc_jax.core.actuators import ActuatorParams
from afsmc_jax.core.controllers import ControllerOptions, ControllerSpec
from afsmc_jax.core.disturbance import DisturbanceParams
from afsmc_jax.core.realism import Realism, RealismSpec, as_arrays
from afsmc_jax.core.sensors import SensorParams
from afsmc_jax.core.setup import Bounds, SaveAt, SimSetup, Solver, System
from afsmc_jax.core.simulate import Scenario


def build_run(cfg: dict):
    """(SimSetup, Scenario) of a config: a :func:`validate`-d one is used as it is (its typed parameters were built
    while validating it); any other dict, e.g. a partial one, is merged over DEFAULTS and validated here.

    The controller's model parameters are the plant parameters (the nominal model); its model error is
    the estimate factors. Scenario leaves are float64 if ``sim.x64`` else float32.
    """
    if not (isinstance(cfg, Validated) and cfg.unchanged()):
        merged = defaults()
        overlay(merged, cfg, "config")
        cfg = validate(merged)
    p, c, s, i = cfg["plant"], cfg["controller"], cfg["sim"], cfg["initial"]
    a, se, d = cfg["actuator"], cfg["sensor"], cfg["disturbance"]
    N_p, N_c = 2 + 2 * p["modes"], 2 + 2 * c["modes"]
    vec = lambda v, n=N_p: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()  # noqa: E731
    off_inf = lambda v, n=N_p: np.where(vec(v, n) > 0, vec(v, n), np.inf)  # 0 = no limit  # noqa: E731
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
            sigma=vec(c["sigma"], N_c),
            theta_max=off_inf(c["theta_max"], N_c),
            deadzone=vec(c["deadzone"], N_c),
            qdot_gain=c["qdot_feedback"],
        ),
        payload_step=p["payload_step"],
        payload_time=p["payload_time"],
    )
    try:
        setup = SimSetup(
            system=System(
                plant_model=p["model"],
                controller=ControllerSpec(
                    kind=c["kind"],
                    model=c["model"],
                    actuated=c["actuated"],
                    adaptation=tuple(c["adaptation"]),
                    modes=c["modes"],
                ),
                realism=spec,
            ),
            solver=Solver(
                method=s["method"],
                dt=s["dt"],
                n_steps=round(s["t_final"] / s["dt"]),
                control_every=round(s["control_period"] / s["dt"]),
            ),  # the kernel is set below, once the scenario has been checked with it
            save=SaveAt(
                save_every=s["save_every"],
                transient=s["transient"],
                residual_window=s["residual_window"],
                reach_tol=s["reach_tol"],
                steady_start=s["steady_start"],
            ),
            bounds=Bounds(max_deflection=s["max_deflection"], max_rate=s["max_rate"]),
        )
    except ValueError as exc:  # already checked above; kept so that any slip still names its key
        raise as_config_error(str(exc).split(".", 1)[0], exc) from None
    plant, gains, estimate = (cfg.typed[k] for k in ("plant", "gains", "estimate"))  # built once, by validate
    dtype = jnp.float64 if s["x64"] else jnp.float32
    scenario = Scenario(
        plant=plant,
        model=plant,
        gains=gains,
        estimate=estimate,
        z0=np.asarray(i["z0"]),
        zdot0=np.asarray(i["zdot0"]),
    )
    # cast on the host and put on the device in one call: each jnp.asarray of a leaf is a dispatch of its own
    # (41 of them were 0.14 s of a warm `afsmc simulate`); the same values and dtypes as params.as_dtype
    scenario = jax.device_put(jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=dtype), scenario))
    # None when every option is off, so the Scenario of the paper's config is exactly what it always was
    scenario = scenario._replace(realism=None if _all_off(cfg) else as_arrays(realism, dtype))
    if s["kernel"] in (backends.FUSED, backends.GENERATED):  # checked here, with the scenario, so that it fails
        why = backends.unsupported(dataclasses.replace(setup, kernel=s["kernel"]), scenario)  # before any compute
        if why is not None:
            raise ConfigError(
                "sim.kernel", f'sim.kernel = "{s["kernel"]}" cannot run this configuration: {why}; use "auto"'
            )
    return dataclasses.replace(setup, kernel=s["kernel"]), scenario


def _all_off(cfg: dict) -> bool:
    return all(cfg[sec][k] == DEFAULTS[sec][k] for sec, keys in _REALISM_KEYS.items() for k in keys)


_REALISM_KEYS = {
    "plant": ("payload_step", "payload_time"),
    "controller": ("actuated", "qdot_feedback", "adaptation", "sigma", "theta_max", "deadzone"),
    "actuator": tuple(DEFAULTS["actuator"]),
    "sensor": tuple(DEFAULTS["sensor"]),
    "disturbance": tuple(DEFAULTS["disturbance"]),
}
