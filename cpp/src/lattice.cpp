#include "pip/lattice.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <mutex>
#include <new>
#include <utility>
#include <vector>

#include "pip/memory.hpp"

#include "pip/polynomial.hpp"
#include "pip/simd.hpp"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace pip {
namespace {

constexpr double kTol = 1e-9;      // [m], [m/s], [m/s^2]: "no move" for the duplicate rule; speed below -kTol
constexpr double kStill2 = 1e-12;  // [m^2/s^2]: |v| < 1e-6 m/s counts as standing (heading along the road)
constexpr double kHalfPi = 1.5707963267948966;
constexpr int kOk = kLatticeReasons;  // reason code of a kept profile or candidate

// Sizes of the profile tables and the cross product, checked: B x options x options must not wrap.
Index profile_rows(const char* what, Index b, std::size_t n1, std::size_t n2) {
  const Index r = checked_mul(what, checked_mul(what, b, static_cast<Index>(n1)), static_cast<Index>(n2));
  require_allocatable(what, r, 8 * sizeof(double));
  return r;
}

// > 0 and finite, the message naming the field and the limit.
void require_above_zero(const char* name, double v) {
  if (!(v > 0.0) || !std::isfinite(v)) fail("`", name, "` must be > 0 and finite; got ", v);
}

void require_nonempty(const char* name, std::size_t n) {
  if (n == 0) fail("`", name, "` must not be empty");
}

void require_durations(const char* name, const std::vector<double>& d) {
  require_nonempty(name, d.size());
  for (std::size_t i = 0; i < d.size(); ++i) {
    if (!std::isfinite(d[i]) || !(d[i] > 0.0))
      fail("`", name, "` must hold positive finite durations [s], got ", d[i], " at index ", i);
    if (i > 0 && !(d[i] > d[i - 1]))
      fail("`", name, "` must be strictly increasing; entry ", i, " (", d[i], ") follows ", d[i - 1]);
  }
}

}  // namespace

void check_lattice(const RefMatD& states, const RefVecI& current_lane, const RefVecD& lanes, double road_left,
                   double road_right, const LatticeOptions& o) {
  if (states.cols() != 6) fail("`state` has ", states.cols(), " columns; expected 6 (x, vx, ax, y, v, a)");
  require_finite("state", states);
  for (Index b = 0; b < states.rows(); ++b)
    if (states(b, 4) < 0.0)
      fail("`state` has a negative speed (v = ", states(b, 4), ") at row ", b, "; the lattice drives forward");
  if (lanes.size() == 0) fail("`lanes` must hold at least one lane centre");
  require_finite("lanes", lanes);
  for (Index i = 1; i < lanes.size(); ++i)
    if (!(lanes[i] > lanes[i - 1]))
      fail("`lanes` must be strictly increasing (left to right); entry ", i, " (", lanes[i], ") follows ",
           lanes[i - 1]);
  require_size("current_lane", current_lane.size(), states.rows());
  for (Index b = 0; b < current_lane.size(); ++b)
    if (current_lane[b] < 0 || current_lane[b] >= lanes.size())
      fail("`current_lane` ", current_lane[b], " at index ", b, " is out of range [0, ", lanes.size(), ")");
  if (!std::isfinite(road_left) || !std::isfinite(road_right) || !(road_left < road_right))
    fail("`road_bounds` must be finite with left < right, got (", road_left, ", ", road_right, ")");
  require_nonempty("options.lane_offsets", o.lane_offsets.size());
  for (std::size_t i = 0; i < o.lane_offsets.size(); ++i)
    for (std::size_t j = 0; j < i; ++j)
      if (o.lane_offsets[i] == o.lane_offsets[j])
        fail("`options.lane_offsets` must not repeat a value; ", o.lane_offsets[i], " appears twice");
  require_durations("options.lateral_durations", o.lateral_durations);
  require_durations("options.longitudinal_durations", o.longitudinal_durations);
  require_nonempty("options.speed_offsets", o.speed_offsets.size());
  for (std::size_t i = 0; i < o.speed_offsets.size(); ++i) {
    if (!std::isfinite(o.speed_offsets[i])) fail("`options.speed_offsets` has a non-finite value at index ", i);
    for (std::size_t j = 0; j < i; ++j)
      if (o.speed_offsets[i] == o.speed_offsets[j])
        fail("`options.speed_offsets` must not repeat a value; ", o.speed_offsets[i], " appears twice");
  }
  require_above_zero("options.speed_max", o.speed_max);
  if (!std::isfinite(o.lon_accel_min) || !std::isfinite(o.lon_accel_max) || !(o.lon_accel_min < o.lon_accel_max))
    fail("`options.lon_accel_min` < `options.lon_accel_max` must hold (finite), got ", o.lon_accel_min, " and ",
         o.lon_accel_max);
  require_above_zero("options.lat_accel_max", o.lat_accel_max);
  require_above_zero("options.lon_jerk_max", o.lon_jerk_max);
  require_above_zero("options.lat_jerk_max", o.lat_jerk_max);
  if (!std::isfinite(o.road_margin) || o.road_margin < 0.0)
    fail("`options.road_margin` must be >= 0 and finite; got ", o.road_margin);
  require_above_zero("options.dt", o.dt);
  if (o.steps < 1) fail("`options.steps` must be >= 1, got ", o.steps);
  if (!std::isfinite(o.dt * static_cast<double>(o.steps)))
    fail("the horizon `options.dt` x `options.steps` (", o.dt, " x ", o.steps, ") overflows");
  // Every per-step output holds steps (+1) samples: refuse a count no memory holds before any arithmetic on it.
  require_allocatable("options.steps", checked_add("options.steps", o.steps, 1), 2 * sizeof(double));
  // The profile tables: B x options x options must not wrap nor exceed memory.
  profile_rows("lateral profiles (states x lane_offsets x lateral_durations)", states.rows(), o.lane_offsets.size(),
               o.lateral_durations.size());
  profile_rows("longitudinal profiles (states x speed_offsets x longitudinal_durations)", states.rows(),
               o.speed_offsets.size(), o.longitudinal_durations.size());
}

