"""The documented config keys: one table, the single source of defaults, units, docs and the per-key rules.

Every key of a run's configuration is one :class:`Key` in :data:`KEYS`. From this table come

* :data:`DEFAULTS` (the paper's scenario, Section IV, with every option beyond the paper off),
* ``configs/paper.toml`` (:func:`paper_toml` renders it; a test checks the committed file against it),
* the lower bounds a sweep checks a distribution's support against, and the leaf a sampled option feeds,
* the static switch a key's value needs to have any effect (``needs``), checked by the config and the sweep,
* ``example``: a valid value other than the default; the every-key test (tests/test_every_key.py) runs each key
  at it through ``afsmc simulate``, a one-chunk ``afsmc sweep`` and the step-size estimate.

Adding a key means adding a row here (and using it in :func:`afsmc_jax.config.build_run`); the tests fail until
the row is complete.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import textwrap
from typing import Any, Callable

from afsmc_jax.config.checks import ConfigError, did_you_mean
from afsmc_jax.core.controllers import BUILTIN, resolve
from afsmc_jax.core.params import N_DOF, BoomParams, Estimate, Gains
from afsmc_jax.core.setup import Bounds, SaveAt, Solver


@dataclasses.dataclass(frozen=True)
class Key:
    """One config key.

    name: "section.key"; default: the paper's value (JSON-safe); unit; doc: one line for paper.toml;
    example: a valid non-default value for the every-key test, given with ``example_with`` (the other keys it
    needs, as --set strings); lower: (bound, allowed) for a sampled value (None: no bound or checked elsewhere);
    size: entries of a per-axis sampled leaf (0: scalar); leaf: path of a sampled option's array in
    :class:`~afsmc_jax.core.realism.Realism` (None: the key is not an option leaf);
    needs: (description, predicate over the resolved config) of the switch without which a value other than the
    default has no effect.
    """

    name: str
    default: Any
    unit: str
    doc: str
    example: Any
    example_with: tuple = ()
    lower: tuple | None = None
    size: int = 0
    leaf: tuple | None = None
    needs: tuple[str, Callable[[dict], bool]] | None = None
    paper: bool = True  # a key of the seed paper's model (else an option beyond it, docs/realism.md)

    @property
    def section(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def key(self) -> str:
        return self.name.split(".", 1)[1]


def _field_defaults(fn_or_cls) -> dict:
    """The parameter defaults of a dataclass or a constructor: the paper's values live once, in core/params.py."""
    sig = inspect.signature(fn_or_cls)
    return {k: p.default for k, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}


_PLANT = _field_defaults(BoomParams)
_ESTIMATE = _field_defaults(Estimate)
_GAINS = _field_defaults(Gains.create)
# the loop's defaults live once, in the parts of core/setup.py's SimSetup (t_final and control_period are theirs
# in seconds: n_steps * dt and control_every * dt)
_SIM = {k: v for part in (Solver, SaveAt, Bounds) for k, v in _field_defaults(part).items()}


def _lag(c):
    return c["actuator"]["kind"] == "lag"


def _mod(name):
    return (f'"{name}" in controller.adaptation', lambda c: name in c["controller"]["adaptation"])


def _reads(law, gain) -> bool:
    """A config key reaches the law: it reads the gain from the built-in Gains (a law with its own gains pytree takes
    its defaults, Controller.gains)."""
    return law.gains is None and gain in law.reads


def _read_by(gain):
    """The switch of a gain: a controller.kind that reads it (core/controllers.py, Controller.reads)."""
    kinds = [k for k, law in BUILTIN.items() if gain in law.reads]
    return (
        f"controller.kind in {kinds}",
        lambda c: _reads(resolve(c["controller"]["kind"]), gain),
    )


_LAG = ('actuator.kind = "lag"', _lag)
_JOINTS = ('controller.actuated = "joints"', lambda c: c["controller"]["actuated"] == "joints")
_ANY_DIST = ('a disturbance.kind other than "none"', lambda c: c["disturbance"]["kind"] != "none")
_STEP_WIND = ('disturbance.kind = "step" or "wind"', lambda c: c["disturbance"]["kind"] in ("step", "wind"))
_WIND = ('disturbance.kind = "wind"', lambda c: c["disturbance"]["kind"] == "wind")
_POS = (0.0, False)  # > 0
_NONNEG = (0.0, True)  # >= 0


