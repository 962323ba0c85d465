"""The peer a performance-minded CPU user would write: the closed loop hand-fused into one Numba kernel.

The same computation as :func:`afsmc_jax.twins.numpy_reference.simulate_numpy` (the paper's consistent model for plant
and controller, the adaptive fuzzy SMC inside the right-hand side, fixed-step classical RK4 on the 42-state closed
loop z, zdot, theta_k, divergence handled as in the project) written the plain way: a ``numba.prange`` loop over the
samples, each one stepped to the end by scalar code (locals for z, zdot and every intermediate, four 42-vectors for
the RK4 stages allocated once per sample), compiled once per dtype with ``@njit(parallel=True, fastmath=False)``
and Numba's default schedule. The right-hand side and the metrics are ``njit`` helpers left to LLVM to inline
(``inline="always"`` would cost ~15 s more compile per dtype for a few per cent). The per-sample
constants (the ``p_*``, ``c_*``, ``f_*`` of :class:`numpy_reference.BatchLoop`) are made by NumPy before the
kernel and passed as one (B, 181) array; the run's constants and the per-step times as arrays of the run's dtype,
so a float32 run computes in float32 throughout (no float64 literal reaches the kernel's arithmetic).

The operations are those of ``BatchLoop.rhs`` in the same order, so float64 results agree with the NumPy twin to
rounding (``exp``, ``sin``, ``cos`` come from another library). Metrics: ``n``, ``sum_e2``, ``max_e``, ``sum_pe2``,
``max_pe``, ``max_pe_norm``, ``sum_u2``, ``max_u``, ``tv_u``, ``u_prev``, ``max_q``, ``sum_q2``, the chattering
high-pass ``hp`` / ``sum_hp2`` and ``t_reach``, reduced at each step start while the sample is alive; not
implemented: ``max_q_end``, the growth fit ``fit_*``, ``mean_u`` / ``m2_u`` and the ``*_steady`` entries.

``numba`` is in the ``bench`` extra (``pip install -e '.[bench]'``); it is imported only when a kernel is first
needed, and without it :func:`bench_numba` returns None and the bench says so.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from afsmc_jax.bench.peers import numpy_leaves
from afsmc_jax.bench.workload import DT, time_median, workload
from afsmc_jax.core.filters import highpass_coefficients
from afsmc_jax.native.layout import (
    A_CZ,
    A_E,
    A_S,
    A_U,
    AG,
    CEN,
    CGB0,
    CGB1,
    CGD0,
    CGD1,
    CH,
    CH00,
    CH01,
    CH12,
    CH13,
    CH20,
    CH21,
    CIW,
    CK20,
    CK21,
    CKC,
    CKQ,
    CM,
    D0,
    D1,
    G_CTH,
    G_DT,
    G_FLOOR,
    G_HA1,
    G_HA2,
    G_HB0,
    G_HB1,
    G_HB2,
    G_HDT,
    G_ONE,
    G_QMAX,
    G_RATE,
    G_REACH,
    G_RMAX,
    G_SIXTH,
    G_STH,
    G_TH1D,
    G_TRANS,
    G_ZERO,
    GAM,
    H00,
    H01,
    H12,
    H13,
    HI,
    HM00,
    HM01,
    HM02,
    HM12,
    HM13,
    IW6,
    IWID,
    L1,
    L2,
    LAM,
    LO,
    M_HP,
    M_ME,
    M_MPE,
    M_MPEN,
    M_MQ,
    M_MU,
    M_N,
    M_SE2,
    M_SHP2,
    M_SPE2,
    M_SQ2,
    M_SU2,
    M_TR,
    M_TV,
    M_UP,
    METRICS,
    MINV,
    N_AUX,
    N_M,
    N_P,
    PCD,
    PGB0,
    PGB1,
    PH,
    PKC,
    PKQ,
    S00A,
    S00B,
    S01,
    S11,
    T_COS,
    T_END,
    T_SIN,
    T_T,
    T_ZD1,
    T_ZD1E,
    T_ZD1H,
)
from afsmc_jax.native.layout import METRIC_KEYS as METRIC_KEYS  # re-exported: the keys simulate_numba returns
from afsmc_jax.twins.numpy_reference import (
    EXP_FLOOR,
    N_DOF,
    N_RULES,
    N_STATE,
    RATE,
    STATUS_BOUND,
    STATUS_NONFINITE,
    THETA1_D,
    BatchLoop,
    batched_leaves,
    full_batch,
)


def available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


@functools.cache
def _kernel():
    """The compiled kernel (numba imported here; one specialisation per dtype, made at its first call)."""
    import numba  # deferred: an optional or heavy dependency, loaded on use

    prange = numba.prange

    @numba.njit(fastmath=False)
    def rhs(zd1, x, p, g, dx, aux, ex, uniform):
        """dx = d/dt x of one sample, the operations of BatchLoop.rhs in its order; e, u, s, cos z[:2] into aux."""
        rate, one, floor = g[G_RATE], g[G_ONE], g[G_FLOOR]
        z0, z1, q0, q1, q2, q3 = x[0], x[1], x[2], x[3], x[4], x[5]
        w0, w1, w2, w3, w4, w5 = x[6], x[7], x[8], x[9], x[10], x[11]
        # ---- controller: e, s, zdot_r (v, rows 0, 1, 4 used), zddot_r = -lam edot (xr)
        e0, e1 = z0 - g[G_TH1D], z1 - zd1
        ed1 = w1 - rate
        le0, le1, le2, le3, le4, le5 = (
            p[LAM] * e0,
            p[LAM + 1] * e1,
            p[LAM + 2] * q0,
            p[LAM + 3] * q1,
            p[LAM + 4] * q2,
            p[LAM + 5] * q3,
        )
        s0, s1, s2, s3, s4, s5 = w0 + le0, ed1 + le1, w2 + le2, w3 + le3, w4 + le4, w5 + le5
        v0, v1, v4 = -le0, rate - le1, -le4
        xr0, xr1, xr2, xr3, xr4, xr5 = (
            -(p[LAM] * w0),
            -(p[LAM + 1] * ed1),
            -(p[LAM + 2] * w2),
            -(p[LAM + 3] * w3),
            -(p[LAM + 4] * w4),
            -(p[LAM + 5] * w5),
        )
        ph = z0 - z1
        c, sn = np.cos(ph), np.sin(ph)
        cz0, cz1 = np.cos(z0), np.cos(z1)
        # ---- u_hat = a_D D xr + a_C C(z, zdot) v + a_B B(z)
        t2 = p[CKC] * c
        ch02 = p[CH] * c
        u0 = p[CGD0] * xr0 + t2 * xr1
        u1 = p[CGD1] * xr1 + t2 * xr0
        u0 = u0 + ((p[CH00] * xr2 + p[CH01] * xr3) + ch02 * xr4)
        u1 = u1 + (p[CH12] * xr4 + p[CH13] * xr5)
        u2 = p[CM] * xr2 + p[CH00] * xr0
        u3 = p[CM + 1] * xr3 + p[CH01] * xr0
        u4 = p[CM + 2] * xr4 + (ch02 * xr0 + p[CH12] * xr1)
        u5 = p[CM + 3] * xr5 + p[CH13] * xr1
        c01 = (p[CK20] * w1 + p[CH20] * w4) * sn
        c10 = (p[CK21] * w0 + p[CH21] * w4) * sn
        c04 = (p[CH20] * sn) * w1
        c14 = (p[CH21] * sn) * w0
        u0 = u0 + (c01 * v1 + c04 * v4)
        u1 = u1 + (c10 * v0 + c14 * v4)
        u4 = u4 + (((v0 + v0) - v1) * c14 + c04 * v0)
        u0 = u0 + p[CGB0] * cz0
        u1 = u1 + p[CGB1] * cz1
        u2 = u2 + p[CKQ] * q0
        u3 = u3 + p[CKQ + 1] * q1
        u4 = u4 + p[CKQ + 2] * q2
        u5 = u5 + p[CKQ + 3] * q3
        aux[A_E], aux[A_E + 1], aux[A_E + 2], aux[A_E + 3], aux[A_E + 4], aux[A_E + 5] = e0, e1, q0, q1, q2, q3
        aux[A_S], aux[A_S + 1], aux[A_S + 2], aux[A_S + 3], aux[A_S + 4], aux[A_S + 5] = s0, s1, s2, s3, s4, s5
        aux[A_U], aux[A_U + 1], aux[A_U + 2], aux[A_U + 3], aux[A_U + 4], aux[A_U + 5] = u0, u1, u2, u3, u4, u5
        aux[A_CZ], aux[A_CZ + 1] = cz0, cz1
        # ---- fuzzy basis xi = softmax(-((s - alpha) / sigma)^2) (clipped s, floored exponents), theta_dot, k
        for i in range(N_DOF):
            s = aux[A_S + i]
            sc = s
            if sc < p[LO + i]:
                sc = p[LO + i]
            if sc > p[HI + i]:
                sc = p[HI + i]
            scw = sc * p[IW6 + i]
            mn = sc
            for m in range(N_RULES):
                j = N_RULES * i + m
                tm = scw - p[CIW + j] if uniform else (sc - p[CEN + j]) * p[IWID + j]
                tm = tm * tm
                ex[m] = tm
                if m == 0 or tm < mn:
                    mn = tm
            for m in range(N_RULES):
                a = mn - ex[m]
                if not a >= floor:  # (fmax: a NaN is floored too)
                    a = floor
                ex[m] = np.exp(a)
            sm = ex[0]
            for m in range(1, N_RULES):
                sm = sm + ex[m]
            r = one / sm
            gs = (p[GAM + i] * s) * r
            k = ex[0] * x[12 + N_RULES * i]
            for m in range(N_RULES):
                dx[12 + N_RULES * i + m] = gs * ex[m]
                if m > 0:
                    k = k + ex[m] * x[12 + N_RULES * i + m]
            aux[A_U + i] = (aux[A_U + i] - p[AG + i] * s) - k * r  # u = u_hat - A s - k
        u0, u1, u2, u3, u4, u5 = aux[A_U], aux[A_U + 1], aux[A_U + 2], aux[A_U + 3], aux[A_U + 4], aux[A_U + 5]
        # ---- plant: r = u - C(z, w) w - B(z) - damping
        r2 = (u2 - p[PKQ] * q0) - p[PCD] * w2
        r3 = (u3 - p[PKQ + 1] * q1) - p[PCD + 1] * w3
        r4 = (u4 - p[PKQ + 2] * q2) - p[PCD + 2] * w4
        r5 = (u5 - p[PKQ + 3] * q3) - p[PCD + 3] * w5
        r0 = u0 - p[PGB0] * cz0
        r1 = u1 - p[PGB1] * cz1
        h = p[PH]
        r0 = r0 - ((p[PKC] * w1 + h * w4) * w1) * sn
        r1 = r1 + ((p[PKC] * w0 + h * w4) * w0) * sn
        r4 = r4 + (((w0 - w1) * w0) * sn) * h
        # ---- D x = r: Schur complement on the rigid 2x2 block, then the deflection rows
        y0 = ((p[HM00] * r2 + p[HM01] * r3) + (p[HM02] * c) * r4) + r0
        y1 = (p[HM12] * r4 + p[HM13] * r5) + r1
        c2 = c * c
        det = one / (p[D0] - p[D1] * c2)
        s00 = p[S00A] - p[S00B] * c2
        s01 = p[S01] * c
        x0 = (p[S11] * y0 - s01 * y1) * det
        x1 = (s00 * y1 - s01 * y0) * det
        hc = h * c
        for j in range(6):
            dx[j] = x[6 + j]
        dx[6], dx[7] = x0, x1
        dx[8] = (r2 - p[H00] * x0) * p[MINV]
        dx[9] = (r3 - p[H01] * x0) * p[MINV + 1]
        dx[10] = (r4 - (hc * x0 + p[H12] * x1)) * p[MINV + 2]
        dx[11] = (r5 - p[H13] * x1) * p[MINV + 3]

    @numba.njit(fastmath=False)
    def metrics(mt, x, aux, p, g, tt):
        """Reductions of the step starting at t (stage-1 values), as update_metrics / _extra_metrics."""
        first = mt[M_N] == 0
        for j in range(4):
            q = x[2 + j]
            mt[M_SQ2 + j] += q * q
            if abs(q) > mt[M_MQ + j]:
                mt[M_MQ + j] = abs(q)
        hb0, hb1, hb2, ha1, ha2 = g[G_HB0], g[G_HB1], g[G_HB2], g[G_HA1], g[G_HA2]
        for i in range(N_DOF):
            u = aux[A_U + i]
            if first:
                x1, x2, y1, y2 = u, u, g[G_ZERO], g[G_ZERO]
            else:
                x1, x2, y1, y2 = mt[M_HP + i], mt[M_HP + 6 + i], mt[M_HP + 12 + i], mt[M_HP + 18 + i]
            y = hb0 * u + hb1 * x1 + hb2 * x2 - ha1 * y1 - ha2 * y2
            mt[M_HP + i], mt[M_HP + 6 + i], mt[M_HP + 12 + i], mt[M_HP + 18 + i] = u, x1, y, y1
            mt[M_SHP2 + i] += y * y
            if abs(aux[A_S + i]) > g[G_REACH]:
                mt[M_TR + i] = tt[T_END]
            e = aux[A_E + i]
            mt[M_SE2 + i] += e * e
            if abs(e) > mt[M_ME + i]:
                mt[M_ME + i] = abs(e)
            mt[M_SU2 + i] += u * u
            if abs(u) > mt[M_MU + i]:
                mt[M_MU + i] = abs(u)
            if not first:
                mt[M_TV + i] += abs(u - mt[M_UP + i])
            mt[M_UP + i] = u
        mt[M_N] += g[G_ONE]
        # platform position error
        l1, l2 = p[L1], p[L2]
        pe0 = l1 * aux[A_CZ] + l2 * aux[A_CZ + 1]
        pe1 = np.sin(x[0]) * l1 + np.sin(x[1]) * l2
        pe0 = pe0 - (l1 * g[G_CTH] + l2 * tt[T_COS])
        pe1 = pe1 - (l1 * g[G_STH] + l2 * tt[T_SIN])
        a0, a1 = pe0 * pe0, pe1 * pe1
        mt[M_SPE2] += a0
        mt[M_SPE2 + 1] += a1
        nrm = np.sqrt(a0 + a1)
        if nrm > mt[M_MPEN]:
            mt[M_MPEN] = nrm
        if abs(pe0) > mt[M_MPE]:
            mt[M_MPE] = abs(pe0)
        if abs(pe1) > mt[M_MPE + 1]:
            mt[M_MPE + 1] = abs(pe1)

    @numba.njit(parallel=True, fastmath=False, cache=False)
    def kernel(P, G, TT, X, M, status, t_fail, uniform):
        """Every sample of X (B, 42) stepped through the rows of TT in place; M, status, t_fail filled."""
        hdt, dt, sixth = G[G_HDT], G[G_DT], G[G_SIXTH]
        qmax, rmax, transient = G[G_QMAX], G[G_RMAX], G[G_TRANS]
        for b in prange(X.shape[0]):
            x, p, mt = X[b], P[b], M[b]
            xs, acc, k, xn = np.empty_like(x), np.empty_like(x), np.empty_like(x), np.empty_like(x)
            aux, ex = np.empty(N_AUX, X.dtype), np.empty(N_RULES, X.dtype)
            for i in range(TT.shape[0]):
                tt = TT[i]
                rhs(tt[T_ZD1], x, p, G, acc, aux, ex, uniform)
                if tt[T_T] >= transient:
                    metrics(mt, x, aux, p, G, tt)
                for j in range(N_STATE):
                    xs[j] = acc[j] * hdt + x[j]
                rhs(tt[T_ZD1H], xs, p, G, k, aux, ex, uniform)
                for j in range(N_STATE):
                    xs[j] = k[j] * hdt + x[j]
                    acc[j] += k[j] + k[j]
                rhs(tt[T_ZD1H], xs, p, G, k, aux, ex, uniform)
                for j in range(N_STATE):
                    xs[j] = k[j] * dt + x[j]
                    acc[j] += k[j] + k[j]
                rhs(tt[T_ZD1E], xs, p, G, k, aux, ex, uniform)
                finite = True
                for j in range(N_STATE):
                    xn[j] = (acc[j] + k[j]) * sixth + x[j]
                    if not np.isfinite(xn[j]):
                        finite = False
                bound = True
                for j in range(2, 6):
                    if not abs(xn[j]) <= qmax:
                        bound = False
                for j in range(6, 12):
                    if not abs(xn[j]) <= rmax:
                        bound = False
                if not (finite and bound):  # freeze: x keeps the last state that held
                    status[b] = STATUS_BOUND if finite else STATUS_NONFINITE
                    t_fail[b] = tt[T_END]
                    break
                for j in range(N_STATE):
                    x[j] = xn[j]

    return kernel


def _sample_constants(leaves: dict, B: int, dtype) -> tuple[np.ndarray, bool]:
    """P (B, N_P): the per-sample constants of BatchLoop (its formulas, float64 then cast), and whether every
    axis has one fuzzy width (then (s - alpha) / sigma is computed as s / sigma - alpha / sigma, as there)."""
    lp = BatchLoop(leaves, B, dtype)
    P = np.empty((B, N_P), dtype)
    for col, a in (
        (S00A, lp.p_s00a),
        (S00B, lp.p_s00b),
        (S01, lp.p_s01),
        (D0, lp.p_d0),
        (D1, lp.p_d1),
        (S11, lp.p_Sd[0]),
        (HM00, lp.p_HM[0, 0]),
        (HM01, lp.p_HM[0, 1]),
        (HM02, lp.p_hM2),
        (HM12, lp.p_HM[1, 2]),
        (HM13, lp.p_HM[1, 3]),
        (H00, lp.p_H[0, 0]),
        (H01, lp.p_H[0, 1]),
        (H12, lp.p_H[1, 2]),
        (H13, lp.p_H[1, 3]),
        (PKC, lp.p_kc),
        (PH, lp.p_h),
        (PGB0, lp.p_gb[0]),
        (PGB1, lp.p_gb[1]),
        (L1, lp.p_l[0]),
        (L2, lp.p_l[1]),
        (CGD0, lp.c_gd[0]),
        (CGD1, lp.c_gd[1]),
        (CKC, lp.c_kc),
        (CH, lp.c_h),
        (CH00, lp.c_H[0, 0]),
        (CH01, lp.c_H[0, 1]),
        (CH12, lp.c_H[1, 2]),
        (CH13, lp.c_H[1, 3]),
        (CK20, lp.c_k2[0]),
        (CK21, lp.c_k2[1]),
        (CH20, lp.c_h2[0]),
        (CH21, lp.c_h2[1]),
        (CGB0, lp.c_gb[0]),
        (CGB1, lp.c_gb[1]),
    ):
        P[:, col] = a
    for col, a in ((MINV, lp.p_Minv), (PKQ, lp.p_Kq), (PCD, lp.p_cd), (CM, lp.c_M), (CKQ, lp.c_Kq)):
        P[:, col : col + 4] = a.T
    for col, a in ((LAM, lp.lam), (AG, lp.A), (GAM, lp.gamma), (LO, lp.f_lo), (HI, lp.f_hi), (IW6, lp.f_iw6)):
        P[:, col : col + N_DOF] = a.T
    for col, a in ((CEN, lp.f_c), (IWID, lp.f_iw), (CIW, lp.f_ciw)):  # (5, 6, B) rule-major -> (B, 6 x 5)
        P[:, col : col + N_DOF * N_RULES] = a.transpose(2, 1, 0).reshape(B, N_DOF * N_RULES)
    return P, lp.f_uniform


def prepare(
    plant: Any,
    model_params: Any,
    gains: Any,
    estimate: Any,
    z0: Any,
    zdot0: Any,
    *,
    dt: float,
    n_steps: int,
    transient: float = 0.0,
    dtype: Any = np.float64,
    max_deflection: float = 1.0,
    max_rate: float = 1.0e3,
    chatter_cutoff: float = 20.0,
    reach_tol: float = 0.5,
    batch_axis: str = "first",
) -> tuple:
    """The kernel's arguments (P, G, TT, X, M, status, t_fail, uniform) for :func:`simulate_numba`'s inputs; also
    those of the SIMD kernel (:mod:`afsmc_jax.bench.simd_peer`), which takes the same layout."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    ty = dtype.type
    leaves, B = batched_leaves(plant, model_params, gains, estimate, z0, zdot0, batch_axis)
    P, uniform = _sample_constants(leaves, B, dtype)

    (hb0, hb1, hb2), (ha1, ha2) = highpass_coefficients(chatter_cutoff, dt)
    dt_ = ty(dt)
    G = np.array(
        [THETA1_D, RATE, 0, dt_, dt_ / ty(6), transient, max_deflection, max_rate, EXP_FLOOR[dtype.itemsize]]
        + [1, 0, reach_tol, hb0, hb1, hb2, ha1, ha2, math.cos(THETA1_D), math.sin(THETA1_D)],
        dtype,
    )
    G[G_HDT] = ty(0.5) * dt_
    # the step times as the NumPy twin forms them (t = i dt in the dtype, z_d row 1 = rate t, its cos / sin)
    t = np.arange(n_steps).astype(dtype) * dt_
    t_half, t_end = t + G[G_HDT], t + dt_
    rate = G[G_RATE]
    td = rate * t
    TT = np.ascontiguousarray(np.stack([t, t_half, t_end, td, rate * t_half, rate * t_end, np.cos(td), np.sin(td)], 1))

    X = np.zeros((B, N_STATE), dtype)
    X[:, 0:6] = full_batch(leaves["z0"], B, dtype).T
    X[:, 6:12] = full_batch(leaves["zdot0"], B, dtype).T
    M = np.zeros((B, N_M), dtype)
    status = np.zeros(B, np.int32)
    t_fail = np.full(B, np.inf, dtype)
    return P, G, TT, X, M, status, t_fail, bool(uniform)


