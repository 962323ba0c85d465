"""NumPy and SciPy reference implementations of the AFSMC closed loop (the baselines of the benchmarks).

Two independent re-implementations of what :func:`afsmc_jax.core.simulate.simulate` computes for

    SimSetup(plant_model="consistent", controller=ControllerSpec("afsmc", "consistent"), method="rk4",
             control_every=0, save_every=0)

i.e. the paper's D and B with C from the Christoffel symbols of D (``model.coriolis_times``, consistent
branch) for both the plant and the controller's model, the adaptive fuzzy SMC (eqs. 4, 5, 7, 9) evaluated
inside the right-hand side, the paper's reference z_d(t) and theta_k(0) = 0. Nothing here imports jax (the
package ``__init__`` does, when this module is imported as ``afsmc_jax.twins.numpy_reference``).

* :func:`simulate_numpy` -- the whole batch at once, **batch on the last axis** (every array op is over
  contiguous memory of length B), fixed-step RK4, the 2x2 Schur-complement solve of D written out
  elementwise, the log-space (max-subtracted softmax) fuzzy basis with the clipping of ``fuzzy.py``,
  preallocated work arrays and ``out=`` ufuncs throughout, divergence handled exactly as in the JAX code and
  the :class:`simulate.Metrics` reductions made in the loop. It agrees with ``vmap(simulate)`` to ~1e-14
  relative in float64. One deliberate deviation: the softmax exponents are floored at -300 (float64; -30
  in float32) before ``exp``, which changes a basis value by at most exp(-300) = 5e-131 (9e-14) but keeps
  NumPy off its slow paths for underflowing exp and subnormal products (several times slower otherwise).
* :func:`simulate_scipy` -- one sample, ``scipy.integrate.solve_ivp`` (RK45 by default) on the same 42-state
  closed loop (z, zdot, theta_k), plain per-sample NumPy / Python floats.

Input convention of :func:`simulate_numpy`
------------------------------------------
The arguments are the pytree objects of the JAX code (:class:`params.BoomParams`, :class:`params.Gains`,
:class:`params.Estimate`, or any object with the same attribute names) and the initial state. With
``batch_axis="first"`` (default) a batched leaf has the batch on its **leading** axis, exactly what one would
``vmap`` over (e.g. leaves stacked with ``tree_map(lambda *x: np.stack(x), *samples)``); with
``batch_axis="last"`` it has it on the trailing axis (the internal layout). Whether a leaf is batched is read
from its number of dimensions, so unbatched leaves broadcast over the batch:

=====================================  ==================  =====================  ====================
leaf                                   shared              batch_axis="first"     batch_axis="last"
=====================================  ==================  =====================  ====================
plant / model fields (m1, ..., zeta)   ()                  (B,)                   (B,)
gains.lam, gains.A, gains.gamma        (6,)                (B, 6)                 (6, B)
gains.centers, gains.widths            (6, 5)              (B, 6, 5)              (6, 5, B)
estimate.a_D, a_C, a_B                 ()                  (B,)                   (B,)
z0, zdot0                              (6,)                (B, 6)                 (6, B)
=====================================  ==================  =====================  ====================

(``gains.K`` and ``gains.phi`` are not used by the adaptive controller and are ignored.) The results are
returned with the batch on the **leading** axis, like the output of ``vmap(simulate)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from afsmc_jax.core.filters import highpass_coefficients
from afsmc_jax.core.metrics import REVERSAL_BAND
from afsmc_jax.core.solution import Metrics

N_DOF = 6
N_RULES = 5
N_STATE = 2 * N_DOF + N_DOF * N_RULES  # z, zdot, theta_k

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_BOUND = 2

_PI = math.pi
RATE = math.pi / 180  # paper reference: theta2_d = pi t / 180
THETA1_D = 2 * math.pi / 3  # paper reference: theta1_d = 120 deg
_CLIP_WIDTHS = 1.0e4  # as fuzzy.CLIP_WIDTHS
EXP_FLOOR = {8: -300.0, 4: -30.0, 2: -6.0}  # by itemsize; see BatchLoop.rhs

_PLANT_FIELDS = ("m1", "m2", "m", "l1", "l2", "g", "EI1", "EI2", "zeta")

# the reductions the twin computes: every field of the loop's Metrics (core/solution.py, the one place a metric is
# defined); the twin fills each by its own arithmetic below
METRIC_KEYS = Metrics._fields


# ----------------------------------------------------------------------------------------------------------
# Input handling
# ----------------------------------------------------------------------------------------------------------


def batched_leaves(plant, model_params, gains, estimate, z0, zdot0, batch_axis: str):
    """All leaves as arrays in the batch-last layout, unbatched ones with a trailing axis of 1."""
    if batch_axis not in ("first", "last"):
        raise ValueError(f"batch_axis must be 'first' or 'last', got {batch_axis!r}")
    first = batch_axis == "first"
    out: dict[str, np.ndarray] = {}

    def scalar_leaf(key, value):
        a = np.asarray(value)
        if a.ndim == 0:
            return a.reshape(1)
        if a.ndim == 1:
            return a
        raise ValueError(f"{key} must be a scalar or have shape (B,), got shape {a.shape}")

    def vector_leaf(key, value):
        a = np.asarray(value)
        if a.shape == (N_DOF,):
            return a[:, None]
        if a.ndim == 2:
            a = a.T if first else a
            if a.shape[0] == N_DOF:
                return a
        raise ValueError(f"{key} must have shape (6,) or, batched ({batch_axis} axis), (B, 6) / (6, B); got {a.shape}")

    def matrix_leaf(key, value):
        a = np.asarray(value)
        if a.shape == (N_DOF, N_RULES):
            return a[:, :, None]
        if a.ndim == 3:
            a = a.transpose(1, 2, 0) if first else a
            if a.shape[:2] == (N_DOF, N_RULES):
                return a
        raise ValueError(f"{key} must have shape (6, 5) or, batched, (B, 6, 5) / (6, 5, B); got {a.shape}")

    for prefix, obj in (("plant", plant), ("model", model_params)):
        for f in _PLANT_FIELDS:
            out[f"{prefix}.{f}"] = scalar_leaf(f"{prefix}.{f}", getattr(obj, f))
    for f in ("lam", "A", "gamma"):
        out[f"gains.{f}"] = vector_leaf(f"gains.{f}", getattr(gains, f))
    for f in ("centers", "widths"):
        out[f"gains.{f}"] = matrix_leaf(f"gains.{f}", getattr(gains, f))
    for f in ("a_D", "a_C", "a_B"):
        out[f"estimate.{f}"] = scalar_leaf(f"estimate.{f}", getattr(estimate, f))
    out["z0"] = vector_leaf("z0", z0)
    out["zdot0"] = vector_leaf("zdot0", zdot0)

    sizes = {a.shape[-1] for a in out.values() if a.shape[-1] != 1}
    if len(sizes) > 1:
        bad = {k: a.shape for k, a in out.items() if a.shape[-1] != 1}
        raise ValueError(f"inconsistent batch sizes (batch-last shapes): {bad}")
    return out, (sizes.pop() if sizes else 1)


def full_batch(a, B, dtype):
    """Broadcast a batch-last leaf to its full batch and cast it (a fresh C-contiguous array)."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), a.shape[:-1] + (B,))).astype(dtype)


