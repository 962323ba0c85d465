"""Closed-loop simulation in ``lax.scan``: plant + controller, fixed step, divergence carried as data.

A run is ``simulate(setup, scenario)``:

* ``setup`` (:class:`SimSetup`, static): model variant, controller kind, integrator, dt, number of steps,
  what to save. Changing it recompiles; changing ``scenario`` never does.
* ``scenario`` (:class:`Scenario`, a pytree of arrays): plant parameters, the controller's model
  parameters, gains, estimate factors and initial state. Batch it and ``vmap`` at the edge.

The state is (z, zdot, theta_k). After every step the new state is checked (finite, |q| and |zdot| within
bounds); the first failure sets ``status`` and ``t_fail`` and freezes the state, so a diverged sample
keeps producing finite numbers and never spreads NaN through a batch.

There is one loop for every configuration. Options beyond the paper (docs/realism.md): ``SimSetup.realism``
(static: actuator model, sensor noise on/off, measurement delay, disturbance kind) and ``Scenario.realism``
(their arrays, :class:`~afsmc_jax.core.realism.Realism`; None, the default, means all neutral). The loop composes them
as a chain of :class:`~afsmc_jax.core.options.Option` pieces, each over its own part of the carry (the actuator lag's
output, the wind filter, the delay ring buffer beside (z, zdot, theta_k)); the paper is the empty chain.
``Solution.u`` and the metrics of u are the generalised forces applied to the plant (after saturation and lag),
not the command.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import backends, dynamics, integrators, metrics, model, nmode
from afsmc_jax.core.controllers import ControlOutput, control, project_theta
from afsmc_jax.core.options import Context, Option, options_of
from afsmc_jax.core.params import BoomParams, Estimate, Gains
from afsmc_jax.core.realism import Realism
from afsmc_jax.core.reference import reference_of
from afsmc_jax.core.setup import SimSetup
from afsmc_jax.core.solution import STATUS_BOUND, STATUS_NONFINITE, STATUS_OK, Solution


class Scenario(NamedTuple):
    """Array inputs of one run (batch any leaf with vmap)."""

    plant: BoomParams
    model: BoomParams  # the controller's model of the plant (nominal parameters)
    gains: Gains
    estimate: Estimate
    z0: jax.Array  # (6,)
    zdot0: jax.Array  # (6,)
    realism: Realism | None = None  # arrays of the options beyond the paper; None: the paper (all off)


@jax.named_scope("status")
def _healthy(x) -> jax.Array:
    z, zdot, theta = x
    ok = jnp.all(jnp.isfinite(z), axis=0) & jnp.all(jnp.isfinite(zdot), axis=0)
    nb = z.ndim - 1  # the batch axes, trailing on every leaf
    for leaf in jax.tree_util.tree_leaves(theta):  # the controller's state (theta_k of the paper's family)
        ok = ok & jnp.all(jnp.isfinite(leaf), axis=tuple(range(leaf.ndim - nb)))
    return ok


@jax.named_scope("status")
def _in_bounds(setup: SimSetup, x) -> jax.Array:
    z, zdot, _ = x
    return (jnp.max(jnp.abs(z[2:]), axis=0) <= setup.max_deflection) & (
        jnp.max(jnp.abs(zdot), axis=0) <= setup.max_rate
    )


def _check_and_freeze(setup: SimSetup, status, t_fail, t, x_next, x, aux_next=None, aux=None):
    """Status and t_fail after the step from x to x_next; a sample that has failed keeps its last good state.

    The first failure (non-finite, or |q| / |zdot| beyond the bounds) sets status and t_fail = t + dt and freezes
    (x, aux), so a diverged sample goes on producing finite numbers and never spreads NaN through a batch.
    """
    finite = _healthy(x_next)
    ok = finite & _in_bounds(setup, x_next)
    fail_now = (status == STATUS_OK) & ~ok
    status = jnp.where(fail_now, jnp.where(finite, STATUS_BOUND, STATUS_NONFINITE), status)
    t_fail = jnp.where(fail_now, t + setup.dt, t_fail)
    keep = status == STATUS_OK
    x, aux = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), (x_next, aux_next), (x, aux))
    return x, aux, status, t_fail


def _scan_metrics_only(setup: SimSetup, step, carry):
    """Run ``step(state) -> state`` over every step, keeping no trajectory; checkpointed if asked (SimSetup)."""
    n = setup.n_steps
    if setup.checkpoint >= n:
        step_ckpt = jax.checkpoint(lambda c, _: (step(c), None), prevent_cse=False)
        return jax.lax.scan(step_ckpt, carry, None, length=n, unroll=setup.unroll)[0]
    if setup.checkpoint > 0:
        k = setup.checkpoint
        n_blocks, n_tail = divmod(n, k)
        step_ckpt = jax.checkpoint(lambda c, _: (step(c), None))

        @jax.checkpoint
        def ck_block(c, _):
            return jax.lax.scan(step_ckpt, c, None, length=k, unroll=setup.unroll)[0], None

        carry, _ = jax.lax.scan(ck_block, carry, None, length=n_blocks)
        if n_tail:
            carry, _ = jax.lax.scan(step_ckpt, carry, None, length=n_tail)
        return carry
    return jax.lax.scan(lambda c, _: (step(c), None), carry, None, length=n, unroll=setup.unroll)[0]


STEP_STORE_BUDGET = 2**30  # bytes: what checkpoint_for lets the stored steps of a reverse-mode gradient take
# Forward mode costs one tangent per parameter, reverse mode about a constant. Through the XLA loop, with p
# tangents jacfwd took (2.6 + 0.85 p) forward runs and the reverse-mode gradient 6.3 (64 samples x 2000 steps,
# float64, 2 cores; afsmc bench measures both), so "auto" modes use forward mode up to this many parameters there.
FORWARD_MAX_TANGENTS = 4


def forward_max_tangents(setup: SimSetup, sc: Scenario | None = None) -> int:
    """The most parameters for which a mode "auto" (tune, worstcase, min-max) takes forward mode: 0 where a native
    backend with a reverse mode of its own runs the configuration -- the fused step (its adjoint kernel, 5.7 forward
    runs at 64 x 2000, while forward mode goes through the XLA step's derivatives, 17 forward runs for one tangent:
    afsmc bench) or the generated kernel (its generated adjoint: 4.8 of its forward runs at 64 x 2000, 4.6 at
    256 x 10,000, float64, the paper's loop; forward mode through the XLA step's jvp); else
    :data:`FORWARD_MAX_TANGENTS`. Without ``sc`` the scenario's checks (modes, dtype, the build) are not made."""
    if setup.kernel != "xla":
        rev = dataclasses.replace(setup, reverse=True)
        for name in backends.auto() if setup.kernel == "auto" else (setup.kernel,):
            why = backends.unsupported(rev, sc, name) if sc is not None else backends.unsupported_setup(rev, name)
            if why is None:
                return 0
    return FORWARD_MAX_TANGENTS


