#include "pip/polynomial.hpp"

#include <Eigen/Dense>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "pip/memory.hpp"
#include "pip/simd.hpp"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace pip {
namespace {

void check_derivative(int derivative) {
  if (derivative < 0 || derivative > 2) fail("`derivative` must be 0, 1 or 2, got ", derivative);
}

// d^k/dt^k of (t)^j.
inline double power_derivative(double t, int j, int k) {
  if (k > j) return 0.0;
  double factor = 1.0;
  for (int i = 0; i < k; ++i) factor *= static_cast<double>(j - i);
  double p = 1.0;
  for (int i = 0; i < j - k; ++i) p *= t;
  return factor * p;
}

void check_bvp_inputs(const RefMatD& start, const RefMatD& end, const RefVecD& duration, Index end_cols) {
  if (start.cols() != 3) fail("`start` has ", start.cols(), " columns; expected 3 (p, v, a)");
  if (end.cols() != end_cols)
    fail("`end` has ", end.cols(), " columns; expected ", end_cols, end_cols == 3 ? " (p, v, a)" : " (v, a)");
  require_size("end", end.rows(), start.rows(), "rows");
  require_size("duration", duration.size(), start.rows());
  require_finite("start", start);
  require_finite("end", end);
  require_finite("duration", duration);
  for (Index b = 0; b < duration.size(); ++b)
    if (!(duration[b] > 0.0)) fail("`duration` must be > 0, got ", duration[b], " at index ", b);
}

}  // namespace

MatD quintic_fit_matrix(const RefVecD& knot_times, const RefVecD& eval_times, int derivative) {
  check_derivative(derivative);
  const Index K = knot_times.size();
  if (K < 6) fail("`knot_times` has ", K, " entries; a quintic needs at least 6");
  require_finite("knot_times", knot_times);
  require_finite("eval_times", eval_times);
  for (Index k = 1; k < K; ++k)
    if (!(knot_times[k] > knot_times[k - 1]))
      fail("`knot_times` must be strictly increasing; entry ", k, " (", knot_times[k], ") follows ", knot_times[k - 1]);
  // Basis s^j, j = 1..5, s = (t - t0) / span: the first knot is pinned, scaling keeps the system well conditioned.
  const double t0 = knot_times[0];
  const double span = knot_times[K - 1] - t0;
  if (!std::isfinite(span)) fail("`knot_times` spans ", knot_times[K - 1], " - ", t0, ", which overflows a double");
  require_allocatable("quintic_fit_matrix output", eval_times.size(), K, sizeof(double));
  Eigen::MatrixXd A(K - 1, 5);
  for (Index k = 1; k < K; ++k) {
    const double s = (knot_times[k] - t0) / span;
    for (int j = 1; j <= 5; ++j) A(k - 1, j - 1) = power_derivative(s, j, 0);
  }
  // coefficients c = P (w - w0 * 1), P = pinv(A) (5 x (K-1)), through a rank-revealing QR.
  const Eigen::MatrixXd P = A.colPivHouseholderQr().solve(Eigen::MatrixXd::Identity(K - 1, K - 1));
  const Index T = eval_times.size();
  Eigen::MatrixXd E(T, 5);
  const double scale = std::pow(span, -derivative);
  for (Index t = 0; t < T; ++t) {
    const double s = (eval_times[t] - t0) / span;
    for (int j = 1; j <= 5; ++j) E(t, j - 1) = power_derivative(s, j, derivative) * scale;
  }
  const Eigen::MatrixXd EP = E * P;  // T x (K-1)
  MatD M(T, K);
  for (Index t = 0; t < T; ++t) {
    M(t, 0) = (derivative == 0 ? 1.0 : 0.0) - EP.row(t).sum();
    for (Index k = 1; k < K; ++k) M(t, k) = EP(t, k - 1);
  }
  return M;
}

