"""Controllers of the folding-boom arm: the paper's sliding-mode family and the baselines the field compares.

A controller is a :class:`Controller`: a pair of pure functions in the style of optax's ``GradientTransformation``,
``init(gains, z, zdot) -> state`` and ``control(gains, model, t, z, zdot, reference, state) -> ControlOutput``
(u, s, k and d state / dt), with the gains it reads, their bounds and which of them a tuner may move. The loop
(:mod:`afsmc_jax.core.simulate`) integrates the controller's state with the plant's, continuously, or by Euler at
the sample instants of a sampled controller. The built-ins are in :data:`BUILTIN`; a user's controller is any
:class:`Controller`, passed as ``ControllerSpec(kind=controller)`` or named by import path
(``"package.module:factory"``, :func:`resolve`). docs/controllers.md has the laws, their sources and a worked example.

Sign conventions (the paper's are inconsistent between e = z_d - z and zdot_r = zdot - s; these are used
throughout the package)::

    e = z - z_d,  edot = zdot - zdot_d,  s = edot + lam e,
    zdot_r = zdot_d - lam e,  zddot_r = zddot_d - lam edot      (so zdot = zdot_r + s)

The paper's family shares u = D_hat zddot_r + C_hat zdot_r + B_hat - A s - k  (eqs. 4 and 5) and differs in k:

* ``afsmc``   -- k_i = theta_k_i^T xi(s_i), d theta_k_i / dt = gamma_i s_i xi(s_i), theta_k(0) = 0 (eqs. 7, 9);
* ``smc``     -- k = K sgn(s) (eq. 4);
* ``smc_sat`` -- k = K sat(s / phi), a boundary layer of width phi;
* ``fsmc``    -- the same fuzzy basis with fixed consequents theta_k_i = K_i alpha / max|alpha|
                 (for the paper's centres K [-1, -1/2, 0, 1/2, 1]): a smooth fuzzy approximation of K sat.

The baselines (u = D_hat a + C_hat zdot + B_hat, an inverse-dynamics law, unless said otherwise):

* ``sta``  -- super-twisting SMC: a = zddot_d - lam edot + w, w = -k1 |s|^(1/2) sgn(s) + v, dv/dt = -k2 sgn(s);
              with exact estimates s' = w, the unperturbed super-twisting algorithm (Levant 1993; Moreno and Osorio
              2012 for the Lyapunov function and its reaching-time bound);
* ``ntsm`` -- non-singular terminal SMC (Feng, Yu and Man 2002): s = e + |edot|^r sgn(edot) / beta, 1 < r < 2,
              a = zddot_d - (beta / r) |edot|^(2 - r) sgn(edot) - eta sgn(s);
* ``ctc``  -- computed torque with PD: a = zddot_d - 2 lam edot - lam^2 e, so with exact estimates
              e'' + 2 lam e' + lam^2 e = 0 and s = e' + lam e decays as exp(-lam t);
* ``pd``   -- a linear design on the linearised flexible model: u = B_hat(z) - D_hat(z_d)(wn^2 e + 2 zeta_d wn edot),
              PD with gravity (and elastic) compensation; the loop linearised about a constant z_d with exact
              estimates has the eigenvalues of s^2 + 2 zeta_d wn s + wn^2 on every axis.

D_hat = a_D D, C_hat = a_C C, B_hat = a_B B of the controller's model variant, evaluated at the measured state
(:class:`Model`). ``s`` is every controller's tracking surface (the reach metric reads it: edot + lam e for all but
``ntsm``), ``k`` its robust term (the switching term of the paper's family, w or the reaching term of ``sta`` and
``ntsm`` in the unit of zddot, zero for ``ctc`` and ``pd``).

Beyond the paper (all off by default; docs/realism.md), chosen statically in :class:`ControllerSpec` with their
array parameters in :class:`ControllerOptions`:

* ``actuated = "joints"`` -- only u1, u2 exist. The law is the same AFSMC on the rigid joint subsystem: the
  controller's model evaluated at q = qdot = 0 (the rigid-body 2x2 G, C, B with z_d's q = 0, so s_q = 0 and
  k_q = 0), u_q = 0. Optional deflection-rate feedback through the joints, u_theta += K_qd H_hat qdot with
  H_hat = a_D H the inertial coupling of the controller's model: the modes gain energy at the rate
  -(H qdot)^T theta_ddot, and the extra torque adds S^-1 K_qd H qdot to theta_ddot (S the joint inertia seen
  by a fast torque), so it drains them at K_qd (H qdot)^T S^-1 (H qdot) >= 0.
* adaptive-law modifications ``adaptation`` (a tuple of "sigma", "projection", "deadzone"), applied in that
  order to theta_dot = gamma s xi: sigma-modification - sigma theta (leakage); a dead zone (theta_dot = 0 on
  an axis where |s_i| < deadzone_i); projection onto the box |theta| <= theta_max (the outward component of
  theta_dot is removed on the face of the box; the simulator also clips theta after each step).
Shapes: z, zdot, s, k, u (6,); theta_k (6, 5) -- or (6, B), (6, 5, B) with a batch on the last axis
(see model.py: the code acts entrywise along the coordinate and rule axes).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import dynamics
from afsmc_jax.core.fuzzy import fuzzy_basis
from afsmc_jax.core.params import N_DOF, N_RULES, BoomParams, Estimate, Gains, pytree_dataclass

ACTUATED = ("all", "joints")
Reference = Callable[[jax.Array], tuple]
ADAPTATION_MODS = ("sigma", "projection", "deadzone")


class ControlOutput(NamedTuple):
    """What a control law returns at one instant (shapes for one sample; a batch adds trailing axes).

    u: (N,) generalised forces; s: (N,) the tracking surface; k: (N,) the robust term (see the module docstring);
    state_dot: d state / dt of the controller's state (a pytree shaped like it; () for a stateless controller)."""

    u: jax.Array
    s: jax.Array
    k: jax.Array
    state_dot: Any


