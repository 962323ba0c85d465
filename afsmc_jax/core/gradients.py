"""Gradients through the loop: the one place where a study's derivative is taken, in forward or reverse mode.

Every study that differentiates a run (``afsmc tune``, its min-max search, ``afsmc worstcase``, ``afsmc margin``)
writes its loss as a function of the setup and of what it differentiates, and asks here for the value and the
gradient::

    (value, aux), g = gradients.value_and_grad(f, setup, x, *args, mode=mode)
    (J, aux), dJ = gradients.per_sample_value_and_grad(f, setup, u, *args, mode=mode)

* :func:`value_and_grad`: ``f(setup, x, *args) -> (value (), aux)``, the gradient of the scalar value in x (any
  pytree of arrays: a tuner's raw parameters);
* :func:`per_sample_value_and_grad`: ``f(setup, u, *args) -> (J (S,), aux)`` where sample s depends on row u[s]
  only (a batch of independent runs at the points u (S, d)), the per-sample gradients dJ/du (S, d).

``mode``:

* ``"forward"``: tangents pushed through the run (``jax.jvp`` / ``jax.jacfwd``): one tangent per scalar of x, or
  per column of u; memory of one forward run;
* ``"reverse"``: the run differentiated in reverse mode (``jax.value_and_grad``; for a batch, of the sum of the
  independent J, whose gradient is every sample's): the setup is marked ``SimSetup.reverse``, so the fused step runs
  its own adjoint where it runs, and the loop rematerialises as ``SimSetup.checkpoint`` asks;
* ``"auto"`` (:func:`resolve`): forward mode while the tangents it needs are at most
  :func:`afsmc_jax.core.simulate.forward_max_tangents` of the setup (forward mode costs about one run per
  tangent, reverse mode about a constant number of runs), reverse mode beyond.

A study resolves ``"auto"`` once, before it compiles (the choice is static: each mode is its own compiled function).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from afsmc_jax.core import simulate

MODES = ("auto", "forward", "reverse")


def resolve(mode: str, setup, tangents: int, sc=None) -> str:
    """``"forward"`` or ``"reverse"``: ``mode`` itself, or for ``"auto"`` forward mode while ``tangents`` (the
    scalars differentiated, or the columns of u) are at most ``forward_max_tangents(setup, sc)``."""
    if mode not in MODES:
        raise ValueError(f"gradient mode must be one of {MODES}, got {mode!r}")
    if mode != "auto":
        return mode
    return "forward" if tangents <= simulate.forward_max_tangents(setup, sc) else "reverse"


def _check(mode: str) -> None:
    if mode not in ("forward", "reverse"):
        raise ValueError(f'resolve the gradient mode first (gradients.resolve): "forward" or "reverse", got {mode!r}')


def value_and_grad(f: Callable, setup, x, *args, mode: str):
    """((value, aux), d value / d x) of ``f(setup, x, *args) -> (value (), aux)`` (see module doc)."""
    _check(mode)
    if mode == "reverse":
        rev = dataclasses.replace(setup, reverse=True)
        return jax.value_and_grad(lambda v: f(rev, v, *args), has_aux=True)(x)

    def out(v):
        value, aux = f(setup, v, *args)
        return value, (value, aux)

    g, (value, aux) = jax.jacfwd(out, has_aux=True)(x)
    return (value, aux), g


def per_sample_value_and_grad(f: Callable, setup, u, *args, mode: str):
    """((J (S,), aux), dJ/du (S, d)) of ``f(setup, u, *args) -> (J (S,), aux)`` with sample s a function of u[s]
    only (see module doc)."""
    _check(mode)
    if mode == "reverse":
        rev = dataclasses.replace(setup, reverse=True)

        def total(v):
            J, aux = f(rev, v, *args)
            return jnp.sum(J), (J, aux)

        (_, (J, aux)), g = jax.value_and_grad(total, has_aux=True)(u)
        return (J, aux), g
    S, d = u.shape
    basis = jnp.broadcast_to(jnp.eye(d, dtype=u.dtype)[:, None, :], (d, S, d))  # tangent j: column j of every row

    def push(t):
        J, dJ, aux = jax.jvp(lambda v: f(setup, v, *args), (u,), (t,), has_aux=True)
        return J, aux, dJ

    J, aux, dJ = jax.vmap(push, out_axes=(None, None, 0))(basis)
    return (J, aux), dJ.T