namespace {

// out_b(j) = sum_k V(k, j) * w_b(k * D + j % D), j = t * D + d: the fit map expanded to interleaved outputs.
// D divides 8, so the weights of one knot repeat with period 8 across j: a loop of fixed width 8 over a tile of
// repeated weights vectorises cleanly (SSE2, AVX2 or AVX-512 by PIP_MULTIVERSION). KF, TDF > 0 fix K and T*D at
// compile time (the PiP plan: 6 knots, 25 steps x 2 axes), which lets the compiler keep the row in registers.
//
// Every kernel returns a NaN-propagating probe (sum of waypoint * 0): NaN exactly when a waypoint is NaN or
// infinite, checked by the caller, so finiteness costs no extra pass over the input.
template <int D, int KF, int TDF, typename Out>
PIP_ALWAYS_INLINE double fit_rows_tiled(const double* __restrict V, Index K_, Index TD_, const double* __restrict W,
                                        Out* __restrict O, Index B, double* __restrict acc_) {
  const Index K = KF > 0 ? KF : K_;
  const Index TD = TDF > 0 ? TDF : TD_;
  const Index full = TD - TD % 8;
  double fixed_acc[TDF > 0 ? TDF : 1];
  double* __restrict acc = TDF > 0 ? fixed_acc : acc_;
  double probe[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * K * D;
    for (Index j = 0; j < TD; ++j) acc[j] = 0.0;
    for (Index k = 0; k < K; ++k) {
      double tile[8];
      for (int q = 0; q < 8; ++q) tile[q] = w[k * D + q % D];
      for (int q = 0; q < 8; ++q) probe[q] += tile[q] * 0.0;
      const double* v = V + k * TD;
      for (Index j = 0; j < full; j += 8)
        for (int q = 0; q < 8; ++q) acc[j + q] += v[j + q] * tile[q];
      for (Index j = full; j < TD; ++j) acc[j] += v[j] * tile[j % 8];
    }
    Out* o = O + b * TD;
    for (Index j = 0; j < TD; ++j) o[j] = static_cast<Out>(acc[j]);
  }
  double total = 0.0;
  for (double p : probe) total += p;
  return total;
}

template <typename Out>
PIP_ALWAYS_INLINE double fit_rows_any(const double* V, Index K, Index TD, Index D, const double* W, Out* O, Index B,
                                      double* acc) {
  double probe = 0.0;
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * K * D;
    for (Index i = 0; i < K * D; ++i) probe += w[i] * 0.0;
    for (Index j = 0; j < TD; ++j) acc[j] = 0.0;
    for (Index k = 0; k < K; ++k)
      for (Index j = 0; j < TD; ++j) acc[j] += V[k * TD + j] * w[k * D + j % D];
    for (Index j = 0; j < TD; ++j) O[b * TD + j] = static_cast<Out>(acc[j]);
  }
  return probe;
}

// The PiP plan (6 knots, 25 steps x 2 axes) at times without the symmetry fit_rows_symmetric uses, hand-blocked: the
// six (x, y) waypoint pairs of a plan stay in registers, broadcast to every lane, and each vector of outputs is one
// chain v0 * w0 + v1 * w1 + ... + v5 * w5 over the rows of the map (padded to PADDED lanes, read from L1), stored at
// once: no accumulator array, no zero-fill. Every version (AVX-512, AVX2, SSE2, the portable loop) runs the same
// operations in the same order, so the result does not depend on the CPU. The probe is the sum of waypoint * 0 (see
// fit_rows_tiled).
constexpr int kPipK = 6, kPipTD = 50;

#if PIP_HAVE_X86_DISPATCH
template <typename Out>
__attribute__((target("avx512f"))) double fit_rows_pip_avx512(const double* __restrict V, const double* __restrict W,
                                                              Out* __restrict O, Index B) {
  double v_padded[kPipK * 56] = {};  // rows padded to 7 x 8 lanes
  for (int k = 0; k < kPipK; ++k)
    for (int j = 0; j < kPipTD; ++j) v_padded[k * 56 + j] = V[k * kPipTD + j];
  __m512d probe = _mm512_setzero_pd();
  const __m512d zero = _mm512_setzero_pd();
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    probe = _mm512_add_pd(probe, _mm512_mul_pd(_mm512_loadu_pd(w), zero));
    probe = _mm512_add_pd(probe, _mm512_mul_pd(_mm512_maskz_loadu_pd(0x0f, w + 8), zero));
    __m512d tile[kPipK];
    for (int k = 0; k < kPipK; ++k) {
      const __m128d pair = _mm_loadu_pd(w + 2 * k);
      tile[k] = _mm512_broadcast_f64x4(_mm256_broadcast_pd(&pair));
    }
    Out* o = O + b * kPipTD;
    for (int q = 0; q < 7; ++q) {
      __m512d acc = _mm512_mul_pd(_mm512_loadu_pd(v_padded + 8 * q), tile[0]);
      for (int k = 1; k < kPipK; ++k)
        acc = _mm512_add_pd(acc, _mm512_mul_pd(_mm512_loadu_pd(v_padded + k * 56 + 8 * q), tile[k]));
      if constexpr (sizeof(Out) == sizeof(double)) {
        _mm512_mask_storeu_pd(reinterpret_cast<double*>(o) + 8 * q, q < 6 ? 0xff : 0x03, acc);
      } else if (q < 6) {
        _mm256_storeu_ps(reinterpret_cast<float*>(o) + 8 * q, _mm512_cvtpd_ps(acc));
      } else {
        alignas(32) float tail[8];
        _mm256_store_ps(tail, _mm512_cvtpd_ps(acc));
        o[48] = tail[0];
        o[49] = tail[1];
      }
    }
  }
  alignas(64) double p[8];
  _mm512_store_pd(p, probe);
  double total = 0.0;
  for (double x : p) total += x;
  return total;
}