namespace {

// The lane index current + offset when it exists (in [0, L)), else -1; no int64 sum that could wrap.
inline Index target_lane_index(Index current, Index offset, Index L) {
  return offset >= -current && offset <= L - 1 - current ? current + offset : -1;
}

// Coefficients of the kept profiles must be finite (states, lane centres and durations of physical magnitude);
// the dummy rows of combinations that are never built are zeroed (they are not evaluated for the output).
void require_finite_profiles(const char* axis, MatD& coeffs, const std::vector<int>& reason, Index per_state) {
  for (Index r = 0; r < coeffs.rows(); ++r) {
    if (reason[static_cast<std::size_t>(r)] != kLatticeReasons) {
      coeffs.row(r).setZero();
      continue;
    }
    for (Index j = 0; j < coeffs.cols(); ++j)
      if (!std::isfinite(coeffs(r, j)))
        fail("the ", axis, " profile of `states` row ", r / per_state,
             " overflows (a polynomial coefficient is not finite); states, lane centres and durations must be of "
             "physical magnitude");
  }
}

// The block kept from the last released result (Lattice::storage), for the next call that fits: one at a time,
// at most kKeepDoubles. Never destroyed (a result may be released after static destructors have run).
constexpr std::size_t kKeepDoubles = (std::size_t{256} << 20) / sizeof(double);

struct BlockPool {
  std::mutex mutex;
  double* block = nullptr;
  std::size_t size = 0;  // doubles
};

BlockPool& pool() {
  static BlockPool* p = new BlockPool;
  return *p;
}

void release_block(double* p, std::size_t size) {
  BlockPool& pl = pool();
  if (size <= kKeepDoubles) {
    std::lock_guard<std::mutex> lock(pl.mutex);
    if (size > pl.size) {  // keep the larger of the two
      std::swap(p, pl.block);
      std::swap(size, pl.size);
    }
  }
  std::free(p);
}

// A block of at least n doubles: the kept one when it is large enough, else a fresh one (a quarter more than asked:
// pages never written cost nothing, and the next, slightly larger result still fits), released to the pool.
std::shared_ptr<double> acquire_block(std::size_t n) {
  BlockPool& pl = pool();
  double* p = nullptr;
  std::size_t size = 0;
  {
    std::lock_guard<std::mutex> lock(pl.mutex);
    if (pl.block != nullptr && pl.size >= n) {
      p = pl.block;
      size = pl.size;
      pl.block = nullptr;
      pl.size = 0;
    }
  }
  if (p == nullptr) {
    size = n + n / 4;
    p = static_cast<double*>(std::malloc(size * sizeof(double)));
    if (p == nullptr)
      throw allocation_error(detail::concat("lattice candidates: ", size * sizeof(double), " bytes not available"));
    advise_huge_pages(p, size * sizeof(double));
  }
  return std::shared_ptr<double>(p, [size](double* q) { release_block(q, size); });
}

// The k-th derivative of sum c_j t^j (n coefficients) at t, in poly_eval's order of operations.
inline double horner(const double* c, int n, double t, int k) {
  double acc = 0.0;
  for (int j = n - 1; j >= k; --j) {
    double f = 1.0;
    for (int i = 0; i < k; ++i) f *= static_cast<double>(j - i);
    acc = acc * t + f * c[j];
  }
  return acc;
}

// Roots of a t^2 + b t + c strictly inside (0, hi), appended to out; returns how many (at most 2).
inline int roots_inside(double a, double b, double c, double hi, double* out) {
  int n = 0;
  if (a == 0.0) {
    if (b == 0.0) return 0;
    const double t = -c / b;
    if (t > 0.0 && t < hi) out[n++] = t;
    return n;
  }
  const double disc = b * b - 4.0 * a * c;
  if (disc < 0.0) return 0;
  const double sq = std::sqrt(disc);
  const double q = -0.5 * (b >= 0.0 ? b + sq : b - sq);  // no cancellation
  const double t1 = q / a;
  if (t1 > 0.0 && t1 < hi) out[n++] = t1;
  if (q != 0.0) {
    const double t2 = c / q;
    if (t2 > 0.0 && t2 < hi) out[n++] = t2;
  }
  return n;
}

// Smallest and largest k-th derivative of the polynomial over [0, hi]: at the ends and at the roots of the
// (k+1)-th derivative, which must be at most quadratic (n <= k + 4).
inline void derivative_range(const double* c, int n, int k, double hi, double& lo, double& up) {
  double q[3] = {0.0, 0.0, 0.0};
  for (int j = k + 1; j < n; ++j) {
    double f = 1.0;
    for (int i = 0; i < k + 1; ++i) f *= static_cast<double>(j - i);
    q[j - k - 1] = f * c[j];
  }
  double ts[4] = {0.0, hi, 0.0, 0.0};
  const int m = 2 + roots_inside(q[2], q[1], q[0], hi, ts + 2);
  lo = up = horner(c, n, ts[0], k);
  for (int i = 1; i < m; ++i) {
    const double v = horner(c, n, ts[i], k);
    lo = std::min(lo, v);
    up = std::max(up, v);
  }
}

inline double max_abs_derivative(const double* c, int n, int k, double hi) {
  double lo, up;
  derivative_range(c, n, k, hi, lo, up);
  return std::max(-lo, up);
}

// atan(i / 8), i = 0..8, from libm: the table of heading_atan2's reduction.
struct AtanTable {
  double v[9];
  AtanTable() {
    for (int i = 0; i < 9; ++i) v[i] = std::atan(static_cast<double>(i) / 8.0);
  }
};
const AtanTable kAtan;

// atan2(y, x) for finite (x, y) not both zero, within 1e-15 [rad] of libm's (which costs ~100 ns a call here, and
// the headings are most of the lattice's work): with z = min(|x|, |y|) / max(|x|, |y|) in [0, 1] and c = i / 8 the
// nearest eighth, atan z = atan c + atan r, r = (z - c) / (1 + z c), |r| <= 1/16 (a little more where the float
// estimate of z picks a neighbouring eighth), where seven terms of the series r - r^3/3 + ... leave under 1e-17;
// then the octant. headings_avx2 / headings_sse2 run the same operations on 4 / 2
// lanes (same results).
constexpr double kAtanPiHi = 3.141592653589793, kAtanPiLo = 1.2246467991473532e-16;
constexpr double kAtanHalfPiHi = 1.5707963267948966, kAtanHalfPiLo = 6.123233995736766e-17;

PIP_ALWAYS_INLINE double heading_atan2(double y, double x) {
  const double ax = std::abs(x), ay = std::abs(y);
  const bool swap = ay > ax;
  const double lo = std::min(ay, ax), hi = std::max(ay, ax);
  // the eighth from a float division (cheap on every lane; any nearby eighth keeps |r| small enough)
  const float zf = static_cast<float>(lo) / static_cast<float>(hi);
  const int i = static_cast<int>((zf <= 1.0f ? zf : 0.0f) * 8.0f + 0.5f);  // NaN (float overflow) to 0
  const double c = static_cast<double>(i) * 0.125;
  const double r = (lo - c * hi) / (hi + c * lo);  // (z - c) / (1 + z c), z = lo / hi, in one division
  const double r2 = r * r;
  double poly = -1.0 / 13.0;
  poly = poly * r2 + 1.0 / 11.0;
  poly = poly * r2 - 1.0 / 9.0;
  poly = poly * r2 + 1.0 / 7.0;
  poly = poly * r2 - 1.0 / 5.0;
  poly = poly * r2 + 1.0 / 3.0;
  const double a = kAtan.v[i] + (r - r * (r2 * poly));
  const double a_swapped = (kAtanHalfPiHi - a) + kAtanHalfPiLo;
  const double b = swap ? a_swapped : a;
  const double b_left = (kAtanPiHi - b) + kAtanPiLo;
  return std::copysign(x < 0.0 ? b_left : b, y);
}

// Position, velocity, acceleration (poly_eval, held past the duration) and jerk (0 once held) at `times`.
struct Profiles {
  MatD coeffs, p, v, a, j;
};

// Horner over the products f c_j of derivative k (f = j (j - 1) ... (j - k + 1)), as poly_eval: from 0.0.
template <int n, int k>
PIP_ALWAYS_INLINE double horner_products(const double* fc, double t) {
  double acc = 0.0;
  for (int j = n - 1; j >= k; --j) acc = acc * t + fc[j];
  return acc;
}

// One row of n coefficients at T times: poly_eval's operations (the products f c_j once per derivative, Horner
// over them; past D the position p(D) + v(D) (t - D), the velocity v(D), the acceleration 0) and jerk 0 past D,
// every step computed both ways and selected, so that the loop over the steps vectorises.
template <int n>
PIP_ALWAYS_INLINE void sample_row(const double* c, double D, const double* __restrict times, Index T,
                                  double* __restrict p, double* __restrict v, double* __restrict a,
                                  double* __restrict j) {
  double fc[4][n];
  for (int k = 0; k < 4; ++k)
    for (int jj = 0; jj < n; ++jj) {
      double f = 1.0;
      for (int i = 0; i < k; ++i) f *= static_cast<double>(jj - i);
      fc[k][jj] = f * c[jj];
    }
  const double pD = horner_products<n, 0>(fc[0], D), vD = horner_products<n, 1>(fc[1], D);
  for (Index t = 0; t < T; ++t) {
    const double tt = times[t];
    const bool held = tt > D;
    const double pt = horner_products<n, 0>(fc[0], tt), vt = horner_products<n, 1>(fc[1], tt);
    const double at = horner_products<n, 2>(fc[2], tt), jt = horner_products<n, 3>(fc[3], tt);
    const double ph = pD + vD * (tt - D);
    p[t] = held ? ph : pt;
    v[t] = held ? vD : vt;
    a[t] = held ? 0.0 : at;
    j[t] = held ? 0.0 : jt;
  }
}

template <int n>
PIP_ALWAYS_INLINE void sample_rows(Profiles& out, const VecD& duration, const VecD& times,
                                   const std::vector<int>& reason) {
  const Index R = out.coeffs.rows(), T = times.size();
  for (Index r = 0; r < R; ++r) {
    if (reason[static_cast<std::size_t>(r)] != kOk) {
      for (MatD* m : {&out.p, &out.v, &out.a, &out.j}) m->row(r).setZero();
      continue;
    }
    sample_row<n>(out.coeffs.row(r).data(), duration[r], times.data(), T, out.p.row(r).data(), out.v.row(r).data(),
                  out.a.row(r).data(), out.j.row(r).data());
  }
}

// One clone per instruction set of each degree (target_clones takes no templates).
PIP_MULTIVERSION void sample_quintics(Profiles& out, const VecD& duration, const VecD& times,
                                      const std::vector<int>& reason) {
  sample_rows<6>(out, duration, times, reason);
}

PIP_MULTIVERSION void sample_quartics(Profiles& out, const VecD& duration, const VecD& times,
                                      const std::vector<int>& reason) {
  sample_rows<5>(out, duration, times, reason);
}

// The profiles of the rows still kept (reason kOk); the others' samples are 0 (never part of a candidate).
template <int n>
Profiles evaluate(MatD coeffs, const VecD& duration, const VecD& times, const std::vector<int>& reason) {
  Profiles out;
  const Index R = coeffs.rows(), T = times.size();
  for (MatD* m : {&out.p, &out.v, &out.a, &out.j}) m->resize(R, T);
  out.coeffs = std::move(coeffs);
  if (n == 6)
    sample_quintics(out, duration, times, reason);
  else
    sample_quartics(out, duration, times, reason);
  return out;
}

// out[2t] = x[t], out[2t + 1] = y[t].
PIP_MULTIVERSION void interleave(double* __restrict out, const double* __restrict x, const double* __restrict y,
                                 Index T) {
  for (Index t = 0; t < T; ++t) {
    out[2 * t] = x[t];
    out[2 * t + 1] = y[t];
  }
}

// interleave with non-temporal stores where SSE2 has them (out 16-byte aligned): the arrays written once per call
// and not read back here (position, acceleration, jerk; tens of MB) go to memory without being read into the cache
// first.
void interleave_stream(double* __restrict out, const double* __restrict x, const double* __restrict y, Index T) {
#if defined(__SSE2__)
  if ((reinterpret_cast<std::uintptr_t>(out) & 15) == 0) {
    for (Index t = 0; t < T; ++t) _mm_stream_pd(out + 2 * t, _mm_set_pd(y[t], x[t]));
    return;
  }
#endif
  interleave(out, x, y, T);
}

// Heading atan2(vy, vx), pi/2 (along the road) when |v| < 1e-6, of the velocities (vx, vy) interleaved in v:
// entries [t, n) one at a time.
PIP_ALWAYS_INLINE void headings_scalar(double* out, const double* v, Index t, Index n) {
  for (; t < n; ++t) {
    const double x = v[2 * t], y = v[2 * t + 1];
    const bool still = x * x + y * y < kStill2;
    const double h = heading_atan2(still ? 1.0 : y, still ? 0.0 : x);  // a stand-in direction when standing
    out[t] = still ? kHalfPi : h;
  }
}

// heading_atan2's operations lane by lane (min, max, selects, the table read per lane): the same results. One
// long loop over a block of candidates (not one per candidate of 25 steps), N vectors per iteration in lockstep,
// each step for all N before the next: one vector's chain (two divisions, the polynomial: ~130 cycles) is latency
// bound, and the out-of-order window alone does not overlap enough of them (twice the throughput on AMD Zen 1).
#if PIP_HAVE_X86_DISPATCH
#define PIP_EACH for (int j = 0; j < N; ++j)
template <int N>
__attribute__((target("avx2"), always_inline)) inline void headings_avx2_block(double* out, const double* v,
                                                                               __m256i table_low, __m256i table_high) {
  const __m256d sign = _mm256_set1_pd(-0.0), zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
  __m256d x[N], y[N], still[N], swap[N], lo[N], hi[N], r[N], r2[N], poly[N], a[N];
  __m128i i[N];
  PIP_EACH {
    const __m256d p0 = _mm256_loadu_pd(v + 8 * j), p1 = _mm256_loadu_pd(v + 8 * j + 4);
    const __m256d x0 = _mm256_unpacklo_pd(p0, p1), y0 = _mm256_unpackhi_pd(p0, p1);
    still[j] =
        _mm256_cmp_pd(_mm256_add_pd(_mm256_mul_pd(x0, x0), _mm256_mul_pd(y0, y0)), _mm256_set1_pd(kStill2), _CMP_LT_OQ);
    x[j] = _mm256_blendv_pd(x0, zero, still[j]);
    y[j] = _mm256_blendv_pd(y0, one, still[j]);
  }
  PIP_EACH {
    const __m256d ax = _mm256_andnot_pd(sign, x[j]), ay = _mm256_andnot_pd(sign, y[j]);
    swap[j] = _mm256_cmp_pd(ay, ax, _CMP_GT_OQ);
    lo[j] = _mm256_min_pd(ay, ax);
    hi[j] = _mm256_max_pd(ay, ax);
  }
  PIP_EACH {
    const __m128 zf0 = _mm_div_ps(_mm256_cvtpd_ps(lo[j]), _mm256_cvtpd_ps(hi[j]));
    const __m128 zf = _mm_and_ps(zf0, _mm_cmple_ps(zf0, _mm_set1_ps(1.0f)));
    i[j] = _mm_cvttps_epi32(_mm_add_ps(_mm_mul_ps(zf, _mm_set1_ps(8.0f)), _mm_set1_ps(0.5f)));
  }
  PIP_EACH {
    const __m256d c = _mm256_mul_pd(_mm256_cvtepi32_pd(i[j]), _mm256_set1_pd(0.125));
    r[j] = _mm256_div_pd(_mm256_sub_pd(lo[j], _mm256_mul_pd(c, hi[j])), _mm256_add_pd(hi[j], _mm256_mul_pd(c, lo[j])));
  }
  PIP_EACH {
    r2[j] = _mm256_mul_pd(r[j], r[j]);
    poly[j] = _mm256_set1_pd(-1.0 / 13.0);
  }
  PIP_EACH poly[j] = _mm256_add_pd(_mm256_mul_pd(poly[j], r2[j]), _mm256_set1_pd(1.0 / 11.0));
  PIP_EACH poly[j] = _mm256_sub_pd(_mm256_mul_pd(poly[j], r2[j]), _mm256_set1_pd(1.0 / 9.0));
  PIP_EACH poly[j] = _mm256_add_pd(_mm256_mul_pd(poly[j], r2[j]), _mm256_set1_pd(1.0 / 7.0));
  PIP_EACH poly[j] = _mm256_sub_pd(_mm256_mul_pd(poly[j], r2[j]), _mm256_set1_pd(1.0 / 5.0));
  PIP_EACH poly[j] = _mm256_add_pd(_mm256_mul_pd(poly[j], r2[j]), _mm256_set1_pd(1.0 / 3.0));
  // the table read by two register permutations (a gather is slow on AMD): entries 0-3 and 4-7 picked by the
  // 32-bit halves (2 (i & 3), 2 (i & 3) + 1) of each lane, then the half, then entry 8
  PIP_EACH {
    const __m256i i64 = _mm256_cvtepi32_epi64(i[j]);
    const __m256i twice = _mm256_slli_epi64(_mm256_and_si256(i64, _mm256_set1_epi64x(3)), 1);
    const __m256i halves =
        _mm256_or_si256(twice, _mm256_slli_epi64(_mm256_add_epi64(twice, _mm256_set1_epi64x(1)), 32));
    const __m256d low = _mm256_castsi256_pd(_mm256_permutevar8x32_epi32(table_low, halves));
    const __m256d high = _mm256_castsi256_pd(_mm256_permutevar8x32_epi32(table_high, halves));
    const __m256d upper = _mm256_castsi256_pd(_mm256_cmpgt_epi64(i64, _mm256_set1_epi64x(3)));
    const __m256d last = _mm256_castsi256_pd(_mm256_cmpeq_epi64(i64, _mm256_set1_epi64x(8)));
    const __m256d table = _mm256_blendv_pd(_mm256_blendv_pd(low, high, upper), _mm256_set1_pd(kAtan.v[8]), last);
    a[j] = _mm256_add_pd(table, _mm256_sub_pd(r[j], _mm256_mul_pd(r[j], _mm256_mul_pd(r2[j], poly[j]))));
  }
  PIP_EACH {
    const __m256d a_swapped =
        _mm256_add_pd(_mm256_sub_pd(_mm256_set1_pd(kAtanHalfPiHi), a[j]), _mm256_set1_pd(kAtanHalfPiLo));
    const __m256d b = _mm256_blendv_pd(a[j], a_swapped, swap[j]);
    const __m256d b_left = _mm256_add_pd(_mm256_sub_pd(_mm256_set1_pd(kAtanPiHi), b), _mm256_set1_pd(kAtanPiLo));
    const __m256d q = _mm256_blendv_pd(b, b_left, _mm256_cmp_pd(x[j], zero, _CMP_LT_OQ));
    const __m256d h = _mm256_or_pd(_mm256_andnot_pd(sign, q), _mm256_and_pd(sign, y[j]));
    const __m256d res = _mm256_blendv_pd(h, _mm256_set1_pd(kHalfPi), still[j]);
    _mm256_storeu_pd(out + 4 * j, _mm256_permute4x64_pd(res, 0xd8));
  }
}

__attribute__((target("avx2"))) void headings_avx2(double* out, const double* v, Index n) {
  const __m256i table_low = _mm256_castpd_si256(_mm256_loadu_pd(kAtan.v));
  const __m256i table_high = _mm256_castpd_si256(_mm256_loadu_pd(kAtan.v + 4));
  constexpr int N = 4;
  Index t = 0;
  for (; t + 4 * N <= n; t += 4 * N) headings_avx2_block<N>(out + t, v + 2 * t, table_low, table_high);
  for (; t + 4 <= n; t += 4) headings_avx2_block<1>(out + t, v + 2 * t, table_low, table_high);
  headings_scalar(out, v, t, n);
}
#undef PIP_EACH
#endif

#if defined(__SSE2__)
inline __m128d select_pd(__m128d mask, __m128d if_true, __m128d if_false) {
  return _mm_or_pd(_mm_and_pd(mask, if_true), _mm_andnot_pd(mask, if_false));
}

#define PIP_EACH for (int j = 0; j < N; ++j)
template <int N>
PIP_ALWAYS_INLINE void headings_sse2_block(double* out, const double* v) {
  const __m128d sign = _mm_set1_pd(-0.0), zero = _mm_setzero_pd(), one = _mm_set1_pd(1.0);
  __m128d x[N], y[N], still[N], swap[N], lo[N], hi[N], r[N], r2[N], poly[N], a[N];
  __m128i i[N];
  PIP_EACH {
    const __m128d p0 = _mm_loadu_pd(v + 4 * j), p1 = _mm_loadu_pd(v + 4 * j + 2);
    const __m128d x0 = _mm_unpacklo_pd(p0, p1), y0 = _mm_unpackhi_pd(p0, p1);
    still[j] = _mm_cmplt_pd(_mm_add_pd(_mm_mul_pd(x0, x0), _mm_mul_pd(y0, y0)), _mm_set1_pd(kStill2));
    x[j] = select_pd(still[j], zero, x0);
    y[j] = select_pd(still[j], one, y0);
  }
  PIP_EACH {
    const __m128d ax = _mm_andnot_pd(sign, x[j]), ay = _mm_andnot_pd(sign, y[j]);
    swap[j] = _mm_cmpgt_pd(ay, ax);
    lo[j] = _mm_min_pd(ay, ax);
    hi[j] = _mm_max_pd(ay, ax);
  }
  PIP_EACH {
    const __m128 zf0 = _mm_div_ps(_mm_cvtpd_ps(lo[j]), _mm_cvtpd_ps(hi[j]));
    const __m128 zf = _mm_and_ps(zf0, _mm_cmple_ps(zf0, _mm_set1_ps(1.0f)));
    i[j] = _mm_cvttps_epi32(_mm_add_ps(_mm_mul_ps(zf, _mm_set1_ps(8.0f)), _mm_set1_ps(0.5f)));
  }
  PIP_EACH {
    const __m128d c = _mm_mul_pd(_mm_cvtepi32_pd(i[j]), _mm_set1_pd(0.125));
    r[j] = _mm_div_pd(_mm_sub_pd(lo[j], _mm_mul_pd(c, hi[j])), _mm_add_pd(hi[j], _mm_mul_pd(c, lo[j])));
  }
  PIP_EACH {
    r2[j] = _mm_mul_pd(r[j], r[j]);
    poly[j] = _mm_set1_pd(-1.0 / 13.0);
  }
  PIP_EACH poly[j] = _mm_add_pd(_mm_mul_pd(poly[j], r2[j]), _mm_set1_pd(1.0 / 11.0));
  PIP_EACH poly[j] = _mm_sub_pd(_mm_mul_pd(poly[j], r2[j]), _mm_set1_pd(1.0 / 9.0));
  PIP_EACH poly[j] = _mm_add_pd(_mm_mul_pd(poly[j], r2[j]), _mm_set1_pd(1.0 / 7.0));
  PIP_EACH poly[j] = _mm_sub_pd(_mm_mul_pd(poly[j], r2[j]), _mm_set1_pd(1.0 / 5.0));
  PIP_EACH poly[j] = _mm_add_pd(_mm_mul_pd(poly[j], r2[j]), _mm_set1_pd(1.0 / 3.0));
  PIP_EACH {
    const __m128d table =
        _mm_set_pd(kAtan.v[_mm_cvtsi128_si32(_mm_srli_si128(i[j], 4))], kAtan.v[_mm_cvtsi128_si32(i[j])]);
    a[j] = _mm_add_pd(table, _mm_sub_pd(r[j], _mm_mul_pd(r[j], _mm_mul_pd(r2[j], poly[j]))));
  }
  PIP_EACH {
    const __m128d a_swapped = _mm_add_pd(_mm_sub_pd(_mm_set1_pd(kAtanHalfPiHi), a[j]), _mm_set1_pd(kAtanHalfPiLo));
    const __m128d b = select_pd(swap[j], a_swapped, a[j]);
    const __m128d b_left = _mm_add_pd(_mm_sub_pd(_mm_set1_pd(kAtanPiHi), b), _mm_set1_pd(kAtanPiLo));
    const __m128d q = select_pd(_mm_cmplt_pd(x[j], zero), b_left, b);
    const __m128d h = _mm_or_pd(_mm_andnot_pd(sign, q), _mm_and_pd(sign, y[j]));
    _mm_storeu_pd(out + 2 * j, select_pd(still[j], _mm_set1_pd(kHalfPi), h));
  }
}

void headings_sse2(double* out, const double* v, Index n) {
  constexpr int N = 6;  // as headings_avx2: N vectors in lockstep
  Index t = 0;
  for (; t + 2 * N <= n; t += 2 * N) headings_sse2_block<N>(out + t, v + 2 * t);
  for (; t + 2 <= n; t += 2) headings_sse2_block<1>(out + t, v + 2 * t);
  headings_scalar(out, v, t, n);
}
#undef PIP_EACH
#endif

using HeadingsFn = void (*)(double*, const double*, Index);

HeadingsFn pick_headings() {
#if PIP_HAVE_X86_DISPATCH
  if (__builtin_cpu_supports("avx2")) return headings_avx2;
#endif
#if defined(__SSE2__)
  return headings_sse2;
#else
  return [](double* out, const double* v, Index n) { headings_scalar(out, v, 0, n); };
#endif
}

// Headings of n velocities (vx, vy) interleaved in v; libm's atan2 unless they are all finite below 1e30.
void headings(double* out, const double* v, Index n, bool finite) {
  static const HeadingsFn fast = pick_headings();
  if (finite) return fast(out, v, n);
  for (Index t = 0; t < n; ++t) {
    const double x = v[2 * t], y = v[2 * t + 1];
    out[t] = x * x + y * y < kStill2 ? kHalfPi : std::atan2(y, x);
  }
}

}  // namespace