@dataclasses.dataclass(frozen=True)
class Model:
    """The controller's model of the plant: its parameters, the estimate factors and the variant (not a pytree: it is
    built inside the loop from the scenario's arrays). Its terms act entrywise along trailing batch axes."""

    params: BoomParams
    estimate: Estimate
    variant: str

    def inverse(self, z, zdot, zdot_r, zddot_r) -> jax.Array:
        """a_D D(z) zddot_r + a_C C(z, zdot) zdot_r + a_B B(z): (N,) (the paper's equivalent control)."""
        Dz, Cv, B = dynamics.inverse_dynamics(self.params, z, zdot, zdot_r, zddot_r, self.variant)
        est = self.estimate
        return est.a_D * Dz + est.a_C * Cv + est.a_B * B

    def mass_times(self, z, a) -> jax.Array:
        """a_D D(z) a: (N,)."""
        Dz, _, _ = dynamics.inverse_dynamics(self.params, z, jnp.zeros_like(z), jnp.zeros_like(z), a, self.variant)
        return self.estimate.a_D * Dz

    def potential(self, z) -> jax.Array:
        """a_B B(z): the estimated gravity and elastic forces, (N,)."""
        zero = jnp.zeros_like(z)
        _, _, B = dynamics.inverse_dynamics(self.params, z, zero, zero, zero, self.variant)
        return self.estimate.a_B * B


class Controller(NamedTuple):
    """A control law as pure functions (hashable: it is part of the static setup; give it tuples, not lists).

    name: what reports call it;
    init(gains, z, zdot) -> state: the controller's state at t = 0 (any pytree of arrays; z, zdot (N, *batch) are the
    coordinates it measures, so shapes and dtype follow them);
    control(gains, model, t, z, zdot, reference, state) -> ControlOutput: the law at time t for the measured state,
    with ``model`` the :class:`Model` of its estimates and ``reference`` the (z_d, zdot_d, zddot_d) at t, each (N,)
    (with trailing unit axes against a batch); u, s and k must be shaped like z and state_dot like state;
    reads: the fields of ``gains`` it reads (a config key of another kind is refused, naming the key);
    bounds: ((name, low, high), ...) of the gains a tuner may move, ``tunable`` their names;
    gains: None (the built-ins): its gains are a :class:`~afsmc_jax.core.params.Gains`, which the config's
    controller keys build; or gains(n) -> its own gains pytree for n axes, the defaults a config run uses (the
    config's gain keys are then refused: they would not reach it)."""

    name: str
    init: Callable
    control: Callable
    reads: tuple = ()
    bounds: tuple = ()
    gains: Callable | None = None

    @property
    def tunable(self) -> tuple:
        return tuple(b[0] for b in self.bounds)