template <typename Out>
__attribute__((target("avx2"))) double fit_rows_pip_avx2(const double* __restrict V, const double* __restrict W,
                                                         Out* __restrict O, Index B) {
  alignas(32) double v_padded[kPipK * 52] = {};  // rows padded to 13 x 4 lanes
  for (int k = 0; k < kPipK; ++k)
    for (int j = 0; j < kPipTD; ++j) v_padded[k * 52 + j] = V[k * kPipTD + j];
  __m256d probe = _mm256_setzero_pd();
  const __m256d zero = _mm256_setzero_pd();
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    for (int q = 0; q < 3; ++q) probe = _mm256_add_pd(probe, _mm256_mul_pd(_mm256_loadu_pd(w + 4 * q), zero));
    __m256d tile[kPipK];
    for (int k = 0; k < kPipK; ++k) tile[k] = _mm256_broadcast_pd(reinterpret_cast<const __m128d*>(w + 2 * k));
    Out* o = O + b * kPipTD;
    for (int q = 0; q < 12; ++q) {
      __m256d acc = _mm256_mul_pd(_mm256_load_pd(v_padded + 4 * q), tile[0]);
      for (int k = 1; k < kPipK; ++k)
        acc = _mm256_add_pd(acc, _mm256_mul_pd(_mm256_load_pd(v_padded + k * 52 + 4 * q), tile[k]));
      if constexpr (sizeof(Out) == sizeof(double))
        _mm256_storeu_pd(reinterpret_cast<double*>(o) + 4 * q, acc);
      else
        _mm_storeu_ps(reinterpret_cast<float*>(o) + 4 * q, _mm256_cvtpd_ps(acc));
    }
    __m128d acc = _mm_mul_pd(_mm_load_pd(v_padded + 48), _mm256_castpd256_pd128(tile[0]));
    for (int k = 1; k < kPipK; ++k)
      acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load_pd(v_padded + k * 52 + 48), _mm256_castpd256_pd128(tile[k])));
    if constexpr (sizeof(Out) == sizeof(double)) {
      _mm_storeu_pd(reinterpret_cast<double*>(o) + 48, acc);
    } else {
      alignas(16) double pair[2];
      _mm_store_pd(pair, acc);
      o[48] = static_cast<float>(pair[0]);
      o[49] = static_cast<float>(pair[1]);
    }
  }
  alignas(32) double p[4];
  _mm256_store_pd(p, probe);
  return (p[0] + p[1]) + (p[2] + p[3]);
}
#endif

#if defined(__SSE2__)
// Baseline x86-64 (SSE2): one (x, y) pair per register, 25 chains per plan.
template <typename Out>
PIP_ALWAYS_INLINE double fit_rows_pip_sse2(const double* __restrict V, const double* __restrict W, Out* __restrict O,
                                           Index B) {
  alignas(16) double v_padded[kPipK * kPipTD];
  for (int j = 0; j < kPipK * kPipTD; ++j) v_padded[j] = V[j];
  __m128d probe = _mm_setzero_pd();
  const __m128d zero = _mm_setzero_pd();
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    __m128d tile[kPipK];
    for (int k = 0; k < kPipK; ++k) {
      tile[k] = _mm_loadu_pd(w + 2 * k);
      probe = _mm_add_pd(probe, _mm_mul_pd(tile[k], zero));
    }
    Out* o = O + b * kPipTD;
    for (int q = 0; q < kPipTD / 2; ++q) {
      __m128d acc = _mm_mul_pd(_mm_load_pd(v_padded + 2 * q), tile[0]);
      for (int k = 1; k < kPipK; ++k)
        acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load_pd(v_padded + k * kPipTD + 2 * q), tile[k]));
      if constexpr (sizeof(Out) == sizeof(double)) {
        _mm_storeu_pd(reinterpret_cast<double*>(o) + 2 * q, acc);
      } else {
        const __m128 f = _mm_cvtpd_ps(acc);
        _mm_store_sd(reinterpret_cast<double*>(o + 2 * q), _mm_castps_pd(f));
      }
    }
  }
  alignas(16) double p[2];
  _mm_store_pd(p, probe);
  return p[0] + p[1];
}
#endif

// The same chains in portable C++ (other architectures).
template <typename Out>
PIP_ALWAYS_INLINE double fit_rows_pip_portable(const double* __restrict V, const double* __restrict W,
                                               Out* __restrict O, Index B) {
  double probe[2] = {0.0, 0.0};
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    for (int k = 0; k < kPipK; ++k)
      for (int d = 0; d < 2; ++d) probe[d] += w[2 * k + d] * 0.0;
    Out* o = O + b * kPipTD;
    for (int j = 0; j < kPipTD; ++j) {
      double acc = V[j] * w[j % 2];
      for (int k = 1; k < kPipK; ++k) acc += V[k * kPipTD + j] * w[2 * k + j % 2];
      o[j] = static_cast<Out>(acc);
    }
  }
  return probe[0] + probe[1];
}

