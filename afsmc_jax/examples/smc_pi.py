"""docs/controllers.md's worked example of a controller of your own, shipped so that a config can name it as is:
``controller.kind = "afsmc_jax.examples.smc_pi:factory"``. A sliding-mode PI law, u = u_hat - A s - Ki int s, with
its own gains pytree (lam, A, Ki per axis) and the bounds a tuner may move them in. The code below the docstring is
the docs' code, character for character (tests/test_user_controller.py holds them equal)."""

import dataclasses

import jax
import jax.numpy as jnp

from afsmc_jax import Controller, ControlOutput


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PIGains:
    lam: jax.Array  # (N,) surface slope [1/s]
    A: jax.Array  # (N,) gain on s
    Ki: jax.Array  # (N,) gain on the integral of s


def init(gains, z, zdot):
    return jnp.zeros_like(z)  # the integral of s, one per axis


def control(gains, model, t, z, zdot, reference, integral):
    zd, zdd, zddd = reference
    e, edot = z - zd, zdot - zdd
    s = edot + gains.lam * e
    u_hat = model.inverse(z, zdot, zdd - gains.lam * e, zddd - gains.lam * edot)
    k = gains.Ki * integral
    return ControlOutput(u=u_hat - gains.A * s - k, s=s, k=k, state_dot=s)


def factory():
    return Controller(
        name="smc_pi",
        init=init,
        control=control,
        reads=("lam", "A", "Ki"),
        bounds=(("lam", 1.0, 1.0e3), ("A", 1.0e2, 1.0e7), ("Ki", 1.0, 1.0e8)),
        gains=lambda n: PIGains(jnp.full(n, 100.0), jnp.full(n, 5.0e4), jnp.full(n, 1.0e5)),
    )