def remat_text(setup: SimSetup) -> str:
    """How a reverse-mode gradient of ``setup`` rematerialises the loop, in words (reports)."""
    if setup.checkpoint >= setup.n_steps:
        return "every step rematerialised, the state of every step stored"
    if setup.checkpoint > 0:
        return f"nested checkpointing, blocks of {setup.checkpoint} steps"
    return "no checkpointing, every intermediate of every step stored"


def step_state_bytes(setup: SimSetup, sc: Scenario) -> int:
    """Bytes of one step's state of ``sc`` (with its batch, if it has one): the loop state (z, zdot, theta_k) and the
    options' states. Nothing is computed (``jax.eval_shape``)."""
    lp = _loop_pieces(setup, sc)
    theta0, ctx = _start(lp, sc)
    shapes = jax.eval_shape(lambda: (sc.z0, sc.zdot0, theta0, lp.opt.ode_init(ctx), lp.opt.init(ctx)))
    return sum(int(np.prod(x.shape)) * jnp.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(shapes))


def checkpoint_for(setup: SimSetup, sc: Scenario, samples: int = 1, budget: int = STEP_STORE_BUDGET) -> int:
    """The ``SimSetup.checkpoint`` of a reverse-mode gradient of this run: n_steps (every step rematerialised, the
    inputs of every step stored: the fastest) when n_steps times the bytes of one step's state fits ``budget``,
    else round(sqrt(n_steps)) (nested blocks: memory O(sqrt(n)) for one more forward pass).

    One step's state is the loop state (z, zdot, theta_k) and the options' states of ``sc`` (with its batch, if it
    has one) times ``samples`` (the batch of a gradient whose ``sc`` is one sample); XLA stores about that per step
    (``afsmc bench`` measures both variants and this estimate side by side). Nothing is compiled."""
    if setup.n_steps * step_state_bytes(setup, sc) * samples <= budget:
        return setup.n_steps
    return max(1, round(float(np.sqrt(setup.n_steps))))


