"""Independent symbolic (sympy) derivation of the n-mode assumed-mode model, checked against ``afsmc_jax.core.nmode``.

Nothing here is taken from the code's formulas: for each n the Lagrangian is derived from the kinematics below
(the integrals over the beams are done by sympy), every Coriolis term comes from Lagrange's equations / the
Christoffel symbols of the respective D, and the reference acceleration is ``np.linalg.solve`` of the symbolic D.
For n = 2 the module must also agree with the hand-written 6-DOF code of :mod:`afsmc_jax.core.model`, and with
u = 0 and no damping a fixed-step RK4 run must conserve the energy to O(dt^4).

Kinematics (beam i at absolute angle theta_i to the horizontal, e(t) = (cos t, sin t), nrm(t) = (-sin t, cos t)):

    w_i(x) = sum_{j=1..n} q_ij sin(j pi x / l_i)
    beam 1:   r = x e(theta1) + w_1(x) nrm(theta1),                       x in [0, l1], density m1 / l1
    beam 2:   r = l1 e(theta1) + x e(theta2) + w_2(x) nrm(theta2),        x in [0, l2], density m2 / l2
    tip mass: r = l1 e(theta1) + l2 e(theta2)                             (the modes vanish at the beam ends)

    z = [theta1, theta2, q1_1 .. q1_n, q2_1 .. q2_n],   N = 2 + 2n,   r_dot = J zdot,  J = dr/dz  (2 x N)

    T = sum_i int rho_i |r_dot|^2 / 2 dx + m |r_tip_dot|^2 / 2 = zdot^T D zdot / 2,
    D = d^2 T / dzdot^2 = sum_i int rho_i J^T J dx + m J_tip^T J_tip            (checked against T itself, n <= 2)
    P = sum_i int rho_i g y dx + m g y_tip + sum_i EI_i / 2 int (w_i'')^2 dx,   B = dP/dz,
    (C zdot)_k = sum_ij (dD_ki/dz_j - 1/2 dD_ij/dz_k) zdot_i zdot_j,
    C_kj = sum_i Gamma_kji zdot_i,  Gamma_kji = 1/2 (dD_kj/dz_i + dD_ki/dz_j - dD_ij/dz_k)   (Christoffel).

Variants: "full" is exactly this Lagrangian; "consistent" takes D at q = 0 (so D depends on z only through
theta1 - theta2), P = rigid-body gravity (q = 0 in the gravity part) + strain energy, C the Christoffel symbols
of that D.

The derivation builds each entry of D as an x-integral of J_a . J_b, term by term with the x-factors cached, so
n = 1..4 take about a second each and run by default; n = 6 and 8 (the module's maximum) are marked ``slow``.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp
from helpers import close
from sympy.simplify.fu import TR8

import afsmc_jax  # noqa: F401  (enables float64 in JAX)
from afsmc_jax.core import model as _model
from afsmc_jax.core import nmode as _nmode
from afsmc_jax.core.params import BoomParams

VARIANTS = ("consistent", "full")
RTOL = 1e-10
RTOL_ACC = 1e-8
N_STATES = 5

PARAM_SETS = {
    "default": BoomParams(),
    "other": BoomParams(m1=500.0, m2=700.0, m=80.0, l1=6.0, l2=9.0, g=9.81, EI1=3e8, EI2=2e8),
}


# ----------------------------------------------------------------------------------------------------------
# The module under test: everything at one state in one jitted call per (n, variant) (one compile each)
# ----------------------------------------------------------------------------------------------------------
def _everything(p, z, zd, v, u, n, variant):
    D = _nmode.mass_matrix(p, z, n, variant)
    _, Ddot = jax.jvp(lambda zz: _nmode.mass_matrix(p, zz, n, variant), (z,), (zd,))
    return dict(
        D=D,
        Ddot=Ddot,
        B=_nmode.potential_forces(p, z, n, variant),
        P=_nmode.potential_energy(p, z, n, variant),
        T=_nmode.kinetic_energy(p, z, zd, n, variant),
        E=_nmode.energy(p, z, zd, n, variant),
        Czd=_nmode.coriolis_times(p, z, zd, zd, n, variant),
        Cv=_nmode.coriolis_times(p, z, zd, v, n, variant),
        C=_nmode.coriolis_matrix(p, z, zd, n, variant),
        acc=_nmode.acceleration(p, z, zd, u, n, variant),
    )


everything = jax.jit(_everything, static_argnames=("n", "variant"))


def _model_everything(p, z, zd, v, u, variant):
    return dict(
        D=_model.mass_matrix(p, z, variant),
        B=_model.potential_forces(p, z, variant),
        P=_model.potential_energy(p, z, variant),
        T=_model.kinetic_energy(p, z, zd, variant),
        Cv=_model.coriolis_times(p, z, zd, v, variant),
        C=_model.coriolis_matrix(p, z, zd, variant),
        acc=_model.acceleration(p, z, zd, u, variant),
    )


model_everything = jax.jit(_model_everything, static_argnames="variant")


# ----------------------------------------------------------------------------------------------------------
# Symbols
# ----------------------------------------------------------------------------------------------------------
m1, m2, m, l1, l2, g, EI1, EI2 = sp.symbols("m1 m2 m l1 l2 g EI1 EI2", positive=True)
PARAM_SYMS = (m1, m2, m, l1, l2, g, EI1, EI2)
PARAM_NAMES = ("m1", "m2", "m", "l1", "l2", "g", "EI1", "EI2")
th1, th2 = sp.symbols("theta1 theta2", real=True)
x = sp.symbols("x", nonnegative=True)
PI = sp.pi


def _names(n):
    return ["theta1", "theta2"] + [f"q1{j}" for j in range(1, n + 1)] + [f"q2{j}" for j in range(1, n + 1)]


@functools.lru_cache(maxsize=None)
def _coords(n):
    """(Z, ZD): the N coordinates and their velocities as sympy column vectors."""
    Z = sp.Matrix([sp.Symbol(s, real=True) for s in _names(n)])
    ZD = sp.Matrix([sp.Symbol(s + "_d", real=True) for s in _names(n)])
    return Z, ZD


def _e(t):
    return sp.Matrix([sp.cos(t), sp.sin(t)])


def _nrm(t):
    return sp.Matrix([-sp.sin(t), sp.cos(t)])


@functools.lru_cache(maxsize=None)
def _int_x(xpart, length):
    """Exact int_0^length xpart dx of one x-dependent factor (cached across entries, variants and n)."""
    val = sp.integrate(xpart, (x, 0, length))
    assert not val.has(sp.Integral, sp.Piecewise), (xpart, val)
    return sp.expand(val)


def _integrate_x(expr, length):
    """Exact int_0^length expr dx, term by term (the x-dependent factor of each term is integrated once)."""
    total = sp.Integer(0)
    for term in sp.Add.make_args(sp.expand(expr)):
        coeff, xpart = term.as_independent(x, as_Add=False)
        total += coeff * _int_x(xpart, length)
    return sp.expand(total)


def _canon(expr):
    """Canonical trig form: products and powers of sin/cos turned into sums (fu's TR8), then expanded."""
    return sp.expand(TR8(sp.expand(expr)))


def _christoffel_C(D, Z, ZD):
    """C_kj = sum_i Gamma_kji zdot_i for the mass matrix D(z) (N x N sympy)."""
    N = len(Z)
    dD = [D.diff(Z[i]) for i in range(N)]  # dD[i][k, j] = dD_kj / dz_i
    C = sp.zeros(N, N)
    for k in range(N):
        for j in range(N):
            C[k, j] = sp.expand(
                sum(sp.Rational(1, 2) * (dD[i][k, j] + dD[j][k, i] - dD[k][i, j]) * ZD[i] for i in range(N))
            )
    return C


def _lagrange_Czdot(D, Z, ZD):
    """(C zdot)_k = sum_ij (dD_ki/dz_j - 1/2 dD_ij/dz_k) zdot_i zdot_j, straight from Lagrange's equations.

    Equivalently d/dt(D zdot)_k - dT/dz_k with the D zddot part taken out.
    """
    N = len(Z)
    out = sp.zeros(N, 1)
    for k in range(N):
        out[k] = sp.expand(
            sum(
                (D[k, i].diff(Z[j]) - sp.Rational(1, 2) * D[i, j].diff(Z[k])) * ZD[i] * ZD[j]
                for i in range(N)
                for j in range(N)
            )
        )
    return out


# ----------------------------------------------------------------------------------------------------------
# Derivations (once per n / variant per session)
# ----------------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _kinematics(n):
    Z, _ = _coords(n)
    th1_, th2_ = Z[0], Z[1]
    q1, q2 = list(Z[2 : 2 + n]), list(Z[2 + n :])
    w1 = sum(q1[j - 1] * sp.sin(j * PI * x / l1) for j in range(1, n + 1))
    w2 = sum(q2[j - 1] * sp.sin(j * PI * x / l2) for j in range(1, n + 1))
    r1 = x * _e(th1_) + w1 * _nrm(th1_)
    r2 = l1 * _e(th1_) + x * _e(th2_) + w2 * _nrm(th2_)
    rt = l1 * _e(th1_) + l2 * _e(th2_)
    return dict(w1=w1, w2=w2, r1=r1, r2=r2, rt=rt, q=q1 + q2)


@functools.lru_cache(maxsize=None)
def derive_lagrangian(n):
    """The exact ("full") Lagrangian: D(z) = int rho J^T J + m J_tip^T J_tip, P_grav(z), P_strain(q)."""
    Z, _ = _coords(n)
    N = len(Z)
    k = _kinematics(n)
    J1, J2, Jt = k["r1"].jacobian(Z), k["r2"].jacobian(Z), k["rt"].jacobian(Z)
    rho1, rho2 = m1 / l1, m2 / l2
    D = sp.zeros(N, N)
    for a in range(N):
        for b in range(a, N):
            entry = (
                _integrate_x(rho1 * J1[:, a].dot(J1[:, b]), l1)
                + _integrate_x(rho2 * J2[:, a].dot(J2[:, b]), l2)
                + m * Jt[:, a].dot(Jt[:, b])
            )
            D[a, b] = D[b, a] = _canon(entry)
    P_grav = _canon(
        _integrate_x(rho1 * g * k["r1"][1], l1) + _integrate_x(rho2 * g * k["r2"][1], l2) + m * g * k["rt"][1]
    )
    P_strain = sp.expand(
        _integrate_x(EI1 / 2 * k["w1"].diff(x, 2) ** 2, l1) + _integrate_x(EI2 / 2 * k["w2"].diff(x, 2) ** 2, l2)
    )
    return dict(D=D, P_grav=P_grav, P_strain=P_strain, q=k["q"])


@functools.lru_cache(maxsize=None)
def derive(n, variant):
    """D, P, B, C zdot (Lagrange), C (Christoffel) and D' (along zdot) of one variant, symbolic."""
    Z, ZD = _coords(n)
    L = derive_lagrangian(n)
    q0 = {qi: 0 for qi in L["q"]}
    if variant == "full":
        D, P = L["D"], L["P_grav"] + L["P_strain"]
    elif variant == "consistent":
        D, P = L["D"].subs(q0), L["P_grav"].subs(q0) + L["P_strain"]
    else:
        raise ValueError(variant)
    B = sp.Matrix([sp.expand(sp.diff(P, zi)) for zi in Z])
    Ddot = sum((D.diff(Z[i]) * ZD[i] for i in range(len(Z))), sp.zeros(len(Z), len(Z)))
    return dict(D=D, P=P, B=B, Czdot=_lagrange_Czdot(D, Z, ZD), C=_christoffel_C(D, Z, ZD), Ddot=Ddot)


@functools.lru_cache(maxsize=None)
def numeric(n, variant):
    """lambdified versions of :func:`derive`: f(params, z, zdot) -> numpy."""
    Z, ZD = _coords(n)
    args = (PARAM_SYMS, tuple(Z), tuple(ZD))
    return {key: sp.lambdify(args, expr, modules="numpy") for key, expr in derive(n, variant).items()}


# ----------------------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------------------
def _pvals(p: BoomParams):
    return tuple(float(getattr(p, name)) for name in PARAM_NAMES)


def _states(n, seed=0, count=N_STATES):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        z = np.concatenate([rng.uniform(-1.0, 1.5, 2), rng.uniform(-0.05, 0.05, 2 * n)])
        zd = np.concatenate([rng.normal(scale=0.5, size=2), rng.normal(scale=0.2, size=2 * n)])
        out.append((z, zd))
    return out


def _call(f, p, z, zd):
    out = np.asarray(f(_pvals(p), tuple(z), tuple(zd)), dtype=float)
    return out.ravel() if out.ndim == 2 and out.shape[1] == 1 else out


def _close(actual, expected, what, rtol=RTOL):
    """tests/helpers.close at this module's tolerance."""
    close(actual, expected, what, rtol)


def _j(a):
    return jnp.asarray(np.asarray(a, dtype=float))


def _vu(N, z):
    """An arbitrary vector v (for C v with v != zdot) and a generalised force u."""
    return np.cos(np.arange(N) + z[0]), np.linspace(-1e4, 1e4, N)


SYMBOLIC_NS = [1, 2, 3, 4, pytest.param(6, marks=pytest.mark.slow), pytest.param(8, marks=pytest.mark.slow)]


# ----------------------------------------------------------------------------------------------------------
# 0. Static API and the derivation's own consistency
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 4, 8])
def test_n_dof_and_coords(n):
    assert _nmode.n_dof(n) == 2 + 2 * n
    assert tuple(_nmode.coords(n)) == tuple(_names(n)), f"coords({n}) = {_nmode.coords(n)}"