def _as_list(v):
    return v if isinstance(v, list) else [v]


KEYS: tuple[Key, ...] = (
    # [plant]
    Key(
        "plant.model",
        "consistent",
        "-",
        'simulated plant: "paper" (D, C, B as printed below eq. 2), "consistent" '
        '(printed D, B; C from the Christoffel symbols of D), "full" (exact assumed-mode Lagrangian)',
        "full",
    ),
    Key(
        "plant.modes",
        2,
        "-",
        "assumed modes per beam of the simulated plant, 1..8 (the paper: 2); the stiffest mode's frequency grows "
        "as n^2: RK4 needs dt < 2 sqrt(2) / omega_max (0.68 ms at 3 modes, docs/model.md section 9)",
        3,
        example_with=("sim.dt=2.0e-4",),
        paper=False,
    ),
    Key("plant.m1", _PLANT["m1"], "kg", "mass of beam 1 (Section IV)", 700.0, lower=_POS),
    Key("plant.m2", _PLANT["m2"], "kg", "mass of beam 2 (Section IV)", 600.0, lower=_POS),
    Key("plant.m", _PLANT["m"], "kg", "platform + load at the tip of beam 2 (Section IV)", 200.0, lower=_POS),
    Key("plant.l1", _PLANT["l1"], "m", "length of beam 1 (Section IV)", 7.0, lower=_POS),
    Key("plant.l2", _PLANT["l2"], "m", "length of beam 2 (Section IV)", 8.0, lower=_POS),
    Key("plant.g", _PLANT["g"], "m/s^2", "gravity (Section IV)", 9.81, lower=_POS),
    Key("plant.EI1", _PLANT["EI1"], "N m^2", "bending stiffness of beam 1 (Section IV)", 5.0e8, lower=_POS),
    Key("plant.EI2", _PLANT["EI2"], "N m^2", "bending stiffness of beam 2 (Section IV)", 4.0e8, lower=_POS),
    Key(
        "plant.zeta",
        _PLANT["zeta"],
        "-",
        "modal damping ratio of the deflection modes: a number or 2 plant.modes (q11, q12, q21, q22 for 2 modes)",
        [0.01, 0.02, 0.01, 0.02],
        lower=_NONNEG,
        paper=False,
    ),
    Key(
        "plant.rayleigh_alpha",
        _PLANT["rayleigh_alpha"],
        "1/s",
        "Rayleigh damping alpha M of the deflection block",
        0.5,
        lower=_NONNEG,
        paper=False,
    ),
    Key(
        "plant.rayleigh_beta",
        _PLANT["rayleigh_beta"],
        "s",
        "Rayleigh damping beta K of the deflection block",
        1.0e-5,
        lower=_NONNEG,
        paper=False,
    ),
    Key(
        "plant.payload_step",
        0.0,
        "kg",
        "tip mass m + payload_step for t >= payload_time (the plant only)",
        50.0,
        leaf=("payload_step",),
        paper=False,
    ),
    Key(
        "plant.payload_time",
        5.0,
        "s",
        "time of the payload step",
        0.005,
        example_with=("plant.payload_step=50",),
        lower=_NONNEG,
        leaf=("payload_time",),
        paper=False,
    ),
    # [controller]
    Key(
        "controller.kind",
        "afsmc",
        "-",
        'controller: "afsmc" (adaptive fuzzy SMC, eqs. 5-9); baselines "smc" '
        '(K sgn s, eq. 4), "smc_sat" (K sat(s/phi)), "fsmc" (fixed fuzzy consequents), "sta" (super-twisting), '
        '"ntsm" (non-singular terminal SMC), "ctc" (computed torque), "pd" (PD + gravity compensation); or '
        '"package.module:factory", a Controller of your own (this runs your code; docs/controllers.md)',
        "smc_sat",
    ),
    Key(
        "controller.gains",
        {},
        "-",
        "the gains of a controller.kind with its own gains pytree (a Controller whose gains(n) gives them): a table "
        "{field = a number or one per axis} over the factory's defaults, e.g. {Ki = 2.0e5} (afsmc tune writes the "
        "tuned ones here)",
        {"Ki": 2.0e5},
        ('controller.kind="afsmc_jax.examples.smc_pi:factory"',),
        needs=(
            "a controller.kind with its own gains pytree (Controller.gains)",
            lambda c: resolve(c["controller"]["kind"]).gains is not None,
        ),
        paper=False,
    ),
    Key("controller.model", "consistent", "-", "model variant of D_hat, C_hat, B_hat (as plant.model)", "paper"),
    Key(
        "controller.modes",
        2,
        "-",
        "modes per beam of the controller's model, 1..plant.modes (the paper: 2): its gains, s and theta_k have "
        "2 + 2 modes axes; the plant's modes beyond them get no input of their own and are not measured (spillover)",
        1,
        paper=False,
    ),
    Key(
        "controller.estimate",
        [_ESTIMATE[k] for k in ("a_D", "a_C", "a_B")],
        "-",
        "model-error factors [a_D, a_C, a_B]: D_hat = a_D D, ... (Section IV)",
        [1.0, 1.0, 0.9],
    ),
    Key(
        "controller.lam",
        _GAINS["lam"],
        "1/s",
        "sliding-surface slope lambda, a number or 6 (Section IV)",
        80.0,
        lower=_POS,
        needs=_read_by("lam"),
    ),
    Key(
        "controller.A",
        _GAINS["A"],
        "N m s | N s",
        "gain on s, a number or 6 (Section IV)",
        4.0e4,
        lower=_POS,
        needs=_read_by("A"),
    ),
    Key(
        "controller.K",
        _GAINS["K"],
        "N m | N",
        "switching gain of smc / smc_sat / fsmc (not in the paper: the "
        "smallest round number above (1 - a_B) max|B_1| = 22,601 N m)",
        3.0e4,
        lower=_NONNEG,
        example_with=('controller.kind="smc_sat"',),
        needs=_read_by("K"),
    ),
    Key(
        "controller.phi",
        _GAINS["phi"],
        "unit of s",
        "boundary layer of smc_sat, pi/24 (the width of the ZE set)",
        0.2,
        lower=_POS,
        example_with=('controller.kind="smc_sat"',),
        needs=_read_by("phi"),
    ),
    Key(
        "controller.gamma",
        _GAINS["gamma"],
        "-",
        "adaptation gain, d theta_k/dt = gamma s xi(s) (eq. 9)",
        2.0,
        lower=_NONNEG,
        needs=_read_by("gamma"),
    ),
    Key(
        "controller.centers",
        list(_GAINS["centers"]),
        "unit of s",
        "centres of NB, NS, ZE, PS, PB: -pi/6, -pi/12, 0, "
        "pi/12, pi/6 (Section IV); 5 increasing numbers, or 6 lists of 5",
        [-0.6, -0.3, 0.0, 0.3, 0.6],
        needs=_read_by("centers"),
    ),
    Key(
        "controller.widths",
        _GAINS["widths"],
        "unit of s",
        "width sigma of every set, pi/24 (Section IV); a number, 6, 5 or 6 lists of 5",
        0.2,
        lower=_POS,
        needs=_read_by("widths"),
    ),
    Key(
        "controller.k1",
        _GAINS["k1"],
        "unit of s^(1/2) / s",
        "super-twisting gain on |s|^(1/2) sgn s of sta, a number or 6 (1.5 sqrt(L), L = 100)",
        20.0,
        example_with=('controller.kind="sta"',),
        lower=_POS,
        needs=_read_by("k1"),
        paper=False,
    ),
    Key(
        "controller.k2",
        _GAINS["k2"],
        "unit of s / s^2",
        "super-twisting integral gain of sta, dv/dt = -k2 sgn s, a number or 6 (1.1 L, L = 100)",
        150.0,
        example_with=('controller.kind="sta"',),
        lower=_POS,
        needs=_read_by("k2"),
        paper=False,
    ),
    Key(
        "controller.beta",
        _GAINS["beta"],
        "(unit of zdot)^power / unit of z",
        "terminal surface s = e + |edot|^power sgn(edot) / beta of ntsm, a number or 6",
        5.0,
        example_with=('controller.kind="ntsm"',),
        lower=_POS,
        needs=_read_by("beta"),
        paper=False,
    ),
    Key(
        "controller.power",
        _GAINS["power"],
        "-",
        "power p/q of the terminal surface of ntsm, in (1, 2) (5/3: p = 5, q = 3)",
        1.4,
        example_with=('controller.kind="ntsm"',),
        lower=_POS,
        needs=_read_by("power"),
        paper=False,
    ),
    Key(
        "controller.eta",
        _GAINS["eta"],
        "unit of zddot",
        "reaching gain of ntsm, a = ... - eta sgn s, a number or 6",
        2.0,
        example_with=('controller.kind="ntsm"',),
        lower=_NONNEG,
        needs=_read_by("eta"),
        paper=False,
    ),
    Key(
        "controller.wn",
        _GAINS["wn"],
        "rad/s",
        "designed natural frequency of each axis of pd, a number or 6",
        5.0,
        example_with=('controller.kind="pd"',),
        lower=_POS,
        needs=_read_by("wn"),
        paper=False,
    ),
    Key(
        "controller.zeta_d",
        _GAINS["zeta_d"],
        "-",
        "designed damping ratio of each axis of pd, a number or 6",
        1.2,
        example_with=('controller.kind="pd"',),
        lower=_POS,
        needs=_read_by("zeta_d"),
        paper=False,
    ),
    Key("controller.actuated", "all", "-", '"joints": only u1, u2 act (u3..u6 = 0)', "joints", paper=False),
    Key(
        "controller.qdot_feedback",
        0.0,
        "1/s",
        "deflection-rate feedback gain K_qd through the joints",
        300.0,
        example_with=('controller.actuated="joints"',),
        lower=_NONNEG,
        leaf=("control", "qdot_gain"),
        needs=_JOINTS,
        paper=False,
    ),
    Key(
        "controller.adaptation",
        [],
        "-",
        'robust adaptive-law modifications, a subset of "sigma", "projection", "deadzone"',
        ["sigma", "deadzone"],
        paper=False,
    ),
    Key(
        "controller.sigma",
        0.0,
        "1/s",
        "sigma-modification (leakage) of theta_k, a number or 6",
        0.5,
        example_with=('controller.adaptation=["sigma"]',),
        lower=_NONNEG,
        size=N_DOF,
        leaf=("control", "sigma"),
        needs=_mod("sigma"),
        paper=False,
    ),
    Key(
        "controller.theta_max",
        0.0,
        "unit of k",
        'box bound of the projection of theta_k (0: no bound; > 0 with "projection")',
        1.0e4,
        example_with=('controller.adaptation=["projection"]',),
        lower=_POS,
        size=N_DOF,
        leaf=("control", "theta_max"),
        needs=_mod("projection"),
        paper=False,
    ),
    Key(
        "controller.deadzone",
        0.0,
        "unit of s",
        "no adaptation on axis i while |s_i| < deadzone_i",
        0.01,
        example_with=('controller.adaptation=["deadzone"]',),
        lower=_NONNEG,
        size=N_DOF,
        leaf=("control", "deadzone"),
        needs=_mod("deadzone"),
        paper=False,
    ),
    # [sim]
    Key("sim.dt", _SIM["dt"], "s", "integration step", 5.0e-4),
    Key(
        "sim.t_final",
        _SIM["n_steps"] * _SIM["dt"],
        "s",
        "simulated time (the paper's plots span 10 s); n_steps = round(t_final / dt)",
        0.02,
    ),
    Key("sim.save_every", _SIM["save_every"], "steps", "keep every k-th step in trajectory.npz (integer >= 1)", 3),
    Key("sim.method", _SIM["method"], "-", 'fixed-step integrator: "euler", "heun" or "rk4"', "heun"),
    Key("sim.x64", True, "-", "float64 (true) or float32 (false) arithmetic", False),
    Key(
        "sim.kernel",
        _SIM["kernel"],
        "-",
        '"auto": the fused step (the paper\'s loop) where it applies, else the generated kernel (the traced step as '
        'C++, docs/performance.md), else the XLA loop; "xla": always the XLA loop; "fused", "generated": that one or '
        "an error naming why not",
        "xla",
    ),
    Key(
        "sim.control_period",
        _SIM["control_every"] * _SIM["dt"],
        "s",
        "0: continuous controller (as in Simulink); else a multiple of dt, zero-order hold",
        2.0e-3,
    ),
    Key("sim.max_deflection", _SIM["max_deflection"], "m", "a run counts as diverged once any |q| exceeds this", 0.5),
    Key("sim.max_rate", _SIM["max_rate"], "rad/s | m/s", "... or any |zdot| exceeds this", 500.0),
    Key("sim.transient", _SIM["transient"], "s", "metrics ignore t < transient", 0.001),
    Key(
        "sim.residual_window",
        _SIM["residual_window"],
        "s",
        "the last part of the run over which max_q_end is taken and the growth of |q| is fitted (growth_rate_q; "
        "growth_rate_ms sets its mean square against the window before)",
        0.005,
    ),
    Key(
        "sim.reach_tol",
        _SIM["reach_tol"],
        "unit of s",
        "the band |s_i| <= reach_tol that a converged run stays in (t_reach: when s entered it for good); a run "
        "that is ok but leaves it within the last sim.residual_window is 'unsettled' (a limit cycle, a persistent "
        "oscillation, or a reaching phase not over), counted apart by the sweeps",
        0.25,
    ),
    Key(
        "sim.steady_start",
        _SIM["steady_start"],
        "s",
        "start of the steady window of the tuning objective's *_steady terms (0: none; else >= sim.transient and "
        "< sim.t_final; the reaching-phase terms then cover sim.transient to it)",
        0.004,
    ),
    # [initial]
    Key(
        "initial.z0",
        [2 * math.pi / 3, 0.52, 0.0, 0.0, 0.0, 0.0],
        "rad, rad, m, m, m, m",
        "initial z = [theta1, theta2, q11, q12, q21, q22]: 2 pi/3 rad, 0.52 rad, no deflection (Section IV)",
        [2.0, 0.5, 0.001, 0.0, 0.0, 0.0],
    ),
    Key(
        "initial.zdot0",
        [0.0] * N_DOF,
        "rad/s, m/s",
        "initial zdot: at rest (Section IV)",
        [0.01, 0.0, 0.0, 0.0, 0.0, 0.0],
    ),
    # [actuator]
    Key(
        "actuator.kind",
        "ideal",
        "-",
        '"lag": first-order lag with a slew-rate limit (its output is a state)',
        "lag",
        example_with=("actuator.tau=0.002",),
        paper=False,
    ),
    Key(
        "actuator.u_max",
        0.0,
        "N m | N",
        "torque / force limit per axis, a number or 6 (0: none; > 0 switches saturation on)",
        [2.0e5, 1.0e5, 0.0, 0.0, 0.0, 0.0],
        lower=_POS,
        size=N_DOF,
        leaf=("actuator", "u_max"),
        paper=False,
    ),
    Key(
        "actuator.tau",
        0.0,
        "s",
        "lag time constant (>= sim.dt with the lag)",
        0.002,
        example_with=('actuator.kind="lag"',),
        lower=_POS,
        size=N_DOF,
        leaf=("actuator", "tau"),
        needs=_LAG,
        paper=False,
    ),
    Key(
        "actuator.rate_max",
        0.0,
        "(N m | N)/s",
        "slew-rate limit of the lag (0: none)",
        1.0e7,
        example_with=('actuator.kind="lag"', "actuator.tau=0.002"),
        lower=_POS,
        size=N_DOF,
        leaf=("actuator", "rate_max"),
        needs=_LAG,
        paper=False,
    ),
    # [sensor]
    Key(
        "sensor.noise_z",
        0.0,
        "rad | m",
        "std of the Gaussian noise on z, a number or 6 (> 0 switches noise on)",
        1.0e-5,
        lower=_NONNEG,
        size=N_DOF,
        leaf=("sensor", "noise_z"),
        paper=False,
    ),
    Key(
        "sensor.noise_zdot",
        0.0,
        "rad/s | m/s",
        "std of the Gaussian noise on zdot, a number or 6",
        1.0e-4,
        lower=_NONNEG,
        size=N_DOF,
        leaf=("sensor", "noise_zdot"),
        paper=False,
    ),
    Key(
        "sensor.seed",
        0,
        "-",
        "seed of the sensor noise and the wind",
        7,
        example_with=("sensor.noise_z=1e-5",),
        paper=False,
    ),
    Key(
        "sensor.delay",
        0,
        "controller samples",
        "measurement delay (needs sim.control_period > 0)",
        1,
        example_with=("sim.control_period=1e-3",),
        paper=False,
    ),
    # [disturbance]
    Key(
        "disturbance.kind",
        "none",
        "-",
        'force at the platform: "constant", "step" or "wind"',
        "step",
        example_with=("disturbance.force=[500.0, -200.0]",),
        paper=False,
    ),
    Key(
        "disturbance.force",
        [0.0, 0.0],
        "N",
        "platform force (x, y): constant value, step height or mean wind",
        [500.0, -200.0],
        example_with=('disturbance.kind="constant"',),
        size=2,
        leaf=("disturbance", "force"),
        needs=_ANY_DIST,
        paper=False,
    ),
    Key(
        "disturbance.t_on",
        0.0,
        "s",
        "start of the step or the wind",
        0.005,
        example_with=('disturbance.kind="step"', "disturbance.force=[500.0, -200.0]"),
        lower=_NONNEG,
        leaf=("disturbance", "t_on"),
        needs=_STEP_WIND,
        paper=False,
    ),
    Key(
        "disturbance.wind_std",
        [0.0, 0.0],
        "N",
        "standard deviation of the band-limited wind (x, y)",
        [200.0, 100.0],
        example_with=('disturbance.kind="wind"',),
        lower=_NONNEG,
        size=2,
        leaf=("disturbance", "wind_std"),
        needs=_WIND,
        paper=False,
    ),
    Key(
        "disturbance.wind_cutoff",
        1.0,
        "Hz",
        "first-order cutoff of the wind",
        2.0,
        example_with=('disturbance.kind="wind"', "disturbance.wind_std=[200.0, 100.0]"),
        lower=_POS,
        leaf=("disturbance", "wind_cutoff"),
        needs=_WIND,
        paper=False,
    ),
)