def _zero_output(theta0, z0, n_ctrl: int) -> ControlOutput:
    """The held controller output before the first sample: zeros shaped like (u, s, k, state_dot); u is the plant's
    (like z0), s and k the controller's (n_ctrl axes)."""
    zc = jnp.zeros((n_ctrl, *z0.shape[1:]), z0.dtype)
    return ControlOutput(u=jnp.zeros_like(z0), s=zc, k=zc, state_dot=jax.tree_util.tree_map(jnp.zeros_like, theta0))


def _realism_leaves(sc: Scenario, batch: tuple) -> Realism:
    """sc.realism, or neutral defaults; leaves without the batch axes get trailing unit axes (batch-last)."""
    r = sc.realism if sc.realism is not None else Realism()
    nd = jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.ndim, Realism()))
    leaves, treedef = jax.tree_util.tree_flatten(r)
    fix = [
        jnp.reshape(x, np.shape(x) + (1,) * len(batch)) if (batch and np.ndim(x) == n) else x
        for x, n in zip(leaves, nd, strict=True)
    ]
    return jax.tree_util.tree_unflatten(treedef, fix)


class _Loop(NamedTuple):
    """The pieces of one run, built once from (setup, scenario) and shared by the loop and the step-size estimate.

    ctl(t, z_meas, zdot_meas, theta) -> ControlOutput: the control law with its options;
    opt: the chain of options beyond the paper (:mod:`afsmc_jax.core.options`; the empty chain for the paper);
    rhs(i, opt_state) -> f(t, y) with y = (z, zdot, theta, ode): the continuous closed loop during step i;
    project(theta): theta after a step (the projection's clip; the identity without it).
    """

    ctl: object
    opt: Option
    rhs: object
    project: object
    realism: Realism
    modes: int  # the controller's modes per beam (its s, k and gains have 2 + 2 modes rows)
    law: object  # the Controller (core/controllers.py)


def _loop_pieces(setup: SimSetup, sc: Scenario) -> _Loop:
    batch = sc.z0.shape[1:]
    dynamics.check_variant(setup.plant_model, dynamics.modes_of(sc.z0), "plant.model")
    r = _realism_leaves(sc, batch)
    ctrl = setup.controller
    copts = r.control
    opt = options_of(setup.realism, r, setup.control_every, jnp.asarray(setup.dt, sc.z0.dtype))

    def ctl(t, z, zdot, theta):
        return control(ctrl, sc.gains, sc.estimate, sc.model, reference_of(setup), t, z, zdot, theta, copts)

    def accel(t, z, zdot, u, state):
        F = opt.force(state, t, sc.plant, z)
        f = u if F is None else u + F
        return dynamics.acceleration(opt.plant(sc.plant, t), z, zdot, f, setup.plant_model)

    def rhs(i, state):
        def f(t, y):
            z, zdot, theta, ode = y
            # a continuous controller measures at every stage; the noise of step i is held over its stages
            zm, zdm, _ = opt.measure(state, i, True, z, zdot)
            out = ctl(t, zm, zdm, theta)
            u, dode = opt.actuate(ode, out.u)
            return (zdot, accel(t, z, zdot, u, state), out.state_dot, dode), out._replace(u=u)

        return f, accel

    return _Loop(ctl, opt, rhs, lambda theta: project_theta(ctrl, copts, theta), r, ctrl.modes, ctrl.law)


def _start(lp: _Loop, sc: Scenario):
    """The controller's state at t = 0 (theta_k = 0 for the paper's family) and the Context the options' init
    functions read (the first command only if asked for). The controller's outputs are checked against the shapes
    the loop needs here, before anything is computed (``jax.eval_shape``)."""
    dtype, batch = sc.z0.dtype, sc.z0.shape[1:]
    idx = dynamics.controller_index(dynamics.modes_of(sc.z0), lp.modes)
    theta0 = lp.law.init(sc.gains, sc.z0[idx], sc.zdot0[idx])
    _check_outputs(lp, sc, theta0, len(idx))
    first_u = lambda: lp.ctl(jnp.asarray(0.0, dtype), sc.z0, sc.zdot0, theta0).u  # noqa: E731
    return theta0, Context(sc.z0, sc.zdot0, first_u, batch, dtype)