def gain_fields(gains) -> tuple[str, ...]:
    """The field names of a gains pytree: a dataclass (as :class:`~afsmc_jax.core.params.Gains`) or a NamedTuple."""
    if dataclasses.is_dataclass(gains):
        return tuple(f.name for f in dataclasses.fields(gains))
    if hasattr(gains, "_fields"):
        return tuple(gains._fields)
    raise TypeError(f"a gains pytree must be a dataclass or a NamedTuple, got {type(gains).__name__}")


def per_axis_fields(gains, n: int) -> tuple[str, ...]:
    """The fields of a gains pytree that hold one value per axis, shape (n,): what a config or a sample may set."""
    return tuple(k for k in gain_fields(gains) if np.shape(getattr(gains, k)) == (n,))


def replace_gains(gains, **fields):
    """``gains`` with ``fields`` replaced (a dataclass or a NamedTuple)."""
    return dataclasses.replace(gains, **fields) if dataclasses.is_dataclass(gains) else gains._replace(**fields)


def _zeros_state(gains, z, zdot):
    """theta_k = 0, (N, N_RULES, *batch): the paper's family (the non-adaptive kinds keep it at zero)."""
    return jnp.zeros((z.shape[0], N_RULES, *z.shape[1:]), z.dtype)


def _no_state(gains, z, zdot):
    return ()


def _sliding(gains, z, zdot, reference):
    zd, zdd, zddd = reference
    e = z - zd
    edot = zdot - zdd
    return e, edot, edot + gains.lam * e, zddd


def _smc_family(switch) -> Callable:
    """The control function of a kind of the paper's family: u = u_hat - A s - k with k, theta_dot =
    switch(gains, s, theta)."""

    def control(gains, model, t, z, zdot, reference, theta):
        zd, zdd, zddd = reference
        e = z - zd
        edot = zdot - zdd
        s = edot + gains.lam * e
        zdot_r = zdd - gains.lam * e
        zddot_r = zddd - gains.lam * edot
        u_hat = model.inverse(z, zdot, zdot_r, zddot_r)
        k, theta_dot = switch(gains, s, theta)
        u = u_hat - gains.A * s - k
        return ControlOutput(u=u, s=s, k=k, state_dot=theta_dot)

    return control


def _k_smc(gains, s, theta):
    return gains.K * jnp.sign(s), jnp.zeros_like(theta)


def _k_sat(gains, s, theta):
    return gains.K * jnp.clip(s / gains.phi, -1.0, 1.0), jnp.zeros_like(theta)


def _k_fsmc(gains, s, theta):
    xi = fuzzy_basis(s, gains.centers, gains.widths)
    scale = jnp.max(jnp.abs(gains.centers), axis=1, keepdims=True)
    theta_fixed = gains.K[:, None] * gains.centers / scale
    return jnp.sum(theta_fixed * xi, axis=1), jnp.zeros_like(theta)


def _k_afsmc(gains, s, theta):
    xi = fuzzy_basis(s, gains.centers, gains.widths)
    k = jnp.sum(theta * xi, axis=1)
    return k, gains.gamma[:, None] * s[:, None] * xi


def _spow(x, r):
    """sgn(x) |x|^r, with a derivative of 0 (in x and in r) at x = 0 instead of inf * 0 (r < 1) or log(0) (in r)."""
    zero = x == 0
    a = jnp.where(zero, 1.0, jnp.abs(x))
    return jnp.where(zero, 0.0, jnp.sign(x) * a**r)


