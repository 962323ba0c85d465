// The run-time of the generated kernels (afsmc_jax/native/codegen.py): lane vectors of W samples and the few
// functions a primitive maps to that are not one C++ operator.
//
// Every per-sample value of the traced step is a GCC vector of W lanes (AFSMC_W, set by the generator; a power of
// two), whatever the target: the compiler splits a vector wider than the registers. IEEE arithmetic: no fast-math,
// no FMA contraction (-ffp-contract=off). exp, log, sin and cos are glibc's vector math (libmvec) on x86-64 with
// AVX2 or AVX-512 where the vector is exactly one register wide; everywhere else (another CPU, another C library,
// or -DAFSMC_GENERIC, which CI uses to test this path) they are the C library's, lane by lane. This block is the
// only target-specific part of a generated kernel.

#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <utility>

#ifndef AFSMC_W
#error "AFSMC_W (lanes per vector) must be defined by the generated source"
#endif

typedef double v_f64 __attribute__((vector_size(8 * AFSMC_W)));
typedef float v_f32 __attribute__((vector_size(4 * AFSMC_W)));
typedef int64_t v_i64 __attribute__((vector_size(8 * AFSMC_W)));
typedef uint64_t v_u64 __attribute__((vector_size(8 * AFSMC_W)));
typedef int32_t v_i32 __attribute__((vector_size(4 * AFSMC_W)));
typedef uint32_t v_u32 __attribute__((vector_size(4 * AFSMC_W)));
typedef int8_t v_i8 __attribute__((vector_size(AFSMC_W)));
typedef uint8_t v_u8 __attribute__((vector_size(AFSMC_W)));
typedef int16_t v_i16 __attribute__((vector_size(2 * AFSMC_W)));
typedef uint16_t v_u16 __attribute__((vector_size(2 * AFSMC_W)));
// bool: a lane mask, 0 or -1, as wide a lane as the kernel's float (AFSMC_MASK_BYTES), so that comparing and
// selecting floats needs no conversion (it is converted where it selects another width)
#if AFSMC_MASK_BYTES == 8
typedef int64_t v_b __attribute__((vector_size(8 * AFSMC_W)));
#else
typedef int32_t v_b __attribute__((vector_size(4 * AFSMC_W)));
#endif

template <class V>
using lane_t = std::remove_reference_t<decltype(std::declval<V>()[0])>;
template <class V>
using mask_t = decltype(std::declval<V>() < std::declval<V>());

template <class To, class From>
static inline To cvt(From x) {
  return __builtin_convertvector(x, To);
}
template <class V>
static inline V bc(lane_t<V> x) {
  V r;
  for (int l = 0; l < AFSMC_W; ++l) r[l] = x;
  return r;
}
template <class M>
static inline v_b as_b(M m) {  // a comparison's mask (any element size) -> bool
  return cvt<v_b>(m);
}
template <class V>
static inline V sel(v_b m, V on_true, V on_false) {
  return cvt<mask_t<V>>(m) ? on_true : on_false;
}
template <class V>
static inline V from_b(v_b m) {  // bool -> 0 / 1 of V
  return cvt<V>(m & 1);
}
template <class V>
static inline v_b isnan_v(V x) {
  return as_b(x != x);
}
// lax.max / lax.min propagate NaN: a NaN in a is taken by the first test, one in b by the comparison's false
template <class V>
static inline V vmax(V a, V b) {
  return ((a > b) | (a != a)) ? a : b;
}
template <class V>
static inline V vmin(V a, V b) {
  return ((a < b) | (a != a)) ? a : b;
}
template <class V>
static inline V imax(V a, V b) {
  return a > b ? a : b;
}
template <class V>
static inline V imin(V a, V b) {
  return a < b ? a : b;
}

#define AFSMC_LANEWISE1(NAME, FN)                                  \
  template <class V>                                               \
  static inline V NAME(V x) {                                      \
    V r;                                                           \
    for (int l = 0; l < AFSMC_W; ++l) r[l] = FN(x[l]);             \
    return r;                                                      \
  }
