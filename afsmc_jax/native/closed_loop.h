// The closed loop of the paper (consistent model for plant and controller, the adaptive fuzzy SMC inside the
// right-hand side) written for the vector unit: every operation acts on a vector of W samples (GCC vector
// extensions; W = the native vector width / sizeof(T): 8 float64 or 16 float32 lanes with AVX-512).
//
// rhs and metrics are numba_peer.py's, operation for operation and in the same order (the NumPy twin's); the
// index constants (S00A, ..., N_P, G_*, T_*, M_*, A_*, N_*) are afsmc_jax/native/layout.py's, in the header the Python side that
// compiles this generates (afsmc_jax/native/build.py). exp, sin and cos are glibc's vector math (libmvec) where the
// target has it; no fast-math, no FMA contraction (-ffp-contract=off).
//
// Used by the bench's SIMD peer (afsmc_jax/bench/simd_kernel.cpp, whole runs) and by the fused step of the
// project's loop (afsmc_jax/native/fused_step.cpp, one RK4 step through jax.ffi).

#pragma once

#include <immintrin.h>

#include "afsmc_constants.h"  // generated from afsmc_jax/native/layout.py

#include <cmath>
#include <cstdint>

#if defined(__AVX512F__)
#define VB 64
#elif defined(__AVX__)
#define VB 32
#else
#define VB 16
#endif

typedef double vd __attribute__((vector_size(VB)));
typedef float vf __attribute__((vector_size(VB)));

#if VB == 64
extern "C" __m512d _ZGVeN8v_exp(__m512d);
extern "C" __m512d _ZGVeN8v_sin(__m512d);
extern "C" __m512d _ZGVeN8v_cos(__m512d);
extern "C" __m512 _ZGVeN16v_expf(__m512);
extern "C" __m512 _ZGVeN16v_sinf(__m512);
extern "C" __m512 _ZGVeN16v_cosf(__m512);
static inline vd vexp(vd x) { return (vd)_ZGVeN8v_exp((__m512d)x); }
static inline vd vsin(vd x) { return (vd)_ZGVeN8v_sin((__m512d)x); }
static inline vd vcos(vd x) { return (vd)_ZGVeN8v_cos((__m512d)x); }
static inline vf vexp(vf x) { return (vf)_ZGVeN16v_expf((__m512)x); }
static inline vf vsin(vf x) { return (vf)_ZGVeN16v_sinf((__m512)x); }
static inline vf vcos(vf x) { return (vf)_ZGVeN16v_cosf((__m512)x); }
#define VECTOR_MATH "libmvec AVX-512"
#elif VB == 32 && defined(__AVX2__)
extern "C" __m256d _ZGVdN4v_exp(__m256d);
extern "C" __m256d _ZGVdN4v_sin(__m256d);
extern "C" __m256d _ZGVdN4v_cos(__m256d);
extern "C" __m256 _ZGVdN8v_expf(__m256);
extern "C" __m256 _ZGVdN8v_sinf(__m256);
extern "C" __m256 _ZGVdN8v_cosf(__m256);
static inline vd vexp(vd x) { return (vd)_ZGVdN4v_exp((__m256d)x); }
static inline vd vsin(vd x) { return (vd)_ZGVdN4v_sin((__m256d)x); }
static inline vd vcos(vd x) { return (vd)_ZGVdN4v_cos((__m256d)x); }
static inline vf vexp(vf x) { return (vf)_ZGVdN8v_expf((__m256)x); }
static inline vf vsin(vf x) { return (vf)_ZGVdN8v_sinf((__m256)x); }
static inline vf vcos(vf x) { return (vf)_ZGVdN8v_cosf((__m256)x); }
#define VECTOR_MATH "libmvec AVX2"
#else
#define LANEWISE(NAME, FN)                                                         \
  template <class V>                                                               \
  static inline V NAME(V x) {                                                      \
    V r;                                                                           \
    for (int l = 0; l < (int)(sizeof(V) / sizeof(x[0])); ++l) r[l] = std::FN(x[l]); \
    return r;                                                                      \
  }
LANEWISE(vexp, exp)
LANEWISE(vsin, sin)
LANEWISE(vcos, cos)
#define VECTOR_MATH "scalar libm, lane by lane"
#endif

