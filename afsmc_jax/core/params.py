"""Parameters of the folding-boom arm, the controller gains and the model-error factors.

Three pytrees, kept apart so that ``vmap(in_axes=...)`` and ``grad`` can target each one:

* :class:`BoomParams` -- the physical plant (uncertain in a robustness study);
* :class:`Gains` -- what a designer chooses and a tuner optimises (lam, A, K, gamma, centres, widths);
* :class:`Estimate` -- the controller's model error: D_hat = a_D * D, C_hat = a_C * C, B_hat = a_B * B.

Every field is an array leaf. Names follow the seed paper (Hu et al., Section IV); SI units.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

N_DOF = 6
N_RULES = 5


def pytree_dataclass(cls):
    """Frozen dataclass registered as a pytree whose fields are all leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])
    return cls


def _check_finite_positive(name: str, value: Any, *, allow_zero: bool = False) -> None:
    arr = np.asarray(value, dtype=float)
    value = arr.tolist()  # shown as a number or a list in the message
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if allow_zero:
        if np.any(arr < 0):
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    elif np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")


DAMPING_FIELDS = ("zeta", "rayleigh_alpha", "rayleigh_beta")


@pytree_dataclass
class BoomParams:
    """Physical parameters of the two-beam arm (paper Section IV defaults).

    m1, m2: beam masses [kg]; m: platform + load mass at the tip of beam 2 [kg];
    l1, l2: beam lengths [m]; g: gravity [m/s^2]; EI1, EI2: bending stiffness [N m^2];
    zeta: modal damping ratio of the deflection modes [-] (0 in the paper): a scalar for all four modes or
    (4,) one per mode (q11, q12, q21, q22); rayleigh_alpha [1/s], rayleigh_beta [s]: Rayleigh damping
    alpha M + beta K of the deflection block (0 in the paper), see :func:`afsmc_jax.core.model.damping_forces`.
    """

    m1: Any = 650.0
    m2: Any = 550.0
    m: Any = 150.0
    l1: Any = 7.5
    l2: Any = 8.5
    g: Any = 9.8
    EI1: Any = 6.0e8
    EI2: Any = 5.0e8
    zeta: Any = 0.0
    rayleigh_alpha: Any = 0.0
    rayleigh_beta: Any = 0.0

    @classmethod
    def create(cls, **kwargs: Any) -> "BoomParams":
        """Validated constructor for user input: every field positive and finite (the damping fields >= 0)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        for key in kwargs:
            if key not in fields:
                raise ValueError(f"unknown plant parameter {key!r}; allowed: {sorted(fields)}")
        out = cls(**kwargs)
        for f in dataclasses.fields(cls):
            _check_finite_positive(f"plant.{f.name}", getattr(out, f.name), allow_zero=f.name in DAMPING_FIELDS)
        zeta = np.asarray(out.zeta, dtype=float)
        if zeta.ndim > 1 or (zeta.ndim == 1 and (zeta.size < 2 or zeta.size % 2)):
            raise ValueError(
                f"plant.zeta must be a number or a list of 2 plant.modes (one per mode), got shape {zeta.shape}"
            )
        return out


@pytree_dataclass
class Estimate:
    """Model-error factors of the controller: D_hat = a_D D, C_hat = a_C C, B_hat = a_B B [-]."""

    a_D: Any = 0.9
    a_C: Any = 0.8
    a_B: Any = 0.7

    @classmethod
    def create(cls, a_D: Any = 0.9, a_C: Any = 0.8, a_B: Any = 0.7) -> "Estimate":
        _check_finite_positive("controller.estimate[0] (a_D)", a_D)
        _check_finite_positive("controller.estimate[1] (a_C)", a_C, allow_zero=True)
        _check_finite_positive("controller.estimate[2] (a_B)", a_B, allow_zero=True)
        return cls(a_D=a_D, a_C=a_C, a_B=a_B)


PAPER_CENTERS = (-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6)
PAPER_WIDTH = math.pi / 24
# Default switching gain of the SMC baselines [N or N m]: the smallest round number above the worst-case
# gravity-estimate error of the paper's scenario, (1 - a_B) max_theta |B_1| = 0.3 * 75,337 = 22,601 N m.
DEFAULT_K = 2.5e4
# Default boundary-layer width of SMC-sat [rad/s, like s]: the width of the fuzzy ZE set, so SMC-sat and the
# fixed fuzzy SMC switch over the same band of s.
DEFAULT_PHI = math.pi / 24
# Defaults of the baselines beyond the paper (docs/controllers.md says how each was chosen).
# Super-twisting: k1 = 1.5 sqrt(L), k2 = 1.1 L (Levant's rule of thumb) for a bound L = 100 [unit of s / s^2] on the
# derivative of the perturbation of s' = w + d.
DEFAULT_K1 = 15.0
DEFAULT_K2 = 110.0
# Non-singular terminal SMC (Feng, Yu and Man 2002): power p/q = 5/3, beta such that the sliding phase brings the
# paper's initial error of beam 2 (0.52 rad) to zero in r / (r - 1) beta^(-1/r) |e|^(1 - 1/r) = 0.49 s, and a reaching
# gain of 5 rad/s^2.
DEFAULT_POWER = 5.0 / 3.0
DEFAULT_BETA = 9.5
DEFAULT_ETA = 5.0
# PD with gravity compensation: each axis of the linearised loop at s^2 + 2 zeta wn s + wn^2.
DEFAULT_WN = 10.0
DEFAULT_ZETA_D = 0.8


@pytree_dataclass
class Gains:
    """Controller gains, one value per axis after :meth:`create` broadcasts them.

    lam: (6,) sliding-surface slope [1/s]; A: (6,) proportional gain on s [N s or N m s];
    K: (6,) switching gain of the SMC baselines and scale of the fixed fuzzy SMC [N or N m];
    phi: (6,) boundary-layer width of SMC-sat [same unit as s];
    gamma: (6,) adaptation gain of theta_k [-, paper: 1];
    centers: (6, 5) centres alpha of the NB, NS, ZE, PS, PB sets [unit of s];
    widths: (6, 5) widths sigma of those sets [unit of s];
    k1, k2: (6,) super-twisting gains of ``sta`` [unit of s^(1/2) / s, unit of s / s^2];
    beta, power, eta: (6,) the terminal surface s = e + |edot|^power sgn(edot) / beta of ``ntsm`` (1 < power < 2)
    and its reaching gain [unit of zddot];
    wn, zeta_d: (6,) the designed natural frequency [rad/s] and damping ratio [-] of each axis of ``pd``.

    One pytree for every built-in kind (:mod:`afsmc_jax.core.controllers`), so that a sweep or a tuner sees the same
    scenario whichever controller it runs; each kind reads its own fields (``Controller.reads``).
    """

    lam: Any
    A: Any
    K: Any
    phi: Any
    gamma: Any
    centers: Any
    widths: Any
    k1: Any
    k2: Any
    beta: Any
    power: Any
    eta: Any
    wn: Any
    zeta_d: Any

    @classmethod
    def create(
        cls,
        lam: Any = 100.0,
        A: Any = 5.0e4,
        K: Any = DEFAULT_K,
        phi: Any = DEFAULT_PHI,
        gamma: Any = 1.0,
        centers: Any = PAPER_CENTERS,
        widths: Any = PAPER_WIDTH,
        k1: Any = DEFAULT_K1,
        k2: Any = DEFAULT_K2,
        beta: Any = DEFAULT_BETA,
        power: Any = DEFAULT_POWER,
        eta: Any = DEFAULT_ETA,
        wn: Any = DEFAULT_WN,
        zeta_d: Any = DEFAULT_ZETA_D,
        n_dof: int = N_DOF,
    ) -> "Gains":
        """Validate and broadcast: scalars or one value per axis; centres (5,) or (n_dof, 5). ``n_dof``: the
        controller's axes, 2 + 2 modes (6: the paper's 2 modes per beam)."""
        out = {}
        values = dict(lam=lam, A=A, K=K, phi=phi, gamma=gamma, k1=k1, k2=k2, beta=beta, power=power, eta=eta, wn=wn)
        for name, value in {**values, "zeta_d": zeta_d}.items():
            arr = np.asarray(value, dtype=float)
            if arr.shape not in ((), (n_dof,)):
                raise ValueError(f"controller.{name} must be a scalar or a list of {n_dof}, got shape {arr.shape}")
            _check_finite_positive(f"controller.{name}", arr, allow_zero=name in ("K", "gamma", "eta"))
            if name == "power" and not np.all((arr > 1) & (arr < 2)):
                raise ValueError(f"controller.power must be in (1, 2) (a terminal surface), got {arr.tolist()!r}")
            out[name] = np.broadcast_to(arr, (n_dof,)).copy()
        c = np.asarray(centers, dtype=float)
        if c.shape not in ((N_RULES,), (n_dof, N_RULES)):
            raise ValueError(f"controller.centers must have {N_RULES} values or {n_dof}x{N_RULES}, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("controller.centers must be finite")
        if np.any(np.diff(c, axis=-1) <= 0):
            raise ValueError("controller.centers must be strictly increasing (NB < NS < ZE < PS < PB)")
        w = np.asarray(widths, dtype=float)
        if w.shape not in ((), (n_dof,), (N_RULES,), (n_dof, N_RULES)):
            raise ValueError(f"controller.widths must be a scalar, {n_dof} values (one per axis) or {n_dof}x{N_RULES}")
        _check_finite_positive("controller.widths", w)
        if w.shape == (n_dof,):
            w = w[:, None]
        out["centers"] = np.broadcast_to(c, (n_dof, N_RULES)).copy()
        out["widths"] = np.broadcast_to(w, (n_dof, N_RULES)).copy()
        return cls(**{f.name: out[f.name] for f in dataclasses.fields(cls)})


# The vector gains (one value per axis) in the order of Gains; centres and widths are the (axes, N_RULES) ones.
GAIN_VECTORS = ("lam", "A", "K", "phi", "gamma", "k1", "k2", "beta", "power", "eta", "wn", "zeta_d")


def as_dtype(tree: Any, dtype: Any) -> Any:
    """Cast every leaf of a parameter pytree to ``dtype`` (jnp array)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=dtype), tree)