#define AFSMC_LANEWISE2(NAME, FN)                                  \
  template <class V>                                               \
  static inline V NAME(V x, V y) {                                 \
    V r;                                                           \
    for (int l = 0; l < AFSMC_W; ++l) r[l] = FN(x[l], y[l]);       \
    return r;                                                      \
  }

AFSMC_LANEWISE1(l_exp, std::exp)
AFSMC_LANEWISE1(l_log, std::log)
AFSMC_LANEWISE1(l_sin, std::sin)
AFSMC_LANEWISE1(l_cos, std::cos)
AFSMC_LANEWISE1(vsqrt, std::sqrt)
AFSMC_LANEWISE1(vtan, std::tan)
AFSMC_LANEWISE1(vtanh, std::tanh)
AFSMC_LANEWISE1(vlog1p, std::log1p)
AFSMC_LANEWISE1(vexpm1, std::expm1)
AFSMC_LANEWISE1(vexp2, std::exp2)
AFSMC_LANEWISE1(vfloor, std::floor)
AFSMC_LANEWISE1(vceil, std::ceil)
AFSMC_LANEWISE1(vabs_f, std::fabs)
AFSMC_LANEWISE1(verf, std::erf)
AFSMC_LANEWISE1(vasin, std::asin)
AFSMC_LANEWISE1(vacos, std::acos)
AFSMC_LANEWISE1(vatan, std::atan)
AFSMC_LANEWISE1(vcbrt, std::cbrt)
AFSMC_LANEWISE2(vpow, std::pow)
AFSMC_LANEWISE2(vatan2, std::atan2)
AFSMC_LANEWISE2(vfmod, std::fmod)
AFSMC_LANEWISE2(vnextafter, std::nextafter)

template <class T>
static inline T round_half_even(T x) {
  return std::nearbyint(x);  // the default rounding mode: to nearest, ties to even
}
template <class T>
static inline T round_half_away(T x) {
  return std::round(x);
}
AFSMC_LANEWISE1(vround_even, round_half_even)
AFSMC_LANEWISE1(vround_away, round_half_away)

template <class T>
static inline T sign_s(T x) {
  return x != x ? x : (x > 0 ? T(1) : (x < 0 ? T(-1) : x));
}
AFSMC_LANEWISE1(vsign, sign_s)


// glibc's vector math on x86-64: one call per native register of the lane vector (AVX-512: 8 float64 / 16 float32
// lanes a register, AVX2: 4 / 8), where W is a multiple of that width.
#if !defined(AFSMC_GENERIC) && defined(__x86_64__) && defined(__GLIBC__) && (defined(__AVX512F__) || defined(__AVX2__))
#include <immintrin.h>
#if defined(__AVX512F__)
#define AFSMC_REG_BYTES 64
#define AFSMC_MVEC_NAME "libmvec AVX-512"
typedef __m512d afsmc_rd;
typedef __m512 afsmc_rf;
extern "C" __m512d _ZGVeN8v_exp(__m512d);
extern "C" __m512d _ZGVeN8v_log(__m512d);
extern "C" __m512d _ZGVeN8v_sin(__m512d);
extern "C" __m512d _ZGVeN8v_cos(__m512d);
extern "C" __m512 _ZGVeN16v_expf(__m512);
extern "C" __m512 _ZGVeN16v_logf(__m512);
extern "C" __m512 _ZGVeN16v_sinf(__m512);
extern "C" __m512 _ZGVeN16v_cosf(__m512);
#define AFSMC_D_EXP _ZGVeN8v_exp
#define AFSMC_D_LOG _ZGVeN8v_log
#define AFSMC_D_SIN _ZGVeN8v_sin
#define AFSMC_D_COS _ZGVeN8v_cos
#define AFSMC_F_EXP _ZGVeN16v_expf
#define AFSMC_F_LOG _ZGVeN16v_logf
#define AFSMC_F_SIN _ZGVeN16v_sinf
#define AFSMC_F_COS _ZGVeN16v_cosf
#else
#define AFSMC_REG_BYTES 32
#define AFSMC_MVEC_NAME "libmvec AVX2"
typedef __m256d afsmc_rd;
typedef __m256 afsmc_rf;
extern "C" __m256d _ZGVdN4v_exp(__m256d);
extern "C" __m256d _ZGVdN4v_log(__m256d);
extern "C" __m256d _ZGVdN4v_sin(__m256d);
extern "C" __m256d _ZGVdN4v_cos(__m256d);
extern "C" __m256 _ZGVdN8v_expf(__m256);
extern "C" __m256 _ZGVdN8v_logf(__m256);
extern "C" __m256 _ZGVdN8v_sinf(__m256);
extern "C" __m256 _ZGVdN8v_cosf(__m256);
#define AFSMC_D_EXP _ZGVdN4v_exp
#define AFSMC_D_LOG _ZGVdN4v_log
#define AFSMC_D_SIN _ZGVdN4v_sin
#define AFSMC_D_COS _ZGVdN4v_cos
#define AFSMC_F_EXP _ZGVdN8v_expf
#define AFSMC_F_LOG _ZGVdN8v_logf
#define AFSMC_F_SIN _ZGVdN8v_sinf
#define AFSMC_F_COS _ZGVdN8v_cosf
#endif
#define AFSMC_BY_REGISTER(NAME, V, R, FN)                                   \
  static inline V NAME(V x) {                                               \
    V r;                                                                    \
    for (size_t c = 0; c < sizeof(V) / sizeof(R); ++c) {                    \
      R a;                                                                  \
      std::memcpy(&a, (const char*)&x + c * sizeof(R), sizeof(R));          \
      a = FN(a);                                                            \
      std::memcpy((char*)&r + c * sizeof(R), &a, sizeof(R));                \
    }                                                                       \
    return r;                                                               \
  }