def _sta(gains, model, t, z, zdot, reference, v):
    e, edot, s, zddd = _sliding(gains, z, zdot, reference)
    w = -gains.k1 * _spow(s, 0.5) + v
    u = model.inverse(z, zdot, zdot, zddd - gains.lam * edot + w)
    return ControlOutput(u=u, s=s, k=w, state_dot=-gains.k2 * jnp.sign(s))


def _ntsm(gains, model, t, z, zdot, reference, state):
    zd, zdd, zddd = reference
    e, edot = z - zd, zdot - zdd
    s = e + _spow(edot, gains.power) / gains.beta
    w = -gains.eta * jnp.sign(s)
    a = zddd - gains.beta / gains.power * _spow(edot, 2.0 - gains.power) + w
    return ControlOutput(u=model.inverse(z, zdot, zdot, a), s=s, k=w, state_dot=())


def _ctc(gains, model, t, z, zdot, reference, state):
    e, edot, s, zddd = _sliding(gains, z, zdot, reference)
    a = zddd - 2.0 * gains.lam * edot - gains.lam**2 * e
    return ControlOutput(u=model.inverse(z, zdot, zdot, a), s=s, k=jnp.zeros_like(s), state_dot=())


def _pd(gains, model, t, z, zdot, reference, state):
    e, edot, s, _ = _sliding(gains, z, zdot, reference)
    zd = jnp.broadcast_to(reference[0], z.shape)
    fb = model.mass_times(zd, gains.wn**2 * e + 2.0 * gains.zeta_d * gains.wn * edot)
    return ControlOutput(u=model.potential(z) - fb, s=s, k=jnp.zeros_like(s), state_dot=())


# The default box [low, high] of a tuner (studies/tune) for each gain a built-in reads.
GAIN_BOUNDS = {
    "lam": (1.0, 1.0e4),
    "A": (1.0e2, 1.0e7),
    "K": (1.0, 1.0e7),
    "phi": (1.0e-3, 10.0),
    "gamma": (1.0e-3, 1.0e3),
    "widths": (1.0e-3, 10.0),
    "k1": (1.0e-2, 1.0e4),
    "k2": (1.0e-2, 1.0e6),
    "beta": (1.0e-2, 1.0e4),
    "eta": (1.0e-3, 1.0e4),
    "wn": (1.0e-2, 1.0e3),
    "zeta_d": (1.0e-2, 10.0),
}


def _bounds(*names):
    return tuple((n, *GAIN_BOUNDS[n]) for n in names)


def _family(kind, switch, reads):
    tuned = tuple(n for n in reads if n != "centers")  # the centres' spacing has its own box (studies/tune)
    return Controller(kind, _zeros_state, _smc_family(switch), reads, _bounds(*tuned))


BUILTIN: dict[str, Controller] = {
    "afsmc": _family("afsmc", _k_afsmc, ("lam", "A", "gamma", "centers", "widths")),
    "smc": _family("smc", _k_smc, ("lam", "A", "K")),
    "smc_sat": _family("smc_sat", _k_sat, ("lam", "A", "K", "phi")),
    "fsmc": _family("fsmc", _k_fsmc, ("lam", "A", "K", "centers", "widths")),
    "sta": Controller("sta", lambda g, z, zd: jnp.zeros_like(z), _sta, ("lam", "k1", "k2"), _bounds("lam", "k1", "k2")),
    "ntsm": Controller("ntsm", _no_state, _ntsm, ("beta", "power", "eta"), _bounds("beta", "eta")),
    "ctc": Controller("ctc", _no_state, _ctc, ("lam",), _bounds("lam")),
    # pd reads lam for its s only (the reach metric's surface), not for its law
    "pd": Controller("pd", _no_state, _pd, ("lam", "wn", "zeta_d"), _bounds("wn", "zeta_d")),
}
KINDS = tuple(BUILTIN)