// The PiP plan at times symmetric about the middle one (t_12 -/+ u_k, k = 1..12, as 0.2 ... 5.0 s), from the Taylor
// coefficients e_0..e_5 of the fitted polynomial (or its derivative) about t_12, each a 6-term map of the waypoints:
// with A_k = e_0 + e_2 u_k^2 + e_4 u_k^4 and B_k = e_1 u_k + e_3 u_k^3 + e_5 u_k^5, the values are A_k + B_k at
// t_12 + u_k and A_k - B_k at t_12 - u_k: 5 products and 6 sums per pair of steps instead of 12 and 10, and the
// map (66 operations per plan) small enough for L1. One (x, y) pair per 128-bit register; `C2` (36 entries, m-major)
// and `U2` (12 x (u, u^2, u^3, u^4, u^5)) hold every constant twice, one per axis. The same operations in every
// version (SSE2, the same code VEX-encoded for AVX2 CPUs, portable C++), so the result does not depend on the CPU.
// The probe is the sum of waypoint * 0 (see fit_rows_tiled).
constexpr int kPipT = kPipTD / 2, kPipMid = kPipT / 2;  // the steps of one axis; the middle one

struct SymmetricMap {
  alignas(16) double C2[2 * kPipK * kPipK];  // e_m = sum_k C(m, k) w_k at [2 (6 m + k)], twice
  alignas(16) double U2[2 * 5 * kPipMid];    // u_k^j, j = 1..5, at [2 (5 (k - 1) + j - 1)], twice
};

#if defined(__SSE2__)
template <typename Out>
PIP_ALWAYS_INLINE void store_pair(Out* o, int t, __m128d v) {
  if constexpr (sizeof(Out) == sizeof(double))
    _mm_storeu_pd(reinterpret_cast<double*>(o) + 2 * t, v);
  else
    _mm_store_sd(reinterpret_cast<double*>(o + 2 * t), _mm_castps_pd(_mm_cvtpd_ps(v)));
}

template <typename Out>
PIP_ALWAYS_INLINE double fit_rows_symmetric_sse2(const SymmetricMap& map, const double* __restrict W, Out* __restrict O,
                                                 Index B) {
  const double* __restrict C2 = map.C2;
  const double* __restrict U2 = map.U2;
  __m128d probe = _mm_setzero_pd();
  const __m128d zero = _mm_setzero_pd();
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    __m128d wk[kPipK];
    for (int k = 0; k < kPipK; ++k) {
      wk[k] = _mm_loadu_pd(w + 2 * k);
      probe = _mm_add_pd(probe, _mm_mul_pd(wk[k], zero));
    }
    __m128d e[kPipK];
    for (int m = 0; m < kPipK; ++m) {
      __m128d acc = _mm_mul_pd(_mm_load_pd(C2 + 2 * (m * kPipK)), wk[0]);
      for (int k = 1; k < kPipK; ++k) acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load_pd(C2 + 2 * (m * kPipK + k)), wk[k]));
      e[m] = acc;
    }
    Out* o = O + b * kPipTD;
    store_pair(o, kPipMid, e[0]);
    for (int k = 1; k <= kPipMid; ++k) {
      const double* u = U2 + 10 * (k - 1);
      const __m128d even =
          _mm_add_pd(_mm_add_pd(e[0], _mm_mul_pd(e[2], _mm_load_pd(u + 2))), _mm_mul_pd(e[4], _mm_load_pd(u + 6)));
      const __m128d odd = _mm_add_pd(_mm_add_pd(_mm_mul_pd(e[1], _mm_load_pd(u)), _mm_mul_pd(e[3], _mm_load_pd(u + 4))),
                                     _mm_mul_pd(e[5], _mm_load_pd(u + 8)));
      store_pair(o, kPipMid + k, _mm_add_pd(even, odd));
      store_pair(o, kPipMid - k, _mm_sub_pd(even, odd));
    }
  }
  alignas(16) double p[2];
  _mm_store_pd(p, probe);
  return p[0] + p[1];
}
#endif

#if PIP_HAVE_X86_DISPATCH
// The SSE2 kernel compiled for AVX2 (three-operand VEX forms, fewer moves): 128-bit operations are the fastest on
// CPUs that split 256-bit ones into two (AMD Zen 1), and the results are those of the SSE2 kernel.
template <typename Out>
__attribute__((target("avx2"))) double fit_rows_symmetric_avx2_128(const SymmetricMap& map, const double* __restrict W,
                                                                   Out* __restrict O, Index B) {
  return fit_rows_symmetric_sse2(map, W, O, B);
}

// out_b0[t] and out_b1[t] from the two halves of v (the (x, y) pairs of two plans).
template <typename Out>
__attribute__((target("avx2"), always_inline)) inline void store_pairs(Out* o0, Out* o1, int t, __m256d v) {
  if constexpr (sizeof(Out) == sizeof(double)) {
    _mm_storeu_pd(reinterpret_cast<double*>(o0) + 2 * t, _mm256_castpd256_pd128(v));
    _mm_storeu_pd(reinterpret_cast<double*>(o1) + 2 * t, _mm256_extractf128_pd(v, 1));
  } else {
    const __m128 f = _mm256_cvtpd_ps(v);
    _mm_storel_pi(reinterpret_cast<__m64*>(o0 + 2 * t), f);
    _mm_storeh_pi(reinterpret_cast<__m64*>(o1 + 2 * t), f);
  }
}

