// One classical RK4 step of the paper's closed loop for a batch, fused into one XLA FFI call (jax.ffi).
//
// Inputs (batch on the last axis, N samples, any leading axes L... that vmap adds, all of the run's dtype):
//   P (L..., N_P, N) the per-sample constants (afsmc_jax/native/layout.py; built in JAX by fused.py),
//   G (L..., N_G) the run's constants, t (L...) the step's start time,
//   z, zdot (L..., 6, N), theta_k (L..., 6, 5, N), status (L..., N) int32 and t_fail (L..., N).
// Outputs: z, zdot, theta_k after the step, status and t_fail after it, and u, s (L..., 6, N) of the first stage
// (the step start), which the loop's metrics read. The check after the step is simulate._check_and_freeze's: a
// sample still OK whose new state is not finite, or has |q| > max_deflection or |zdot| > max_rate, gets status
// BOUND (finite) or NONFINITE and t_fail = t + dt; a sample that is not OK keeps its state. The metrics stay in the
// XLA loop (simulate.py).
//
// A tile of W samples (W lanes of the vector unit) goes through the four stages in registers and L1: one pass over
// memory per step instead of one per XLA kernel. The stages are integrators.rk4's: k1 at t, k2 and k3 at t + dt/2
// from x + dt/2 k, k4 at t + dt from x + dt k3, x + dt/6 (k1 + 2 k2 + 2 k3 + k4).

#include <cstring>

#include "closed_loop.h"
#include "adjoint.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

template <class T, class V>
static inline V load(const T *src, int nb) {
  V v;
  if (nb == (int)(sizeof(V) / sizeof(T))) {
    std::memcpy(&v, src, sizeof(V));
  } else {
    for (int l = 0; l < (int)(sizeof(V) / sizeof(T)); ++l) v[l] = src[l < nb ? l : 0];
  }
  return v;
}

template <class T, class V>
static inline void store(T *dst, V v, int nb) {
  if (nb == (int)(sizeof(V) / sizeof(T))) {
    std::memcpy(dst, &v, sizeof(V));
  } else {
    for (int l = 0; l < nb; ++l) dst[l] = v[l];
  }
}