# ----------------------------------------------------------------------------------------------------------
# Batched closed loop
# ----------------------------------------------------------------------------------------------------------


class BatchLoop:
    """Constants and work arrays of one batched run; :meth:`rhs` is the closed-loop right-hand side.

    The state is one (42, B) array: rows 0-5 z, 6-11 zdot, 12-41 theta_k rule-major (a (5, 6, B) view:
    X[12 + 6 m + i] = theta_k[i, m]).

    At B ~ 1e3 a NumPy call costs about as much in fixed overhead as in arithmetic, so the right-hand side is
    written for few calls: rows that share a formula are computed as one (2, B) or (2, 4, B) op, constants are
    stored at full size (loops with a broadcast or scalar operand are slower than contiguous ones), views of
    the persistent buffers are made once, and every op writes into a preallocated array.
    """

    def __init__(self, leaves: dict, B: int, dtype):
        self.B = B
        self.dtype = dt = np.dtype(dtype)
        L = {k: full_batch(v, B, np.float64) for k, v in leaves.items()}  # constants in float64, then cast
        zero = np.zeros(B)

        def cast(x):
            return np.ascontiguousarray(x, dtype=dt)

        # ---- plant (consistent model): D = [[G, H], [H^T, diag M]], C from Christoffel symbols, B, damping
        m1, m2, m, l1, l2, g = (L[f"plant.{f}"] for f in ("m1", "m2", "m", "l1", "l2", "g"))
        EI1, EI2, zeta = L["plant.EI1"], L["plant.EI2"], L["plant.zeta"]
        kc = (m2 / 2 + m) * l1 * l2  # G01 = kc cos(phi)
        h = 2 * m2 * l1 / _PI  # H02 = h cos(phi)
        a1, a2 = m1 * l1 / _PI, m2 * l2 / _PI
        M = np.stack([m1 / 2, m1 / 2, m2 / 2, m2 / 2])
        Kq = _modal_stiffness(EI1, EI2, l1, l2)
        g11 = (m1 / 3 + m2 + m) * l1**2
        g22 = (m2 / 3 + m) * l2**2
        # Schur complement S = G - H M^-1 H^T: S00 = s00a - s00b c^2, S01 = s01 c, S11 = s11 (c = cos phi),
        # det S = d0 - d1 c^2
        s00a = g11 - a1 * a1 / M[0] - (a1 / 2) ** 2 / M[1]
        s00b = h * h / M[2]
        s01 = kc - h * a2 / M[2]
        s11 = g22 - a2 * a2 / M[2] - (a2 / 2) ** 2 / M[3]
        self.p_s00a, self.p_s00b, self.p_s01 = cast(s00a), cast(s00b), cast(s01)
        self.p_d0, self.p_d1 = cast(s00a * s11), cast(s00b * s11 + s01 * s01)
        self.p_Sd = cast(np.stack([s11, zero]))  # [S11, S00]; row 1 refreshed at every call
        # y = r_rigid - H M^-1 r_q: rows of -H M^-1 (entry (0, 2) times c at every call)
        self.p_HM = cast(np.stack([[-a1 / M[0], a1 / 2 / M[1], zero, zero], [zero, zero, -a2 / M[2], a2 / 2 / M[3]]]))
        self.p_hM2 = cast(-h / M[2])
        self.p_H = cast(np.stack([[a1, -a1 / 2, zero, zero], [zero, zero, a2, -a2 / 2]]))  # (0, 2) = h c
        self.p_Minv = cast(1.0 / M)
        self.p_kc, self.p_h = cast(kc), cast(h)
        self.p_gb = cast(np.stack([(m1 / 2 + m2 + m) * g * l1, (m2 / 2 + m) * g * l2]))
        self.p_Kq = cast(Kq)
        cd = 2 * zeta * np.sqrt(Kq / M) * M
        self.p_damped = bool(np.any(cd != 0))
        self.p_cd = cast(cd)
        self.p_l = cast(np.stack([l1, l2]))  # platform position

        # ---- controller's model, estimate factors folded in: D_hat = a_D D, C_hat = a_C C, B_hat = a_B B
        m1, m2, m, l1, l2, g = (L[f"model.{f}"] for f in ("m1", "m2", "m", "l1", "l2", "g"))
        EI1, EI2 = L["model.EI1"], L["model.EI2"]
        aD, aC, aB = L["estimate.a_D"], L["estimate.a_C"], L["estimate.a_B"]
        kc = (m2 / 2 + m) * l1 * l2
        h = 2 * m2 * l1 / _PI
        a1, a2 = m1 * l1 / _PI, m2 * l2 / _PI
        M = np.stack([m1 / 2, m1 / 2, m2 / 2, m2 / 2])
        self.c_gd = cast(aD * np.stack([(m1 / 3 + m2 + m) * l1**2, (m2 / 3 + m) * l2**2]))  # diag of G
        self.c_kc = cast(aD * kc)
        self.c_h = cast(aD * h)
        self.c_M = cast(aD * M)
        self.c_H = cast(aD * np.stack([[a1, -a1 / 2, zero, zero], [zero, zero, a2, -a2 / 2]]))  # (0, 2) = h c
        # C(z, w) has six non-zeros (ck = kc / 2, ch = h / 2, sin = sin phi):
        #   [C01, C10] = sin [2 ck w1 + ch w4, -(2 ck w0 + ch w4)],   [C04, C14] = ch sin [w1, -w0],
        #   C40 = C04 + 2 C14,  C41 = -C14
        self.c_k2 = cast(aC * np.stack([kc, -kc]))  # a_C [2 ck, -2 ck]
        self.c_h2 = cast(aC * np.stack([h / 2, -h / 2]))  # a_C [ch, -ch]
        self.c_gb = cast(aB * np.stack([(m1 / 2 + m2 + m) * g * l1, (m2 / 2 + m) * g * l2]))
        self.c_Kq = cast(aB * _modal_stiffness(EI1, EI2, l1, l2))

        # ---- gains and fuzzy sets
        lam = L["gains.lam"]
        self.lam = cast(lam)
        self.neglam = cast(-lam)
        self.A = cast(L["gains.A"])
        self.gamma = cast(L["gains.gamma"])
        centers, widths = L["gains.centers"], L["gains.widths"]
        wmax = widths.max(axis=1)
        self.f_lo = cast(centers[:, 0] - _CLIP_WIDTHS * wmax)
        self.f_hi = cast(centers[:, -1] + _CLIP_WIDTHS * wmax)
        # rule-major (5, 6, B) like theta_k in the state: reductions over the rules are then elementwise ops
        # on contiguous (6, B) slabs
        self.f_c = cast(centers.transpose(1, 0, 2))
        self.f_iw = cast(1.0 / widths.transpose(1, 0, 2))
        # one width per axis (what Gains.create makes of a scalar or per-axis width): (s - alpha) / sigma =
        # s / sigma - alpha / sigma, one pass over the (5, 6, B) array instead of two
        self.f_uniform = bool(np.all(widths == widths[:, :1]))
        self.f_iw6 = cast(1.0 / widths[:, 0])
        self.f_ciw = cast(centers.transpose(1, 0, 2) / widths.transpose(1, 0, 2))
        self.exp_floor = np.full((N_RULES, N_DOF, B), EXP_FLOOR[dt.itemsize], dt)

        # ---- reference z_d, zdot_d at full size (row 1 of zd is refreshed at every call)
        self.zd = np.zeros((N_DOF, B), dt)
        self.zd[0] = THETA1_D
        self.zd1 = self.zd[1]
        self.zdd = np.zeros((N_DOF, B), dt)
        self.zdd[1] = RATE

        # ---- work arrays (and the views of them that rhs uses)
        e6 = lambda: np.empty((N_DOF, B), dt)  # noqa: E731
        self.e, self.edot, self.le, self.s, self.vr, self.xr, self.u, self.r = (e6() for _ in range(8))
        self.sc, self.k, self.g6 = e6(), e6(), e6()
        self.cz = np.empty((2, B), dt)
        self.c, self.sn, self.c2, self.det, self.t1, self.t2, self.t3 = (np.empty(B, dt) for _ in range(7))
        self.a2, self.b2, self.q2, self.y2 = (np.empty((2, B), dt) for _ in range(4))
        self.w4 = np.empty((4, B), dt)
        self.w8 = np.empty((2, 4, B), dt)
        self.T = np.empty((N_RULES, N_DOF, B), dt)
        self.mn = np.empty((N_DOF, B), dt)
        self.sm = np.empty((N_DOF, B), dt)
        xr, vr, u, r = self.xr, self.vr, self.u, self.r
        self.v_xr = (xr[:2], xr[1::-1], xr[2:], xr[:2, None, :])
        self.v_vr = (vr[0], vr[1], vr[4], vr[1::-1])
        self.v_u = (u[:2], u[2:], u[4])
        self.v_r = (r[:2], r[2:], r[0], r[1], r[4])
        self.v_w8 = (self.w8[0], self.w8[1])
        self.v_q2 = (self.q2[0], self.q2[1])
        self.v_y2rev = self.y2[1::-1]
        self.v_Sd1 = self.p_Sd[1]
        self.v_cH02, self.v_pH02, self.v_pHM02 = self.c_H[0, 2], self.p_H[0, 2], self.p_HM[0, 2]
        self._views: dict[int, tuple] = {}

    def _state_views(self, X):
        v = self._views.get(id(X))
        if v is None or v[0] is not X:
            z, w = X[0:6], X[6:12]
            th = X[12:].reshape(N_RULES, N_DOF, self.B)  # th[m, i] = theta_k[i, m]
            v = (X, z, w, z[0], z[1], z[:2], z[2:], w[0], w[1], w[4], w[1::-1], w[2:], th)
            self._views[id(X)] = v
        return v

    def _deriv_views(self, K):
        v = self._views.get(id(K))
        if v is None or v[0] is not K:
            v = (K, K[0:6], K[6:8], K[8:12], K[6:8, None, :], K[12:].reshape(N_RULES, N_DOF, self.B))
            self._views[id(K)] = v
        return v

    # ------------------------------------------------------------------------------------------------------
    def rhs(self, t, X, K):
        """K = d/dt X at time t (scalar of the run's dtype); leaves e, u, cz of this evaluation in the work arrays."""
        mul, add, sub = np.multiply, np.add, np.subtract
        _, z, w, z0, z1, z01, zq, w0, w1, w4, wrev, wq, th = self._state_views(X)
        _, Kz, x01, xq_, x01n, Kth = self._deriv_views(K)
        e, edot, le, s, vr, xr, u = self.e, self.edot, self.le, self.s, self.vr, self.xr, self.u
        c, sn, c2, det, t1, t2, t3 = self.c, self.sn, self.c2, self.det, self.t1, self.t2, self.t3
        a2, b2, q2, y2, w4_, w8 = self.a2, self.b2, self.q2, self.y2, self.w4, self.w8
        cz = self.cz
        xr01, xrrev, xrq, xr01n = self.v_xr
        v0, v1, v4, vrev = self.v_vr
        u01, uq, u4 = self.v_u
        r01, rq, r0, r1, r4 = self.v_r
        w80, w81 = self.v_w8
        q20, q21 = self.v_q2

        # ---------------- controller: e, s, zdot_r, zddot_r
        self.zd1.fill(RATE * t)
        sub(z, self.zd, e)
        sub(w, self.zdd, edot)
        mul(self.lam, e, le)
        add(edot, le, s)
        sub(self.zdd, le, vr)  # zdot_r = zdot_d - lam e
        mul(self.neglam, edot, xr)  # zddot_r = -lam edot
        # trigonometry shared by the controller's model and the plant (both at the measured z)
        sub(z0, z1, t1)
        np.cos(t1, c)
        np.sin(t1, sn)
        np.cos(z01, cz)

        # ---------------- u_hat = a_D D xr + a_C C(z, zdot) vr + a_B B(z)   (into u)
        # rigid rows: G xr[:2] + H xr[2:]
        mul(self.c_gd, xr01, u01)  # [g11 x0, g22 x1]
        mul(self.c_kc, c, t2)  # g12
        mul(t2, xrrev, a2)  # [g12 x1, g12 x0]
        add(u01, a2, u01)
        mul(self.c_h, c, self.v_cH02)  # H02 = h cos(phi)
        mul(self.c_H, xrq, w8)
        np.add.reduce(w8, axis=1, out=a2)
        add(u01, a2, u01)
        # deflection rows: diag(M) xr[2:] + H^T xr[:2]
        mul(self.c_M, xrq, uq)
        mul(self.c_H, xr01n, w8)
        add(w80, w81, w4_)
        add(uq, w4_, uq)
        # a_C C(z, w) vr, with the six non-zeros of C (see __init__)
        mul(self.c_k2, wrev, a2)
        mul(self.c_h2, w4, b2)
        add(a2, b2, a2)
        mul(a2, sn, a2)  # [C01, C10]
        mul(self.c_h2, sn, q2)
        mul(q2, wrev, q2)  # [C04, C14]
        mul(a2, vrev, a2)  # [C01 v1, C10 v0]
        mul(q2, v4, b2)  # [C04 v4, C14 v4]
        add(a2, b2, a2)
        add(u01, a2, u01)
        add(v0, v0, t1)  # Cv4 = C04 v0 + C14 (2 v0 - v1)
        sub(t1, v1, t1)
        mul(t1, q21, t1)
        mul(q20, v0, t2)
        add(t1, t2, t1)
        add(u4, t1, u4)
        # a_B B(z)
        mul(self.c_gb, cz, a2)
        add(u01, a2, u01)
        mul(self.c_Kq, zq, w4_)
        add(uq, w4_, uq)

        # ---------------- fuzzy basis (softmax of -((s - alpha) / sigma)^2), k and theta_dot
        T, mn, sm, sc, k, g6 = self.T, self.mn, self.sm, self.sc, self.k, self.g6
        np.maximum(s, self.f_lo, out=sc)  # (out= keyword: a positional out is deprecated for maximum / minimum)
        np.minimum(sc, self.f_hi, out=sc)
        if self.f_uniform:
            mul(sc, self.f_iw6, sc)
            sub(sc, self.f_ciw, T)
        else:
            sub(sc, self.f_c, T)
            mul(T, self.f_iw, T)
        np.square(T, T)  # -logits
        np.minimum.reduce(T, axis=0, out=mn)
        # logits - max logit, floored at EXP_FLOOR: NumPy's SIMD exp takes a slow scalar path (~8x) where the
        # result is subnormal or underflows, and subnormal products are slow too; exp(floor) = 5e-131 in
        # float64 (9e-14 in float32) is far below round-off of the sum (>= 1) and of every k and theta_dot.
        # (A NaN s, which makes u and theta_dot NaN anyway, is floored here instead of propagating.)
        sub(mn, T, T)
        np.fmax(T, self.exp_floor, out=T)  # fmax: faster than maximum; a NaN here comes from a NaN s
        np.exp(T, T)
        np.add.reduce(T, axis=0, out=sm)
        np.reciprocal(sm, sm)  # 1 / sum_j exp(.)
        # theta_dot = gamma s xi  (written straight into K)
        mul(self.gamma, s, g6)
        mul(g6, sm, g6)
        mul(g6, T, Kth)
        # k = sum_m theta_m xi_m
        np.einsum("mib,mib->ib", T, th, out=k)
        mul(k, sm, k)
        # u = u_hat - A s - k
        mul(self.A, s, g6)
        sub(u, g6, u)
        sub(u, k, u)

        # ---------------- plant: r = u - C(z, w) w - B(z) - damping
        mul(self.p_Kq, zq, w4_)
        sub(uq, w4_, rq)
        if self.p_damped:
            mul(self.p_cd, wq, w4_)
            sub(rq, w4_, rq)
        mul(self.p_gb, cz, a2)
        sub(u01, a2, r01)
        # C w:  Cw0 = sin w1 (kc w1 + h w4),  Cw1 = -sin w0 (kc w0 + h w4),  Cw4 = -h sin w0 (w0 - w1)
        hp = self.p_h
        mul(self.p_kc, wrev, a2)
        mul(hp, w4, t1)
        add(a2, t1, a2)
        mul(a2, wrev, a2)
        mul(a2, sn, a2)  # [Cw0, -Cw1]
        sub(r0, a2[0], r0)
        add(r1, a2[1], r1)
        sub(w0, w1, t1)
        mul(t1, w0, t1)
        mul(t1, sn, t1)
        mul(t1, hp, t1)
        add(r4, t1, r4)

        # ---------------- structured solve D x = r (Schur complement on the 2x2 rigid block)
        # y = r_rigid - H M^-1 r_q
        mul(self.p_hM2, c, self.v_pHM02)
        mul(self.p_HM, rq, w8)
        np.add.reduce(w8, axis=1, out=y2)
        add(y2, r01, y2)
        # S = [[S00, S01], [S01, S11]], 1 / det S
        mul(c, c, c2)
        mul(self.p_d1, c2, det)
        sub(self.p_d0, det, det)
        np.reciprocal(det, det)
        Sd1 = self.v_Sd1
        mul(self.p_s00b, c2, Sd1)
        sub(self.p_s00a, Sd1, Sd1)  # S00
        mul(self.p_s01, c, t3)  # S01
        # [x0, x1] = [S11 y0 - S01 y1, S00 y1 - S01 y0] / det
        mul(self.p_Sd, y2, x01)
        mul(t3, self.v_y2rev, a2)
        sub(x01, a2, x01)
        mul(x01, det, x01)
        # x_q = M^-1 (r_q - H^T x_rigid)
        mul(self.p_h, c, self.v_pH02)
        mul(self.p_H, x01n, w8)
        add(w80, w81, w4_)
        sub(rq, w4_, xq_)
        mul(xq_, self.p_Minv, xq_)

        np.copyto(Kz, w)


