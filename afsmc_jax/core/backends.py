"""Where the loop integrates a step: the backends of :func:`afsmc_jax.core.simulate.step`, chosen in one place.

``sim.kernel`` (:data:`KERNELS`): ``"xla"`` is core's own step (the XLA loop, every configuration, every
derivative); ``"fused"`` is the hand-written native step of the paper's loop (one RK4 step per call);
``"generated"`` is core's own step traced for one sample and emitted as C++ (native/generated.py: K steps per
call, every configuration the generator has rules for); ``"auto"`` (the default) takes the first of :data:`AUTO`
that :attr:`Backend.supports` the run and the XLA loop where none does, warning once per process and reason
(:class:`KernelFallbackWarning`) and keeping the reason for provenance (:func:`fallbacks`, recorded in every
``versions.json``; :func:`chosen` records which backend ran).

A native backend is a plugin: an entry point of the group :data:`GROUP` that names a :class:`Backend`
(``pyproject.toml`` registers ``fused = "afsmc_jax.native.fused:BACKEND"``). Core depends on no backend; a backend
depends on core (it differentiates through core's XLA step), and another one (a GPU kernel, a generated one) plugs
in the same way, without a change here.
"""

from __future__ import annotations

import functools
import os
import warnings
from importlib.metadata import entry_points
from typing import Callable, NamedTuple

from afsmc_jax.runtime import provenance

KERNELS = ("auto", "xla", "fused", "generated")
GROUP = "afsmc_jax.backends"
FUSED = "fused"
GENERATED = "generated"
# the order "auto" tries the native backends in: the hand-written fused step where it runs (the paper's loop: built
# once per machine, its own reverse mode, as fast as the generated kernel there: docs/performance.md), then the
# generated kernel (every other forward run it has rules for)
AUTO = (FUSED, GENERATED)
# AFSMC_GENERATED=off: "auto" skips the generated kernel (it compiles C++ for each new configuration, ~10 s: worth it
# for a sweep, not for a test suite of hundreds of configurations of a few steps each)
SWITCH = "AFSMC_GENERATED"


class Backend(NamedTuple):
    """A native step (optax-style: a tuple of pure functions).

    supports_setup(setup) -> None | reason: the static checks (a reason names the setting it cannot run);
    supports(setup, sc) -> None | reason: every check, the scenario's (modes, dtype, platform) and the build's too;
    available() -> bool: whether it can run here at all; description() -> str: what it runs, or why not;
    make_step(setup, sc, xla_step) -> f(x, ode, state, t, i, status, t_fail) -> (x1, status, t_fail, (u, s)): the
    step of one run, its constants computed once; ``xla_step`` is core's step of the same run, for derivatives;
    or make_steps(setup, sc, xla_steps) -> f(LoopState, n) -> LoopState: n whole steps of the loop (metrics, status
    and freeze included) in one call; ``xla_steps(sc, state, n)`` is core's n steps, for derivatives;
    targets: the names of the custom calls its step emits, or a function giving them (a run exported with it,
    :mod:`afsmc_jax.core.warm`, names them; ``available()`` or ``supports`` registers them in a process).
    """

    name: str
    supports_setup: Callable
    supports: Callable
    available: Callable
    description: Callable
    make_step: Callable | None
    targets: tuple | Callable = ()
    make_steps: Callable | None = None

    def target_names(self) -> tuple:
        return tuple(self.targets() if callable(self.targets) else self.targets)


class KernelFallbackWarning(UserWarning):
    """``sim.kernel = "auto"`` runs the XLA loop because the fused step cannot run the configuration."""