def _check_outputs(lp: _Loop, sc: Scenario, theta0, n_ctrl: int) -> None:
    """A controller whose outputs have the wrong shape or dtype is refused by name before any compute."""
    out = jax.eval_shape(lambda: lp.ctl(jnp.asarray(0.0, sc.z0.dtype), sc.z0, sc.zdot0, theta0))
    name, batch, dtype = lp.law.name, sc.z0.shape[1:], sc.z0.dtype
    want = {"u": sc.z0.shape, "s": (n_ctrl, *batch), "k": (n_ctrl, *batch)}
    for field, shape in want.items():
        got = getattr(out, field)
        if getattr(got, "shape", None) != shape or got.dtype != dtype:
            raise ValueError(
                f"controller {name!r}: control() returned {field} of shape {getattr(got, 'shape', None)} and dtype "
                f"{getattr(got, 'dtype', None)}; the loop needs {shape} {dtype} (z has {sc.z0.shape})"
            )
    s0, d0 = jax.eval_shape(lambda: theta0), out.state_dot
    if jax.tree_util.tree_structure(s0) != jax.tree_util.tree_structure(d0) or any(
        a.shape != b.shape or a.dtype != b.dtype
        for a, b in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(d0), strict=True)
    ):
        shapes = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), (s0, d0))
        raise ValueError(
            f"controller {name!r}: control() returned state_dot {shapes[1]}, which must be shaped like the state "
            f"init() gave, {shapes[0]}"
        )


def modal_split(sc: Scenario, n_ctrl: int):
    """(rot, lin) of the ``"rk4_split"`` step (API only, measured in experiments/modes.py; integrators.SPLIT):
    the undamped stiffness of the plant's modes that a controller of ``n_ctrl`` modes per beam does not model,
    q_j'' = -omega_j^2 q_j with omega_j^2 = K_j / M_j (nmode's modal stiffness and mass, per sample). ``lin(x)`` is
    that linear part of d/dt x for a state x = (z, zdot, ...), ``rot(x, h)`` its exact flow (a rotation of each
    (q_j, qdot_j / omega_j)); every other coordinate and state is left to RK4. What is left for RK4 on those modes
    is the inertial coupling with the joints (D's H block), the damping and the forces."""
    n = dynamics.modes_of(sc.z0)
    idx = np.setdiff1d(np.arange(2 + 2 * n), dynamics.controller_index(n, n_ctrl))
    if idx.size == 0:
        raise ValueError(
            f'sim.method = "rk4_split" splits off the modes the controller does not model, and controller.modes = '
            f"{n_ctrl} models all of plant.modes = {n}: use rk4, or a plant with more modes"
        )
    w2 = (nmode.modal_stiffness(sc.plant, n) / nmode.modal_mass(sc.plant, n))[idx - 2]  # (m, batch...)
    w = jnp.sqrt(w2)

    def lin(x):
        z, zdot = x[0], x[1]
        dz = jnp.zeros_like(z).at[idx].set(zdot[idx])
        dzd = jnp.zeros_like(zdot).at[idx].set(-w2 * z[idx])
        return (dz, dzd, *jax.tree_util.tree_map(jnp.zeros_like, tuple(x[2:])))

    def rot(x, h):
        z, zdot = x[0], x[1]
        c, s_ = jnp.cos(w * h), jnp.sin(w * h)
        q, v = z[idx], zdot[idx]
        z = z.at[idx].set(c * q + s_ * v / w)
        zdot = zdot.at[idx].set(c * v - w * s_ * q)
        return (z, zdot, *x[2:])

    return rot, lin


def closed_loop_rhs(setup: SimSetup, sc: Scenario):
    """f(t, (z, zdot, theta, ode)) -> (d/dt state, ControlOutput): the continuous closed loop of the run at step 0,
    with every option of ``setup`` (ode: the options' continuous states, e.g. the actuator lag's output), and
    x0(): the initial (z, zdot, theta, ode). The step-size estimate linearises it."""
    lp = _loop_pieces(setup, sc)
    theta0, ctx = _start(lp, sc)
    state0 = lp.opt.init(ctx)
    f, _ = lp.rhs(jnp.asarray(0), state0)
    return f, (sc.z0, sc.zdot0, theta0, lp.opt.ode_init(ctx))


