"""core/gradients.py: one entry for a study's derivatives, in forward or reverse mode.

On functions whose gradients are written down (no loop: the studies' tests differentiate the loop itself through
these entries): both modes give the analytic gradient, the per-sample entry gives each sample's own gradient, reverse
mode marks the setup ``reverse`` (the fused step's adjoint) and forward mode leaves it, and "auto" resolves by the
number of tangents."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax.core import gradients, simulate
from afsmc_jax.core.simulate import SimSetup

jax.config.update("jax_enable_x64", True)

SETUP = SimSetup(kernel="xla", n_steps=10, save_every=0)


def _scalar(setup, x, w):
    # value = sum_i w_i sin(x_i) + x_a . x_b  (x: a pytree of two arrays); aux records the setup's mode
    value = jnp.sum(w * jnp.sin(x["a"])) + jnp.dot(x["a"], x["b"])
    return value, {"reverse": setup.reverse, "twice": 2.0 * value}


def _per_sample(setup, u, c):
    # sample s depends on row u[s] only: J_s = c . u_s^2 + prod(u_s)
    J = u**2 @ c + jnp.prod(u, axis=1)
    return J, {"reverse": setup.reverse, "J": J}


@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_both_modes_give_the_written_down_gradient(mode):
    x = {"a": jnp.array([0.3, -1.2, 2.0]), "b": jnp.array([1.5, 0.25, -0.7])}
    w = jnp.array([2.0, -1.0, 0.5])
    (value, aux), g = gradients.value_and_grad(_scalar, SETUP, x, w, mode=mode)
    assert float(value) == pytest.approx(float(jnp.sum(w * jnp.sin(x["a"])) + x["a"] @ x["b"]))
    assert float(aux["twice"]) == pytest.approx(2.0 * float(value))
    np.testing.assert_allclose(g["a"], w * jnp.cos(x["a"]) + x["b"], rtol=1e-14)
    np.testing.assert_allclose(g["b"], x["a"], rtol=1e-14)
    assert aux["reverse"] is (mode == "reverse")  # the fused step's own adjoint in reverse mode only


@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_the_per_sample_gradient_is_each_samples_own(mode):
    u = jnp.array([[0.5, 2.0, -1.0], [1.5, -0.5, 0.25], [0.4, 1.0, 3.0], [-2.0, 0.75, 0.5]])
    c = jnp.array([1.0, -2.0, 0.5])
    (J, aux), g = gradients.per_sample_value_and_grad(_per_sample, SETUP, u, c, mode=mode)
    assert g.shape == u.shape and J.shape == (4,)
    prod = np.prod(np.asarray(u), axis=1, keepdims=True)
    want = 2 * np.asarray(u) * np.asarray(c) + prod / np.asarray(u)  # d prod / d u_j = prod of the others
    np.testing.assert_allclose(g, want, rtol=1e-13)
    np.testing.assert_allclose(aux["J"], J)
    assert aux["reverse"] is (mode == "reverse")


def test_auto_resolves_by_the_number_of_tangents_and_bad_modes_are_refused():
    n = simulate.forward_max_tangents(SETUP)
    assert n > 0  # the XLA loop: forward mode up to FORWARD_MAX_TANGENTS
    assert gradients.resolve("auto", SETUP, n) == "forward"
    assert gradients.resolve("auto", SETUP, n + 1) == "reverse"
    assert gradients.resolve("reverse", SETUP, 1) == "reverse"
    with pytest.raises(ValueError, match="gradient mode must be one of"):
        gradients.resolve("backward", SETUP, 1)
    with pytest.raises(ValueError, match="resolve the gradient mode first"):
        gradients.value_and_grad(_scalar, SETUP, {"a": jnp.ones(3), "b": jnp.ones(3)}, jnp.ones(3), mode="auto")