// Two plans per 256-bit register (x0, y0, x1, y1), for CPUs with full-width 256-bit units (and those with
// AVX-512): per lane the SSE2 kernel's operations, so the same results; an odd last plan by the SSE2 kernel.
template <typename Out>
__attribute__((target("avx2"))) double fit_rows_symmetric_avx2_256(const SymmetricMap& map, const double* __restrict W,
                                                                   Out* __restrict O, Index B) {
  const double* __restrict C2 = map.C2;
  const double* __restrict U2 = map.U2;
  __m256d probe = _mm256_setzero_pd();
  const __m256d zero = _mm256_setzero_pd();
  Index b = 0;
  for (; b + 2 <= B; b += 2) {
    const double* w = W + b * 12;
    __m256d wk[kPipK];
    for (int k = 0; k < kPipK; ++k) {
      wk[k] = _mm256_loadu2_m128d(w + 12 + 2 * k, w + 2 * k);
      probe = _mm256_add_pd(probe, _mm256_mul_pd(wk[k], zero));
    }
    __m256d e[kPipK];
    for (int m = 0; m < kPipK; ++m) {
      __m256d acc = _mm256_mul_pd(_mm256_broadcast_sd(C2 + 2 * (m * kPipK)), wk[0]);
      for (int k = 1; k < kPipK; ++k)
        acc = _mm256_add_pd(acc, _mm256_mul_pd(_mm256_broadcast_sd(C2 + 2 * (m * kPipK + k)), wk[k]));
      e[m] = acc;
    }
    Out* o0 = O + b * kPipTD;
    Out* o1 = o0 + kPipTD;
    store_pairs(o0, o1, kPipMid, e[0]);
    for (int k = 1; k <= kPipMid; ++k) {
      const double* u = U2 + 10 * (k - 1);
      const __m256d even = _mm256_add_pd(_mm256_add_pd(e[0], _mm256_mul_pd(e[2], _mm256_broadcast_sd(u + 2))),
                                         _mm256_mul_pd(e[4], _mm256_broadcast_sd(u + 6)));
      const __m256d odd = _mm256_add_pd(
          _mm256_add_pd(_mm256_mul_pd(e[1], _mm256_broadcast_sd(u)), _mm256_mul_pd(e[3], _mm256_broadcast_sd(u + 4))),
          _mm256_mul_pd(e[5], _mm256_broadcast_sd(u + 8)));
      store_pairs(o0, o1, kPipMid + k, _mm256_add_pd(even, odd));
      store_pairs(o0, o1, kPipMid - k, _mm256_sub_pd(even, odd));
    }
  }
  alignas(32) double p[4];
  _mm256_store_pd(p, probe);
  const double tail = b < B ? fit_rows_symmetric_sse2(map, W + b * 12, O + b * kPipTD, B - b) : 0.0;
  return ((p[0] + p[1]) + (p[2] + p[3])) + tail;
}
#endif

// The same operations in portable C++ (other architectures).
template <typename Out>
PIP_ALWAYS_INLINE double fit_rows_symmetric_portable(const SymmetricMap& map, const double* __restrict W,
                                                     Out* __restrict O, Index B) {
  double probe[2] = {0.0, 0.0};
  for (Index b = 0; b < B; ++b) {
    const double* w = W + b * 12;
    Out* o = O + b * kPipTD;
    for (int d = 0; d < 2; ++d) {
      for (int k = 0; k < kPipK; ++k) probe[d] += w[2 * k + d] * 0.0;
      double e[kPipK];
      for (int m = 0; m < kPipK; ++m) {
        double acc = map.C2[2 * (m * kPipK)] * w[d];
        for (int k = 1; k < kPipK; ++k) acc += map.C2[2 * (m * kPipK + k)] * w[2 * k + d];
        e[m] = acc;
      }
      o[2 * kPipMid + d] = static_cast<Out>(e[0]);
      for (int k = 1; k <= kPipMid; ++k) {
        const double* u = map.U2 + 10 * (k - 1);
        const double even = (e[0] + e[2] * u[2]) + e[4] * u[6];
        const double odd = (e[1] * u[0] + e[3] * u[4]) + e[5] * u[8];
        o[2 * (kPipMid + k) + d] = static_cast<Out>(even + odd);
        o[2 * (kPipMid - k) + d] = static_cast<Out>(even - odd);
      }
    }
  }
  return probe[0] + probe[1];
}

template <typename Out>
double fit_rows_symmetric(const SymmetricMap& map, const double* W, Out* O, Index B) {
#if PIP_HAVE_X86_DISPATCH
  if (__builtin_cpu_supports("avx2")) {
    static const bool split_256 = __builtin_cpu_is("znver1");  // 256-bit operations as two 128-bit ones
    if (split_256) return fit_rows_symmetric_avx2_128(map, W, O, B);
    return fit_rows_symmetric_avx2_256(map, W, O, B);
  }
#endif
#if defined(__SSE2__)
  return fit_rows_symmetric_sse2(map, W, O, B);
#else
  return fit_rows_symmetric_portable(map, W, O, B);
#endif
}

