// The vector-Jacobian product of closed_loop.h's right-hand side, written by hand (reverse-mode differentiation
// of its operations, in reverse order): what the fused step's adjoint (fused_step.cpp) runs for each RK4 stage.
//
// rhs_vjp(zd1, x, p, g, cdx, cu, cs, bx, bp) adds to bx (N_STATE) and bp (N_P) the cotangent of x and of every
// per-sample constant, given cdx (the cotangent of dx) and, if cu is not null, cu and cs (those of the outputs u
// and s that the metrics read). The forward values it needs are recomputed here, the same operations as rhs's
// (the fuzzy sets' non-uniform path, the one the fused step takes). Two choices, both exact in real arithmetic:
// the softmax's shift by the smallest exponent (mn) gets no derivative (the basis does not depend on it), and an
// exponent at the floor gets none (as the select in rhs).
//
// tests/test_fused_adjoint.py holds the result to JAX's transpose of the XLA step (1e-10 in float64).

#pragma once

#include "closed_loop.h"

template <class T, class V>
static inline void rhs_vjp(T zd1, const V *x, const V *p, const T *g, const V *cdx, const V *cu, const V *cs, V *bx,
                           V *bp) {
  const T rate = g[G_RATE], one = g[G_ONE], floor = g[G_FLOOR];
  const V zero = bc<V>(T(0));
  // ---------------- forward (rhs's operations)
  const V z0 = x[0], z1 = x[1], q0 = x[2], q1 = x[3], q2 = x[4], q3 = x[5];
  const V w0 = x[6], w1 = x[7], w2 = x[8], w3 = x[9], w4 = x[10], w5 = x[11];
  const V e0 = z0 - g[G_TH1D], e1 = z1 - zd1;
  const V ed1 = w1 - rate;
  const V L0 = p[LAM], L1 = p[LAM + 1], L2 = p[LAM + 2], L3 = p[LAM + 3], L4 = p[LAM + 4], L5 = p[LAM + 5];
  const V le0 = L0 * e0, le1 = L1 * e1, le2 = L2 * q0, le3 = L3 * q1, le4 = L4 * q2, le5 = L5 * q3;
  V s[6] = {w0 + le0, ed1 + le1, w2 + le2, w3 + le3, w4 + le4, w5 + le5};
  const V v0 = -le0, v1 = rate - le1, v4 = -le4;
  const V wr[6] = {w0, ed1, w2, w3, w4, w5};
  V xr[6];
  for (int k = 0; k < 6; ++k) xr[k] = -(p[LAM + k] * wr[k]);
  const V ph = z0 - z1;
  const V c = vcos(ph), sn = vsin(ph);
  const V cz0 = vcos(z0), cz1 = vcos(z1);
  const V t2 = p[CKC] * c;
  const V ch02 = p[CH] * c;
  const V c01m = p[CK20] * w1 + p[CH20] * w4, c10m = p[CK21] * w0 + p[CH21] * w4;
  const V c01 = c01m * sn, c10 = c10m * sn;
  const V c04 = (p[CH20] * sn) * w1;
  const V c14 = (p[CH21] * sn) * w0;
  V u[6];
  {
    V u0 = p[CGD0] * xr[0] + t2 * xr[1];
    V u1 = p[CGD1] * xr[1] + t2 * xr[0];
    u0 = u0 + ((p[CH00] * xr[2] + p[CH01] * xr[3]) + ch02 * xr[4]);
    u1 = u1 + (p[CH12] * xr[4] + p[CH13] * xr[5]);
    V u2 = p[CM] * xr[2] + p[CH00] * xr[0];
    V u3 = p[CM + 1] * xr[3] + p[CH01] * xr[0];
    V u4 = p[CM + 2] * xr[4] + (ch02 * xr[0] + p[CH12] * xr[1]);
    V u5 = p[CM + 3] * xr[5] + p[CH13] * xr[1];
    u0 = u0 + (c01 * v1 + c04 * v4);
    u1 = u1 + (c10 * v0 + c14 * v4);
    u4 = u4 + (((v0 + v0) - v1) * c14 + c04 * v0);
    u0 = u0 + p[CGB0] * cz0;
    u1 = u1 + p[CGB1] * cz1;
    u[0] = u0, u[1] = u1;
    u[2] = u2 + p[CKQ] * q0;
    u[3] = u3 + p[CKQ + 1] * q1;
    u[4] = u4 + p[CKQ + 2] * q2;
    u[5] = u5 + p[CKQ + 3] * q3;
  }
  // the fuzzy part: what its reverse needs, per axis
  V sc1[6], scl[6], ex[6][N_RULES], live[6][N_RULES], r[6], kk[6], gs[6];
  V uf[6];
  for (int i = 0; i < N_DOF; ++i) {
    const V si = s[i];
    const V a1 = vsel(si < p[LO + i], p[LO + i], si);
    sc1[i] = a1;
    const V sc = vsel(a1 > p[HI + i], p[HI + i], a1);
    scl[i] = sc;
    V tm[N_RULES];
    V mn = sc;
    for (int m = 0; m < N_RULES; ++m) {
      const int j = N_RULES * i + m;
      V d = (sc - p[CEN + j]) * p[IWID + j];
      tm[m] = d * d;
      mn = (m == 0) ? tm[m] : vsel(tm[m] < mn, tm[m], mn);
    }
    for (int m = 0; m < N_RULES; ++m) {
      V a = mn - tm[m];
      const auto ok = a >= floor;
      live[i][m] = vsel(ok, bc<V>(T(1)), zero);
      a = vsel(ok, a, floor);
      ex[i][m] = vexp(a);
    }
    V sm = ex[i][0];
    for (int m = 1; m < N_RULES; ++m) sm = sm + ex[i][m];
    r[i] = one / sm;
    gs[i] = (p[GAM + i] * si) * r[i];
    V k = ex[i][0] * x[12 + N_RULES * i];
    for (int m = 1; m < N_RULES; ++m) k = k + ex[i][m] * x[12 + N_RULES * i + m];
    kk[i] = k;
    uf[i] = (u[i] - p[AG + i] * si) - k * r[i];
  }
  // the plant
  const V h = p[PH];
  const V r2 = (uf[2] - p[PKQ] * q0) - p[PCD] * w2;
  const V r3 = (uf[3] - p[PKQ + 1] * q1) - p[PCD + 1] * w3;
  const V r4a = (uf[4] - p[PKQ + 2] * q2) - p[PCD + 2] * w4;
  const V r5 = (uf[5] - p[PKQ + 3] * q3) - p[PCD + 3] * w5;
  const V r0a = uf[0] - p[PGB0] * cz0;
  const V r1a = uf[1] - p[PGB1] * cz1;
  const V B0 = p[PKC] * w1 + h * w4, A0 = B0 * w1;
  const V B1 = p[PKC] * w0 + h * w4, A1 = B1 * w0;
  const V dw = w0 - w1, A4 = dw * w0;
  const V r0 = r0a - A0 * sn;
  const V r1 = r1a + A1 * sn;
  const V r4 = r4a + (A4 * sn) * h;
  const V y0 = ((p[HM00] * r2 + p[HM01] * r3) + (p[HM02] * c) * r4) + r0;
  const V y1 = (p[HM12] * r4 + p[HM13] * r5) + r1;
  const V c2 = c * c;
  const V det = one / (p[D0] - p[D1] * c2);
  const V s00 = p[S00A] - p[S00B] * c2;
  const V s01 = p[S01] * c;
  const V n0 = p[S11] * y0 - s01 * y1, n1 = s00 * y1 - s01 * y0;
  const V x0 = n0 * det, x1 = n1 * det;
  const V hc = h * c;

  // ---------------- reverse
  V bw[6], bz0 = zero, bz1 = zero, bq[4] = {zero, zero, zero, zero};
  for (int j = 0; j < 6; ++j) bw[j] = cdx[j];  // dx[j] = w_j
  V bx0 = cdx[6], bx1 = cdx[7];
  V bc_ = zero, bsn = zero, bh = zero;
  V br2, br3, br4, br5;
  {
    const V b8 = cdx[8] * p[MINV], b9 = cdx[9] * p[MINV + 1], b10 = cdx[10] * p[MINV + 2], b11 = cdx[11] * p[MINV + 3];
    bp[MINV] += cdx[8] * (r2 - p[H00] * x0);
    bp[MINV + 1] += cdx[9] * (r3 - p[H01] * x0);
    bp[MINV + 2] += cdx[10] * (r4 - (hc * x0 + p[H12] * x1));
    bp[MINV + 3] += cdx[11] * (r5 - p[H13] * x1);
    br2 = b8, br3 = b9, br4 = b10, br5 = b11;
    bp[H00] -= b8 * x0, bx0 -= b8 * p[H00];
    bp[H01] -= b9 * x0, bx0 -= b9 * p[H01];
    const V bhc = -(b10 * x0);
    bx0 -= b10 * hc;
    bp[H12] -= b10 * x1, bx1 -= b10 * p[H12];
    bp[H13] -= b11 * x1, bx1 -= b11 * p[H13];
    bh += bhc * c, bc_ += bhc * h;
  }
  V by0, by1, bc2;
  {
    const V bdet = bx0 * n0 + bx1 * n1;
    const V bn0 = bx0 * det, bn1 = bx1 * det;
    bp[S11] += bn0 * y0;
    by0 = bn0 * p[S11] - bn1 * s01;
    by1 = bn1 * s00 - bn0 * s01;
    const V bs01 = -(bn0 * y1 + bn1 * y0);
    const V bs00 = bn1 * y1;
    bp[S01] += bs01 * c, bc_ += bs01 * p[S01];
    bp[S00A] += bs00, bp[S00B] -= bs00 * c2;
    bc2 = -(bs00 * p[S00B]);
    const V bdd = -(bdet * det * det);
    bp[D0] += bdd, bp[D1] -= bdd * c2;
    bc2 -= bdd * p[D1];
    bc_ += (c + c) * bc2;
  }
  bp[HM12] += by1 * r4, br4 += by1 * p[HM12];
  bp[HM13] += by1 * r5, br5 += by1 * p[HM13];
  V br1 = by1;
  bp[HM00] += by0 * r2, br2 += by0 * p[HM00];
  bp[HM01] += by0 * r3, br3 += by0 * p[HM01];
  bp[HM02] += (by0 * c) * r4, bc_ += (by0 * p[HM02]) * r4, br4 += by0 * (p[HM02] * c);
  V br0 = by0;
  {  // r4 = r4a + A4 sn h; r1 = r1a + A1 sn; r0 = r0a - A0 sn
    const V bA4 = br4 * sn * h;
    bsn += br4 * A4 * h, bh += br4 * A4 * sn;
    bw[0] += bA4 * (dw + w0), bw[1] -= bA4 * w0;
    const V bA1 = br1 * sn;
    bsn += br1 * A1;
    const V bB1 = bA1 * w0;
    bw[0] += bA1 * B1 + bB1 * p[PKC];
    bp[PKC] += bB1 * w0, bh += bB1 * w4, bw[4] += bB1 * h;
    const V bA0 = -(br0 * sn);
    bsn -= br0 * A0;
    const V bB0 = bA0 * w1;
    bw[1] += bA0 * B0 + bB0 * p[PKC];
    bp[PKC] += bB0 * w1, bh += bB0 * w4, bw[4] += bB0 * h;
  }
  bp[PH] += bh;
  V buf[6] = {br0, br1, br2, br3, br4, br5};
  V bcz0 = -(br0 * p[PGB0]), bcz1 = -(br1 * p[PGB1]);
  bp[PGB0] -= br0 * cz0, bp[PGB1] -= br1 * cz1;
  {
    const V qs[4] = {q0, q1, q2, q3}, ws[4] = {w2, w3, w4, w5}, brs[4] = {br2, br3, br4, br5};
    for (int k = 0; k < 4; ++k) {
      bp[PKQ + k] -= brs[k] * qs[k], bq[k] -= brs[k] * p[PKQ + k];
      bp[PCD + k] -= brs[k] * ws[k], bw[2 + k] -= brs[k] * p[PCD + k];
    }
  }
  // the fuzzy part, axis by axis: uf = (u - A s) - k r, dtheta = gs ex
  V bu[6], bs[6];
  for (int i = 0; i < N_DOF; ++i) {
    const V bui = cu != nullptr ? buf[i] + cu[i] : buf[i];
    const V si = s[i];
    bu[i] = bui;
    V bsi = cs != nullptr ? cs[i] : zero;
    bp[AG + i] -= bui * si, bsi -= bui * p[AG + i];
    const V bk = -(bui * r[i]);
    V br = -(bui * kk[i]);
    V bgs = zero;
    V bex[N_RULES];
    for (int m = 0; m < N_RULES; ++m) {
      const V cth = cdx[12 + N_RULES * i + m];
      bgs += cth * ex[i][m];
      bex[m] = cth * gs[i] + bk * x[12 + N_RULES * i + m];
      bx[12 + N_RULES * i + m] += bk * ex[i][m];
    }
    bp[GAM + i] += bgs * si * r[i], bsi += bgs * p[GAM + i] * r[i], br += bgs * p[GAM + i] * si;
    const V bsm = -(br * r[i] * r[i]);
    V bsc = zero;
    for (int m = 0; m < N_RULES; ++m) {
      const int j = N_RULES * i + m;
      const V ba = (bex[m] + bsm) * ex[i][m] * live[i][m];  // ex = exp(a), a = mn - tm (mn: no derivative)
      const V dc = scl[i] - p[CEN + j];
      const V d = dc * p[IWID + j];
      const V bd = -(ba * (d + d));  // tm = d^2, a = mn - tm
      bsc += bd * p[IWID + j];
      bp[CEN + j] -= bd * p[IWID + j];
      bp[IWID + j] += bd * dc;
    }
    // sc = clip(s, LO, HI): s < LO -> LO; else > HI -> HI; else s
    const auto hi = sc1[i] > p[HI + i];
    const auto lo = si < p[LO + i];
    bp[HI + i] += vsel(hi, bsc, zero);
    const V b1 = vsel(hi, zero, bsc);
    bp[LO + i] += vsel(lo, b1, zero);
    bsi += vsel(lo, zero, b1);
    bs[i] = bsi;
  }
  // the controller's u_hat, from its last operation back
  bp[CKQ] += bu[2] * q0, bq[0] += bu[2] * p[CKQ];
  bp[CKQ + 1] += bu[3] * q1, bq[1] += bu[3] * p[CKQ + 1];
  bp[CKQ + 2] += bu[4] * q2, bq[2] += bu[4] * p[CKQ + 2];
  bp[CKQ + 3] += bu[5] * q3, bq[3] += bu[5] * p[CKQ + 3];
  bp[CGB0] += bu[0] * cz0, bcz0 += bu[0] * p[CGB0];
  bp[CGB1] += bu[1] * cz1, bcz1 += bu[1] * p[CGB1];
  V bv0 = bu[4] * ((c14 + c14) + c04), bv1 = -(bu[4] * c14), bv4 = zero;
  V bc14 = bu[4] * ((v0 + v0) - v1), bc04 = bu[4] * v0;
  V bc10 = bu[1] * v0, bc01 = bu[0] * v1;
  bv0 += bu[1] * c10, bc14 += bu[1] * v4, bv4 += bu[1] * c14;
  bv1 += bu[0] * c01, bc04 += bu[0] * v4, bv4 += bu[0] * c04;
  bp[CH21] += bc14 * sn * w0, bsn += bc14 * p[CH21] * w0, bw[0] += bc14 * (p[CH21] * sn);
  bp[CH20] += bc04 * sn * w1, bsn += bc04 * p[CH20] * w1, bw[1] += bc04 * (p[CH20] * sn);
  {
    const V bm10 = bc10 * sn, bm01 = bc01 * sn;
    bsn += bc10 * c10m + bc01 * c01m;
    bp[CK21] += bm10 * w0, bw[0] += bm10 * p[CK21], bp[CH21] += bm10 * w4, bw[4] += bm10 * p[CH21];
    bp[CK20] += bm01 * w1, bw[1] += bm01 * p[CK20], bp[CH20] += bm01 * w4, bw[4] += bm01 * p[CH20];
  }
  V bxr[6] = {zero, zero, zero, zero, zero, zero};
  V bch02 = zero, bt2 = zero;
  for (int k = 0; k < 4; ++k) bp[CM + k] += bu[2 + k] * xr[2 + k], bxr[2 + k] += bu[2 + k] * p[CM + k];
  bp[CH13] += bu[5] * xr[1], bxr[1] += bu[5] * p[CH13];
  bch02 += bu[4] * xr[0], bxr[0] += bu[4] * ch02;
  bp[CH12] += bu[4] * xr[1], bxr[1] += bu[4] * p[CH12];
  bp[CH01] += bu[3] * xr[0], bxr[0] += bu[3] * p[CH01];
  bp[CH00] += bu[2] * xr[0], bxr[0] += bu[2] * p[CH00];
  bp[CH12] += bu[1] * xr[4], bxr[4] += bu[1] * p[CH12];
  bp[CH13] += bu[1] * xr[5], bxr[5] += bu[1] * p[CH13];
  bp[CH00] += bu[0] * xr[2], bxr[2] += bu[0] * p[CH00];
  bp[CH01] += bu[0] * xr[3], bxr[3] += bu[0] * p[CH01];
  bch02 += bu[0] * xr[4], bxr[4] += bu[0] * ch02;
  bp[CGD1] += bu[1] * xr[1], bxr[1] += bu[1] * p[CGD1];
  bt2 += bu[1] * xr[0], bxr[0] += bu[1] * t2;
  bp[CGD0] += bu[0] * xr[0], bxr[0] += bu[0] * p[CGD0];
  bt2 += bu[0] * xr[1], bxr[1] += bu[0] * t2;
  bp[CH] += bch02 * c, bc_ += bch02 * p[CH];
  bp[CKC] += bt2 * c, bc_ += bt2 * p[CKC];
  bz0 -= bcz0 * vsin(z0);
  bz1 -= bcz1 * vsin(z1);
  const V bph = bsn * c - bc_ * sn;
  bz0 += bph, bz1 -= bph;
  // xr_k = -(lam_k wr_k); v4 = -le4, v1 = rate - le1, v0 = -le0; s_k = wr_k + le_k; le_k = lam_k er_k
  V bwr[6];
  for (int k = 0; k < 6; ++k) bp[LAM + k] -= bxr[k] * wr[k], bwr[k] = bs[k] - bxr[k] * p[LAM + k];
  V ble[6] = {bs[0] - bv0, bs[1] - bv1, bs[2], bs[3], bs[4] - bv4, bs[5]};
  const V er[6] = {e0, e1, q0, q1, q2, q3};
  V ber[6];
  for (int k = 0; k < 6; ++k) bp[LAM + k] += ble[k] * er[k], ber[k] = ble[k] * p[LAM + k];
  bw[0] += bwr[0], bw[1] += bwr[1];  // ed1 = w1 - rate
  for (int k = 2; k < 6; ++k) bw[k] += bwr[k];
  bz0 += ber[0], bz1 += ber[1];
  for (int k = 0; k < 4; ++k) bq[k] += ber[2 + k];
  bx[0] += bz0, bx[1] += bz1;
  for (int k = 0; k < 4; ++k) bx[2 + k] += bq[k];
  for (int k = 0; k < 6; ++k) bx[6 + k] += bw[k];
}