@pytest.mark.parametrize("n", [1, 2])
def test_symbolic_D_is_hessian_of_kinetic_energy(n):
    """Self-check of the derivation: the J^T J route equals d^2T/dzdot^2 of T = int rho |r_dot|^2 / 2 itself."""
    Z, ZD = _coords(n)
    k = _kinematics(n)

    def sq(r):
        v = r.jacobian(Z) * ZD
        return v.dot(v)

    T = (
        _integrate_x(m1 / l1 * sq(k["r1"]) / 2, l1)
        + _integrate_x(m2 / l2 * sq(k["r2"]) / 2, l2)
        + sp.expand(m * sq(k["rt"]) / 2)
    )
    D = derive_lagrangian(n)["D"]
    assert _canon((ZD.T * D * ZD)[0, 0] / 2 - T) == 0, "zdot^T D zdot / 2 != T"


# ----------------------------------------------------------------------------------------------------------
# 1. nmode against the symbolic route, n = 1..4, both variants
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("n", SYMBOLIC_NS)
def test_matches_symbolic(n, variant):
    num = numeric(n, variant)
    N = 2 + 2 * n
    for k, (pname, p) in enumerate(PARAM_SETS.items()):
        # modal stiffness = d^2 P_strain / dq^2 and modal mass = the (diagonal) q-block of D
        L = derive_lagrangian(n)
        Z, _ = _coords(n)
        K_sym = [float(L["P_strain"].diff(qi, 2).subs(dict(zip(PARAM_SYMS, _pvals(p), strict=True)))) for qi in Z[2:]]
        _close(_nmode.modal_stiffness(p, n), K_sym, f"n={n} [{pname}] modal_stiffness")
        for i, (z, zd) in enumerate(_states(n, seed=10 * n + k)):
            what = f"n={n} {variant} [{pname}, state {i}]"
            v, u = _vu(N, z)
            got = {key: np.asarray(val) for key, val in everything(p, _j(z), _j(zd), _j(v), _j(u), n, variant).items()}
            D_sym = _call(num["D"], p, z, zd)
            B_sym = _call(num["B"], p, z, zd)
            czd = _call(num["Czdot"], p, z, zd)
            C_sym = _call(num["C"], p, z, zd)
            _close(got["D"], D_sym, f"{what} D")
            _close(_nmode.modal_mass(p, n), np.diag(D_sym)[2:], f"{what} modal_mass vs diag of the q-block of D")
            _close(got["B"], B_sym, f"{what} B = dP/dz")
            _close(got["P"], _call(num["P"], p, z, zd), f"{what} P")
            _close(got["T"], 0.5 * zd @ D_sym @ zd, f"{what} kinetic energy")
            _close(got["E"], 0.5 * zd @ D_sym @ zd + _call(num["P"], p, z, zd), f"{what} energy")
            _close(got["Czd"], czd, f"{what} C(z, zdot) zdot vs Lagrange")
            _close(got["C"], C_sym, f"{what} C matrix (Christoffel)")
            _close(got["Cv"], C_sym @ v, f"{what} C(z, zdot) v")
            # the symbolic Christoffel matrix reproduces Lagrange's C zdot, and D' - 2C is skew
            _close(C_sym @ zd, czd, f"{what} sympy Christoffel C zdot vs sympy Lagrange")
            Nm = _call(num["Ddot"], p, z, zd) - 2 * C_sym
            assert np.max(np.abs(Nm + Nm.T)) <= 1e-10 * np.max(np.abs(Nm)), f"{what}: sympy D' - 2C not skew"
            acc = np.linalg.solve(D_sym, u - czd - B_sym)
            _close(got["acc"], acc, f"{what} acceleration", rtol=RTOL_ACC)