template <typename Out>
double fit_rows_pip(const double* V, const double* W, Out* O, Index B) {
#if PIP_HAVE_X86_DISPATCH
  if (__builtin_cpu_supports("avx512f")) return fit_rows_pip_avx512(V, W, O, B);
  if (__builtin_cpu_supports("avx2")) return fit_rows_pip_avx2(V, W, O, B);
#endif
#if defined(__SSE2__)
  return fit_rows_pip_sse2(V, W, O, B);
#else
  return fit_rows_pip_portable(V, W, O, B);
#endif
}

template <typename Out>
PIP_MULTIVERSION double fit_rows(const double* V, Index K, Index TD, Index D, const double* W, Out* O, Index B,
                                 double* acc) {
  switch (D) {
    case 1:
      return fit_rows_tiled<1, 0, 0>(V, K, TD, W, O, B, acc);
    case 2:
      return fit_rows_tiled<2, 0, 0>(V, K, TD, W, O, B, acc);
    case 4:
      return fit_rows_tiled<4, 0, 0>(V, K, TD, W, O, B, acc);
    default:
      return fit_rows_any(V, K, TD, D, W, O, B, acc);
  }
}

// The symmetric form of the PiP plan's map (see fit_rows_symmetric) for these times, or false where the 25 times
// are not symmetric about the middle one to within 64 ulps of their offsets (then the expanded map serves). In the
// scaled time s = (t - t0) / span of quintic_fit_matrix: the pinned fit's power-basis coefficients a_j (a_0 = w_0,
// a_1..5 = P (w_1..5 - w_0), P as there), the derivative's q(s) = span^-d sum_j a_j j! / (j - d)! s^(j - d), and
// its Taylor coefficients about s_c, e_m = sum_j a_j span^-d j! / (j - d)! C(j - d, m) s_c^(j - d - m).
bool symmetric_map(const RefVecD& knot_times, const RefVecD& eval_times, int derivative, SymmetricMap& out) {
  if (knot_times.size() != kPipK || eval_times.size() != kPipT) return false;
  const double t0 = knot_times[0];
  const double span = knot_times[kPipK - 1] - t0;
  const double sc = (eval_times[kPipMid] - t0) / span;
  double u[kPipMid + 1] = {};
  for (int k = 1; k <= kPipMid; ++k) {
    const double up = (eval_times[kPipMid + k] - t0) / span - sc;
    const double down = sc - (eval_times[kPipMid - k] - t0) / span;
    if (!(std::abs(up - down) <= 64.0 * std::numeric_limits<double>::epsilon() * (std::abs(sc) + std::abs(up))))
      return false;
    u[k] = up;
  }
  Eigen::Matrix<double, kPipK - 1, kPipK - 1> S;
  for (int k = 1; k < kPipK; ++k) {
    const double sk = (knot_times[k] - t0) / span;
    for (int j = 1; j < kPipK; ++j) S(k - 1, j - 1) = power_derivative(sk, j, 0);
  }
  const Eigen::Matrix<double, kPipK - 1, kPipK - 1> P =
      S.colPivHouseholderQr().solve(Eigen::Matrix<double, kPipK - 1, kPipK - 1>::Identity());
  double a[kPipK][kPipK] = {};  // a_j = sum_k a[j][k] w_k
  a[0][0] = 1.0;
  for (int j = 1; j < kPipK; ++j)
    for (int k = 1; k < kPipK; ++k) {
      a[j][k] = P(j - 1, k - 1);
      a[j][0] -= P(j - 1, k - 1);
    }
  const double scale = std::pow(span, -derivative);
  for (int m = 0; m < kPipK; ++m)
    for (int k = 0; k < kPipK; ++k) {
      double c = 0.0;
      for (int j = derivative + m; j < kPipK; ++j) {
        double binom = 1.0;  // C(j - d, m)
        for (int i = 0; i < m; ++i)
          binom = binom * static_cast<double>(j - derivative - i) / static_cast<double>(i + 1);
        c += a[j][k] * power_derivative(1.0, j, derivative) * binom * power_derivative(sc, j - derivative - m, 0);
      }
      out.C2[2 * (m * kPipK + k)] = out.C2[2 * (m * kPipK + k) + 1] = c * scale;
    }
  for (int k = 1; k <= kPipMid; ++k) {
    double pw = 1.0;
    for (int j = 0; j < 5; ++j) {
      pw *= u[k];
      out.U2[2 * (5 * (k - 1) + j)] = out.U2[2 * (5 * (k - 1) + j) + 1] = pw;
    }
  }
  for (double x : out.C2)
    if (!std::isfinite(x)) return false;
  for (double x : out.U2)
    if (!std::isfinite(x)) return false;
  return true;
}

// The fit map expanded to interleaved outputs, V(k, t * D + d) = M(t, k), for these times, and for the PiP plan at
// symmetric times its symmetric form: remembered per thread for the last times seen (callers fit with the same times
// every call; the QR and the checks cost more than a small batch). Times equal bit for bit to checked ones need no
// new checks.
struct FitMap {
  std::vector<double> knots, evals;
  int derivative = -1;
  Index dims = 0;
  MatD V;
  bool symmetric = false;
  SymmetricMap sym;
};

