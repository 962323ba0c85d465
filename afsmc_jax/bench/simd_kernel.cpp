// The bench's SIMD peer: the closed loop of closed_loop.h stepped to the end, a tile of W samples at a time.
//
// A tile keeps its state and every intermediate in registers and L1 for all steps; the tiles are spread over
// OpenMP threads. A sample that fails is frozen at its last good state with its status and t_fail, like the other
// loops; its lane goes on computing finite numbers (selected away) until every lane of its tile has failed.
// Compiled by simd_peer.py (afsmc_jax/native/build.py, with -fopenmp).

#include "closed_loop.h"

template <class T, class V>
static void run(const T *P, const T *G, const T *TT, T *X, T *M, int32_t *status, T *t_fail, int64_t B,
                int64_t n_steps, int uniform, int n_threads) {
  constexpr int W = sizeof(V) / sizeof(T);
  typedef decltype(V{} < V{}) Mk;
  const T hdt = G[G_HDT], dt = G[G_DT], sixth = G[G_SIXTH];
  const T qmax = G[G_QMAX], rmax = G[G_RMAX], transient = G[G_TRANS];
  const int64_t n_tiles = (B + W - 1) / W;
#pragma omp parallel for schedule(dynamic, 1) num_threads(n_threads)
  for (int64_t tile = 0; tile < n_tiles; ++tile) {
    const int64_t b0 = tile * W;
    const int nb = (int)(B - b0 < W ? B - b0 : W);  // lanes past the batch copy its sample b0 and are not stored
    V p[N_P], x[N_STATE], xs[N_STATE], acc[N_STATE], k[N_STATE], xn[N_STATE], aux[N_AUX], mt[N_M];
    for (int l = 0; l < W; ++l) {
      const int64_t b = b0 + (l < nb ? l : 0);
      for (int j = 0; j < N_P; ++j) p[j][l] = P[b * N_P + j];
      for (int j = 0; j < N_STATE; ++j) x[j][l] = X[b * N_STATE + j];
      for (int j = 0; j < N_M; ++j) mt[j][l] = M[b * N_M + j];
    }
    Mk alive = bc<V>(T(0)) == 0;
    V tfail = bc<V>(t_fail[b0]);
    Mk st_bound = bc<V>(T(0)) != 0, st_nonfinite = st_bound;
    for (int64_t i = 0; i < n_steps; ++i) {
      const T *tt = TT + i * 8;
      rhs<T, V>(tt[T_ZD1], x, p, G, acc, aux, uniform);
      if (tt[T_T] >= transient) metrics<T, V, Mk>(mt, x, aux, p, G, tt, alive);
      for (int j = 0; j < N_STATE; ++j) xs[j] = acc[j] * hdt + x[j];
      rhs<T, V>(tt[T_ZD1H], xs, p, G, k, aux, uniform);
      for (int j = 0; j < N_STATE; ++j) {
        xs[j] = k[j] * hdt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(tt[T_ZD1H], xs, p, G, k, aux, uniform);
      for (int j = 0; j < N_STATE; ++j) {
        xs[j] = k[j] * dt + x[j];
        acc[j] += k[j] + k[j];
      }
      rhs<T, V>(tt[T_ZD1E], xs, p, G, k, aux, uniform);
      Mk finite = alive | ~alive;
      for (int j = 0; j < N_STATE; ++j) {
        xn[j] = (acc[j] + k[j]) * sixth + x[j];
        finite = finite & ((xn[j] - xn[j]) == 0);  // false for inf and NaN
      }
      Mk bound = finite | ~finite;
      for (int j = 2; j < 6; ++j) bound = bound & (vabs(xn[j]) <= qmax);
      for (int j = 6; j < 12; ++j) bound = bound & (vabs(xn[j]) <= rmax);
      const Mk ok = finite & bound;
      const Mk dies = alive & ~ok;  // freeze: x keeps the last state that held
      st_bound = st_bound | (dies & finite);
      st_nonfinite = st_nonfinite | (dies & ~finite);
      tfail = dies ? bc<V>(tt[T_END]) : tfail;
      alive = alive & ok;
      for (int j = 0; j < N_STATE; ++j) x[j] = alive ? xn[j] : x[j];
      bool any = false;
      for (int l = 0; l < W; ++l) any = any || alive[l];
      if (!any) break;
    }
    for (int l = 0; l < nb; ++l) {
      const int64_t b = b0 + l;
      for (int j = 0; j < N_STATE; ++j) X[b * N_STATE + j] = x[j][l];
      for (int j = 0; j < N_M; ++j) M[b * N_M + j] = mt[j][l];
      status[b] = st_nonfinite[l] ? STATUS_NONFINITE : (st_bound[l] ? STATUS_BOUND : 0);
      t_fail[b] = tfail[l];
    }
  }
}

extern "C" {
int simd_lanes_f64() { return sizeof(vd) / sizeof(double); }
int simd_lanes_f32() { return sizeof(vf) / sizeof(float); }
const char *simd_math() { return VECTOR_MATH; }
void simd_run_f64(const double *P, const double *G, const double *TT, double *X, double *M, int32_t *status,
                  double *t_fail, int64_t B, int64_t n_steps, int uniform, int n_threads) {
  run<double, vd>(P, G, TT, X, M, status, t_fail, B, n_steps, uniform, n_threads);
}
void simd_run_f32(const float *P, const float *G, const float *TT, float *X, float *M, int32_t *status,
                  float *t_fail, int64_t B, int64_t n_steps, int uniform, int n_threads) {
  run<float, vf>(P, G, TT, X, M, status, t_fail, B, n_steps, uniform, n_threads);
}
}