def resolve(kind) -> Controller:
    """The :class:`Controller` of ``kind``: a built-in's name, ``"package.module:factory"`` (the factory, called with
    no arguments, returns a Controller; this imports and runs the user's code), or a Controller itself."""
    if isinstance(kind, Controller):
        return kind
    if not isinstance(kind, str):
        raise ValueError(f"controller.kind must be a name, an import path or a Controller, got {type(kind).__name__}")
    if kind in BUILTIN:
        return BUILTIN[kind]
    if ":" not in kind:
        close = difflib.get_close_matches(kind, KINDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"controller.kind must be one of {KINDS} or an import path 'package.module:factory', got {kind!r}{hint}"
        )
    module, _, attr = kind.partition(":")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"controller.kind = {kind!r}: cannot import it ({exc})") from None
    law = factory() if callable(factory) and not isinstance(factory, Controller) else factory
    if not isinstance(law, Controller):
        raise ValueError(f"controller.kind = {kind!r} gives a {type(law).__name__}, not an afsmc_jax Controller")
    return law


def kind_name(kind) -> str:
    """The name reports give the kind (a built-in's name, an import path, or a Controller's name)."""
    return kind.name if isinstance(kind, Controller) else str(kind)


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static choices of the controller: its kind (a built-in's name, an import path or a :class:`Controller`) and
    the model variant of D_hat, C_hat, B_hat."""

    kind: Any = "afsmc"
    model: str = "consistent"
    actuated: str = "all"  # "all" (paper) or "joints" (u1, u2 only)
    adaptation: tuple = ()  # adaptive-law modifications, a subset of ADAPTATION_MODS
    modes: int = 2  # modes per beam in the controller's model (its gains, s, theta: 2 + 2 modes axes)

    def __post_init__(self):
        if self.actuated not in ACTUATED:
            raise ValueError(f"controller.actuated must be one of {ACTUATED}, got {self.actuated!r}")
        object.__setattr__(self, "adaptation", tuple(self.adaptation))
        for mod in self.adaptation:
            if mod not in ADAPTATION_MODS:
                raise ValueError(f"controller.adaptation entries must be in {ADAPTATION_MODS}, got {mod!r}")
        law = resolve(self.kind)
        if self.adaptation and law is not BUILTIN["afsmc"]:
            raise ValueError(f"controller.adaptation modifies the adaptive law of afsmc; {law.name} has none")
        dynamics.check_variant(self.model, self.modes, "controller.model")

    @property
    def law(self) -> Controller:
        return resolve(self.kind)


@pytree_dataclass
class ControllerOptions:
    """Array parameters of the options beyond the paper (each used only when its static switch is on).

    sigma (6,): leakage of the sigma-modification [1/s]; theta_max (6,): bound of |theta_k_i| [unit of k];
    deadzone (6,): no adaptation on axis i while |s_i| < deadzone_i [unit of s];
    qdot_gain (): deflection-rate feedback gain K_qd of joint-only actuation [1/s] (0: none).
    """

    sigma: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    theta_max: Any = dataclasses.field(default_factory=lambda: np.full(N_DOF, np.inf))
    deadzone: Any = dataclasses.field(default_factory=lambda: np.zeros(N_DOF))
    qdot_gain: Any = 0.0


def switching_term(spec: ControllerSpec, gains: Gains, s: jax.Array, theta: jax.Array):
    """(k, theta_dot) of a kind of the paper's family (its switching term and adaptation rate)."""
    return _SWITCH[spec.kind](gains, s, theta)


_SWITCH = {"afsmc": _k_afsmc, "smc": _k_smc, "smc_sat": _k_sat, "fsmc": _k_fsmc}


def equivalent_control(spec: ControllerSpec, mp: BoomParams, est: Estimate, z, zdot, zdot_r, zddot_r) -> jax.Array:
    """u_hat = a_D D zddot_r + a_C C(z, zdot) zdot_r + a_B B(z): (N,) of the controller's model (N = len(z))."""
    return Model(mp, est, spec.model).inverse(z, zdot, zdot_r, zddot_r)


def modify_adaptation(spec: ControllerSpec, opts: ControllerOptions, s, theta, theta_dot):
    """theta_dot of the plain law with the modifications listed in ``spec.adaptation`` (in a fixed order)."""
    if "sigma" in spec.adaptation:
        theta_dot = theta_dot - opts.sigma[:, None] * theta
    if "deadzone" in spec.adaptation:
        theta_dot = jnp.where((jnp.abs(s) < opts.deadzone)[:, None], 0.0, theta_dot)
    if "projection" in spec.adaptation:
        tmax = opts.theta_max[:, None]
        out = ((theta >= tmax) & (theta_dot > 0)) | ((theta <= -tmax) & (theta_dot < 0))
        theta_dot = jnp.where(out, 0.0, theta_dot)
    return theta_dot


def project_theta(spec: ControllerSpec, opts: ControllerOptions, theta):
    """theta clipped to the box of the projection (identity when "projection" is off)."""
    if "projection" in spec.adaptation:
        tmax = opts.theta_max[:, None]
        return jnp.clip(theta, -tmax, tmax)
    return theta


def _rigid(v):
    """v with the deflection entries set to zero (entrywise, so batches on trailing axes work)."""
    return jnp.concatenate([v[:2], jnp.zeros_like(v[2:])])


def control(
    spec: ControllerSpec,
    gains: Gains,
    est: Estimate,
    mp: BoomParams,
    reference: Reference,
    t: jax.Array,
    z: jax.Array,
    zdot: jax.Array,
    theta: jax.Array,
    opts: ControllerOptions | None = None,
) -> ControlOutput:
    """The control law of ``spec.kind`` at time t [s] for the measured state (z, zdot) and the controller's state
    ``theta`` (theta_k, (N_c, 5), for the paper's family), with the options beyond the paper around it.

    ``opts`` holds the array parameters of the options beyond the paper (None: the paper's law; the static
    switches in ``spec`` must then be at their defaults).

    z, zdot are the plant's (2 + 2 n_plant coordinates); a controller designed on fewer modes
    (``spec.modes`` < n_plant) measures the angles and its own modes only, and its modal forces act on those
    modes: the unmodelled modes get no input of their own (u is zero there) and are seen by nobody.
    """
    n_plant = dynamics.modes_of(z)
    if spec.modes != n_plant:
        idx = dynamics.controller_index(n_plant, spec.modes)
        out = control(spec, gains, est, mp, reference, t, z[idx], zdot[idx], theta, opts)
        return out._replace(u=jnp.zeros_like(z).at[idx].set(out.u))
    if opts is None:
        if spec.actuated != "all" or spec.adaptation:
            raise ValueError("controller options (actuated, adaptation) need ControllerOptions")
        return _control(spec, gains, est, mp, reference, t, z, zdot, theta)
    if spec.actuated == "all":
        out = _control(spec, gains, est, mp, reference, t, z, zdot, theta)
    else:
        # The joint subsystem's law: the same AFSMC with the model at q = qdot = 0 (see module docstring).
        out = _control(spec, gains, est, mp, reference, t, _rigid(z), _rigid(zdot), theta)
        fb = opts.qdot_gain * est.a_D * dynamics.joint_coupling(mp, _rigid(z), zdot[2:], spec.model)
        u = jnp.concatenate([out.u[:2] + fb, jnp.zeros_like(out.u[2:])])
        out = out._replace(u=u)
    if spec.adaptation:
        out = out._replace(state_dot=modify_adaptation(spec, opts, out.s, theta, out.state_dot))
    return out


def _pad(r, N: int):
    """A reference of the angles and 2 modes per beam, (6,), on N = 2 + 2n coordinates: the desired deflection is
    zero in every mode (the paper's reference has q_d = 0)."""
    if r.shape[0] == N:
        return r
    return jnp.concatenate([r[:2], jnp.zeros((N - 2,) + r.shape[1:], r.dtype)])


def _control(spec, gains, est, mp, reference, t, z, zdot, state) -> ControlOutput:
    law = resolve(spec.kind)
    with jax.named_scope(f"controller_{law.name}"):
        # the reference is common to a batch: give it trailing unit axes to broadcast against (6, *batch)
        ref = tuple(_pad(r, z.shape[0]).reshape((z.shape[0],) + (1,) * (z.ndim - 1)) for r in reference(t))
        return law.control(gains, Model(mp, est, spec.model), t, z, zdot, ref, state)