template <class T, class V>
static void step(const T *P, const T *G, const T *tp, const T *z, const T *zd, const T *th, const int32_t *st,
                 const T *tf, T *z1, T *zd1, T *th1, int32_t *st1, T *tf1, T *u, T *s, int64_t L, int64_t N) {
  constexpr int W = sizeof(V) / sizeof(T);
  typedef decltype(V{} < V{}) Mk;
  for (int64_t o = 0; o < L; ++o) {
    const T *g = G + o * N_G;
    const T t = tp[o], hdt = g[G_HDT], dt = g[G_DT], sixth = g[G_SIXTH], rate = g[G_RATE];
    const T qmax = g[G_QMAX], rmax = g[G_RMAX];
    const T t_half = t + hdt, t_end = t + dt;
    const T *Po = P + o * N_P * N;
    const int64_t o6 = o * 6 * N, o30 = o * 30 * N, o1 = o * N;
    V p[N_P], x[N_STATE], xs[N_STATE], acc[N_STATE], k[N_STATE], xn[N_STATE], aux[N_AUX], u1[6], s1[6];
    for (int64_t b0 = 0; b0 < N; b0 += W) {
      const int nb = (int)(N - b0 < W ? N - b0 : W);
      for (int j = 0; j < N_P; ++j) p[j] = load<T, V>(Po + j * N + b0, nb);
      for (int j = 0; j < 6; ++j) {
        x[j] = load<T, V>(z + o6 + j * N + b0, nb);
        x[6 + j] = load<T, V>(zd + o6 + j * N + b0, nb);
      }
      for (int j = 0; j < 30; ++j) x[12 + j] = load<T, V>(th + o30 + j * N + b0, nb);
      rhs<T, V>(rate * t, x, p, g, acc, aux, false);
      for (int j = 0; j < 6; ++j) u1[j] = aux[A_U + j], s1[j] = aux[A_S + j];
      for (int j = 0; j < N_STATE; ++j) xs[j] = acc[j] * hdt + x[j];
      rhs<T, V>(rate * t_half, xs, p, g, k, aux, false);
      for (int j = 0; j < N_STATE; ++j) {
        xs[j] = k[j] * hdt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(rate * t_half, xs, p, g, k, aux, false);
      for (int j = 0; j < N_STATE; ++j) {
        xs[j] = k[j] * dt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(rate * t_end, xs, p, g, k, aux, false);
      Mk finite = bc<V>(T(0)) == 0, bound = finite;
      for (int j = 0; j < N_STATE; ++j) {
        xn[j] = (acc[j] + k[j]) * sixth + x[j];
        finite = finite & ((xn[j] - xn[j]) == 0);  // false for inf and NaN
      }
      for (int j = 2; j < 6; ++j) bound = bound & (vabs(xn[j]) <= qmax);
      for (int j = 6; j < 12; ++j) bound = bound & (vabs(xn[j]) <= rmax);
      // status and t_fail lane by lane (int32 status, T t_fail), then the freeze as a vector select
      Mk keep = finite & ~finite;  // the lanes still OK after the step take the new state
      for (int l = 0; l < nb; ++l) {
        const int32_t s0 = st[o1 + b0 + l];
        int32_t s1n = s0;
        T f1 = tf[o1 + b0 + l];
        if (s0 == 0 && !(finite[l] && bound[l])) {
          s1n = finite[l] ? STATUS_BOUND : STATUS_NONFINITE;
          f1 = t + dt;
        }
        st1[o1 + b0 + l] = s1n;
        tf1[o1 + b0 + l] = f1;
        keep[l] = s1n == 0 ? -1 : 0;
      }
      for (int j = 0; j < N_STATE; ++j) x[j] = keep ? xn[j] : x[j];
      for (int j = 0; j < 6; ++j) {
        store<T, V>(z1 + o6 + j * N + b0, x[j], nb);
        store<T, V>(zd1 + o6 + j * N + b0, x[6 + j], nb);
        store<T, V>(u + o6 + j * N + b0, u1[j], nb);
        store<T, V>(s + o6 + j * N + b0, s1[j], nb);
      }
      for (int j = 0; j < 30; ++j) store<T, V>(th1 + o30 + j * N + b0, x[12 + j], nb);
    }
  }
}

// The adjoint of step: the cotangents of (z, zdot, theta_k, t_fail) after the step and of (u, s) at its start give
// those of (z, zdot, theta_k, t_fail) before it and of P (bP, per sample). The step is recomputed (its stage inputs),
// then the stages are run backwards, each a rhs_vjp (adjoint.h); a lane that does not take the new state (frozen
// before, or failing now) gets the cotangent of the state after the step on its state before it, and nothing from
// the stages but the first one's (u, s).
template <class T, class V>
static void adjoint(const T *P, const T *G, const T *tp, const T *z, const T *zd, const T *th, const int32_t *st,
                    const T *tf, const T *cz, const T *czd, const T *cth, const T *ctf, const T *cu, const T *cs,
                    T *bP, T *bz, T *bzd, T *bth, T *btf, int64_t L, int64_t N) {
  constexpr int W = sizeof(V) / sizeof(T);
  typedef decltype(V{} < V{}) Mk;
  for (int64_t o = 0; o < L; ++o) {
    const T *g = G + o * N_G;
    const T t = tp[o], hdt = g[G_HDT], dt = g[G_DT], sixth = g[G_SIXTH], rate = g[G_RATE];
    const T qmax = g[G_QMAX], rmax = g[G_RMAX];
    const T t_half = t + hdt, t_end = t + dt;
    const T *Po = P + o * N_P * N;
    T *bPo = bP + o * N_P * N;
    const int64_t o6 = o * 6 * N, o30 = o * 30 * N, o1 = o * N;
    V p[N_P], bp[N_P], x[N_STATE], x2[N_STATE], x3[N_STATE], x4[N_STATE], acc[N_STATE], k[N_STATE];
    V xn[N_STATE], aux[N_AUX], c[N_STATE], ck[N_STATE], bx[N_STATE], bs[N_STATE], bq[N_P], cu1[6], cs1[6];
    const V zero = bc<V>(T(0));
    for (int64_t b0 = 0; b0 < N; b0 += W) {
      const int nb = (int)(N - b0 < W ? N - b0 : W);
      for (int j = 0; j < N_P; ++j) p[j] = load<T, V>(Po + j * N + b0, nb), bp[j] = zero;
      for (int j = 0; j < 6; ++j) {
        x[j] = load<T, V>(z + o6 + j * N + b0, nb);
        x[6 + j] = load<T, V>(zd + o6 + j * N + b0, nb);
        c[j] = load<T, V>(cz + o6 + j * N + b0, nb);
        c[6 + j] = load<T, V>(czd + o6 + j * N + b0, nb);
        cu1[j] = load<T, V>(cu + o6 + j * N + b0, nb);
        cs1[j] = load<T, V>(cs + o6 + j * N + b0, nb);
      }
      for (int j = 0; j < 30; ++j) {
        x[12 + j] = load<T, V>(th + o30 + j * N + b0, nb);
        c[12 + j] = load<T, V>(cth + o30 + j * N + b0, nb);
      }
      // the step again, as step() does it, keeping the stage inputs
      rhs<T, V>(rate * t, x, p, g, acc, aux, false);
      for (int j = 0; j < N_STATE; ++j) x2[j] = acc[j] * hdt + x[j];
      rhs<T, V>(rate * t_half, x2, p, g, k, aux, false);
      for (int j = 0; j < N_STATE; ++j) {
        x3[j] = k[j] * hdt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(rate * t_half, x3, p, g, k, aux, false);
      for (int j = 0; j < N_STATE; ++j) {
        x4[j] = k[j] * dt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(rate * t_end, x4, p, g, k, aux, false);
      Mk finite = bc<V>(T(0)) == 0, bound = finite;
      for (int j = 0; j < N_STATE; ++j) {
        xn[j] = (acc[j] + k[j]) * sixth + x[j];
        finite = finite & ((xn[j] - xn[j]) == 0);
      }
      for (int j = 2; j < 6; ++j) bound = bound & (vabs(xn[j]) <= qmax);
      for (int j = 6; j < 12; ++j) bound = bound & (vabs(xn[j]) <= rmax);
      Mk keep = finite & ~finite;
      for (int l = 0; l < nb; ++l) {
        const int32_t s0 = st[o1 + b0 + l];
        const bool fails = s0 == 0 && !(finite[l] && bound[l]);
        const bool kept = s0 == 0 && !fails;
        keep[l] = kept ? -1 : 0;
        btf[o1 + b0 + l] = fails ? T(0) : ctf[o1 + b0 + l];
      }
      // x1 = keep ? xn : x, xn = x + dt/6 (k1 + 2 k2 + 2 k3 + k4)
      for (int j = 0; j < N_STATE; ++j) {
        const V cn = keep ? c[j] : zero;
        bx[j] = c[j];       // x itself: through xn (kept) or as the frozen state
        c[j] = cn * sixth;  // the cotangent of k4 (and of k1); 2 c of k2, k3
      }
      for (int j = 0; j < N_P; ++j) bq[j] = zero;
      // stage 4: k4 = f(x4), x4 = x + dt k3
      for (int j = 0; j < N_STATE; ++j) bs[j] = zero;
      rhs_vjp<T, V>(rate * t_end, x4, p, g, c, nullptr, nullptr, bs, bq);
      for (int j = 0; j < N_STATE; ++j) bx[j] += keep ? bs[j] : zero, ck[j] = (c[j] + c[j]) + bs[j] * dt;
      // stage 3: k3 = f(x3), x3 = x + dt/2 k2
      for (int j = 0; j < N_STATE; ++j) bs[j] = zero;
      rhs_vjp<T, V>(rate * t_half, x3, p, g, ck, nullptr, nullptr, bs, bq);
      for (int j = 0; j < N_STATE; ++j) bx[j] += keep ? bs[j] : zero, ck[j] = (c[j] + c[j]) + bs[j] * hdt;
      // stage 2: k2 = f(x2), x2 = x + dt/2 k1
      for (int j = 0; j < N_STATE; ++j) bs[j] = zero;
      rhs_vjp<T, V>(rate * t_half, x2, p, g, ck, nullptr, nullptr, bs, bq);
      for (int j = 0; j < N_STATE; ++j) bx[j] += keep ? bs[j] : zero, ck[j] = c[j] + bs[j] * hdt;
      // (a lane that does not take the new state keeps none of stages 2-4: a select, so that what they did with a
      // state that failed -- inf or NaN partials times a zero cotangent -- stays out)
      for (int j = 0; j < N_P; ++j) bp[j] += keep ? bq[j] : zero;
      // stage 1: k1 = f(x), with (u, s) read by the metrics
      for (int j = 0; j < N_STATE; ++j) bs[j] = zero, ck[j] = keep ? ck[j] : zero;
      rhs_vjp<T, V>(rate * t, x, p, g, ck, cu1, cs1, bs, bp);
      for (int j = 0; j < N_STATE; ++j) bx[j] += bs[j];
      for (int j = 0; j < 6; ++j) {
        store<T, V>(bz + o6 + j * N + b0, bx[j], nb);
        store<T, V>(bzd + o6 + j * N + b0, bx[6 + j], nb);
      }
      for (int j = 0; j < 30; ++j) store<T, V>(bth + o30 + j * N + b0, bx[12 + j], nb);
      for (int j = 0; j < N_P; ++j) store<T, V>(bPo + j * N + b0, bp[j], nb);
    }
  }
}

template <ffi::DataType DT, class T, class V>
static ffi::Error step_ffi(ffi::Buffer<DT> P, ffi::Buffer<DT> G, ffi::Buffer<DT> t, ffi::Buffer<DT> z,
                          ffi::Buffer<DT> zd, ffi::Buffer<DT> th, ffi::Buffer<ffi::S32> st, ffi::Buffer<DT> tf,
                          ffi::ResultBuffer<DT> z1, ffi::ResultBuffer<DT> zd1, ffi::ResultBuffer<DT> th1,
                          ffi::ResultBuffer<ffi::S32> st1, ffi::ResultBuffer<DT> tf1, ffi::ResultBuffer<DT> u,
                          ffi::ResultBuffer<DT> s) {
  auto dims = z.dimensions();
  if (dims.size() < 2 || dims[dims.size() - 2] != 6) return ffi::Error::InvalidArgument("z must be (..., 6, N)");
  const int64_t N = dims[dims.size() - 1];
  const int64_t L = N ? (int64_t)z.element_count() / (6 * N) : 0;
  if ((int64_t)P.element_count() != L * N_P * N || (int64_t)G.element_count() != L * N_G ||
      (int64_t)t.element_count() != L || (int64_t)zd.element_count() != L * 6 * N ||
      (int64_t)th.element_count() != L * 30 * N || (int64_t)st.element_count() != L * N ||
      (int64_t)tf.element_count() != L * N)
    return ffi::Error::InvalidArgument("fused_step: inconsistent input shapes");
  step<T, V>(P.typed_data(), G.typed_data(), t.typed_data(), z.typed_data(), zd.typed_data(), th.typed_data(),
             st.typed_data(), tf.typed_data(), z1->typed_data(), zd1->typed_data(), th1->typed_data(),
             st1->typed_data(), tf1->typed_data(), u->typed_data(), s->typed_data(), L, N);
  return ffi::Error::Success();
}

#define BIND(DT)                                                                                            \
  ffi::Ffi::Bind()                                                                                          \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<ffi::S32>>()                                                                         \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<ffi::S32>>()                                                                         \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(afsmc_fused_step_f64, (step_ffi<ffi::F64, double, vd>), BIND(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(afsmc_fused_step_f32, (step_ffi<ffi::F32, float, vf>), BIND(ffi::F32));

template <ffi::DataType DT, class T, class V>
static ffi::Error adjoint_ffi(ffi::Buffer<DT> P, ffi::Buffer<DT> G, ffi::Buffer<DT> t, ffi::Buffer<DT> z,
                             ffi::Buffer<DT> zd, ffi::Buffer<DT> th, ffi::Buffer<ffi::S32> st, ffi::Buffer<DT> tf,
                             ffi::Buffer<DT> cz, ffi::Buffer<DT> czd, ffi::Buffer<DT> cth, ffi::Buffer<DT> ctf,
                             ffi::Buffer<DT> cu, ffi::Buffer<DT> cs, ffi::ResultBuffer<DT> bP,
                             ffi::ResultBuffer<DT> bz, ffi::ResultBuffer<DT> bzd, ffi::ResultBuffer<DT> bth,
                             ffi::ResultBuffer<DT> btf) {
  auto dims = z.dimensions();
  if (dims.size() < 2 || dims[dims.size() - 2] != 6) return ffi::Error::InvalidArgument("z must be (..., 6, N)");
  const int64_t N = dims[dims.size() - 1];
  const int64_t L = N ? (int64_t)z.element_count() / (6 * N) : 0;
  const int64_t n6 = L * 6 * N, n30 = L * 30 * N;
  if ((int64_t)P.element_count() != L * N_P * N || (int64_t)G.element_count() != L * N_G ||
      (int64_t)t.element_count() != L || (int64_t)zd.element_count() != n6 || (int64_t)th.element_count() != n30 ||
      (int64_t)st.element_count() != L * N || (int64_t)tf.element_count() != L * N ||
      (int64_t)cz.element_count() != n6 || (int64_t)czd.element_count() != n6 ||
      (int64_t)cth.element_count() != n30 || (int64_t)ctf.element_count() != L * N ||
      (int64_t)cu.element_count() != n6 || (int64_t)cs.element_count() != n6)
    return ffi::Error::InvalidArgument("fused_adjoint: inconsistent input shapes");
  adjoint<T, V>(P.typed_data(), G.typed_data(), t.typed_data(), z.typed_data(), zd.typed_data(), th.typed_data(),
                st.typed_data(), tf.typed_data(), cz.typed_data(), czd.typed_data(), cth.typed_data(),
                ctf.typed_data(), cu.typed_data(), cs.typed_data(), bP->typed_data(), bz->typed_data(),
                bzd->typed_data(), bth->typed_data(), btf->typed_data(), L, N);
  return ffi::Error::Success();
}

#define BIND_ADJOINT(DT)                                                                                    \
  ffi::Ffi::Bind()                                                                                          \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<ffi::S32>>()                                                                         \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Arg<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()                                                                               \
      .Ret<ffi::Buffer<DT>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(afsmc_fused_adjoint_f64, (adjoint_ffi<ffi::F64, double, vd>), BIND_ADJOINT(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(afsmc_fused_adjoint_f32, (adjoint_ffi<ffi::F32, float, vf>), BIND_ADJOINT(ffi::F32));

extern "C" int afsmc_fused_lanes_f64() { return sizeof(vd) / sizeof(double); }
extern "C" int afsmc_fused_lanes_f32() { return sizeof(vf) / sizeof(float); }
extern "C" const char *afsmc_fused_math() { return VECTOR_MATH; }