def _modal_stiffness(EI1, EI2, l1, l2):
    pi4 = _PI**4
    return np.stack([EI1 * pi4 / (2 * l1**3), 8 * EI1 * pi4 / l1**3, EI2 * pi4 / (2 * l2**3), 8 * EI2 * pi4 / l2**3])


def simulate_numpy(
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
    residual_window: float = 1.0,
    chatter_cutoff: float = 20.0,
    reach_tol: float = 0.5,
    batch_axis: str = "first",
    chunk: int | None = 1024,
) -> dict[str, np.ndarray]:
    """Batched fixed-step RK4 run of the AFSMC closed loop, the NumPy twin of ``vmap(simulate)``.

    Same semantics as :func:`afsmc_jax.core.simulate.simulate` with the setup in the module docstring: at step i,
    t = i dt; the metrics reduce the state and u at the step start over t >= ``transient`` while the sample
    is alive; after the step the new state is checked (all finite, max |q| <= ``max_deflection``, max |zdot|
    <= ``max_rate``) and the first failure sets ``status`` (1 non-finite, 2 bound exceeded), ``t_fail`` =
    t + dt and freezes that sample's state.

    See the module docstring for the shapes of the inputs (``batch_axis``). All arithmetic is done in
    ``dtype``. Returns a dict of arrays with a leading batch axis: the :class:`simulate.Metrics` fields
    (``n`` (B,), ``sum_e2`` (B, 6), ``max_e``, ``sum_pe2`` (B, 2), ``max_pe``, ``max_pe_norm`` (B,),
    ``sum_u2``, ``max_u``, ``tv_u``, ``u_prev`` (B, 6), ``max_q`` (B, 4)) and ``status`` (B,) int32,
    ``t_fail`` (B,) (inf if none), ``z_final``, ``zdot_final`` (B, 6), ``theta_final`` (B, 6, 5).

    ``chunk``: the samples are independent, so a large batch is run as consecutive sub-batches of at most
    this many samples (``None``: all at once). This bounds the working set (~3.5 kB of arrays per sample in
    float64); around 1e3 the fixed cost per NumPy call and the cache misses balance. The results do not
    depend on it.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if chunk is not None and chunk < 1:
        raise ValueError(f"chunk must be >= 1 or None, got {chunk}")
    dtype = np.dtype(dtype)
    leaves, B = batched_leaves(plant, model_params, gains, estimate, z0, zdot0, batch_axis)
    opts = dict(
        dt=dt,
        n_steps=n_steps,
        transient=transient,
        dtype=dtype,
        max_deflection=max_deflection,
        max_rate=max_rate,
        residual_window=residual_window,
        chatter_cutoff=chatter_cutoff,
        reach_tol=reach_tol,
    )
    if chunk is None or B <= chunk:
        return _simulate_batch(leaves, B, **opts)
    parts = []
    for lo in range(0, B, chunk):
        hi = min(lo + chunk, B)
        sub = {k: (v[..., lo:hi] if v.shape[-1] == B else v) for k, v in leaves.items()}
        parts.append(_simulate_batch(sub, hi - lo, **opts))
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}


def _simulate_batch(
    leaves, B, *, dt, n_steps, transient, dtype, max_deflection, max_rate, residual_window, chatter_cutoff, reach_tol
):
    """:func:`simulate_numpy` on batch-last leaves of one (sub-)batch of B samples."""
    loop = BatchLoop(leaves, B, dtype)

    X = np.zeros((N_STATE, B), dtype)
    X[0:6] = full_batch(leaves["z0"], B, dtype)
    X[6:12] = full_batch(leaves["zdot0"], B, dtype)
    Xn, Xs, acc = np.empty_like(X), np.empty_like(X), np.empty_like(X)
    K = np.empty_like(X)

    dt_ = dtype.type(dt)
    half_dt = dtype.type(0.5) * dt_
    sixth_dt = dt_ / dtype.type(6)
    transient_ = dtype.type(transient)
    max_q_bound = dtype.type(max_deflection)
    max_rate_bound = dtype.type(max_rate)

    status = np.zeros(B, np.int32)
    t_fail = np.full(B, np.inf, dtype)
    n_alive = B

    met = {
        "n": np.zeros(B, dtype),
        "sum_e2": np.zeros((6, B), dtype),
        "sum_ae": np.zeros((6, B), dtype),
        "sum_tae": np.zeros((6, B), dtype),
        "max_e": np.zeros((6, B), dtype),
        "sum_pe2": np.zeros((2, B), dtype),
        "max_pe": np.zeros((2, B), dtype),
        "max_pe_norm": np.zeros(B, dtype),
        "sum_u2": np.zeros((6, B), dtype),
        "max_u": np.zeros((6, B), dtype),
        "tv_u": np.zeros((6, B), dtype),
        "u_prev": np.zeros((6, B), dtype),
        "max_q": np.zeros((4, B), dtype),
        "sum_q2": np.zeros((4, B), dtype),
        "max_q_end": np.zeros((4, B), dtype),
        "hp": np.zeros((4, 6, B), dtype),
        "sum_hp2": np.zeros((6, B), dtype),
        "mean_u": np.zeros((6, B), dtype),
        "m2_u": np.zeros((6, B), dtype),
        "t_reach": np.zeros((6, B), dtype),
        "rev_ext": np.zeros((6, B), dtype),
        "rev_dir": np.zeros((6, B), dtype),
        "n_rev": np.zeros((6, B), dtype),
        **{
            k: np.zeros(B, dtype)
            for k in ("fit_n", "fit_t", "fit_tt", "fit_y", "fit_ty", "ms_n", "ms_t", "ms_prev", "ms_last")
        },
        # the steady window of the tuning objective is not implemented in the twin (steady_start = 0 only)
        "n_steady": np.zeros(B, dtype),
        "sum_e2_steady": np.zeros((6, B), dtype),
        "sum_pe2_steady": np.zeros((2, B), dtype),
        "n_late": np.zeros(B, dtype),
        "sum_e2_late": np.zeros((2, B), dtype),
    }
    (hb0, hb1, hb2), (ha1, ha2) = (tuple(dtype.type(c) for c in cs) for cs in highpass_coefficients(chatter_cutoff, dt))
    t_end = dtype.type(n_steps * dt)
    t_mid = 0.5 * (transient + n_steps * dt)  # a Python float, compared as metrics.update compares it
    m_a6, m_b6 = np.empty((6, B), dtype), np.empty((6, B), dtype)
    m_a2, m_b2 = np.empty((2, B), dtype), np.empty((2, B), dtype)
    m_1 = np.empty(B, dtype)
    m_4 = np.empty((4, B), dtype)
    chk = np.empty((10, B), dtype)
    mx = np.empty(B, dtype)
    ok, bnd = np.empty(B, bool), np.empty(B, bool)
    pl = loop.p_l
    used_any = False  # whether a step has been reduced yet (all alive samples share met["n"])

    def update_metrics(t, alive):
        """The :func:`metrics.update` of the step starting at t, from the stage-1 work arrays."""
        nonlocal used_any
        if not t >= transient_:
            return
        e, u, cz = loop.e, loop.u, loop.cz
        _extra_metrics(t, alive)
        zq = X[2:6]
        # platform error: l1 (cos th1 - cos th1_d) + l2 (...),  l1 (sin th1 - sin th1_d) + ...
        td = RATE * t
        pe = m_a2
        np.multiply(pl, cz, out=pe)
        np.add(pe[0], pe[1], out=m_1)
        pe[0] = m_1
        np.sin(X[0:2], out=m_b2)
        np.multiply(m_b2, pl, out=m_b2)
        np.add(m_b2[0], m_b2[1], out=pe[1])
        np.multiply(pl[0], math.cos(THETA1_D), out=m_1)
        np.multiply(pl[1], np.cos(td), out=m_b2[0])
        np.add(m_1, m_b2[0], out=m_1)
        pe[0] -= m_1
        np.multiply(pl[0], math.sin(THETA1_D), out=m_1)
        np.multiply(pl[1], np.sin(td), out=m_b2[0])
        np.add(m_1, m_b2[0], out=m_1)
        pe[1] -= m_1
        if alive is None:  # every sample alive and t >= transient: plain reductions
            met["n"] += 1
            np.square(e, out=m_a6)
            met["sum_e2"] += m_a6
            np.abs(e, out=m_a6)
            np.maximum(met["max_e"], m_a6, out=met["max_e"])
            np.square(pe, out=m_b2)
            met["sum_pe2"] += m_b2
            np.add(m_b2[0], m_b2[1], out=m_1)
            np.sqrt(m_1, out=m_1)
            np.maximum(met["max_pe_norm"], m_1, out=met["max_pe_norm"])
            np.abs(pe, out=m_b2)
            np.maximum(met["max_pe"], m_b2, out=met["max_pe"])
            np.square(u, out=m_a6)
            met["sum_u2"] += m_a6
            np.abs(u, out=m_a6)
            np.maximum(met["max_u"], m_a6, out=met["max_u"])
            if used_any:
                np.subtract(u, met["u_prev"], out=m_a6)
                np.abs(m_a6, out=m_a6)
                met["tv_u"] += m_a6
            met["u_prev"][...] = u
            np.abs(zq, out=m_4)
            np.maximum(met["max_q"], m_4, out=met["max_q"])
        else:  # masked, exactly as the JAX code (w = use as a float, first = (n == 0) per sample)
            use = alive
            wgt = use.astype(dtype)
            first = met["n"] == 0
            met["n"] += wgt
            np.square(e, out=m_a6)
            np.multiply(m_a6, wgt, out=m_a6)
            met["sum_e2"] += m_a6
            np.abs(e, out=m_a6)
            np.maximum(met["max_e"], m_a6, out=m_b6)
            np.copyto(met["max_e"], m_b6, where=use)
            np.square(pe, out=m_b2)
            np.add(m_b2[0], m_b2[1], out=m_1)
            np.multiply(m_b2, wgt, out=m_b2)
            met["sum_pe2"] += m_b2
            np.sqrt(m_1, out=m_1)
            np.maximum(met["max_pe_norm"], m_1, out=m_1)
            np.copyto(met["max_pe_norm"], m_1, where=use)
            np.abs(pe, out=m_b2)
            np.maximum(met["max_pe"], m_b2, out=m_b2)
            np.copyto(met["max_pe"], m_b2, where=use)
            np.square(u, out=m_a6)
            np.multiply(m_a6, wgt, out=m_a6)
            met["sum_u2"] += m_a6
            np.abs(u, out=m_a6)
            np.maximum(met["max_u"], m_a6, out=m_b6)
            np.copyto(met["max_u"], m_b6, where=use)
            np.subtract(u, met["u_prev"], out=m_a6)
            np.abs(m_a6, out=m_a6)
            m_a6[:, first] = 0.0
            np.multiply(m_a6, wgt, out=m_a6)
            met["tv_u"] += m_a6
            np.copyto(met["u_prev"], u, where=use)
            np.abs(zq, out=m_4)
            np.maximum(met["max_q"], m_4, out=m_4)
            np.copyto(met["max_q"], m_4, where=use)
        used_any = True

    def _extra_metrics(t, alive):
        """sum_q2, max_q_end, the high-pass of u (sum_hp2) and t_reach, as in metrics.update."""
        use = np.ones(B, bool) if alive is None else alive
        wgt = use.astype(dtype)
        first = met["n"] == 0  # before this step's increment of n
        u, zq, hp = loop.u, X[2:6], met["hp"]
        met["sum_q2"] += wgt * zq**2
        if t >= t_end - dtype.type(residual_window):
            np.copyto(met["max_q_end"], np.maximum(met["max_q_end"], np.abs(zq)), where=use)
        # the growth fit: log |q|^2 against tau = t - t_end, over the same last window, in runs at least twice the
        # window whose window lies after the transient
        w = dtype.type(residual_window)
        fits = t_end >= 2 * w and t_end - w >= transient_
        if fits and t >= t_end - w:
            tau = t - t_end
            q2 = np.sum(zq**2, axis=0) + dtype.type(1e-30)
            logq2 = np.log(q2)
            met["fit_n"] += wgt
            met["fit_t"] += wgt * tau
            met["fit_tt"] += wgt * tau * tau
            met["fit_y"] += wgt * logq2
            met["fit_ty"] += wgt * tau * logq2
            met["ms_last"] += wgt * q2
        elif fits and t >= t_end - 2 * w:
            # the window before the last: the mean-square estimate's reference (growth_rate_ms)
            met["ms_n"] += wgt
            met["ms_t"] += wgt * (t - t_end)
            met["ms_prev"] += wgt * (np.sum(zq**2, axis=0) + dtype.type(1e-30))
        x1 = np.where(first, u, hp[0])
        x2 = np.where(first, u, hp[1])
        y1 = np.where(first, 0.0, hp[2]).astype(dtype)
        y2 = np.where(first, 0.0, hp[3]).astype(dtype)
        y = hb0 * u + hb1 * x1 + hb2 * x2 - ha1 * y1 - ha2 * y2
        np.copyto(hp, np.stack([u, x1, y, y1]), where=use)
        met["sum_hp2"] += wgt * y**2
        delta = u - met["mean_u"]
        met["mean_u"] += wgt * delta / np.maximum(met["n"] + wgt, 1.0)
        met["m2_u"] += wgt * delta * (u - met["mean_u"])
        np.copyto(met["t_reach"], np.broadcast_to(t + dt_, u.shape), where=use & (np.abs(loop.s) > reach_tol))
        met["sum_ae"] += wgt * np.abs(loop.e)
        if t >= t_mid:  # the second half of the metric window (drift_e)
            met["n_late"] += wgt
            met["sum_e2_late"] += wgt * loop.e[:2] ** 2
        met["sum_tae"] += wgt * t * np.abs(loop.e)
        # turning points of u beyond the band (the Schmitt trigger of metrics.update)
        band = dtype.type(REVERSAL_BAND) * np.maximum(met["max_u"], np.abs(u))
        ext = np.where(first, u, met["rev_ext"])
        d = np.where(first, 0.0, met["rev_dir"]).astype(dtype)
        down, up = ext - u > band, u - ext > band
        turn = ((d > 0) & down) | ((d < 0) & up)
        new_d = np.where((d >= 0) & down, -1.0, np.where((d <= 0) & up, 1.0, d)).astype(dtype)
        held = np.where(d > 0, np.maximum(ext, u), np.where(d < 0, np.minimum(ext, u), ext))
        np.copyto(met["rev_ext"], np.where(new_d != d, u, held), where=use)
        np.copyto(met["rev_dir"], new_d, where=use)
        met["n_rev"] += wgt * turn

    with np.errstate(all="ignore"):
        for i in range(n_steps):
            t = dtype.type(i) * dt_
            alive = None if n_alive == B else status == STATUS_OK
            # ---- RK4, the controller inside the right-hand side; acc = k1 + 2 k2 + 2 k3 + k4
            loop.rhs(t, X, acc)
            if n_alive:
                update_metrics(t, alive)
            np.multiply(acc, half_dt, out=Xs)
            Xs += X
            t_half = t + half_dt
            loop.rhs(t_half, Xs, K)
            np.multiply(K, half_dt, out=Xs)
            Xs += X
            K *= 2
            acc += K
            loop.rhs(t_half, Xs, K)
            np.multiply(K, dt_, out=Xs)
            Xs += X
            K *= 2
            acc += K
            loop.rhs(t + dt_, Xs, K)
            acc += K
            np.multiply(acc, sixth_dt, out=Xn)
            Xn += X
            # ---- divergence check and freeze. NaN and inf fail the bounds; theta_k is finite iff the sum of
            # its 30 entries is (unless that sum overflows, which the exact check below then clears).
            np.abs(Xn[2:12], out=chk)
            np.maximum.reduce(chk[:4], axis=0, out=mx)
            np.less_equal(mx, max_q_bound, out=bnd)
            np.maximum.reduce(chk[4:], axis=0, out=mx)
            np.less_equal(mx, max_rate_bound, out=ok)
            bnd &= ok
            np.add.reduce(Xn[12:], axis=0, out=mx)
            np.isfinite(mx, out=ok)
            ok &= bnd
            if n_alive == B and ok.all():
                X, Xn = Xn, X
                continue
            finite = np.isfinite(Xn).all(axis=0)
            ok2 = finite & bnd
            fail_now = (status == STATUS_OK) & ~ok2
            if fail_now.any():
                status[fail_now] = np.where(finite[fail_now], STATUS_BOUND, STATUS_NONFINITE)
                t_fail[fail_now] = t + dt_
            keep = status == STATUS_OK
            n_alive = int(keep.sum())
            np.copyto(X, Xn, where=keep)
            if n_alive == 0:  # every sample frozen: nothing changes any more
                break

    out = {key: np.ascontiguousarray(np.moveaxis(val, -1, 0)) for key, val in met.items()}
    out["status"] = status
    out["t_fail"] = t_fail
    out["z_final"] = np.ascontiguousarray(X[0:6].T)
    out["zdot_final"] = np.ascontiguousarray(X[6:12].T)
    out["theta_final"] = np.ascontiguousarray(X[12:].reshape(N_RULES, N_DOF, B).transpose(2, 1, 0))
    return out


# ----------------------------------------------------------------------------------------------------------
# One sample with scipy.integrate.solve_ivp
# ----------------------------------------------------------------------------------------------------------


def _scalar(obj, name):
    a = np.asarray(getattr(obj, name), dtype=np.float64)
    if a.size != 1:
        raise ValueError(f"simulate_scipy takes one sample: {name} must be a scalar, got shape {a.shape}")
    return float(a.reshape(()))


def scipy_rhs(plant: Any, model_params: Any, gains: Any, estimate: Any):
    """f(t, y) -> dy/dt of the 42-state closed loop y = [z (6), zdot (6), theta_k (6x5, row-major)] (one sample)."""
    p = {f: _scalar(plant, f) for f in _PLANT_FIELDS}
    mp = {f: _scalar(model_params, f) for f in _PLANT_FIELDS}
    aD, aC, aB = (_scalar(estimate, f) for f in ("a_D", "a_C", "a_B"))
    lam = np.broadcast_to(np.asarray(gains.lam, np.float64), (N_DOF,)).copy()
    A = np.broadcast_to(np.asarray(gains.A, np.float64), (N_DOF,)).copy()
    gamma = np.broadcast_to(np.asarray(gains.gamma, np.float64), (N_DOF,)).copy()
    centers = np.broadcast_to(np.asarray(gains.centers, np.float64), (N_DOF, N_RULES)).copy()
    widths = np.broadcast_to(np.asarray(gains.widths, np.float64), (N_DOF, N_RULES)).copy()
    wmax = widths.max(axis=1)
    lo = centers[:, 0] - _CLIP_WIDTHS * wmax
    hi = centers[:, -1] + _CLIP_WIDTHS * wmax
    iw = 1.0 / widths
    lam_l = lam.tolist()
    A_l = A.tolist()

    def consts(q):
        kc = (q["m2"] / 2 + q["m"]) * q["l1"] * q["l2"]
        h = 2 * q["m2"] * q["l1"] / _PI
        a1, a2 = q["m1"] * q["l1"] / _PI, q["m2"] * q["l2"] / _PI
        M = [q["m1"] / 2, q["m1"] / 2, q["m2"] / 2, q["m2"] / 2]
        g11 = (q["m1"] / 3 + q["m2"] + q["m"]) * q["l1"] ** 2
        g22 = (q["m2"] / 3 + q["m"]) * q["l2"] ** 2
        gb1 = (q["m1"] / 2 + q["m2"] + q["m"]) * q["g"] * q["l1"]
        gb2 = (q["m2"] / 2 + q["m"]) * q["g"] * q["l2"]
        Kq = _modal_stiffness(q["EI1"], q["EI2"], q["l1"], q["l2"]).tolist()
        return kc, h, a1, a2, M, g11, g22, gb1, gb2, Kq

    kc, h, a1, a2, M, g11, g22, gb1, gb2, Kq = consts(p)
    cd = [2 * p["zeta"] * math.sqrt(Kq[j] / M[j]) * M[j] for j in range(4)]
    Mi = [1.0 / x for x in M]
    s00a = g11 - a1 * a1 * Mi[0] - (a1 / 2) ** 2 * Mi[1]
    s00b = h * h * Mi[2]
    s01 = kc - h * a2 * Mi[2]
    s11 = g22 - a2 * a2 * Mi[2] - (a2 / 2) ** 2 * Mi[3]
    mkc, mh, ma1, ma2, mM, mg11, mg22, mgb1, mgb2, mKq = consts(mp)

    def f(t, y):
        z0, z1, q0, q1, q2, q3, w0, w1, w2, w3, w4, w5 = y[:12].tolist()
        z = (z0, z1, q0, q1, q2, q3)
        w = (w0, w1, w2, w3, w4, w5)
        zd = (THETA1_D, RATE * t, 0.0, 0.0, 0.0, 0.0)
        zdd = (0.0, RATE, 0.0, 0.0, 0.0, 0.0)
        e = [z[j] - zd[j] for j in range(6)]
        ed = [w[j] - zdd[j] for j in range(6)]
        s = [ed[j] + lam_l[j] * e[j] for j in range(6)]
        v = [zdd[j] - lam_l[j] * e[j] for j in range(6)]  # zdot_r
        x = [-lam_l[j] * ed[j] for j in range(6)]  # zddot_r
        phi = z0 - z1
        c, sn = math.cos(phi), math.sin(phi)
        c1, c2 = math.cos(z0), math.cos(z1)
        # D_hat x (a_D D of the controller's model)
        g12, h13 = mkc * c, mh * c
        Dx = [
            mg11 * x[0] + g12 * x[1] + ma1 * x[2] - ma1 / 2 * x[3] + h13 * x[4],
            g12 * x[0] + mg22 * x[1] + ma2 * x[4] - ma2 / 2 * x[5],
            ma1 * x[0] + mM[0] * x[2],
            -ma1 / 2 * x[0] + mM[1] * x[3],
            h13 * x[0] + ma2 * x[1] + mM[2] * x[4],
            -ma2 / 2 * x[1] + mM[3] * x[5],
        ]
        # C(z, w) v, Christoffel symbols of the paper's D (which depends on phi only)
        ck, ch = 0.5 * mkc, 0.5 * mh
        v0, v1, v4 = v[0], v[1], v[4]
        Cv0 = sn * ((ck * v1 + ch * v4) * w1 + (ck * w1 + ch * w4) * v1)
        Cv1 = -sn * (2 * ck * v0 * w0 + ch * (w0 * v4 + v0 * w4))
        Cv4 = -ch * sn * (2 * v0 * w0 - v0 * w1 - w0 * v1)
        Bm = [mgb1 * c1, mgb2 * c2, mKq[0] * q0, mKq[1] * q1, mKq[2] * q2, mKq[3] * q3]
        Cv = [Cv0, Cv1, 0.0, 0.0, Cv4, 0.0]
        # fuzzy basis and adaptive gain
        sa = np.array(s)
        sc = np.minimum(np.maximum(sa, lo), hi)
        T = (sc[:, None] - centers) * iw
        T *= T
        ex = np.exp(T.min(axis=1, keepdims=True) - T)
        xi = ex / ex.sum(axis=1, keepdims=True)
        theta = y[12:].reshape(N_DOF, N_RULES)
        k = (theta * xi).sum(axis=1).tolist()
        u = [aD * Dx[j] + aC * Cv[j] + aB * Bm[j] - A_l[j] * s[j] - k[j] for j in range(6)]
        # plant: r = u - C(z, w) w - B(z) - damping
        Cw0 = sn * w1 * (kc * w1 + h * w4)
        Cw1 = -sn * w0 * (kc * w0 + h * w4)
        Cw4 = -h * sn * w0 * (w0 - w1)
        r = [
            u[0] - Cw0 - gb1 * c1,
            u[1] - Cw1 - gb2 * c2,
            u[2] - Kq[0] * q0 - cd[0] * w2,
            u[3] - Kq[1] * q1 - cd[1] * w3,
            u[4] - Cw4 - Kq[2] * q2 - cd[2] * w4,
            u[5] - Kq[3] * q3 - cd[3] * w5,
        ]
        # Schur-complement solve
        hc = h * c
        y0 = r[0] - a1 * Mi[0] * r[2] + a1 / 2 * Mi[1] * r[3] - hc * Mi[2] * r[4]
        y1 = r[1] - a2 * Mi[2] * r[4] + a2 / 2 * Mi[3] * r[5]
        S00 = s00a - s00b * c * c
        S01 = s01 * c
        det = S00 * s11 - S01 * S01
        x0 = (s11 * y0 - S01 * y1) / det
        x1 = (S00 * y1 - S01 * y0) / det
        out = np.empty(N_STATE)
        out[0:6] = w
        out[6:12] = (
            x0,
            x1,
            Mi[0] * (r[2] - a1 * x0),
            Mi[1] * (r[3] + a1 / 2 * x0),
            Mi[2] * (r[4] - hc * x0 - a2 * x1),
            Mi[3] * (r[5] + a2 / 2 * x1),
        )
        out[12:] = ((gamma * sa)[:, None] * xi).ravel()
        return out

    return f


def simulate_scipy(
    plant: Any,
    model_params: Any,
    gains: Any,
    estimate: Any,
    z0: Any,
    zdot0: Any,
    *,
    t_final: float,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    method: str = "RK45",
) -> dict[str, Any]:
    """One sample (scalar parameters, gains (6,) / (6, 5)) with ``scipy.integrate.solve_ivp``.

    The same closed loop as :func:`simulate_numpy` (consistent model, AFSMC, theta_k(0) = 0) as a 42-state
    ODE, no divergence handling, no metrics. Returns ``z_final``, ``zdot_final`` (6,), ``theta_final`` (6, 5),
    ``t`` (the final time reached), ``nfev``, ``n_steps`` (accepted steps), ``success``, ``status`` and
    ``message`` of solve_ivp.
    """
    from scipy.integrate import solve_ivp  # deferred: an optional or heavy dependency, loaded on use

    f = scipy_rhs(plant, model_params, gains, estimate)
    y0 = np.zeros(N_STATE)
    y0[0:6] = np.asarray(z0, np.float64).reshape(N_DOF)
    y0[6:12] = np.asarray(zdot0, np.float64).reshape(N_DOF)
    sol = solve_ivp(f, (0.0, float(t_final)), y0, method=method, rtol=rtol, atol=atol)
    yf = sol.y[:, -1]
    return {
        "z_final": yf[0:6].copy(),
        "zdot_final": yf[6:12].copy(),
        "theta_final": yf[12:].reshape(N_DOF, N_RULES).copy(),
        "t": float(sol.t[-1]),
        "nfev": int(sol.nfev),
        "n_steps": int(len(sol.t) - 1),
        "success": bool(sol.success),
        "status": int(sol.status),
        "message": sol.message,
    }