def _record(sc, t, x, out):
    z, zdot, theta = x
    u, s, k = out
    return dict(
        t=t + jnp.zeros_like(z[0]),
        z=z,
        zdot=zdot,
        u=u,
        s=s,
        k=k,
        theta_k=theta,
        platform=model.platform_position(sc.plant, z),
    )


class LoopState(NamedTuple):
    """The loop's state between two steps, by name: what :func:`step` maps to the next one.

    Shapes for one sample; a batch adds its axes at the end of every leaf (batch-last, as inside :func:`run`).

    z: (n,) generalised coordinates [rad, rad, m, ...] (n = 2 + 2 plant.modes); zdot: (n,) their rates;
    controller: the controller's state (any pytree, ``Controller.init``): theta_k, (2 + 2 controller.modes, N_RULES),
    the adaptive fuzzy consequents (eq. 9) [unit of k], for the paper's family; () for a stateless law;
    ode: the options' continuous states, integrated with the plant (the actuator lag's output; () without);
    options: the options' discrete states (the noise key, the delay ring buffer, the wind filter; () without);
    status: int32 ``STATUS_*``; t_fail [s]: the time of the first failure (inf while ok);
    metrics: the running reductions (:class:`~afsmc_jax.core.solution.Metrics`);
    held: a sampled controller's output held between its samples (ControlOutput; zeros before the first);
    i: int32, the index of the next step: the state is at t = i dt.
    """

    z: jax.Array
    zdot: jax.Array
    controller: object
    ode: object
    options: object
    status: jax.Array
    t_fail: jax.Array
    metrics: object
    held: ControlOutput
    i: jax.Array


class _Stepper(NamedTuple):
    """The loop of one (setup, scenario), built once: ``init() -> LoopState``, ``step(LoopState) -> LoopState``,
    ``output(LoopState) -> ControlOutput`` (the output of the step that starts at a state, recomputed from it) and
    ``steps(LoopState, n) -> LoopState`` (n steps: a scan of ``step``, or one call of a backend that runs whole
    chunks)."""

    init: object
    step: object
    output: object
    steps: object
    whole: bool = False  # steps() is one call of a backend that differentiates (and checkpoints) it itself


