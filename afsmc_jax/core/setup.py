"""The static description of a run, in the parts a user chooses: :class:`SimSetup` = system + solver + save + bounds
+ adjoint.

* :class:`System`: what is simulated -- the plant's model variant, the controller, the options beyond the paper, the
  reference trajectory;
* :class:`Solver`: how it is stepped -- integrator, dt, number of steps, the controller's sample period, the scan's
  unroll, the backend (``sim.kernel``);
* :class:`SaveAt`: what a run records -- the trajectory every k steps, and the windows of its metrics;
* :class:`Bounds`: where a run counts as diverged;
* :class:`Adjoint`: how a run is differentiated -- checkpointing, and whether it is differentiated in reverse mode only
  (set by :func:`afsmc_jax.core.gradients.value_and_grad`, not by hand).

As diffrax separates ``solver``, ``saveat`` and ``adjoint``::

    setup = SimSetup(solver=Solver(dt=2e-4, n_steps=5000), save=SaveAt(save_every=0, transient=2.0))

Every field of a part is also readable, and settable at construction, by its own name (``setup.dt``,
``SimSetup(dt=2e-4)``, ``dataclasses.replace(setup, dt=2e-4)``): a name belongs to exactly one part
(:data:`PART_OF`). The defaults here are the config schema's (``afsmc_jax/config/schema.py`` reads them from these
classes, as it reads the paper's parameters from core/params.py). A setup is hashable: it is part of the compiled
function's identity, so changing it recompiles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from afsmc_jax.core import backends, integrators
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.model import VARIANTS
from afsmc_jax.core.realism import RealismSpec


@dataclasses.dataclass(frozen=True)
class System:
    """What is simulated.

    plant_model: the plant's variant (core/model.py ``VARIANTS``; the number of modes is the state's, checked in run);
    controller: the controller and the model it assumes (:class:`~afsmc_jax.core.controllers.ControllerSpec`);
    realism: static choices of the options beyond the paper (:class:`~afsmc_jax.core.realism.RealismSpec`);
    reference: the desired trajectory, a pure function t -> (z_d, zdot_d, zddot_d) of (6,) arrays (angles of both
    booms, then the deflections' targets, which the controller and the metrics read as 0 beyond the rigid rows);
    None: the paper's (:func:`afsmc_jax.core.reference.paper_reference`). The controller tracks it and every error
    metric is measured against it. Not in the config (a function); the hand-written fused step runs the paper's.
    """

    plant_model: str = "consistent"
    controller: ControllerSpec = ControllerSpec()
    realism: RealismSpec = RealismSpec()
    reference: Callable | None = None

    def __post_init__(self):
        if self.plant_model not in VARIANTS:
            raise ValueError(f"plant.model must be one of {VARIANTS}, got {self.plant_model!r}")
        if self.reference is not None and not callable(self.reference):
            raise ValueError(
                "SimSetup.reference must be a function t -> (z_d, zdot_d, zddot_d) or None, got "
                f"{type(self.reference).__name__}"
            )


@dataclasses.dataclass(frozen=True)
class Solver:
    """How a run is stepped.

    method: the fixed-step integrator (core/integrators.py); dt [s]; n_steps; control_every: 0 = controller inside the
    right-hand side (continuous, as in Simulink), m >= 1 = sampled every m steps with zero-order hold (theta_k then
    updated by Euler at the sample instants); unroll: the scan's unroll factor; kernel: ``sim.kernel``, the backend
    (core/backends.py: "auto", "xla", or a native one).
    """

    method: str = "rk4"
    dt: float = 1.0e-3
    n_steps: int = 10_000
    control_every: int = 0
    unroll: int = 1
    kernel: str = "auto"

    def __post_init__(self):
        if self.kernel not in backends.KERNELS:
            raise ValueError(f"sim.kernel must be one of {backends.KERNELS}, got {self.kernel!r}")
        if self.method not in integrators.METHODS and self.method not in integrators.SPLIT:
            raise ValueError(f"sim.method must be one of {sorted(integrators.METHODS)}, got {self.method!r}")
        if not (self.dt > 0):
            raise ValueError(f"sim.dt must be > 0, got {self.dt}")
        if self.n_steps < 1:
            raise ValueError(f"sim.t_final must give at least one step, got n_steps={self.n_steps}")
        if self.control_every < 0:
            raise ValueError(f"sim.control_period must be >= 0, got {self.control_every} steps")


@dataclasses.dataclass(frozen=True)
class SaveAt:
    """What a run records.

    save_every: record every k-th step (0: keep no trajectory, metrics only); transient [s]: metrics ignore
    t < transient; steady_start [s]: the start of the steady window of ``Metrics.*_steady`` (0: none, the sums stay
    zero); residual_window [s]: ``max_q_end`` is the peak |deflection| over the last residual_window of the run;
    chatter_cutoff [Hz]: ``sum_hp2`` is the power of u above it (2nd-order Butterworth high-pass, in the scan);
    reach_tol [units of s]: ``t_reach`` is the time after which |s_i| <= reach_tol holds to the end.
    """

    save_every: int = 10
    transient: float = 0.0
    steady_start: float = 0.0
    residual_window: float = 1.0
    chatter_cutoff: float = 20.0
    reach_tol: float = 0.5

    def __post_init__(self):
        if self.save_every < 0:
            raise ValueError(f"sim.save_every must be >= 0, got {self.save_every}")
        if not (self.residual_window > 0):
            raise ValueError(f"sim.residual_window must be > 0, got {self.residual_window}")
        if not (self.steady_start >= 0):
            raise ValueError(f"sim.steady_start must be >= 0, got {self.steady_start}")
        if not (self.reach_tol > 0):
            raise ValueError(f"sim.reach_tol must be > 0, got {self.reach_tol}")


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Where a run counts as diverged: max_deflection [m] on any |q|, max_rate [rad/s or m/s] on any |zdot|."""

    max_deflection: float = 1.0
    max_rate: float = 1.0e3


@dataclasses.dataclass(frozen=True)
class Adjoint:
    """How a run is differentiated.

    checkpoint: 0, or a block length k for reverse-mode gradients when save_every == 0. k < n_steps: the scan is
    nested (blocks of k steps), each block and each step inside it is rematerialised (``jax.checkpoint``), so the
    backward pass stores n_steps / k block carries plus k step carries instead of every RK4 stage of every step --
    memory O((n/k + k) * state) for two extra forward passes of compute; k ~ sqrt(n_steps). k >= n_steps: every step
    is rematerialised and the inputs of all n_steps steps are stored (memory O(n * state), one extra forward pass):
    the fastest gradient where it fits (:func:`afsmc_jax.core.simulate.checkpoint_for` chooses).
    reverse: the run is differentiated in reverse mode only (``grad``, ``vjp``): a native backend then carries its own
    adjoint kernel, which forward mode (``jvp``, ``jacfwd``) cannot differentiate; False (the default): the native
    step's derivatives are the XLA step's, in either mode. :func:`afsmc_jax.core.gradients.value_and_grad` sets it.
    """

    checkpoint: int = 0
    reverse: bool = False


PARTS: dict[str, type] = {"system": System, "solver": Solver, "save": SaveAt, "bounds": Bounds, "adjoint": Adjoint}
# the part each field name belongs to (a name is in exactly one part)
PART_OF: dict[str, str] = {f.name: part for part, cls in PARTS.items() for f in dataclasses.fields(cls)}


@dataclasses.dataclass(frozen=True, init=False)
class SimSetup:
    """Static description of a run: the parts (see the module doc), each field also by its own name.

    ``SimSetup(system=..., solver=..., save=..., bounds=..., adjoint=..., **fields)``: a part not given is its
    default; ``fields`` (any field of any part, by name) replace those of the parts given. Checks across parts: the
    backend named can run the configuration, the sensor delay has a sampled controller, the chatter cut-off is below
    the Nyquist frequency of dt.
    """

    system: System
    solver: Solver
    save: SaveAt
    bounds: Bounds
    adjoint: Adjoint

    def __init__(self, *, system=None, solver=None, save=None, bounds=None, adjoint=None, **fields):
        given = {"system": system, "solver": solver, "save": save, "bounds": bounds, "adjoint": adjoint}
        unknown = sorted(set(fields) - set(PART_OF))
        if unknown:
            raise TypeError(f"SimSetup got unknown field(s) {unknown}; the fields of its parts: {sorted(PART_OF)}")
        for name, cls in PARTS.items():
            part = cls() if given[name] is None else given[name]
            if not isinstance(part, cls):
                raise TypeError(f"SimSetup.{name} must be a {cls.__name__}, got {type(part).__name__}")
            mine = {k: v for k, v in fields.items() if PART_OF[k] == name}
            object.__setattr__(self, name, dataclasses.replace(part, **mine) if mine else part)
        self._check()

    def _check(self):
        if self.kernel in (backends.FUSED, backends.GENERATED):
            why = backends.unsupported_setup(self)
            if why is not None:
                raise ValueError(
                    f'sim.kernel = "{self.kernel}" cannot run this configuration: {why}; use "auto" or "xla"'
                )
        if self.realism.delay > 0 and self.control_every == 0:
            raise ValueError("sensor.delay needs a sampled controller (sim.control_period > 0)")
        if not (0 < self.chatter_cutoff < 0.5 / self.dt):
            raise ValueError(
                f"sim.chatter_cutoff must be in (0, 1 / (2 dt)) = (0, {0.5 / self.dt:g}) Hz, got {self.chatter_cutoff}"
            )


class _Field:
    """A field of a part by its own name: ``setup.dt`` is ``setup.solver.dt``; on the class, ``SimSetup.dt`` is the
    default (as on a plain dataclass)."""

    def __init__(self, part: str, name: str):
        self.part, self.name = part, name
        self.__doc__ = f"``{part}.{name}``"

    def __get__(self, obj, owner=None):
        if obj is None:
            return getattr(PARTS[self.part], self.name)
        return getattr(getattr(obj, self.part), self.name)

    def __set__(self, obj, value):
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {self.name!r}")


for _name, _part in PART_OF.items():  # setup.dt is setup.solver.dt, and so on for every field of every part
    setattr(SimSetup, _name, _Field(_part, _name))
del _name, _part