const FitMap& expanded_map(const RefVecD& knot_times, const RefVecD& eval_times, int derivative, Index dims) {
  thread_local FitMap cache;
  const auto same = [](const std::vector<double>& a, const RefVecD& b) {
    return static_cast<Index>(a.size()) == b.size() &&
           (b.size() == 0 || std::memcmp(a.data(), b.data(), a.size() * sizeof(double)) == 0);
  };
  if (cache.derivative == derivative && cache.dims == dims && same(cache.knots, knot_times) &&
      same(cache.evals, eval_times))
    return cache;
  const MatD M = quintic_fit_matrix(knot_times, eval_times, derivative);
  const Index K = knot_times.size(), T = eval_times.size();
  require_allocatable("quintic_fit expanded map", K, checked_mul("`out` columns", T, dims), sizeof(double));
  cache.derivative = -1;  // invalid until complete
  cache.V.resize(K, T * dims);
  for (Index k = 0; k < K; ++k)
    for (Index t = 0; t < T; ++t)
      for (Index d = 0; d < dims; ++d) cache.V(k, t * dims + d) = M(t, k);
  cache.symmetric = dims == 2 && symmetric_map(knot_times, eval_times, derivative, cache.sym);
  cache.knots.assign(knot_times.data(), knot_times.data() + K);
  cache.evals.assign(eval_times.data(), eval_times.data() + T);
  cache.dims = dims;
  cache.derivative = derivative;
  return cache;
}

template <typename Out, typename OutRef>
void quintic_fit_impl(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                      int derivative, OutRef out) {
  if (dims < 1) fail("`dims` must be >= 1, got ", dims);
  const Index K = knot_times.size();
  // Every product of a caller's count is checked before it is compared or sizes a loop: a `dims` whose product
  // wraps would otherwise match a small array and send the loops far past it.
  const Index KD = checked_mul("`waypoints` columns (knots x `dims`)", K, dims);
  const Index B = waypoints.rows(), T = eval_times.size();
  const Index TD = checked_mul("`out` columns (eval_times x `dims`)", T, dims);
  if (waypoints.cols() != KD)
    fail("`waypoints` has ", waypoints.cols(), " values per plan; expected ", K, " knots x ", dims, " dims = ", KD);
  if (out.rows() != B || out.cols() != TD)
    fail("`out` has shape (", out.rows(), ", ", out.cols(), "); expected (", B, ", ", TD, ")");
  // (an empty array has no layout to check: NumPy gives it any strides)
  if ((waypoints.size() > 0 && waypoints.outerStride() != waypoints.cols()) ||
      (out.size() > 0 && out.outerStride() != out.cols()))
    fail("`waypoints` and `out` must be C-contiguous");
  // `out` is written while the inputs are read: it must not share memory with them.
  const ByteRange written = byte_range("out", out.data(), out.size(), sizeof(Out));
  if (ranges_overlap(written, byte_range("waypoints", waypoints.data(), waypoints.size(), sizeof(double))) ||
      ranges_overlap(written, byte_range("knot_times", knot_times.data(), knot_times.size(), sizeof(double))) ||
      ranges_overlap(written, byte_range("eval_times", eval_times.data(), eval_times.size(), sizeof(double))))
    fail("`out` shares memory with an input (`waypoints`, `knot_times` or `eval_times`); pass a separate array");
  const FitMap& map = expanded_map(knot_times, eval_times, derivative, dims);
  const MatD& V = map.V;
  if (B == 0) return;
  if (TD == 0) {
    require_finite("waypoints", waypoints);
    return;
  }
  double probe;
  if (map.symmetric) {
    probe = fit_rows_symmetric<Out>(map.sym, waypoints.data(), out.data(), B);
  } else if (dims == 2 && K == kPipK && TD == kPipTD) {
    probe = fit_rows_pip<Out>(V.data(), waypoints.data(), out.data(), B);
  } else {
    std::vector<double> acc(static_cast<std::size_t>(TD));
    probe = fit_rows<Out>(V.data(), K, TD, dims, waypoints.data(), out.data(), B, acc.data());
  }
  if (probe != 0.0) require_finite("waypoints", waypoints);  // names the bad entry; `out` is then unspecified
}

}  // namespace

void quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative, Eigen::Ref<MatD> out) {
  quintic_fit_impl<double>(knot_times, waypoints, dims, eval_times, derivative, out);
}

void quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative, Eigen::Ref<MatF> out) {
  quintic_fit_impl<float>(knot_times, waypoints, dims, eval_times, derivative, out);
}

MatD quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative) {
  if (dims < 1) fail("`dims` must be >= 1, got ", dims);
  const Index TD = checked_mul("output columns (eval_times x `dims`)", eval_times.size(), dims);
  require_allocatable("quintic_fit output", waypoints.rows(), TD, sizeof(double));
  MatD out(waypoints.rows(), TD);
  quintic_fit(knot_times, waypoints, dims, eval_times, derivative, out);
  return out;
}