def _stepper(setup: SimSetup, sc: Scenario) -> _Stepper:
    """The step of (setup, sc), with everything that does not change between steps (the loop's pieces, the fused
    kernel's constants) computed once, outside the step."""
    dtype = sc.z0.dtype
    batch = sc.z0.shape[1:]
    lp = _loop_pieces(setup, sc)
    opt, ctl = lp.opt, lp.ctl
    if setup.method in integrators.SPLIT:
        method = integrators.strang(integrators.SPLIT[setup.method], *modal_split(sc, lp.modes))
    else:
        method = integrators.METHODS[setup.method]

    def step_method(f, t, x, h):
        # the right-hand side as one jit: traced once and called at every stage (a jaxpr a quarter the size for RK4,
        # and 8-35 % less time to trace and lower a run); XLA inlines the calls, so the compiled step is the same
        return method(jax.jit(f), t, x, h)

    dt = jnp.asarray(setup.dt, dtype)
    native = backends.choose(setup, sc)  # a native step where one runs this configuration (core/backends.py)
    chunk = None
    if native is not None and native.make_steps is not None:  # whole chunks of steps in one call

        def xla_steps(sc_, st, n):  # closes over nothing traced (the jvp rule)
            one = _stepper(dataclasses.replace(setup, kernel="xla"), sc_).step
            return jax.lax.scan(lambda c, _: (one(c), None), st, None, length=n)[0]

        chunk = native.make_steps(setup, sc, xla_steps)
        native = None
    if native is not None:

        def xla_step(sc_, t, i, state, ode, x, status, t_fail):  # closes over nothing traced (the jvp rule)
            f, _ = _loop_pieces(setup, sc_).rhs(i, state)
            (z1, zd1, th1, _), out = step_method(f, t, (*x, ode), jnp.asarray(setup.dt, dtype))
            x1, _, status, t_fail = _check_and_freeze(setup, status, t_fail, t, (z1, zd1, th1), x)
            return x1, status, t_fail, (out.u, out.s)

        native_step = native.make_step(setup, sc, xla_step)

        def fused_step(x, ode, state, t, i, status, t_fail):
            """(x, ode, state after the step, checked and frozen; status; t_fail; the output at the step start)"""
            x1, status, t_fail, (u, s) = native_step(x, ode, state, t, i, status, t_fail)
            return x1, ode, state, status, t_fail, ControlOutput(u=u, s=s, k=None, state_dot=None)

    else:
        fused_step = None

    def sample(x, state, t, i, held):
        """A sampled controller's (held output, option state, theta) after step i's sample instant, if it is one:
        the measurement is taken and the controller evaluated there only (zero-order hold in between), and
        theta is updated there by Euler over the sample period."""
        z, zdot, theta = x
        now = (i % setup.control_every) == 0
        zm, zdm, state = opt.measure(state, i, now, z, zdot)
        new = ctl(t, zm, zdm, theta)
        held = jax.tree_util.tree_map(lambda a, b: jnp.where(now, a, b), new, held)
        # project: the identity but for the projection of afsmc's theta_k (the only state it may act on)
        theta = jax.tree_util.tree_map(
            lambda th, d: jnp.where(now, lp.project(th + dt * setup.control_every * d), th), theta, new.state_dot
        )
        return held, state, theta

    def plant_step(x, ode, state, t, i, held):
        """One step from (x, ode, state) at t = i dt: (x_next, ode_next, state_next, output at the step start, held).

        The output's u is the u applied to the plant (after the actuator)."""
        z, zdot, theta = x
        f, accel = lp.rhs(i, state)
        if setup.control_every == 0:
            # Continuous controller inside the right-hand side (as in Simulink).
            (z1, zd1, th1, ode1), out = step_method(f, t, (z, zdot, theta, ode), dt)
            return (z1, zd1, lp.project(th1)), ode1, opt.update(state, i), out, held
        held, state, theta = sample(x, state, t, i, held)

        def g(tt, y):
            u, dode = opt.actuate(y[2], held.u)
            return (y[1], accel(tt, y[0], y[1], u, state), dode), u

        (z1, zd1, ode1), u = step_method(g, t, (z, zdot, ode), dt)
        return (z1, zd1, theta), ode1, opt.update(state, i), held._replace(u=u), held

    def output(st: LoopState) -> ControlOutput:
        t, x = st.i.astype(dtype) * dt, (st.z, st.zdot, st.controller)
        if setup.control_every == 0:
            f, _ = lp.rhs(st.i, st.options)
            return f(t, (*x, st.ode))[1]
        held, _, _ = sample(x, st.options, t, st.i, st.held)
        return held._replace(u=opt.actuate(st.ode, held.u)[0])

    def step(st: LoopState) -> LoopState:
        if chunk is not None:
            return chunk(st, 1)
        x, ode, state, status, t_fail, met, held, i = (st.z, st.zdot, st.controller), *st[3:]
        t = i.astype(dtype) * dt
        if fused_step is not None:  # the kernel steps, checks and freezes; the metrics read the status before
            use = (status == STATUS_OK) & (t >= setup.transient)
            x1, ode, state, status1, t_fail, out = fused_step(x, ode, state, t, i, status, t_fail)
            met = metrics.update(setup, met, use, met.n == 0, sc.plant, t, x[0], out.u, out.s)
            return LoopState(*x1, ode, state, status1, t_fail, met, held, i + 1)
        x_next, ode_next, state_next, out, held = plant_step(x, ode, state, t, i, held)
        use = (status == STATUS_OK) & (t >= setup.transient)
        met = metrics.update(setup, met, use, met.n == 0, sc.plant, t, x[0], out.u, out.s)
        x, (ode, state), status, t_fail = _check_and_freeze(
            setup, status, t_fail, t, x_next, x, (ode_next, state_next), (ode, state)
        )
        return LoopState(*x, ode, state, status, t_fail, met, held, i + 1)

    def init_state() -> LoopState:
        theta0, ctx = _start(lp, sc)
        return LoopState(
            z=sc.z0,
            zdot=sc.zdot0,
            controller=theta0,
            ode=opt.ode_init(ctx),
            options=opt.init(ctx),
            status=jnp.full(batch, STATUS_OK, jnp.int32),
            t_fail=jnp.full(batch, jnp.inf, dtype),
            metrics=metrics.init(dtype, batch, dynamics.modes_of(sc.z0), setup.controller.modes),
            held=_zero_output(theta0, sc.z0, 2 + 2 * lp.modes),
            i=jnp.zeros((), jnp.int32),
        )

    def steps(st: LoopState, n: int) -> LoopState:
        if chunk is not None:
            return chunk(st, n)
        return jax.lax.scan(lambda c, _: (step(c), None), st, None, length=n, unroll=setup.unroll)[0]

    return _Stepper(init_state, step, output, steps, whole=chunk is not None)