#if (8 * AFSMC_W) % AFSMC_REG_BYTES == 0
AFSMC_BY_REGISTER(mvec_exp, v_f64, afsmc_rd, AFSMC_D_EXP)
AFSMC_BY_REGISTER(vlog, v_f64, afsmc_rd, AFSMC_D_LOG)
AFSMC_BY_REGISTER(vsin, v_f64, afsmc_rd, AFSMC_D_SIN)
AFSMC_BY_REGISTER(vcos, v_f64, afsmc_rd, AFSMC_D_COS)
#define AFSMC_VMATH_F64 AFSMC_MVEC_NAME
#define AFSMC_MVEC_F64 1
#endif
#if (4 * AFSMC_W) % AFSMC_REG_BYTES == 0
AFSMC_BY_REGISTER(mvec_exp, v_f32, afsmc_rf, AFSMC_F_EXP)
AFSMC_BY_REGISTER(vlog, v_f32, afsmc_rf, AFSMC_F_LOG)
AFSMC_BY_REGISTER(vsin, v_f32, afsmc_rf, AFSMC_F_SIN)
AFSMC_BY_REGISTER(vcos, v_f32, afsmc_rf, AFSMC_F_COS)
#define AFSMC_VMATH_F32 AFSMC_MVEC_NAME
#define AFSMC_MVEC_F32 1
#endif
#endif
#ifndef AFSMC_MVEC_F64
static inline v_f64 vexp(v_f64 x) { return l_exp(x); }
static inline v_f64 vlog(v_f64 x) { return l_log(x); }
static inline v_f64 vsin(v_f64 x) { return l_sin(x); }
static inline v_f64 vcos(v_f64 x) { return l_cos(x); }
#define AFSMC_VMATH_F64 "the C library, lane by lane"
#endif
#ifndef AFSMC_MVEC_F32
static inline v_f32 vexp(v_f32 x) { return l_exp(x); }
static inline v_f32 vlog(v_f32 x) { return l_log(x); }
static inline v_f32 vsin(v_f32 x) { return l_sin(x); }
static inline v_f32 vcos(v_f32 x) { return l_cos(x); }
#define AFSMC_VMATH_F32 "the C library, lane by lane"
#endif