template <class V>
static inline V vsqrt(V x) {
  V r;
  for (int l = 0; l < (int)(sizeof(V) / sizeof(x[0])); ++l) r[l] = std::sqrt(x[l]);
  return r;
}

template <class V, class T>
static inline V bc(T v) {
  V r;
  for (int l = 0; l < (int)(sizeof(V) / sizeof(T)); ++l) r[l] = v;
  return r;
}

template <class V>
static inline V vabs(V x) {
  return x < 0 ? -x : x;
}

// m ? a : b lane by lane
template <class M, class V>
static inline V vsel(M m, V a, V b) {
  return m ? a : b;
}
template <class M, class V, class T>
static inline V vsel(M m, V a, T b) {
  return m ? a : bc<V>(b);
}

// dx = d/dt x of W samples; e, u, s, cos z[:2] into aux (numba_peer.rhs, same operations, same order)
template <class T, class V>
static inline void rhs(T zd1, const V *x, const V *p, const T *g, V *dx, V *aux, bool uniform) {
  const T rate = g[G_RATE], one = g[G_ONE], floor = g[G_FLOOR];
  const V z0 = x[0], z1 = x[1], q0 = x[2], q1 = x[3], q2 = x[4], q3 = x[5];
  const V w0 = x[6], w1 = x[7], w2 = x[8], w3 = x[9], w4 = x[10], w5 = x[11];
  const V e0 = z0 - g[G_TH1D], e1 = z1 - zd1;
  const V ed1 = w1 - rate;
  const V le0 = p[LAM] * e0, le1 = p[LAM + 1] * e1, le2 = p[LAM + 2] * q0, le3 = p[LAM + 3] * q1,
          le4 = p[LAM + 4] * q2, le5 = p[LAM + 5] * q3;
  const V s0 = w0 + le0, s1 = ed1 + le1, s2 = w2 + le2, s3 = w3 + le3, s4 = w4 + le4, s5 = w5 + le5;
  const V v0 = -le0, v1 = rate - le1, v4 = -le4;
  const V xr0 = -(p[LAM] * w0), xr1 = -(p[LAM + 1] * ed1), xr2 = -(p[LAM + 2] * w2), xr3 = -(p[LAM + 3] * w3),
          xr4 = -(p[LAM + 4] * w4), xr5 = -(p[LAM + 5] * w5);
  const V ph = z0 - z1;
  const V c = vcos(ph), sn = vsin(ph);
  const V cz0 = vcos(z0), cz1 = vcos(z1);
  // u_hat = a_D D xr + a_C C(z, zdot) v + a_B B(z)
  const V t2 = p[CKC] * c;
  const V ch02 = p[CH] * c;
  V u0 = p[CGD0] * xr0 + t2 * xr1;
  V u1 = p[CGD1] * xr1 + t2 * xr0;
  u0 = u0 + ((p[CH00] * xr2 + p[CH01] * xr3) + ch02 * xr4);
  u1 = u1 + (p[CH12] * xr4 + p[CH13] * xr5);
  V u2 = p[CM] * xr2 + p[CH00] * xr0;
  V u3 = p[CM + 1] * xr3 + p[CH01] * xr0;
  V u4 = p[CM + 2] * xr4 + (ch02 * xr0 + p[CH12] * xr1);
  V u5 = p[CM + 3] * xr5 + p[CH13] * xr1;
  const V c01 = (p[CK20] * w1 + p[CH20] * w4) * sn;
  const V c10 = (p[CK21] * w0 + p[CH21] * w4) * sn;
  const V c04 = (p[CH20] * sn) * w1;
  const V c14 = (p[CH21] * sn) * w0;
  u0 = u0 + (c01 * v1 + c04 * v4);
  u1 = u1 + (c10 * v0 + c14 * v4);
  u4 = u4 + (((v0 + v0) - v1) * c14 + c04 * v0);
  u0 = u0 + p[CGB0] * cz0;
  u1 = u1 + p[CGB1] * cz1;
  u2 = u2 + p[CKQ] * q0;
  u3 = u3 + p[CKQ + 1] * q1;
  u4 = u4 + p[CKQ + 2] * q2;
  u5 = u5 + p[CKQ + 3] * q3;
  aux[A_E] = e0, aux[A_E + 1] = e1, aux[A_E + 2] = q0, aux[A_E + 3] = q1, aux[A_E + 4] = q2, aux[A_E + 5] = q3;
  aux[A_S] = s0, aux[A_S + 1] = s1, aux[A_S + 2] = s2, aux[A_S + 3] = s3, aux[A_S + 4] = s4, aux[A_S + 5] = s5;
  aux[A_U] = u0, aux[A_U + 1] = u1, aux[A_U + 2] = u2, aux[A_U + 3] = u3, aux[A_U + 4] = u4, aux[A_U + 5] = u5;
  aux[A_CZ] = cz0, aux[A_CZ + 1] = cz1;
  // fuzzy basis xi = softmax(-((s - alpha) / sigma)^2) (clipped s, floored exponents), theta_dot, k
  V ex[N_RULES];
  for (int i = 0; i < N_DOF; ++i) {
    const V s = aux[A_S + i];
    V sc = s;
    sc = vsel(sc < p[LO + i], p[LO + i], sc);
    sc = vsel(sc > p[HI + i], p[HI + i], sc);
    V mn = sc;
    for (int m = 0; m < N_RULES; ++m) {
      const int j = N_RULES * i + m;
      V tm = uniform ? sc * p[IW6 + i] - p[CIW + j] : (sc - p[CEN + j]) * p[IWID + j];
      tm = tm * tm;
      ex[m] = tm;
      mn = (m == 0) ? tm : vsel(tm < mn, tm, mn);
    }
    for (int m = 0; m < N_RULES; ++m) {
      V a = mn - ex[m];
      a = vsel(a >= floor, a, floor);  // (a NaN is floored too)
      ex[m] = vexp(a);
    }
    V sm = ex[0];
    for (int m = 1; m < N_RULES; ++m) sm = sm + ex[m];
    const V r = one / sm;
    const V gs = (p[GAM + i] * s) * r;
    V k = ex[0] * x[12 + N_RULES * i];
    for (int m = 0; m < N_RULES; ++m) {
      dx[12 + N_RULES * i + m] = gs * ex[m];
      if (m > 0) k = k + ex[m] * x[12 + N_RULES * i + m];
    }
    aux[A_U + i] = (aux[A_U + i] - p[AG + i] * s) - k * r;  // u = u_hat - A s - k
  }
  u0 = aux[A_U], u1 = aux[A_U + 1], u2 = aux[A_U + 2], u3 = aux[A_U + 3], u4 = aux[A_U + 4], u5 = aux[A_U + 5];
  // plant: r = u - C(z, w) w - B(z) - damping
  V r2 = (u2 - p[PKQ] * q0) - p[PCD] * w2;
  V r3 = (u3 - p[PKQ + 1] * q1) - p[PCD + 1] * w3;
  V r4 = (u4 - p[PKQ + 2] * q2) - p[PCD + 2] * w4;
  V r5 = (u5 - p[PKQ + 3] * q3) - p[PCD + 3] * w5;
  V r0 = u0 - p[PGB0] * cz0;
  V r1 = u1 - p[PGB1] * cz1;
  const V h = p[PH];
  r0 = r0 - ((p[PKC] * w1 + h * w4) * w1) * sn;
  r1 = r1 + ((p[PKC] * w0 + h * w4) * w0) * sn;
  r4 = r4 + (((w0 - w1) * w0) * sn) * h;
  // D x = r: Schur complement on the rigid 2x2 block, then the deflection rows
  const V y0 = ((p[HM00] * r2 + p[HM01] * r3) + (p[HM02] * c) * r4) + r0;
  const V y1 = (p[HM12] * r4 + p[HM13] * r5) + r1;
  const V c2 = c * c;
  const V det = one / (p[D0] - p[D1] * c2);
  const V s00 = p[S00A] - p[S00B] * c2;
  const V s01 = p[S01] * c;
  const V x0 = (p[S11] * y0 - s01 * y1) * det;
  const V x1 = (s00 * y1 - s01 * y0) * det;
  const V hc = h * c;
  for (int j = 0; j < 6; ++j) dx[j] = x[6 + j];
  dx[6] = x0, dx[7] = x1;
  dx[8] = (r2 - p[H00] * x0) * p[MINV];
  dx[9] = (r3 - p[H01] * x0) * p[MINV + 1];
  dx[10] = (r4 - (hc * x0 + p[H12] * x1)) * p[MINV + 2];
  dx[11] = (r5 - p[H13] * x1) * p[MINV + 3];
}