Lattice plan_lattice(const RefMatD& states, const RefVecI& current_lane, const RefVecD& lanes, double road_left,
                     double road_right, const LatticeOptions& o) {
  check_lattice(states, current_lane, lanes, road_left, road_right, o);
  const Index B = states.rows(), L = lanes.size();
  const Index nO = static_cast<Index>(o.lane_offsets.size()), nLD = static_cast<Index>(o.lateral_durations.size());
  const Index nS = static_cast<Index>(o.speed_offsets.size()),
              nTD = static_cast<Index>(o.longitudinal_durations.size());
  const Index first = o.include_t0 ? 0 : 1;  // time index of the first sample
  const Index T = checked_add("options.steps", o.steps, 1 - first);
  const Index t_future = o.include_t0 ? 1 : 0;  // column of the first future sample
  const double horizon = o.dt * static_cast<double>(o.steps);
  Lattice out;
  out.times.resize(T);
  for (Index k = 0; k < T; ++k) out.times[k] = o.dt * static_cast<double>(k + first);

  // Lateral profiles, row (b * nO + io) * nLD + id; a lane that does not exist gets a dummy (stay) profile.
  const Index RL = profile_rows("lateral profiles (states x lane_offsets x lateral_durations)", B,
                                o.lane_offsets.size(), o.lateral_durations.size());
  MatD lat_start(RL, 3), lat_end(RL, 3);
  VecD lat_dur(RL);
  std::vector<int> lat_reason(static_cast<std::size_t>(RL), kOk);
  std::vector<Index> lat_lane(static_cast<std::size_t>(RL), -1);
  for (Index b = 0; b < B; ++b) {
    const double x0 = states(b, 0), vx0 = states(b, 1), ax0 = states(b, 2);
    for (Index io = 0; io < nO; ++io) {
      const Index lane = target_lane_index(current_lane[b], o.lane_offsets[static_cast<std::size_t>(io)], L);
      const bool exists = lane >= 0;
      const double centre = exists ? lanes[lane] : x0;
      const bool still = std::abs(x0 - centre) <= kTol && std::abs(vx0) <= kTol && std::abs(ax0) <= kTol;
      for (Index id = 0; id < nLD; ++id) {
        const Index r = (b * nO + io) * nLD + id;
        lat_start.row(r) << x0, vx0, ax0;
        lat_end.row(r) << centre, 0.0, 0.0;
        lat_dur[r] = o.lateral_durations[static_cast<std::size_t>(id)];
        lat_lane[static_cast<std::size_t>(r)] = exists ? lane : -1;
        if (!exists)
          lat_reason[static_cast<std::size_t>(r)] = static_cast<int>(LatticeReject::NoLane);
        else if (id > 0 && still)
          lat_reason[static_cast<std::size_t>(r)] = static_cast<int>(LatticeReject::Duplicate);
      }
    }
  }
  MatD lat_coeffs = quintic_bvp(lat_start, lat_end, lat_dur);
  require_finite_profiles("lateral", lat_coeffs, lat_reason, nO * nLD);
  const Profiles lat = evaluate<6>(std::move(lat_coeffs), lat_dur, out.times, lat_reason);
  const double lo_x = road_left + o.road_margin, hi_x = road_right - o.road_margin;
  for (Index r = 0; r < RL; ++r) {
    int& reason = lat_reason[static_cast<std::size_t>(r)];
    if (reason != kOk) continue;
    for (Index t = t_future; t < T; ++t)
      if (lat.p(r, t) < lo_x || lat.p(r, t) > hi_x) {
        reason = static_cast<int>(LatticeReject::OffRoad);
        break;
      }
    if (reason != kOk) continue;
    const double* c = lat.coeffs.row(r).data();
    const double hi = std::min(lat_dur[r], horizon);
    if (max_abs_derivative(c, 6, 2, hi) > o.lat_accel_max)
      reason = static_cast<int>(LatticeReject::LatAccel);
    else if (max_abs_derivative(c, 6, 3, hi) > o.lat_jerk_max)
      reason = static_cast<int>(LatticeReject::Jerk);
  }

  // Longitudinal profiles, row (b * nS + is) * nTD + id.
  const Index RS = profile_rows("longitudinal profiles (states x speed_offsets x longitudinal_durations)", B,
                                o.speed_offsets.size(), o.longitudinal_durations.size());
  MatD lon_start(RS, 3), lon_end(RS, 2);
  VecD lon_dur(RS);
  std::vector<int> lon_reason(static_cast<std::size_t>(RS), kOk);
  std::vector<double> target(static_cast<std::size_t>(nS));
  for (Index b = 0; b < B; ++b) {
    const double y0 = states(b, 3), v0 = states(b, 4), a0 = states(b, 5);
    for (Index is = 0; is < nS; ++is) {
      const double vt = std::min(std::max(v0 + o.speed_offsets[static_cast<std::size_t>(is)], 0.0), o.speed_max);
      target[static_cast<std::size_t>(is)] = vt;
      bool repeated = false;
      for (Index k = 0; k < is; ++k) repeated = repeated || target[static_cast<std::size_t>(k)] == vt;
      const bool still = std::abs(vt - v0) <= kTol && std::abs(a0) <= kTol;
      for (Index id = 0; id < nTD; ++id) {
        const Index r = (b * nS + is) * nTD + id;
        lon_start.row(r) << y0, v0, a0;
        lon_end.row(r) << vt, 0.0;
        lon_dur[r] = o.longitudinal_durations[static_cast<std::size_t>(id)];
        if (repeated || (id > 0 && still))
          lon_reason[static_cast<std::size_t>(r)] = static_cast<int>(LatticeReject::Duplicate);
      }
    }
  }
  MatD lon_coeffs = quartic_bvp(lon_start, lon_end, lon_dur);
  require_finite_profiles("longitudinal", lon_coeffs, lon_reason, nS * nTD);
  for (Index r = 0; r < RS; ++r) {
    int& reason = lon_reason[static_cast<std::size_t>(r)];
    if (reason != kOk) continue;
    const double* c = lon_coeffs.row(r).data();
    const double hi = std::min(lon_dur[r], horizon);
    double v_lo, v_up, a_lo, a_up;
    derivative_range(c, 5, 1, hi, v_lo, v_up);
    derivative_range(c, 5, 2, hi, a_lo, a_up);
    if (v_lo < -kTol)
      reason = static_cast<int>(LatticeReject::NegativeSpeed);
    else if (a_lo < o.lon_accel_min || a_up > o.lon_accel_max)
      reason = static_cast<int>(LatticeReject::LonAccel);
    else if (max_abs_derivative(c, 5, 3, hi) > o.lon_jerk_max)
      reason = static_cast<int>(LatticeReject::Jerk);
  }

  const Profiles lon = evaluate<5>(std::move(lon_coeffs), lon_dur, out.times, lon_reason);

  // Cross product: a candidate gets the first reason of either axis; count, then fill the kept ones.
  out.rejected = MatI::Zero(B, kLatticeReasons);
  Index N = 0;
  for (Index b = 0; b < B; ++b)
    for (Index rl = b * nO * nLD; rl < (b + 1) * nO * nLD; ++rl)
      for (Index rs = b * nS * nTD; rs < (b + 1) * nS * nTD; ++rs) {
        const int reason = std::min(lat_reason[static_cast<std::size_t>(rl)], lon_reason[static_cast<std::size_t>(rs)]);
        if (reason == kOk)
          ++N;
        else
          ++out.rejected(b, reason);
      }
  // The fast heading needs velocities within float range (its table index comes from a float division); physical
  // ones are, a huge state could exceed it or overflow: then libm's atan2.
  const bool finite_v = (lat.v.array().abs() < 1e30).all() && (lon.v.array().abs() < 1e30).all();
  require_allocatable("lattice candidates (kept x steps)", checked_mul("lattice candidates", N, 9 * T + 8),
                      sizeof(double));
  {
    // one block: the five per-step arrays, then the seven per-candidate ones, each on a 64-byte boundary (none
    // for no candidate: the empty views point at a dummy)
    static double empty[8];
    const auto round = [](Index k) { return (k + 7) / 8 * 8; };
    const Index per_step = round(N * 2 * T), per_heading = round(N * T), per_one = round(N);
    if (N > 0) out.storage = acquire_block(static_cast<std::size_t>(4 * per_step + per_heading + 7 * per_one));
    double* p = N > 0 ? out.storage.get() : empty;
    for (Lattice::Rows* m : {&out.position, &out.velocity, &out.acceleration, &out.jerk}) {
      new (m) Lattice::Rows(p, N, 2 * T);
      p += per_step;
    }
    new (&out.heading) Lattice::Rows(p, N, T);
    p += per_heading;
    for (Lattice::ColI* v : {&out.state, &out.lane_offset, &out.target_lane}) {
      new (v) Lattice::ColI(reinterpret_cast<std::int64_t*>(p), N);
      p += per_one;
    }
    for (Lattice::ColD* v :
         {&out.target_lateral, &out.lateral_duration, &out.target_speed, &out.longitudinal_duration}) {
      new (v) Lattice::ColD(p, N);
      p += per_one;
    }
  }
  Index n = 0;
  for (Index b = 0; b < B; ++b) {
    const Index n_state = n;  // this state's candidates are rows [n_state, n)
    for (Index rl = b * nO * nLD; rl < (b + 1) * nO * nLD; ++rl) {
      if (lat_reason[static_cast<std::size_t>(rl)] != kOk) continue;
      for (Index rs = b * nS * nTD; rs < (b + 1) * nS * nTD; ++rs) {
        if (lon_reason[static_cast<std::size_t>(rs)] != kOk) continue;
        double* pos = out.position.row(n).data();
        double* vel = out.velocity.row(n).data();
        double* acc = out.acceleration.row(n).data();
        double* jrk = out.jerk.row(n).data();
        interleave_stream(pos, lat.p.row(rl).data(), lon.p.row(rs).data(), T);
        interleave(vel, lat.v.row(rl).data(), lon.v.row(rs).data(), T);
        interleave_stream(acc, lat.a.row(rl).data(), lon.a.row(rs).data(), T);
        interleave_stream(jrk, lat.j.row(rl).data(), lon.j.row(rs).data(), T);
        const Index io = (rl / nLD) % nO;
        out.state[n] = b;
        out.lane_offset[n] = o.lane_offsets[static_cast<std::size_t>(io)];
        out.target_lane[n] = lat_lane[static_cast<std::size_t>(rl)];
        out.target_lateral[n] = lat_end(rl, 0);
        out.lateral_duration[n] = lat_dur[rl];
        out.target_speed[n] = lon_end(rs, 0);
        out.longitudinal_duration[n] = lon_dur[rs];
        ++n;
      }
    }
    // the state's headings in one pass over its velocities, still in cache
    if (n > n_state)
      headings(out.heading.row(n_state).data(), out.velocity.row(n_state).data(), (n - n_state) * T, finite_v);
  }
#if defined(__SSE2__)
  _mm_sfence();  // the streamed stores visible before the result is
#endif
  return out;
}

}  // namespace pip