// libmvec's exp leaves its fast path for arguments whose result underflows, overflows or is NaN (Gaussian
// memberships far from their centre: exp(-1e8)), and that path is slower than the C library lane by lane. The
// vector call gets only arguments in its fast range; below `zero`, the log of the smallest normal number, the result
// is +0 (a subnormal result is flushed, as XLA's CPU runtime flushes subnormals); the rare other lanes (the sliver
// between `zero` and the fast range, an overflow, NaN) are the C library's.
template <class V>
static inline V guarded_exp(V x, V (*vec)(V), lane_t<V> zero, lane_t<V> lo, lane_t<V> hi) {
  auto z = x < zero;
  auto bad = ((x < lo) & ~z) | (x > hi) | (x != x);
  V r = vec((z | bad) ? bc<V>(0) : x);
  r = z ? bc<V>(0) : r;
  // any lane bad: the mask's words OR-ed (a vector test), not a loop over its lanes; the vector math path has whole
  // registers of lanes (>= 32 bytes), so the mask is whole 64-bit words
  static_assert(sizeof(bad) >= 8 && sizeof(bad) % 8 == 0, "a lane mask of whole 64-bit words");
  uint64_t words[sizeof(bad) / 8], any = 0;
  std::memcpy(words, &bad, sizeof(bad));
  for (size_t j = 0; j < sizeof(bad) / 8; ++j) any |= words[j];
  if (any)
    for (int l = 0; l < AFSMC_W; ++l)
      if (bad[l]) r[l] = std::exp(x[l]);
  return r;
}
#ifdef AFSMC_MVEC_F64
static inline v_f64 vexp(v_f64 x) { return guarded_exp<v_f64>(x, mvec_exp, -708.3964185322641, -708.0, 709.0); }
#endif
#ifdef AFSMC_MVEC_F32
static inline v_f32 vexp(v_f32 x) { return guarded_exp<v_f32>(x, mvec_exp, -87.33654475f, -87.0f, 88.0f); }
#endif

// erf_inv over lane vectors: Giles' single-precision approximation ("Approximating the erfinv function", GPU Computing
// Gems 2011: a polynomial in w = -log(1 - x^2), vector log), the float32 result; in float64 one Newton step on erf
// after it (the C library's erf lane by lane), which squares its ~1e-7 relative error. +-1 -> +-inf, |x| > 1 and NaN
// -> NaN, as lax.erf_inv.
template <class V>
static inline V verfinv(V x) {
  using T = lane_t<V>;
  const V one = bc<V>(1);
  const V w = -vlog((one - x) * (one + x));
  const V a = w - bc<V>(2.5), b = vsqrt(w) - bc<V>(3);
  V p = bc<V>(2.81022636e-08), q = bc<V>(-0.000200214257);
  p = bc<V>(3.43273939e-07) + p * a, q = bc<V>(0.000100950558) + q * b;
  p = bc<V>(-3.5233877e-06) + p * a, q = bc<V>(0.00134934322) + q * b;
  p = bc<V>(-4.39150654e-06) + p * a, q = bc<V>(-0.00367342844) + q * b;
  p = bc<V>(0.00021858087) + p * a, q = bc<V>(0.00573950773) + q * b;
  p = bc<V>(-0.00125372503) + p * a, q = bc<V>(-0.0076224613) + q * b;
  p = bc<V>(-0.00417768164) + p * a, q = bc<V>(0.00943887047) + q * b;
  p = bc<V>(0.246640727) + p * a, q = bc<V>(1.00167406) + q * b;
  p = bc<V>(1.50140941) + p * a, q = bc<V>(2.83297682) + q * b;
  V r = (w < bc<V>(5) ? p : q) * x;
  if (sizeof(T) == 8) {
    V e;
    for (int l = 0; l < AFSMC_W; ++l) e[l] = std::erf(r[l]);
    r = r - (e - x) * bc<V>((T)0.88622692545275801364) * vexp(r * r);  // sqrt(pi) / 2
  }
  const V inf = bc<V>(std::numeric_limits<T>::infinity());
  r = (x == one) ? inf : r;
  r = (x == -one) ? -inf : r;
  r = ((x > one) | (x < -one) | (x != x)) ? bc<V>(std::numeric_limits<T>::quiet_NaN()) : r;
  return r;
}
