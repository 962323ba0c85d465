"""Where the loop integrates a step: the backends of :func:`afsmc_jax.core.simulate.step`, chosen in one place.

``sim.kernel`` (:data:`KERNELS`): ``"xla"`` is core's own step (the XLA loop, every configuration, every
derivative); ``"fused"`` is a native backend that integrates a whole RK4 step in one call where it
:attr:`Backend.supports` the run; ``"auto"`` (the default) takes the fused step where it can and the XLA loop
elsewhere, warning once per process and reason (:class:`KernelFallbackWarning`) and keeping the reason for
provenance (:func:`fallbacks`, recorded in every ``versions.json``).

A native backend is a plugin: an entry point of the group :data:`GROUP` that names a :class:`Backend`
(``pyproject.toml`` registers ``fused = "afsmc_jax.native.fused:BACKEND"``). Core depends on no backend; a backend
depends on core (it differentiates through core's XLA step), and another one (a GPU kernel, a generated one) plugs
in the same way, without a change here.
"""

from __future__ import annotations

import functools
import warnings
from importlib.metadata import entry_points
from typing import Callable, NamedTuple

from afsmc_jax.runtime import provenance

KERNELS = ("auto", "xla", "fused")
GROUP = "afsmc_jax.backends"
FUSED = "fused"


class Backend(NamedTuple):
    """A native step (optax-style: a tuple of pure functions).

    supports_setup(setup) -> None | reason: the static checks (a reason names the setting it cannot run);
    supports(setup, sc) -> None | reason: every check, the scenario's (modes, dtype, platform) and the build's too;
    available() -> bool: whether it can run here at all; description() -> str: what it runs, or why not;
    make_step(setup, sc, xla_step) -> f(x, ode, state, t, i, status, t_fail) -> (x1, status, t_fail, (u, s)): the
    step of one run, its constants computed once; ``xla_step`` is core's step of the same run, for derivatives;
    targets: the names of the custom calls its step emits (a run exported with it, :mod:`afsmc_jax.core.warm`, names
    them; ``available()`` registers them in a process).
    """

    name: str
    supports_setup: Callable
    supports: Callable
    available: Callable
    description: Callable
    make_step: Callable
    targets: tuple = ()


class KernelFallbackWarning(UserWarning):
    """``sim.kernel = "auto"`` runs the XLA loop because the fused step cannot run the configuration."""


@functools.cache
def plugins() -> dict[str, Backend]:
    """The installed backends by name (the entry points of :data:`GROUP`), loaded once per process."""
    return {ep.name: ep.load() for ep in entry_points(group=GROUP)}


def _not_installed() -> str:
    return f"no backend {FUSED!r} is installed (entry point group {GROUP})"


def native() -> Backend | None:
    """The fused backend, or None if none is installed."""
    return plugins().get(FUSED)


def unsupported_setup(setup) -> str | None:
    """Why the fused step cannot run ``setup`` (static checks, then whether it is built here); None if it can."""
    b = native()
    if b is None:
        return _not_installed()
    why = b.supports_setup(setup)
    if why is None and not b.available():
        why = b.description()
    return why


def unsupported(setup, sc) -> str | None:
    """Why the fused step cannot run (setup, scenario) here, naming the setting; None if it can."""
    b = native()
    if b is None:
        return _not_installed()
    return b.supports(setup, sc)


_FALLBACKS: dict[str, None] = {}  # the reasons "auto" fell back for in this process, in order


def fallbacks() -> list[str]:
    """Why ``sim.kernel = "auto"`` took the XLA loop in this process, each reason once."""
    return list(_FALLBACKS)


def choose(setup, sc) -> Backend | None:
    """The backend of a run of (setup, sc): the fused one, or None for the XLA loop. The one place the choice is
    made: ``"fused"`` that cannot run raises (naming why); ``"auto"`` falling back warns once per reason."""
    if setup.kernel == "xla":
        return None
    why = unsupported(setup, sc)
    if why is not None and setup.kernel == "fused":
        raise ValueError(f'sim.kernel = "fused" cannot run this configuration: {why}; use "auto" or "xla"')
    if why is not None:
        if why not in _FALLBACKS:
            _FALLBACKS[why] = None
            warnings.warn(
                f'sim.kernel = "auto" runs the XLA loop: the fused step cannot run {why} (sim.kernel = "xla" '
                "chooses the XLA loop without this warning)",
                KernelFallbackWarning,
                stacklevel=3,
            )
        return None
    return native()


def _description() -> str:
    b = native()
    return b.description() if b is not None else _not_installed()


provenance.register("fused_kernel", _description)
provenance.register("kernel_fallbacks", fallbacks)