@functools.cache
def plugins() -> dict:
    """The installed backends' entry points by name (of :data:`GROUP`), found once per process; each is loaded on
    first use (:func:`native`: a run of the paper's loop never imports the generator)."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


_LOADED: set[str] = set()  # the backends loaded in this process


@functools.cache
def _load(name: str) -> Backend | None:
    ep = plugins().get(name)
    if ep is None:
        return None
    backend = ep.load()
    _LOADED.add(name)
    return backend


def _not_installed(name: str = FUSED) -> str:
    return f"no backend {name!r} is installed (entry point group {GROUP})"


def native(name: str = FUSED) -> Backend | None:
    """The installed backend ``name`` (default: the fused step), or None if none is installed."""
    return _load(name)


def auto() -> tuple[str, ...]:
    """The native backends "auto" tries, in order: :data:`AUTO`, less the generated kernel with
    ``AFSMC_GENERATED=off``."""
    off = os.environ.get(SWITCH, "").strip().lower() in ("off", "0", "false", "no")
    return tuple(n for n in AUTO if not (off and n == GENERATED))


def _names(setup) -> tuple[str, ...]:
    if setup.kernel == "auto":
        return auto()
    return (FUSED if setup.kernel == "xla" else setup.kernel,)


def unsupported_setup(setup, name: str | None = None) -> str | None:
    """Why the native backend ``name`` (default: the one ``setup.kernel`` names, the fused step for "auto" and
    "xla") cannot run ``setup`` (static checks, then whether it can run here at all); None if it can."""
    name = name or (_names(setup) + (FUSED,))[0]
    b = native(name)
    if b is None:
        return _not_installed(name)
    why = b.supports_setup(setup)
    if why is None and not b.available():
        why = b.description()
    return why


def unsupported(setup, sc, name: str | None = None) -> str | None:
    """Why the native backend ``name`` (as :func:`unsupported_setup`) cannot run (setup, scenario) here, naming the
    setting; None if it can."""
    name = name or (_names(setup) + (FUSED,))[0]
    b = native(name)
    if b is None:
        return _not_installed(name)
    return b.supports(setup, sc)


_FALLBACKS: dict[str, None] = {}  # the reasons "auto" fell back for in this process, in order
_CHOSEN: dict[str, int] = {}  # how many runs each backend was chosen for in this process


def fallbacks() -> list[str]:
    """Why ``sim.kernel = "auto"`` took the XLA loop in this process, each reason once."""
    return list(_FALLBACKS)


def chosen() -> dict[str, int]:
    """What ``"auto"`` or a named native kernel chose in this process: the number of runs traced with each backend,
    "xla" for a fallback to the XLA loop (a run that asks for ``sim.kernel = "xla"`` is not counted: the generated
    kernel traces such runs of its own)."""
    return dict(_CHOSEN)


def choose(setup, sc) -> Backend | None:
    """The backend of a run of (setup, sc): a native one, or None for the XLA loop. The one place the choice is
    made: ``"fused"`` or ``"generated"`` that cannot run raises (naming why); ``"auto"`` takes the first of
    :data:`AUTO` that can run it, and falling back to the XLA loop warns once per reason."""
    if setup.kernel == "xla":
        return None
    reasons = []
    for name in _names(setup):
        why = unsupported(setup, sc, name)
        if why is None:
            _CHOSEN[name] = _CHOSEN.get(name, 0) + 1
            return native(name)
        if setup.kernel != "auto":
            raise ValueError(f'sim.kernel = "{name}" cannot run this configuration: {why}; use "auto" or "xla"')
        reasons.append(f"the {name} step cannot run {why}")
    why = "; ".join(reasons)
    _CHOSEN["xla"] = _CHOSEN.get("xla", 0) + 1
    if why not in _FALLBACKS:
        _FALLBACKS[why] = None
        warnings.warn(
            f'sim.kernel = "auto" runs the XLA loop: {why} (sim.kernel = "xla" chooses the XLA loop without this '
            "warning)",
            KernelFallbackWarning,
            stacklevel=3,
        )
    return None


def _description(name: str = FUSED) -> str:
    """What backend ``name`` runs, for provenance; one that no run of this process loaded is not imported for it
    (the generator's import was 0.1 s of a warm ``afsmc simulate`` of the paper, which runs the fused step)."""
    if name not in plugins():
        return _not_installed(name)
    if name not in _LOADED:
        return f"not loaded: no run of this process used the {name} backend"
    return native(name).description()


provenance.register("fused_kernel", _description)
provenance.register("generated_kernel", lambda: _description(GENERATED))
provenance.register("kernel_fallbacks", fallbacks)
provenance.register("kernels_chosen", chosen)