// reductions of the step starting at t (stage-1 values) for the lanes still alive (numba_peer.metrics)
template <class T, class V, class Mk>
static inline void metrics(V *mt, const V *x, const V *aux, const V *p, const T *g, const T *tt, Mk alive) {
  const Mk first = mt[M_N] == 0;
  for (int j = 0; j < 4; ++j) {
    const V q = x[2 + j];
    mt[M_SQ2 + j] = alive ? mt[M_SQ2 + j] + q * q : mt[M_SQ2 + j];
    const V aq = vabs(q);
    mt[M_MQ + j] = (alive & (aq > mt[M_MQ + j])) ? aq : mt[M_MQ + j];
  }
  const T hb0 = g[G_HB0], hb1 = g[G_HB1], hb2 = g[G_HB2], ha1 = g[G_HA1], ha2 = g[G_HA2];
  const V zero = bc<V>(g[G_ZERO]);
  const V tend = bc<V>(tt[T_END]);
  for (int i = 0; i < N_DOF; ++i) {
    const V u = aux[A_U + i];
    const V x1 = first ? u : mt[M_HP + i], x2 = first ? u : mt[M_HP + 6 + i];
    const V y1 = first ? zero : mt[M_HP + 12 + i], y2 = first ? zero : mt[M_HP + 18 + i];
    const V y = hb0 * u + hb1 * x1 + hb2 * x2 - ha1 * y1 - ha2 * y2;
    mt[M_HP + i] = alive ? u : mt[M_HP + i];
    mt[M_HP + 6 + i] = alive ? x1 : mt[M_HP + 6 + i];
    mt[M_HP + 12 + i] = alive ? y : mt[M_HP + 12 + i];
    mt[M_HP + 18 + i] = alive ? y1 : mt[M_HP + 18 + i];
    mt[M_SHP2 + i] = alive ? mt[M_SHP2 + i] + y * y : mt[M_SHP2 + i];
    mt[M_TR + i] = (alive & (vabs(aux[A_S + i]) > g[G_REACH])) ? tend : mt[M_TR + i];
    const V e = aux[A_E + i];
    mt[M_SE2 + i] = alive ? mt[M_SE2 + i] + e * e : mt[M_SE2 + i];
    const V ae = vabs(e);
    mt[M_ME + i] = (alive & (ae > mt[M_ME + i])) ? ae : mt[M_ME + i];
    mt[M_SU2 + i] = alive ? mt[M_SU2 + i] + u * u : mt[M_SU2 + i];
    const V au = vabs(u);
    mt[M_MU + i] = (alive & (au > mt[M_MU + i])) ? au : mt[M_MU + i];
    mt[M_TV + i] = (alive & ~first) ? mt[M_TV + i] + vabs(u - mt[M_UP + i]) : mt[M_TV + i];
    mt[M_UP + i] = alive ? u : mt[M_UP + i];
  }
  mt[M_N] = alive ? mt[M_N] + g[G_ONE] : mt[M_N];
  // platform position error
  const V l1 = p[L1], l2 = p[L2];
  V pe0 = l1 * aux[A_CZ] + l2 * aux[A_CZ + 1];
  V pe1 = vsin(x[0]) * l1 + vsin(x[1]) * l2;
  pe0 = pe0 - (l1 * g[G_CTH] + l2 * tt[T_COS]);
  pe1 = pe1 - (l1 * g[G_STH] + l2 * tt[T_SIN]);
  const V a0 = pe0 * pe0, a1 = pe1 * pe1;
  mt[M_SPE2] = alive ? mt[M_SPE2] + a0 : mt[M_SPE2];
  mt[M_SPE2 + 1] = alive ? mt[M_SPE2 + 1] + a1 : mt[M_SPE2 + 1];
  const V nrm = vsqrt(a0 + a1);
  mt[M_MPEN] = (alive & (nrm > mt[M_MPEN])) ? nrm : mt[M_MPEN];
  const V ap0 = vabs(pe0), ap1 = vabs(pe1);
  mt[M_MPE] = (alive & (ap0 > mt[M_MPE])) ? ap0 : mt[M_MPE];
  mt[M_MPE + 1] = (alive & (ap1 > mt[M_MPE + 1])) ? ap1 : mt[M_MPE + 1];
}