# ----------------------------------------------------------------------------------------------------------
# 2. Skew symmetry of D' - 2C from the module's own D (jvp) and C
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("n", [3, 4])
def test_skew_symmetry(n, variant):
    N = 2 + 2 * n
    for pname, p in PARAM_SETS.items():
        for i, (z, zd) in enumerate(_states(n, seed=100 + n, count=10)):
            v, u = _vu(N, z)
            got = everything(p, _j(z), _j(zd), _j(v), _j(u), n, variant)
            Nm = np.asarray(got["Ddot"]) - 2 * np.asarray(got["C"])
            sym = np.linalg.norm(Nm + Nm.T) / np.linalg.norm(np.asarray(got["Ddot"]))
            assert sym <= 1e-12, f"n={n} {variant} [{pname}, state {i}]: ||sym(D' - 2C)|| / ||D'|| = {sym:.3e}"
            # and C is the linear map behind coriolis_times
            _close(np.asarray(got["C"]) @ v, got["Cv"], f"n={n} {variant} [{pname}, state {i}] C v", rtol=1e-12)


# ----------------------------------------------------------------------------------------------------------
# 3. n = 2 is the hand-written 6-DOF model
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
def test_n2_matches_model(variant):
    for pname, p in PARAM_SETS.items():
        for i, (z, zd) in enumerate(_states(2, seed=200, count=10)):
            what = f"n=2 {variant} [{pname}, state {i}] nmode vs model"
            v, u = _vu(6, z)
            got = everything(p, _j(z), _j(zd), _j(v), _j(u), 2, variant)
            ref = model_everything(p, _j(z), _j(zd), _j(v), _j(u), variant)
            for key in ("D", "B", "P", "T", "Cv", "C"):
                _close(got[key], ref[key], f"{what}: {key}", rtol=1e-12)
            _close(got["acc"], ref["acc"], f"{what}: acceleration", rtol=1e-11)
    for pname, p in PARAM_SETS.items():
        _close(_nmode.modal_stiffness(p, 2), _model.modal_stiffness(p), f"n=2 [{pname}] modal_stiffness vs model")
        _close(_nmode.modal_mass(p, 2), _model.modal_mass(p), f"n=2 [{pname}] modal_mass vs model")