def outputs(X: np.ndarray, M: np.ndarray, status: np.ndarray, t_fail: np.ndarray) -> dict[str, np.ndarray]:
    """The result dict of :func:`simulate_numba` from the kernel's arrays after the run."""
    B = X.shape[0]
    out = {k: M[:, o : o + (int(np.prod(s)) if s else 1)].reshape((B, *s)).copy() for k, o, s in METRICS}
    out["status"] = status
    out["t_fail"] = t_fail
    out["z_final"] = X[:, 0:6].copy()
    out["zdot_final"] = X[:, 6:12].copy()
    out["theta_final"] = X[:, 12:].reshape(B, N_DOF, N_RULES).copy()
    return out


def simulate_numba(*args: Any, **kw: Any) -> dict[str, np.ndarray]:
    """:func:`numpy_reference.simulate_numpy` (same inputs, see its module docstring; :func:`prepare`) as one Numba
    kernel.

    Returns, with a leading batch axis, the metrics of :data:`METRIC_KEYS` (shapes as from simulate_numpy),
    ``status`` (B,) int32, ``t_fail`` (B,) (inf if none), ``z_final``, ``zdot_final`` (B, 6) and ``theta_final``
    (B, 6, 5). float32 or float64 throughout.
    """
    P, G, TT, X, M, status, t_fail, uniform = prepare(*args, **kw)
    _kernel()(P, G, TT, X, M, status, t_fail, uniform)
    return outputs(X, M, status, t_fail)


