"""Sampled values -> simulation inputs: the nominal (SimSetup, Scenario) of a sweep and the batched Scenario of
a set of samples.

With any option present, sample i's noise / wind stream (``Realism.sensor.stream``) is i itself, so its noise
does not depend on the chunking either (``draw`` returns the indices as ``values["index"]``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax import config as cfgmod
from afsmc_jax.core.controllers import replace_gains
from afsmc_jax.core.params import BoomParams, Estimate, Gains
from afsmc_jax.core.realism import Realism, as_arrays
from afsmc_jax.studies.sampling.design import INDEX
from afsmc_jax.studies.sampling.spec import ParamSpec, SweepSpec
from afsmc_jax.studies.sampling.targets import (
    ESTIMATE_FIELDS,
    GAIN_VECTORS,
    PLANT_FIELDS,
    REALISM_TARGETS,
    is_realism,
)


def _realism_targets(spec: SweepSpec) -> tuple[ParamSpec, ...]:
    return tuple(p for p in spec.params if is_realism(p))


def nominal(spec: SweepSpec):
    """(SimSetup, Scenario) of the nominal config, metrics only (save_every = 0).

    A sampled option whose static switch follows from its value (actuator.u_max: saturation, sensor.noise_*:
    noise, plant.payload_step: payload) switches it on here, and a Scenario without options gets a neutral
    :class:`~afsmc_jax.core.realism.Realism` to carry the sampled values."""
    setup, sc = cfgmod.build_run(spec.base)
    setup = dataclasses.replace(setup, save_every=0)
    rt = {f"{p.section}.{p.field}" for p in _realism_targets(spec)}
    if rt:
        r = setup.realism
        r = dataclasses.replace(
            r,
            saturate=r.saturate or "actuator.u_max" in rt,
            noise=r.noise or bool(rt & {"sensor.noise_z", "sensor.noise_zdot"}),
            payload=r.payload or "plant.payload_step" in rt,
        )
        setup = dataclasses.replace(setup, realism=r)
        if sc.realism is None:
            sc = sc._replace(realism=as_arrays(Realism(), sc.z0.dtype))
    return setup, sc


def _assign(arr: np.ndarray, v: np.ndarray, index: int | None) -> None:
    """Write the (B,) sampled values into a (B, ...) leaf: every entry of a sample, or entry ``index``."""
    if index is None:
        arr[...] = v.reshape(v.shape + (1,) * (arr.ndim - 1))
    else:
        arr[:, index] = v


def _batched(x, B: int) -> np.ndarray:
    """(B, *shape) float64 copy of a nominal leaf."""
    x = np.asarray(x, np.float64)
    return np.broadcast_to(x, (B, *x.shape)).copy()


def scenario_batch(spec: SweepSpec, values: dict[str, np.ndarray]):
    """(SimSetup, Scenario) for the samples in ``values`` (from :func:`draw`): every Scenario leaf gets a leading
    batch axis; the nominal config fills what is not sampled. Leaves have the config's dtype (sim.x64)."""
    setup, sc = nominal(spec)
    dtype = sc.z0.dtype
    B = len(next(iter(values.values()))) if values else 1
    own_gains = not isinstance(sc.gains, Gains)  # a user's controller with its gains pytree: its defaults, batched
    leaves = {
        # per-mode zeta (4,) stays (B, 4); a sampled plant.zeta[j] makes a scalar one per mode
        "plant": {k: _batched(getattr(sc.plant, k), B) for k in PLANT_FIELDS},
        "model": {k: _batched(getattr(sc.model, k), B) for k in PLANT_FIELDS},
        "estimate": {k: np.full(B, float(getattr(sc.estimate, k))) for k in ESTIMATE_FIELDS},
        "gains": {
            k: np.broadcast_to(
                np.asarray(getattr(sc.gains, k), np.float64), (B, *np.shape(getattr(sc.gains, k)))
            ).copy()
            for k in (
                {p.field for p in spec.params if p.section == "gains"}
                if own_gains
                else (*GAIN_VECTORS, "centers", "widths")
            )  # fmt: skip
        },
        "z0": _batched(sc.z0, B),
        "zdot0": _batched(sc.zdot0, B),
    }
    # shared gains first, so that gains.lam[i] overrides gains.lam on axis i whatever the declaration order
    realism = None
    if sc.realism is not None:
        realism = jax.tree_util.tree_map(lambda x: _batched(x, B), sc.realism)
        # the noise / wind stream of a sample is its index: its noise does not depend on the chunking
        idx = np.asarray(values[INDEX], np.int64) if INDEX in values else np.arange(B)
        realism = dataclasses.replace(realism, sensor=dataclasses.replace(realism.sensor, stream=idx.astype(np.int32)))
    for p in sorted(spec.params, key=lambda q: q.index is not None):
        v = np.asarray(values[p.target], np.float64)
        if is_realism(p):
            path = REALISM_TARGETS[f"{p.section}.{p.field}"][0]
            holder = realism
            for part in path[:-1]:
                holder = getattr(holder, part)
            _assign(getattr(holder, path[-1]), v, p.index)
        elif p.section == "plant":
            for which in ("plant", "model"):
                if p.feed not in (which, "both"):
                    continue
                arr = leaves[which][p.field]
                if p.index is not None and arr.ndim == 1:  # one mode of a scalar zeta: one value per mode
                    arr = leaves[which][p.field] = np.repeat(arr[:, None], np.shape(sc.z0)[0] - 2, axis=1)
                _assign(arr, v, p.index)
        elif p.section == "estimate":
            leaves["estimate"][p.field] = v.copy()
        elif p.section == "gains":
            arr = leaves["gains"][p.field]
            if p.index is None:
                arr[...] = v.reshape((B,) + (1,) * (arr.ndim - 1))
            else:
                arr[:, p.index] = v[:, None] if arr.ndim == 3 else v
        else:
            leaves[p.field][:, p.index] = v
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    scenario = sc._replace(
        plant=BoomParams(**{k: cast(v) for k, v in leaves["plant"].items()}),
        model=BoomParams(**{k: cast(v) for k, v in leaves["model"].items()}),
        estimate=Estimate(**{k: cast(v) for k, v in leaves["estimate"].items()}),
        gains=(
            replace_gains(
                jax.tree_util.tree_map(lambda x: cast(_batched(x, B)), sc.gains),
                **{k: cast(v) for k, v in leaves["gains"].items()},  # the sampled fields of its own pytree
            )
            if own_gains
            else Gains(**{k: cast(v) for k, v in leaves["gains"].items()})
        ),
        z0=cast(leaves["z0"]),
        zdot0=cast(leaves["zdot0"]),
        realism=None if realism is None else as_arrays(realism, dtype),
    )
    return setup, scenario