def init(setup: SimSetup, sc: Scenario) -> LoopState:
    """The loop's state at t = 0: the scenario's initial (z, zdot), theta_k = 0, the options' initial states, status
    ok and empty metrics. ``run`` is ``lax.scan`` of :func:`step` from it."""
    return _stepper(setup, sc).init()


def step(setup: SimSetup, sc: Scenario, state: LoopState) -> LoopState:
    """One step of the closed loop from ``state`` (at t = state.i dt) to the next: measure -> control -> actuate ->
    integrate the plant -> update the options' states -> metrics -> status and freeze (a failed sample keeps its last
    good state). Pure: jit it with ``setup`` static, loop it yourself, or scan it; :func:`run` is the scan of it and
    gives the same numbers bit for bit. Through the fused kernel where ``setup.kernel`` takes it (native/fused.py)."""
    return _stepper(setup, sc).step(state)


def steps(setup: SimSetup, sc: Scenario, state: LoopState, n: int) -> LoopState:
    """``n`` steps from ``state``: :func:`step` scanned, or one call of a backend that runs whole chunks (the
    generated kernel), with the same numbers as the scan of :func:`step` of that backend."""
    return _stepper(setup, sc).steps(state, n)


def solution(state: LoopState, traj: dict | None = None) -> Solution:
    """The :class:`Solution` of a loop that ended in ``state``; ``traj`` the recorded trajectory (None: none)."""
    traj = traj if traj is not None else dict.fromkeys(["t", "z", "zdot", "u", "s", "k", "theta_k", "platform"])
    return Solution(
        **traj,
        status=state.status,
        t_fail=state.t_fail,
        final=(state.z, state.zdot, state.controller),
        metrics=state.metrics,
    )


def run(setup: SimSetup, sc: Scenario) -> Solution:
    """The simulation of one sample, or of a batch on the trailing axes of every leaf: ``lax.scan`` of :func:`step`
    from :func:`init` over ``setup.n_steps`` steps (checkpointed or nested if ``setup.checkpoint`` asks), recording the
    trajectory every ``setup.save_every`` steps.

    One loop for every configuration. The options beyond the paper are the chain
    :func:`afsmc_jax.core.options.options_of` (static choices in ``setup.realism`` and ``setup.controller``); with all
    of them off it is the empty chain and the step is the paper's closed loop.
    """
    dtype = sc.z0.dtype
    loop = _stepper(setup, sc)
    carry = loop.init()

    if setup.save_every == 0:
        if setup.checkpoint == 0 or loop.whole:
            return solution(loop.steps(carry, setup.n_steps))
        return solution(_scan_metrics_only(setup, loop.step, carry))
    n_blocks, n_tail = divmod(setup.n_steps, setup.save_every)
    steps = loop.steps

    def block(c, _):
        # record the state at the block start (without its metrics); its outputs are recomputed from it below (cheap)
        return steps(c, setup.save_every), c._replace(metrics=None)

    carry, starts = jax.lax.scan(block, carry, None, length=n_blocks)
    if n_tail:
        carry = steps(carry, n_tail)
    # append the final state, with the output of the (not applied) step n_steps
    rec = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), starts, carry._replace(metrics=None))
    ts = rec.i.astype(dtype) * jnp.asarray(setup.dt, dtype)
    outs = jax.vmap(loop.output)(rec)
    traj = jax.vmap(lambda t, st, o: _record(sc, t, (st.z, st.zdot, st.controller), (o.u, o.s, o.k)))(ts, rec, outs)
    return solution(carry, traj)


simulate = jax.jit(run, static_argnums=0)
simulate.__doc__ = """Run one closed-loop simulation: :func:`run` jit-compiled with ``setup`` static.

``vmap`` it over a batched Scenario, or use :func:`afsmc_jax.core.batch.simulate_batch` (chunked, batch-last,
spread over devices). Scenario leaves with trailing batch axes (the batch-last layout) also work as they are."""