def bench_numba(B: int, n_steps: int, dtype, repeats: int = 3) -> dict | None:
    """Throughput on the bench workload with all of Numba's threads and with one; None without numba."""
    if not available():
        return None
    import numba  # deferred: an optional or heavy dependency, loaded on use

    leaves = numpy_leaves(workload(B, dtype))
    fn = lambda: simulate_numba(*leaves, dt=DT, n_steps=n_steps, dtype=dtype)  # noqa: E731
    n_threads = numba.get_num_threads()
    first, med, _ = time_median(fn, repeats)  # the first call compiles this dtype's specialisation
    failed = int(np.sum(fn()["status"] != 0))
    numba.set_num_threads(1)
    try:
        _, med1, _ = time_median(fn, repeats)
    finally:
        numba.set_num_threads(n_threads)
    rate = lambda s: dict(median_s=s, sample_steps_per_s=B * n_steps / s)  # noqa: E731
    return dict(
        B=B,
        n_steps=n_steps,
        dtype=np.dtype(dtype).name,
        threads=n_threads,
        all_threads=rate(med),
        one_thread=rate(med1),
        compile_s=max(first - med, 0.0),
        failed=failed,
    )


def text(res) -> str:
    """Markdown for the bench report from a list of :func:`bench_numba` results (None: numba not installed)."""
    res = [r for r in (res or []) if r is not None]
    if not res:
        return "Numba: not installed (`pip install -e '.[bench]'`), so not measured."
    rows = [
        f"| {r['dtype']} | {r['all_threads']['sample_steps_per_s']:.3g} ({r['threads']} threads) "
        f"| {r['one_thread']['sample_steps_per_s']:.3g} | {r['compile_s']:.1f} | {r['failed']} |"
        for r in res
    ]
    b = res[0]
    return (
        "Numba, the closed loop hand-fused into one `prange` kernel over the samples (scalar code per sample, "
        f"RK4, no fastmath; `afsmc_jax/bench/numba_peer.py`), B = {b['B']}, {b['n_steps']} steps of the workload:\n\n"
        "| dtype | sample-steps/s, all threads | one thread | compile [s] | samples failed |\n"
        "|---|---|---|---|---|\n" + "\n".join(rows)
    )