BY_NAME: dict[str, Key] = {k.name: k for k in KEYS}
SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(k.section for k in KEYS))


def defaults() -> dict[str, dict[str, Any]]:
    """A fresh nested dict {section: {key: default}} of every key (the paper's scenario, options off)."""
    out: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for k in KEYS:
        out[k.section][k.key] = json.loads(json.dumps(k.default))
    return out


DEFAULTS = defaults()


def _allowed(section: str) -> str:
    return ", ".join(DEFAULTS[section])


def check_known(section: str, key: str | None = None) -> None:
    """``section`` (and ``section.key``) is a documented config name, else a ConfigError with a close match."""
    if section not in DEFAULTS:
        tip = did_you_mean(section, DEFAULTS)
        raise ConfigError(section, f"unknown config section '{section}'; allowed: {', '.join(DEFAULTS)}{tip}")
    if key is not None and key not in DEFAULTS[section]:
        dotted = f"{section}.{key}"
        tip = did_you_mean(key, DEFAULTS[section], f"{section}.")
        raise ConfigError(dotted, f"unknown config key '{dotted}'; allowed: {_allowed(section)}{tip}")


def unused_values(cfg: dict) -> list[tuple[Key, str]]:
    """(key, what it needs) for every key set away from its default whose switch is off in ``cfg``."""
    return [(k, k.needs[0]) for k in KEYS if k.needs and cfg[k.section][k.key] != k.default and not k.needs[1](cfg)]


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    return repr(v)


def paper_toml() -> str:
    """configs/paper.toml: every key at its default with its unit and meaning (what the committed file holds)."""
    lines = [
        "# The simulation scenario of the seed paper (Hu et al., adaptive fuzzy sliding-mode control of a",
        "# folding-boom aerial platform vehicle, Section IV), with every documented key at its default.",
        "# Generated from afsmc_jax/config/schema.py (the single source of the defaults): `afsmc config > this file`.",
        "# Keys marked [option] are beyond the paper and off by default (docs/realism.md). SI units; TOML has no",
        "# arithmetic, so multiples of pi are written as decimals. Run it with",
        "#",
        "#     afsmc simulate --config configs/paper.toml --out runs/paper",
    ]
    for section in SECTIONS:
        lines += ["", f"[{section}]"]
        for k in (k for k in KEYS if k.section == section):
            tag = "" if k.paper else "[option] "
            lines += textwrap.wrap(f"{tag}{k.doc} [{k.unit}]", 110, initial_indent="# ", subsequent_indent="#   ")
            lines.append(f"{k.key} = {_toml(k.default)}")
    return "\n".join(lines) + "\n"
