"""Independent symbolic (sympy) derivation of the folding-boom dynamics, checked against ``afsmc_jax.core.model``.

Nothing here is taken from the code's formulas: the "full" model is derived from the kinematics of the
assumed-mode discretisation (paper Section II), the "paper"/"consistent" matrices are typed in from the
formulas printed below eq. (2) of the seed paper, and every Coriolis term comes from Lagrange's equations /
the Christoffel symbols of the respective D.

Kinematics (beam i at absolute angle theta_i to the horizontal, e(t) = (cos t, sin t), n(t) = (-sin t, cos t)):

    w_i(x) = q_i1 sin(pi x / l_i) + q_i2 sin(2 pi x / l_i)
    beam 1:   r = x e(theta1) + w_1(x) n(theta1),                       x in [0, l1], density m1 / l1
    beam 2:   r = l1 e(theta1) + x e(theta2) + w_2(x) n(theta2),        x in [0, l2], density m2 / l2
    tip mass: r = l1 e(theta1) + l2 e(theta2)                           (the modes vanish at the beam ends)

    T = sum_i int rho_i |r_dot|^2 / 2 dx + m |r_tip_dot|^2 / 2,    r_dot = (dr/dz) zdot
    P = sum_i int rho_i g y dx + m g y_tip + sum_i EI_i / 2 int (w_i'')^2 dx

    D = d^2 T / dzdot^2,  B = dP/dz,
    (C zdot)_k = sum_ij (dD_ki/dz_j - 1/2 dD_ij/dz_k) zdot_i zdot_j,
    C_kj = sum_i Gamma_kji zdot_i,  Gamma_kji = 1/2 (dD_kj/dz_i + dD_ki/dz_j - dD_ij/dz_k)   (Christoffel).

Run with ``pytest tests/test_symbolic.py -q -s`` to see the measured non-skewness of the printed C.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp
from helpers import close
from sympy.simplify.fu import TR8, TR10i

import afsmc_jax  # noqa: F401  (enables float64 in JAX)
from afsmc_jax.core import model as _model
from afsmc_jax.core.params import BoomParams


class _Jitted:
    """The model functions under test, jitted once per variant (eager jvp/grad/jacfwd is slow)."""

    def __init__(self, names):
        for name in names:
            setattr(self, name, jax.jit(getattr(_model, name), static_argnames="variant"))


model = _Jitted(
    ["mass_matrix", "coriolis_matrix", "coriolis_times", "potential_forces", "potential_energy", "acceleration"]
)

RTOL = 1e-10
N_STATES = 10

# ----------------------------------------------------------------------------------------------------------
# Symbols
# ----------------------------------------------------------------------------------------------------------
m1, m2, m, l1, l2, g, EI1, EI2 = sp.symbols("m1 m2 m l1 l2 g EI1 EI2", positive=True)
PARAM_SYMS = (m1, m2, m, l1, l2, g, EI1, EI2)
PARAM_NAMES = ("m1", "m2", "m", "l1", "l2", "g", "EI1", "EI2")
th1, th2, q11, q12, q21, q22 = sp.symbols("theta1 theta2 q11 q12 q21 q22", real=True)
Z = sp.Matrix([th1, th2, q11, q12, q21, q22])
ZD = sp.Matrix(sp.symbols("theta1_d theta2_d q11_d q12_d q21_d q22_d", real=True))
VV = sp.Matrix(sp.symbols("v0:6", real=True))  # a free vector (for x^T A x and C v)
x = sp.symbols("x", nonnegative=True)
PI = sp.pi

PARAM_SETS = {
    "default": BoomParams(),
    "other": BoomParams(m1=500.0, m2=700.0, m=80.0, l1=6.0, l2=9.0, g=9.81, EI1=3e8, EI2=2e8),
}


def _e(t):
    return sp.Matrix([sp.cos(t), sp.sin(t)])


def _n(t):
    return sp.Matrix([-sp.sin(t), sp.cos(t)])


def _integrate_x(expr, length):
    """Exact int_0^length expr dx, term by term (the x-dependent factor of each term is integrated once)."""
    expr = sp.expand(expr)
    cache: dict = {}
    total = sp.Integer(0)
    for term in sp.Add.make_args(expr):
        coeff, xpart = term.as_independent(x, as_Add=False)
        if xpart not in cache:
            val = sp.integrate(xpart, (x, 0, length))
            assert not val.has(sp.Integral, sp.Piecewise), (xpart, val)
            cache[xpart] = sp.expand(val)
        total += coeff * cache[xpart]
    return sp.expand(total)


def _canon(expr):
    """Canonical trig form: products and powers of sin/cos turned into sums (fu's TR8), then expanded.

    Exact; sin^2 + cos^2 and cos a cos b + sin a sin b = cos(a - b) cancel/combine automatically, so a
    difference of two equal expressions reduces to 0 without the (slow) general ``simplify``.
    """
    return sp.expand(TR8(sp.expand(expr)))


def _is_zero(expr):
    e = _canon(expr)
    return e == 0 or sp.simplify(e) == 0


def _mat_is_zero(A):
    return all(_is_zero(a) for a in A)


def _christoffel_C(D):
    """C_kj = sum_i Gamma_kji zdot_i for the mass matrix D(z) (6x6 sympy)."""
    dD = [D.diff(Z[i]) for i in range(6)]  # dD[i][k, j] = dD_kj / dz_i
    C = sp.zeros(6, 6)
    for k in range(6):
        for j in range(6):
            C[k, j] = sum(sp.Rational(1, 2) * (dD[i][k, j] + dD[j][k, i] - dD[k][i, j]) * ZD[i] for i in range(6))
    return C.applyfunc(sp.expand)


def _lagrange_Czdot(D):
    """(C zdot)_k = sum_ij (dD_ki/dz_j - 1/2 dD_ij/dz_k) zdot_i zdot_j, straight from Lagrange's equations."""
    out = sp.zeros(6, 1)
    for k in range(6):
        out[k] = sum(
            (D[k, i].diff(Z[j]) - sp.Rational(1, 2) * D[i, j].diff(Z[k])) * ZD[i] * ZD[j]
            for i in range(6)
            for j in range(6)
        )
    return out.applyfunc(sp.expand)


def _Ddot(D):
    return sum((D.diff(Z[i]) * ZD[i] for i in range(6)), sp.zeros(6, 6))


# ----------------------------------------------------------------------------------------------------------
# Derivations (once per session)
# ----------------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def derive_full():
    """Exact Lagrangian of the assumed-mode model: T, D, P (gravity + strain parts), B."""
    rho1, rho2 = m1 / l1, m2 / l2
    w1 = q11 * sp.sin(PI * x / l1) + q12 * sp.sin(2 * PI * x / l1)
    w2 = q21 * sp.sin(PI * x / l2) + q22 * sp.sin(2 * PI * x / l2)
    r1 = x * _e(th1) + w1 * _n(th1)
    r2 = l1 * _e(th1) + x * _e(th2) + w2 * _n(th2)
    rt = l1 * _e(th1) + l2 * _e(th2)

    def vel(r):
        return r.jacobian(Z) * ZD

    def sq(v):
        return (v.T * v)[0, 0]

    T = (
        _integrate_x(rho1 * sq(vel(r1)) / 2, l1)
        + _integrate_x(rho2 * sq(vel(r2)) / 2, l2)
        + sp.expand(m * sq(vel(rt)) / 2)
    )
    T = _canon(T)
    D = sp.hessian(T, ZD).applyfunc(_canon)
    # the kinetic energy is a quadratic form: the Hessian reproduces it exactly
    assert _is_zero((ZD.T * D * ZD)[0, 0] / 2 - T)

    P_grav = _integrate_x(rho1 * g * r1[1], l1) + _integrate_x(rho2 * g * r2[1], l2) + m * g * rt[1]
    P_strain = _integrate_x(EI1 / 2 * w1.diff(x, 2) ** 2, l1) + _integrate_x(EI2 / 2 * w2.diff(x, 2) ** 2, l2)
    P_grav, P_strain = _canon(P_grav), _canon(P_strain)
    P = P_grav + P_strain
    B = sp.Matrix([sp.diff(P, zi) for zi in Z]).applyfunc(_canon)
    Czdot = _lagrange_Czdot(D)
    C = _christoffel_C(D)
    return dict(T=T, D=D, P=P, P_grav=P_grav, P_strain=P_strain, B=B, Czdot=Czdot, C=C, Ddot=_Ddot(D))


@functools.lru_cache(maxsize=None)
def derive_paper():
    """D, B and C typed in from the formulas printed below eq. (2) of the paper."""
    phi = th1 - th2
    c, s = sp.cos(phi), sp.sin(phi)
    G = sp.Matrix(
        [
            [(m1 / 3 + m2 + m) * l1**2, (m2 / 2 + m) * l1 * l2 * c],
            [(m2 / 2 + m) * l1 * l2 * c, (m2 / 3 + m) * l2**2],
        ]
    )
    H = sp.Matrix(
        [
            [m1 * l1 / PI, -sp.Rational(1, 2) * m1 * l1 / PI, 2 * m2 * l1 / PI * c, 0],
            [0, 0, m2 * l2 / PI, -sp.Rational(1, 2) * m2 * l2 / PI],
        ]
    )
    M = sp.diag(m1 / 2, m1 / 2, m2 / 2, m2 / 2)
    D = sp.BlockMatrix([[G, H], [H.T, M]]).as_explicit()
    U = sp.Matrix(
        [
            [0, (m2 / 2 + m) * l1 * l2 * s],
            [-sp.Rational(1, 2) * (m2 + m) * l1 * l2 * s, 0],  # as printed
        ]
    )
    V = sp.Matrix([[0, 0, -2 * m2 * l1 * s / PI, 0], [0, 0, 0, 0]])
    X = sp.Matrix([[0, 0, 2 / PI * m2 * l1 * s * (ZD[0] + ZD[1]), 0], [0, 0, 0, 0]])
    Thd = sp.diag(ZD[0], ZD[1])
    C = sp.BlockMatrix([[U * Thd, X], [V.T * Thd, sp.zeros(4, 4)]]).as_explicit()
    B = sp.Matrix(
        [
            (m1 / 2 + m2 + m) * g * l1 * sp.cos(th1),
            (m2 / 2 + m) * g * l2 * sp.cos(th2),
            EI1 * PI**4 / (2 * l1**3) * q11,
            8 * EI1 * PI**4 / l1**3 * q12,
            EI2 * PI**4 / (2 * l2**3) * q21,
            8 * EI2 * PI**4 / l2**3 * q22,
        ]
    )
    C_chr = _christoffel_C(D)  # the "consistent" C
    return dict(D=D, B=B, C=C, C_chr=C_chr, Czdot_chr=_lagrange_Czdot(D), Ddot=_Ddot(D))


def _lam(expr, *extra):
    args = (PARAM_SYMS, tuple(Z), tuple(ZD)) + extra
    return sp.lambdify(args, expr, modules="numpy")


@functools.lru_cache(maxsize=None)
def numeric():
    """lambdified versions of everything compared below: f(params, z, zdot[, v])."""
    F, Pp = derive_full(), derive_paper()
    return dict(
        full_D=_lam(F["D"]),
        full_B=_lam(F["B"]),
        full_P=_lam(F["P"]),
        full_Czdot=_lam(F["Czdot"]),
        full_C=_lam(F["C"]),
        full_Ddot=_lam(F["Ddot"]),
        paper_D=_lam(Pp["D"]),
        paper_B=_lam(Pp["B"]),
        paper_C=_lam(Pp["C"]),
        cons_C=_lam(Pp["C_chr"]),
        cons_Czdot=_lam(Pp["Czdot_chr"]),
        paper_Ddot=_lam(Pp["Ddot"]),
    )


# ----------------------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------------------
def _pvals(p: BoomParams):
    return tuple(float(getattr(p, n)) for n in PARAM_NAMES)


def _states(seed=0, n=N_STATES):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        z = np.concatenate([rng.uniform(0.0, np.pi, 2), rng.uniform(-0.05, 0.05, 4)])
        zd = rng.normal(size=6)
        out.append((z, zd))
    return out


def _call(f, p, z, zd, *extra):
    out = np.asarray(f(_pvals(p), tuple(z), tuple(zd), *extra), dtype=float)
    return out.ravel() if out.ndim == 2 and out.shape[1] == 1 else out


def _close(actual, expected, what, rtol=RTOL):
    """tests/helpers.close at this module's tolerance."""
    close(actual, expected, what, rtol)


def _j(a):
    return jnp.asarray(np.asarray(a, dtype=float))


@pytest.fixture(scope="module")
def num():
    return numeric()


CASES = [(name, z, zd) for k, name in enumerate(PARAM_SETS) for (z, zd) in _states(seed=k)]
CASE_IDS = [f"{name}-{i}" for name in PARAM_SETS for i in range(N_STATES)]


# ----------------------------------------------------------------------------------------------------------
# 1. "full": the exact assumed-mode Lagrangian
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pname,z,zd", CASES, ids=CASE_IDS)
def test_full_matches_lagrangian(num, pname, z, zd):
    p = PARAM_SETS[pname]
    zj, zdj = _j(z), _j(zd)
    _close(model.mass_matrix(p, zj, "full"), _call(num["full_D"], p, z, zd), "full D")
    _close(model.potential_forces(p, zj, "full"), _call(num["full_B"], p, z, zd), "full B")
    _close(model.potential_energy(p, zj, "full"), _call(num["full_P"], p, z, zd), "full P")
    czd = _call(num["full_Czdot"], p, z, zd).ravel()
    _close(model.coriolis_times(p, zj, zdj, zdj, "full"), czd, "full C(z,zdot) zdot")
    C_sym = _call(num["full_C"], p, z, zd)
    _close(model.coriolis_matrix(p, zj, zdj, "full"), C_sym, "full C matrix (Christoffel)")
    # the Christoffel matrix reproduces Lagrange's C zdot, and D' - 2C is skew
    _close(C_sym @ zd, czd, "sympy Christoffel C zdot vs Lagrange")
    N = _call(num["full_Ddot"], p, z, zd) - 2 * C_sym
    assert np.max(np.abs(N + N.T)) <= 1e-10 * np.max(np.abs(N))
    # the whole right-hand side: zddot = D^-1 (u - C zdot - B)
    u = np.linspace(-1e4, 1e4, 6)
    D_sym = _call(num["full_D"], p, z, zd)
    acc = np.linalg.solve(D_sym, u - czd - _call(num["full_B"], p, z, zd).ravel())
    _close(model.acceleration(p, zj, zdj, _j(u), "full"), acc, "full acceleration", rtol=1e-8)


def test_full_reduces_to_paper_at_q0():
    """D_full(q=0) == D_paper exactly; B_full(q=0) - B_paper = gravity acting on the deflection modes."""
    F, Pp = derive_full(), derive_paper()
    q0 = {q11: 0, q12: 0, q21: 0, q22: 0}
    assert _mat_is_zero(F["D"].subs(q0) - Pp["D"])
    dB = (F["B"] - Pp["B"]).subs(q0).applyfunc(_canon)
    expected = sp.Matrix([0, 0, 2 * g * m1 * sp.cos(th1) / PI, 0, 2 * g * m2 * sp.cos(th2) / PI, 0])
    assert _mat_is_zero(dB - expected)
    # at general q: exactly which terms the paper drops
    dD = (F["D"] - Pp["D"]).applyfunc(lambda e: sp.factor(TR10i(_canon(e))))
    dD_expected = sp.zeros(6, 6)
    dD_expected[0, 0] = m1 / 2 * (q11**2 + q12**2)
    dD_expected[1, 1] = m2 / 2 * (q21**2 + q22**2)
    dD_expected[0, 1] = dD_expected[1, 0] = 2 * m2 * l1 / PI * q21 * sp.sin(th1 - th2)
    assert _mat_is_zero(dD - dD_expected)
    dB_all = (F["B"] - Pp["B"]).applyfunc(lambda e: sp.factor(_canon(e)))
    dB_all_expected = sp.Matrix(
        [
            -2 * g * m1 * q11 * sp.sin(th1) / PI,
            -2 * g * m2 * q21 * sp.sin(th2) / PI,
            2 * g * m1 * sp.cos(th1) / PI,
            0,
            2 * g * m2 * sp.cos(th2) / PI,
            0,
        ]
    )
    assert _mat_is_zero(dB_all - dB_all_expected)
    # the strain energy alone reproduces the printed elastic part of B, and the rigid gravity the printed B_theta
    P_paper = F["P_grav"].subs(q0) + F["P_strain"]
    assert _mat_is_zero(sp.Matrix([P_paper.diff(zi) for zi in Z]) - Pp["B"])
    print("\nD_full - D_paper =", dD[:2, :2].tolist(), "(other blocks 0)")
    print("B_full - B_paper =", list(dB_all))


# ----------------------------------------------------------------------------------------------------------
# 2. "consistent": paper D and B, Christoffel C; and the printed D, B for both paper variants
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pname,z,zd", CASES, ids=CASE_IDS)
def test_paper_D_B_and_consistent_C(num, pname, z, zd):
    p = PARAM_SETS[pname]
    zj, zdj = _j(z), _j(zd)
    D_sym = _call(num["paper_D"], p, z, zd)
    B_sym = _call(num["paper_B"], p, z, zd).ravel()
    for variant in ("paper", "consistent"):
        _close(model.mass_matrix(p, zj, variant), D_sym, f"{variant} D vs printed")
        _close(model.potential_forces(p, zj, variant), B_sym, f"{variant} B vs printed")
    czd = _call(num["cons_Czdot"], p, z, zd).ravel()
    _close(model.coriolis_times(p, zj, zdj, zdj, "consistent"), czd, "consistent C zdot")
    C_sym = _call(num["cons_C"], p, z, zd)
    _close(model.coriolis_matrix(p, zj, zdj, "consistent"), C_sym, "consistent C matrix")
    v = np.cos(np.arange(6) + z[0])  # an arbitrary vector: C v for v != zdot
    _close(model.coriolis_times(p, zj, zdj, _j(v), "consistent"), C_sym @ v, "consistent C v")
    N = _call(num["paper_Ddot"], p, z, zd) - 2 * C_sym
    assert np.max(np.abs(N + N.T)) <= 1e-10 * np.max(np.abs(N))
    u = np.linspace(-1e4, 1e4, 6)
    acc = np.linalg.solve(D_sym, u - czd - B_sym)
    _close(model.acceleration(p, zj, zdj, _j(u), "consistent"), acc, "consistent acceleration", rtol=1e-8)


def test_consistent_C_closed_form():
    """Christoffel C zdot of the printed D, in closed form (a = (m2/2+m) l1 l2, b = 2 m2 l1 / pi, s = sin phi)."""
    Pp = derive_paper()
    s = sp.sin(th1 - th2)
    a, b = (m2 / 2 + m) * l1 * l2, 2 * m2 * l1 / PI
    t1d, t2d, q21d = ZD[0], ZD[1], ZD[4]
    expected = sp.Matrix(
        [
            a * s * t2d**2 + b * s * t2d * q21d,
            -a * s * t1d**2 - b * s * t1d * q21d,
            0,
            0,
            -b * s * t1d * (t1d - t2d),
            0,
        ]
    )
    assert _mat_is_zero(Pp["Czdot_chr"] - expected)


# ----------------------------------------------------------------------------------------------------------
# 3. "paper": C exactly as printed, and how far it is from the Christoffel C
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pname,z,zd", CASES, ids=CASE_IDS)
def test_paper_C_as_printed(num, pname, z, zd):
    p = PARAM_SETS[pname]
    zj, zdj = _j(z), _j(zd)
    C_sym = _call(num["paper_C"], p, z, zd)
    _close(model.coriolis_matrix(p, zj, zdj, "paper"), C_sym, "paper C vs printed")
    v = np.sin(np.arange(6) + z[1])
    _close(model.coriolis_times(p, zj, zdj, _j(v), "paper"), C_sym @ v, "paper C v")
    D_sym = _call(num["paper_D"], p, z, zd)
    B_sym = _call(num["paper_B"], p, z, zd).ravel()
    u = np.linspace(-1e4, 1e4, 6)
    acc = np.linalg.solve(D_sym, u - C_sym @ zd - B_sym)
    _close(model.acceleration(p, zj, zdj, _j(u), "paper"), acc, "paper acceleration", rtol=1e-8)


def test_printed_C_is_not_skew_consistent(num):
    """Property 2 fails for the printed C: measure x^T (D' - 2C) x and the error of C zdot vs Lagrange."""
    Pp = derive_paper()
    # symbolic: printed minus Lagrangian C zdot, and the quadratic form x^T (D' - 2C) x
    diff = (Pp["C"] * ZD - Pp["Czdot_chr"]).applyfunc(lambda e: sp.factor(_canon(e)))
    quad = sp.factor(_canon((VV.T * (Pp["Ddot"] - 2 * Pp["C"]) * VV)[0, 0]))
    s = sp.sin(th1 - th2)
    # derived by hand: the X entry has (theta1_d + theta2_d) where Lagrange gives theta2_d, V misses the
    # theta1_d theta2_d term, and U21 = -(1/2)(m2 + m) is short of -(m2/2 + m) by -m/2.
    b = 2 * m2 * l1 / PI
    diff_expected = sp.Matrix(
        [
            b * s * ZD[0] * ZD[4],
            m / 2 * l1 * l2 * s * ZD[0] ** 2 + b * s * ZD[0] * ZD[4],
            0,
            0,
            -b * s * ZD[0] * ZD[1],
            0,
        ]
    )
    assert _mat_is_zero(diff - diff_expected)
    quad_expected = -s * ZD[0] * VV[0] * (m * l1 * l2 * VV[1] + 2 * b * VV[4])
    assert _is_zero(quad - quad_expected)
    print("\nprinted C zdot - Lagrange C zdot =", list(diff))
    print("x^T (Ddot - 2 C_printed) x =", quad)

    rng = np.random.default_rng(123)
    worst_quad, worst_czd, median_czd = {}, {}, {}
    for pname, p in PARAM_SETS.items():
        wq = wc = 0.0
        rel_czd = []
        for z, zd in _states(seed=7, n=200):
            Ddot = _call(num["paper_Ddot"], p, z, zd)
            Cp = _call(num["paper_C"], p, z, zd)
            Cc = _call(num["cons_C"], p, z, zd)
            Nmat = Ddot - 2 * Cp
            nd = np.linalg.norm(Ddot, 2)
            for _ in range(20):
                xv = rng.normal(size=6)
                wq = max(wq, abs(xv @ Nmat @ xv) / (xv @ xv * nd))
            rel_czd.append(np.linalg.norm(Cp @ zd - Cc @ zd) / np.linalg.norm(Cc @ zd))
            wc = max(wc, rel_czd[-1])
            # and the code's "paper" variant has the same defect (it implements the printed C)
            Ccode = np.asarray(model.coriolis_matrix(p, _j(z), _j(zd), "paper"))
            sym = (Ddot - 2 * Ccode) + (Ddot - 2 * Ccode).T  # must vanish for Property 2
            assert np.linalg.norm(sym) > 1e-8 * nd
        worst_quad[pname], worst_czd[pname], median_czd[pname] = wq, wc, float(np.median(rel_czd))
        assert wq > 1e-8, f"printed C unexpectedly skew-consistent for {pname}: {wq}"
        assert wc > 1e-8
    for pname in PARAM_SETS:
        print(
            f"[{pname}] max |x^T (Ddot - 2C_printed) x| / (|x|^2 ||Ddot||_2) = {worst_quad[pname]:.4f};  "
            f"|C_printed zdot - C_Lagrange zdot| / |C_Lagrange zdot|: max {worst_czd[pname]:.4f}, "
            f"median {median_czd[pname]:.4f} (200 states)"
        )