MatD quintic_bvp(const RefMatD& start, const RefMatD& end, const RefVecD& duration) {
  check_bvp_inputs(start, end, duration, 3);
  const Index B = start.rows();
  MatD c(B, 6);
  for (Index b = 0; b < B; ++b) {
    const double T = duration[b], T2 = T * T, T3 = T2 * T, T4 = T3 * T, T5 = T4 * T;
    const double p0 = start(b, 0), v0 = start(b, 1), a0 = start(b, 2);
    const double p1 = end(b, 0), v1 = end(b, 1), a1 = end(b, 2);
    c(b, 0) = p0;
    c(b, 1) = v0;
    c(b, 2) = 0.5 * a0;
    // Remaining three coefficients from the end conditions (closed form of the 3 x 3 system).
    const double h0 = p1 - (p0 + v0 * T + 0.5 * a0 * T2);
    const double h1 = v1 - (v0 + a0 * T);
    const double h2 = a1 - a0;
    c(b, 3) = (10.0 * h0 - 4.0 * h1 * T + 0.5 * h2 * T2) / T3;
    c(b, 4) = (-15.0 * h0 + 7.0 * h1 * T - h2 * T2) / T4;
    c(b, 5) = (6.0 * h0 - 3.0 * h1 * T + 0.5 * h2 * T2) / T5;
  }
  return c;
}

MatD quartic_bvp(const RefMatD& start, const RefMatD& end, const RefVecD& duration) {
  check_bvp_inputs(start, end, duration, 2);
  const Index B = start.rows();
  MatD c(B, 5);
  for (Index b = 0; b < B; ++b) {
    const double T = duration[b], T2 = T * T, T3 = T2 * T;
    const double v0 = start(b, 1), a0 = start(b, 2);
    const double v1 = end(b, 0), a1 = end(b, 1);
    c(b, 0) = start(b, 0);
    c(b, 1) = v0;
    c(b, 2) = 0.5 * a0;
    const double h1 = v1 - (v0 + a0 * T);
    const double h2 = a1 - a0;
    c(b, 3) = (3.0 * h1 - h2 * T) / (3.0 * T2);
    c(b, 4) = (-2.0 * h1 + h2 * T) / (4.0 * T3);
  }
  return c;
}

MatD poly_eval(const RefMatD& coeffs, const RefVecD& times, int derivative, const RefVecD& duration) {
  check_derivative(derivative);
  const Index B = coeffs.rows(), n = coeffs.cols(), T = times.size();
  if (n < 1) fail("`coeffs` has 0 columns; expected at least 1 coefficient");
  require_finite("coeffs", coeffs);
  require_finite("times", times);
  const bool hold = duration.size() > 0;
  if (hold) {
    require_size("duration", duration.size(), B);
    require_finite("duration", duration);
    for (Index b = 0; b < B; ++b)
      if (!(duration[b] > 0.0)) fail("`duration` must be > 0, got ", duration[b], " at index ", b);
  }
  auto horner = [&](const double* c, double t, int k) {
    double acc = 0.0;
    for (Index j = n - 1; j >= k; --j) {
      double f = 1.0;
      for (int i = 0; i < k; ++i) f *= static_cast<double>(j - i);
      acc = acc * t + f * c[j];
    }
    return acc;
  };
  require_allocatable("poly_eval output", B, T, sizeof(double));
  MatD out(B, T);
  // Per row, the products f * c[j] once (each is the same rounded value whichever time it serves) and the held
  // values at the duration once, not per step: the same operations, so the same results.
  // The scratch row only when there is a row: with 0 rows `coeffs` may declare any number of columns.
  std::vector<double> fc(B > 0 ? static_cast<std::size_t>(n) : 0);
  for (Index b = 0; b < B; ++b) {
    const double* c = coeffs.row(b).data();
    for (Index j = derivative; j < n; ++j) {
      double f = 1.0;
      for (int i = 0; i < derivative; ++i) f *= static_cast<double>(j - i);
      fc[static_cast<std::size_t>(j)] = f * c[j];
    }
    const double D = hold ? duration[b] : 0.0;
    const double held = hold && derivative == 1 ? horner(c, D, 1) : 0.0;  // velocity held; acceleration 0
    const double pD = hold && derivative == 0 ? horner(c, D, 0) : 0.0;
    const double vD = hold && derivative == 0 ? horner(c, D, 1) : 0.0;
    double* o = out.row(b).data();
    for (Index t = 0; t < T; ++t) {
      const double tt = times[t];
      if (hold && tt > D) {
        o[t] = derivative == 0 ? pD + vD * (tt - D) : held;
      } else {
        double acc = 0.0;
        for (Index j = n - 1; j >= derivative; --j) acc = acc * tt + fc[static_cast<std::size_t>(j)];
        o[t] = acc;
      }
    }
  }
  return out;
}

}  // namespace pip