@pytest.mark.parametrize("variant", VARIANTS)
def test_n2_damped_acceleration_matches_model(variant):
    """With modal (scalar zeta) and Rayleigh damping, n = 2 still agrees with the 6-DOF model."""
    p = BoomParams(zeta=0.02, rayleigh_alpha=0.3, rayleigh_beta=2e-5)
    for i, (z, zd) in enumerate(_states(2, seed=300)):
        v, u = _vu(6, z)
        got = everything(p, _j(z), _j(zd), _j(v), _j(u), 2, variant)["acc"]
        ref = model_everything(p, _j(z), _j(zd), _j(v), _j(u), variant)["acc"]
        _close(got, ref, f"n=2 {variant} [damped, state {i}] acceleration nmode vs model", rtol=1e-11)


# ----------------------------------------------------------------------------------------------------------
# 4. Energy conservation of the undamped, unforced n = 4 model under RK4: drift O(dt^4)
# ----------------------------------------------------------------------------------------------------------
T_END = 0.2
N_BLOCKS = 100  # energy recorded every T_END / N_BLOCKS


@functools.partial(jax.jit, static_argnames=("n", "variant"))
def _rk4_energies(p, z0, zd0, dt, substeps, n, variant):
    """Energy after each of N_BLOCKS blocks of ``substeps`` fixed RK4 steps of size dt (u = 0)."""
    u = jnp.zeros_like(z0)

    def f(y):
        z, zd = y
        return zd, _nmode.acceleration(p, z, zd, u, n, variant)

    def axpy(a, dy, y):
        return jax.tree_util.tree_map(lambda yi, di: yi + a * di, y, dy)

    def step(_, y):
        k1 = f(y)
        k2 = f(axpy(dt / 2, k1, y))
        k3 = f(axpy(dt / 2, k2, y))
        k4 = f(axpy(dt, k3, y))
        return jax.tree_util.tree_map(lambda yi, a, b, c, d: yi + dt / 6 * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4)

    def block(y, _):
        y = jax.lax.fori_loop(0, substeps, step, y)
        return y, _nmode.energy(p, y[0], y[1], n, variant)

    _, E = jax.lax.scan(block, (z0, zd0), None, length=N_BLOCKS)
    return E


@pytest.mark.parametrize("variant", VARIANTS)
def test_energy_conservation_rk4(variant):
    n = 4
    p = BoomParams()
    j = np.arange(1, n + 1)
    # nonzero deflections in every mode (strain energy ~ 1/j^4 of mode 1's), velocities in every coordinate
    q = np.concatenate([0.01 / j**4, -0.008 / j**4])
    qd = np.concatenate([0.05 / j**2, -0.04 / j**2])
    z0 = np.concatenate([[0.6, -0.3], q])
    zd0 = np.concatenate([[0.3, -0.4], qd])
    # highest frequency of the linearised elastic system, K = EI (j pi / l)^4 l / 2 typed in here
    K = np.concatenate([[0.0, 0.0], [p.EI1 * (jj * math.pi / p.l1) ** 4 * p.l1 / 2 for jj in j]])
    K = np.concatenate([K, [p.EI2 * (jj * math.pi / p.l2) ** 4 * p.l2 / 2 for jj in j]])
    D0 = np.asarray(_nmode.mass_matrix(p, _j(z0), n, variant))
    omega_max = float(np.sqrt(np.max(np.real(np.linalg.eigvals(np.linalg.solve(D0, np.diag(K)))))))
    t_block = T_END / N_BLOCKS
    substeps = math.ceil(t_block * omega_max / 0.2)  # omega dt <= 0.2, well inside RK4's stability (2.8)
    E0 = float(_nmode.energy(p, _j(z0), _j(zd0), n, variant))
    scale = float(_nmode.kinetic_energy(p, _j(z0), _j(zd0), n, variant)) + abs(E0)
    drifts = []
    for sub in (substeps, 2 * substeps):
        dt = t_block / sub
        assert omega_max * dt < 2.8
        E = np.asarray(_rk4_energies(p, _j(z0), _j(zd0), dt, sub, n, variant))
        assert np.all(np.isfinite(E)), f"{variant}: non-finite energy with dt = {dt:.3e}"
        drifts.append(float(np.max(np.abs(E - E0))) / scale)
    ratio = drifts[0] / max(drifts[1], 1e-300)
    msg = (
        f"n={n} {variant}: omega_max = {omega_max:.1f} rad/s, dt = {t_block / substeps:.3e} s; relative energy "
        f"drift {drifts[0]:.3e} -> {drifts[1]:.3e} when dt halves (ratio {ratio:.1f}, expected ~16-32)"
    )
    print("\n" + msg)
    assert drifts[0] < 1e-5, msg
    assert ratio > 8, msg
