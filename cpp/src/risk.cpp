#include "pip/risk.hpp"

#include "pip/collision.hpp"
#include "pip/simd.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <string>
#include <system_error>
#include <thread>
#include <utility>
#include <vector>

namespace pip {
namespace {

constexpr double kMinSigma = 1e-6;      // [m] smaller standard deviations count as this (a point mass, in effect)
constexpr double kMaxSigma = 1e12;      // [m] larger ones count as this (the probability is below 1e-8 anyway)
constexpr double kMaxRho = 1.0 - 1e-6;  // larger |rho| counts as this (a degenerate Gaussian, in effect)
constexpr double kFar = 6.0;            // [sigma] beyond: P(outside) < 1e-9 per half-plane
constexpr double kAngle = 4.0;          // d at or beyond: the triangle integral in the angle
constexpr double kInner = 2.0;          // |s| up to: Gauss-Legendre in s; beyond, in 1/s
constexpr double kTwoPi = 6.283185307179586;
constexpr Index kPairsPerThread = 2048;  // plan-other-steps below this per thread: fewer threads

// 8-point Gauss-Legendre nodes and weights on [-1, 1] (numpy.polynomial.legendre.leggauss(8)).
constexpr double kNode[8] = {-0.9602898564975363, -0.7966664774136267, -0.5255324099163290, -0.1834346424956498,
                             0.1834346424956498,  0.5255324099163290,  0.7966664774136267,  0.9602898564975363};
constexpr double kWeight[8] = {0.1012285362903763, 0.2223810344533745, 0.3137066458778873, 0.3626837833783620,
                               0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763};

// e^y - 1 for y <= 0, within about 2 ulp, from arithmetic alone (the same operations in the scalar and the AVX2
// versions, so both give the same bits): y clamped at -40 (e^-40 < 2^-57: the result rounds to -1 there anyway),
// y = k ln 2 + r with |r| <= ln 2 / 2, e^r - 1 by its Taylor series to r^13 (truncation below 1e-17 relative),
// then 2^k (e^r - 1) + (2^k - 1): exactly e^r - 1 where k = 0, so no cancellation near 0.
constexpr double kExpMinArg = -40.0;
constexpr double kLog2e = 1.4426950408889634;
constexpr double kLn2Hi = 6.93147180369123816490e-01;    // ln 2's leading 32 bits: k * kLn2Hi is exact for |k| < 2^20
constexpr double kLn2Lo = 1.90821492927058770002e-10;    // ln 2 - kLn2Hi
constexpr double kRound = 6755399441055744.0;            // 1.5 * 2^52: (x + kRound) - kRound rounds x to an integer
constexpr std::int64_t kRoundBits = 0x4338000000000000;  // the bits of kRound
// 1 / n! for n = 2 .. 13: e^r - 1 = r + r^2 (c[0] + r (c[1] + ... + r c[11]))
constexpr double kExpC[12] = {1.0 / 2,       1.0 / 6,        1.0 / 24,        1.0 / 120,
                              1.0 / 720,     1.0 / 5040,     1.0 / 40320,     1.0 / 362880,
                              1.0 / 3628800, 1.0 / 39916800, 1.0 / 479001600, 1.0 / 6227020800};
// cos(u) = 1 + u^2 (c[0] + u^2 (c[1] + ...)) to u^16, sin(u) = u (1 + u^2 (s[0] + ...)) to u^17, on |u| <= pi / 4
// (truncation below 1e-17)
constexpr double kCosC[8] = {-1.0 / 2,       1.0 / 24,        -1.0 / 720,         1.0 / 40320,
                             -1.0 / 3628800, 1.0 / 479001600, -1.0 / 87178291200, 1.0 / 20922789888000};
constexpr double kSinC[8] = {-1.0 / 6,        1.0 / 120,        -1.0 / 5040,          1.0 / 362880,
                             -1.0 / 39916800, 1.0 / 6227020800, -1.0 / 1307674368000, 1.0 / 355687428096000};
constexpr double kPio4 = 0.78539816339744830962;
constexpr double kPio2Hi = 1.57079632679489655800e+00;  // pi / 2 rounded to a double
constexpr double kPio2Lo = 6.12323399573676603587e-17;  // pi / 2 - kPio2Hi

double expm1_neg(double y) {
  y = y > kExpMinArg ? y : kExpMinArg;
  const double t = y * kLog2e + kRound;
  const double k = t - kRound;
  const double r = (y - k * kLn2Hi) - k * kLn2Lo;
  double q = kExpC[11];
  for (int i = 10; i >= 0; --i) q = q * r + kExpC[i];
  const double em = r + (r * r) * q;
  std::int64_t bits;
  std::memcpy(&bits, &t, sizeof bits);
  const std::int64_t scale_bits = (bits - kRoundBits + 1023) << 52;
  double scale;
  std::memcpy(&scale, &scale_bits, sizeof scale);
  return scale * em + (scale - 1.0);
}

// cos(psi) for |psi| <= pi / 2 (the angles of atan2(., d), d > 0): the cosine series up to pi / 4, beyond it the
// sine series of pi / 2 - |psi| (with pi / 2 in two parts, so that it keeps its precision near pi / 2).
double cos_half_pi(double psi) {
  const double a = std::abs(psi);
  const bool big = a > kPio4;
  const double u = big ? (kPio2Hi - a) + kPio2Lo : a;
  const double z = u * u;
  double pc = kCosC[7], ps = kSinC[7];
  for (int i = 6; i >= 0; --i) {
    pc = pc * z + kCosC[i];
    ps = ps * z + kSinC[i];
  }
  return big ? u + u * (z * ps) : 1.0 + z * pc;
}

// The integrands of the triangle mass (see triangle()), each for one abscissa.
// g(d^2 + s^2) = (1 - exp(-(d^2 + s^2) / 2)) / (d^2 + s^2), over s.
double inner_f(double d2, double s) {
  const double x = d2 + s * s;
  return x > 0.0 ? -expm1_neg(-0.5 * x) / x : 0.5;
}
// The same over w = 1 / s.
double outer_f(double d2, double w) { return -expm1_neg(-0.5 * (d2 + 1.0 / (w * w))) / (d2 * w * w + 1.0); }
// 1 - exp(-d^2 / (2 cos^2 psi)), over the angle psi.
double angular_f(double d2, double psi) {
  const double c = cos_half_pi(psi);
  return -expm1_neg(-0.5 * d2 / (c * c));
}

// The 8-point Gauss-Legendre rule for the integral of f(d2, .) over [lo, hi] (0 when the interval is empty), the
// weighted values summed in the order of the AVX2 version: (w0 f0 + w4 f4) + (w2 f2 + w6 f6) + ((w1 f1 + w5 f5) +
// (w3 f3 + w7 f7)).
template <double (*F)(double, double)>
double gauss_legendre(double d2, double lo, double hi) {
  if (!(hi > lo)) return 0.0;
  const double half = 0.5 * (hi - lo), mid = 0.5 * (hi + lo);
  double s[4];
  for (int j = 0; j < 4; ++j)
    s[j] = kWeight[j] * F(d2, half * kNode[j] + mid) + kWeight[j + 4] * F(d2, half * kNode[j + 4] + mid);
  return half * ((s[0] + s[2]) + (s[1] + s[3]));
}

#if PIP_HAVE_X86_DISPATCH
#define PIP_RISK_AVX2 __attribute__((target("avx2"), always_inline)) inline

PIP_RISK_AVX2 __m256d expm1_neg4(__m256d y) {
  y = _mm256_max_pd(y, _mm256_set1_pd(kExpMinArg));  // y > min ? y : min, as the scalar version
  const __m256d t = _mm256_add_pd(_mm256_mul_pd(y, _mm256_set1_pd(kLog2e)), _mm256_set1_pd(kRound));
  const __m256d k = _mm256_sub_pd(t, _mm256_set1_pd(kRound));
  const __m256d r = _mm256_sub_pd(_mm256_sub_pd(y, _mm256_mul_pd(k, _mm256_set1_pd(kLn2Hi))),
                                  _mm256_mul_pd(k, _mm256_set1_pd(kLn2Lo)));
  __m256d q = _mm256_set1_pd(kExpC[11]);
  for (int i = 10; i >= 0; --i) q = _mm256_add_pd(_mm256_mul_pd(q, r), _mm256_set1_pd(kExpC[i]));
  const __m256d em = _mm256_add_pd(r, _mm256_mul_pd(_mm256_mul_pd(r, r), q));
  const __m256i bits = _mm256_add_epi64(_mm256_sub_epi64(_mm256_castpd_si256(t), _mm256_set1_epi64x(kRoundBits)),
                                        _mm256_set1_epi64x(1023));
  const __m256d scale = _mm256_castsi256_pd(_mm256_slli_epi64(bits, 52));
  return _mm256_add_pd(_mm256_mul_pd(scale, em), _mm256_sub_pd(scale, _mm256_set1_pd(1.0)));
}

PIP_RISK_AVX2 __m256d cos_half_pi4(__m256d psi) {
  const __m256d a = _mm256_andnot_pd(_mm256_set1_pd(-0.0), psi);
  const __m256d big = _mm256_cmp_pd(a, _mm256_set1_pd(kPio4), _CMP_GT_OQ);
  const __m256d far = _mm256_add_pd(_mm256_sub_pd(_mm256_set1_pd(kPio2Hi), a), _mm256_set1_pd(kPio2Lo));
  const __m256d u = _mm256_blendv_pd(a, far, big);
  const __m256d z = _mm256_mul_pd(u, u);
  __m256d pc = _mm256_set1_pd(kCosC[7]), ps = _mm256_set1_pd(kSinC[7]);
  for (int i = 6; i >= 0; --i) {
    pc = _mm256_add_pd(_mm256_mul_pd(pc, z), _mm256_set1_pd(kCosC[i]));
    ps = _mm256_add_pd(_mm256_mul_pd(ps, z), _mm256_set1_pd(kSinC[i]));
  }
  const __m256d sin_u = _mm256_add_pd(u, _mm256_mul_pd(u, _mm256_mul_pd(z, ps)));
  const __m256d cos_u = _mm256_add_pd(_mm256_set1_pd(1.0), _mm256_mul_pd(z, pc));
  return _mm256_blendv_pd(cos_u, sin_u, big);
}

PIP_RISK_AVX2 __m256d neg(__m256d x) { return _mm256_xor_pd(x, _mm256_set1_pd(-0.0)); }

PIP_RISK_AVX2 __m256d inner_f4(__m256d d2, __m256d s) {
  const __m256d x = _mm256_add_pd(d2, _mm256_mul_pd(s, s));
  const __m256d v = _mm256_div_pd(neg(expm1_neg4(_mm256_mul_pd(_mm256_set1_pd(-0.5), x))), x);
  return _mm256_blendv_pd(_mm256_set1_pd(0.5), v, _mm256_cmp_pd(x, _mm256_setzero_pd(), _CMP_GT_OQ));
}

PIP_RISK_AVX2 __m256d outer_f4(__m256d d2, __m256d w) {
  const __m256d ww = _mm256_mul_pd(w, w);
  const __m256d arg = _mm256_mul_pd(_mm256_set1_pd(-0.5), _mm256_add_pd(d2, _mm256_div_pd(_mm256_set1_pd(1.0), ww)));
  const __m256d den = _mm256_add_pd(_mm256_mul_pd(_mm256_mul_pd(d2, w), w), _mm256_set1_pd(1.0));
  return _mm256_div_pd(neg(expm1_neg4(arg)), den);
}

PIP_RISK_AVX2 __m256d angular_f4(__m256d d2, __m256d psi) {
  const __m256d c = cos_half_pi4(psi);
  return neg(expm1_neg4(_mm256_div_pd(_mm256_mul_pd(_mm256_set1_pd(-0.5), d2), _mm256_mul_pd(c, c))));
}

// gauss_legendre with the 8 abscissas in two vectors (the same operations and order of sums).
template <__m256d (*F)(__m256d, __m256d)>
__attribute__((target("avx2"))) double gauss_legendre_avx2(double d2, double lo, double hi) {
  if (!(hi > lo)) return 0.0;
  const double half = 0.5 * (hi - lo), mid = 0.5 * (hi + lo);
  const __m256d vh = _mm256_set1_pd(half), vm = _mm256_set1_pd(mid), vd2 = _mm256_set1_pd(d2);
  const __m256d x0 = _mm256_add_pd(_mm256_mul_pd(vh, _mm256_loadu_pd(kNode)), vm);
  const __m256d x1 = _mm256_add_pd(_mm256_mul_pd(vh, _mm256_loadu_pd(kNode + 4)), vm);
  const __m256d s = _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(kWeight), F(vd2, x0)),
                                  _mm256_mul_pd(_mm256_loadu_pd(kWeight + 4), F(vd2, x1)));
  const __m128d pair = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd(s, 1));  // s0 + s2, s1 + s3
  return half * _mm_cvtsd_f64(_mm_add_sd(pair, _mm_unpackhi_pd(pair, pair)));
}
#undef PIP_RISK_AVX2
#endif

// The three quadratures, the scalar versions or the AVX2 ones (the same results).
struct Quadrature {
  double (*inner)(double, double, double);
  double (*outer)(double, double, double);
  double (*angular)(double, double, double);
};

// risk_path's limit: whether the AVX2 quadrature may be used (a test hook; both give the same results).
std::atomic<bool> g_allow_avx2{true};

bool avx2_quadrature() {
#if PIP_HAVE_X86_DISPATCH
  return g_allow_avx2.load(std::memory_order_relaxed) && __builtin_cpu_supports("avx2");
#else
  return false;
#endif
}

Quadrature pick_quadrature() {
#if PIP_HAVE_X86_DISPATCH
  if (avx2_quadrature())
    return {gauss_legendre_avx2<inner_f4>, gauss_legendre_avx2<outer_f4>, gauss_legendre_avx2<angular_f4>};
#endif
  return {gauss_legendre<inner_f>, gauss_legendre<outer_f>, gauss_legendre<angular_f>};
}

// Standard normal mass of the triangle (0, d n + a t, d n + b t), a < b, d >= 0: the origin at distance d from
// the edge's line, a and b the edge's ends along it.
double triangle(const Quadrature& q, double d, double a, double b) {
  const double d2 = d * d;
  if (d >= kAngle) {  // (the angles only here: near the edge they are not needed)
    const double pa = std::atan2(a, d), pb = std::atan2(b, d);
    if (d >= kFar) return (pb - pa) / kTwoPi;
    if (pa < 0.0 && pb > 0.0) return (q.angular(d2, pa, 0.0) + q.angular(d2, 0.0, pb)) / kTwoPi;
    return q.angular(d2, pa, pb) / kTwoPi;
  }
  double sum = q.inner(d2, std::max(a, -kInner), std::min(b, kInner));
  if (b > kInner) sum += q.outer(d2, 1.0 / b, 1.0 / std::max(a, kInner));
  if (a < -kInner) sum += q.outer(d2, -1.0 / a, -1.0 / std::min(b, -kInner));
  return d * sum / kTwoPi;
}

// Whitening of a bivariate Gaussian: z = L^-1 (p - mu), L the Cholesky factor of the covariance.
struct Whiten {
  double sx, sy, rho, q;
  Whiten(double sigma_x, double sigma_y, double r)
      : sx(std::min(std::max(sigma_x, kMinSigma), kMaxSigma)),
        sy(std::min(std::max(sigma_y, kMinSigma), kMaxSigma)),
        rho(std::min(std::max(r, -kMaxRho), kMaxRho)),
        q(std::sqrt(1.0 - rho * rho)) {}
  void apply(double px, double py, double& zx, double& zy) const {
    zx = px / sx;
    zy = (py - rho * sy * zx) / (sy * q);
  }
  //! Standard deviation along the unit vector (nx, ny).
  double along(double nx, double ny) const {
    const double v = nx * sx * (nx * sx) + ny * sy * (ny * sy) + 2.0 * rho * (nx * sx) * (ny * sy);
    return std::sqrt(std::max(v, 0.0));
  }
};

// A box about the origin: axes u = (c, s), v = (-s, c), half extents (hl, hw).
struct Box {
  double c, s, hl, hw;
};

// Signed mass contributions of the edges of A + B whose outward normals are +-w, w an axis of box X (half extent
// h along w, h2 along its other axis), Y the other box; tie: which way Y's corner goes along the edge when Y's face
// is parallel (-1 for X = a, +1 for X = b, so that the two parallel faces' edges tile the sum's edge).
double edges(const Quadrature& q, const Whiten& g, double mx, double my, double wx, double wy, double h, double h2,
             const Box& y, double tie) {
  double sum = 0.0;
  for (double sign = -1.0; sign <= 1.0; sign += 2.0) {
    const double nx = sign * wx, ny = sign * wy;
    const double tx = -ny, ty = nx;
    // Y's support corner in direction n.
    const double du = nx * y.c + ny * y.s, dv = ny * y.c - nx * y.s;
    const double su = du > 0.0 ? 1.0 : du < 0.0 ? -1.0 : tie * ((tx * y.c + ty * y.s) > 0.0 ? 1.0 : -1.0);
    const double sv = dv > 0.0 ? 1.0 : dv < 0.0 ? -1.0 : tie * ((ty * y.c - tx * y.s) > 0.0 ? 1.0 : -1.0);
    const double cx = su * y.hl * y.c - sv * y.hw * y.s, cy = su * y.hl * y.s + sv * y.hw * y.c;
    const double fx = h * nx + cx, fy = h * ny + cy;
    double px, py, qx, qy;
    g.apply(fx - h2 * tx - mx, fy - h2 * ty - my, px, py);
    g.apply(fx + h2 * tx - mx, fy + h2 * ty - my, qx, qy);
    const double ex = qx - px, ey = qy - py;
    const double len = std::sqrt(ex * ex + ey * ey);
    if (!(len > 0.0)) continue;
    const double cross = px * qy - py * qx;
    const double d = std::abs(cross) / len;
    const double a = (px * ex + py * ey) / len, b = (qx * ex + qy * ey) / len;
    const double m = triangle(q, d, a, b);
    sum += cross > 0.0 ? m : cross < 0.0 ? -m : 0.0;
  }
  return sum;
}

// Probability that b's centre, N((mx, my), cov) relative to a's centre, puts the boxes in overlap.
double pair_probability(const Quadrature& q, const Box& a, const Box& b, double mx, double my, const Whiten& g) {
  // Rejects on the four separating axes: mean beyond an axis' slab by kFar sigma -> 0, inside all by kFar -> 1.
  const double K = std::abs(a.c * b.c + a.s * b.s), J = std::abs(a.c * b.s - a.s * b.c);
  const double axis[4][3] = {{a.c, a.s, a.hl + (b.hl * K + b.hw * J)},
                             {-a.s, a.c, a.hw + (b.hl * J + b.hw * K)},
                             {b.c, b.s, b.hl + (a.hl * K + a.hw * J)},
                             {-b.s, b.c, b.hw + (a.hl * J + a.hw * K)}};
  bool deep = true;
  for (const auto& n : axis) {
    const double off = std::abs(mx * n[0] + my * n[1]) - n[2];
    const double sd = kFar * g.along(n[0], n[1]);
    if (off > sd) return 0.0;
    deep = deep && off < -sd;
  }
  if (deep) return 1.0;
  double p = edges(q, g, mx, my, a.c, a.s, a.hl, a.hw, b, -1.0) + edges(q, g, mx, my, -a.s, a.c, a.hw, a.hl, b, -1.0) +
             edges(q, g, mx, my, b.c, b.s, b.hl, b.hw, a, 1.0) + edges(q, g, mx, my, -b.s, b.c, b.hw, b.hl, a, 1.0);
  return std::min(std::max(p, 0.0), 1.0);
}

using detail::cos_sin;

void check_inputs(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                  const RefMatD& b_cov, Index steps, bool per_plan) {
  const Index rows = detail::check_box_pairs(a_poses, a_size, b_poses, b_size, steps, per_plan);
  if (b_cov.rows() != rows) {
    if (per_plan)
      fail("`b_cov` has ", b_cov.rows(), " rows; expected P x M = ", a_poses.rows(), " x ", b_size.rows(), " = ", rows);
    fail("`b_cov` has ", b_cov.rows(), " rows; expected M = ", b_size.rows(), " (one per row of `b_size`)");
  }
  if (b_cov.cols() != 3 * steps)
    fail("`b_cov` has ", b_cov.cols(), " columns; expected ", steps,
         " steps x 3 (sigma_x, sigma_y, rho) = ", 3 * steps);
  for (const auto& [name, size] : {std::pair<const char*, const RefMatD*>{"a_size", &a_size}, {"b_size", &b_size}})
    for (Index i = 0; i < size->rows(); ++i)
      for (Index j = 0; j < size->cols(); ++j)
        if (!((*size)(i, j) <= kMaxBoxSize))
          fail("`", name, "` has ", (*size)(i, j), " m at [", i, ", ", j, "]; box sizes above ", kMaxBoxSize,
               " m are not supported");
  require_finite("b_cov", b_cov);
  for (Index i = 0; i < rows; ++i)
    for (Index t = 0; t < steps; ++t) {
      const double sx = b_cov(i, 3 * t), sy = b_cov(i, 3 * t + 1), r = b_cov(i, 3 * t + 2);
      if (!(sx >= 0.0 && sy >= 0.0)) fail("`b_cov` has a negative sigma at row ", i, ", step ", t);
      if (!(r >= -1.0 && r <= 1.0)) fail("`b_cov` has rho = ", r, " outside [-1, 1] at row ", i, ", step ", t);
    }
}

// Rows [p0, p1) of collision_probability's output (the plans p0 .. p1 - 1), written into `out` with the quadrature
// `q`; `ac` and `as`: room for T values each (allocated by the caller: nothing here throws, as a thread of its own
// must not).
void probability_rows(const Quadrature& q, const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses,
                      const RefMatD& b_size, const RefMatD& b_cov, Index T, bool per_plan, Index p0, Index p1,
                      double* ac, double* as, MatD& out) noexcept {
  const Index M = b_size.rows();
  for (Index p = p0; p < p1; ++p) {
    const Index sa = a_size.rows() == 1 ? 0 : p;
    const double hla = 0.5 * a_size(sa, 0), hwa = 0.5 * a_size(sa, 1), ra = std::sqrt(hla * hla + hwa * hwa);
    const double* ap = a_poses.row(p).data();
    for (Index t = 0; t < T; ++t) cos_sin(ap[3 * t + 2], ac[t], as[t]);
    for (Index m = 0; m < M; ++m) {
      const Index row = per_plan ? p * M + m : m;
      const double hlb = 0.5 * b_size(m, 0), hwb = 0.5 * b_size(m, 1);
      const double reach = ra + std::sqrt(hlb * hlb + hwb * hwb);
      const double* bp = b_poses.row(row).data();
      const double* cov = b_cov.row(row).data();
      for (Index t = 0; t < T; ++t) {
        const double mx = bp[3 * t] - ap[3 * t], my = bp[3 * t + 1] - ap[3 * t + 1];
        // Bounding circles: the mean farther than kFar times the largest standard deviation (at most |sigma|)
        // beyond them -> 0 (the axis test below would say so too, at a higher cost).
        const double sx = std::min(std::max(cov[3 * t], kMinSigma), kMaxSigma);
        const double sy = std::min(std::max(cov[3 * t + 1], kMinSigma), kMaxSigma);
        const double gap = std::sqrt(mx * mx + my * my) - reach;
        if (gap > 0.0 && gap * gap > kFar * kFar * (sx * sx + sy * sy)) continue;
        double bc, bs;
        cos_sin(bp[3 * t + 2], bc, bs);
        const Whiten g(cov[3 * t], cov[3 * t + 1], cov[3 * t + 2]);
        out(p, m * T + t) = pair_probability(q, {ac[t], as[t], hla, hwa}, {bc, bs, hlb, hwb}, mx, my, g);
      }
    }
  }
}

}  // namespace

MatD collision_probability(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                           const RefMatD& b_cov, Index steps, bool per_plan, Index threads) {
  if (threads < 1 || threads > kMaxThreads) fail("`threads` must be in [1, ", kMaxThreads, "], got ", threads);
  check_inputs(a_poses, a_size, b_poses, b_size, b_cov, steps, per_plan);
  const Index P = a_poses.rows(), M = b_size.rows(), T = steps;
  require_allocatable("collision_probability output (P x M x T)", P, checked_mul("M x T", M, T), sizeof(double));
  MatD out = MatD::Zero(P, M * T);
  if (P == 0 || M == 0 || T == 0) return out;
  // Each thread takes a contiguous block of plans (rows of `out`: no two write the same entry), so the result does
  // not depend on `threads`. Small problems stay on the calling thread (starting one costs tens of microseconds).
  const Index pairs = checked_mul("P x M x T", P, M * T);
  const Index n = std::min({threads, P, std::max<Index>(1, pairs / kPairsPerThread)});
  std::vector<double> scratch(static_cast<std::size_t>(2 * n * T));  // each thread's cos and sin of a's steps
  const Quadrature q = pick_quadrature();  // once: every thread uses the same (both give the same bits anyway)
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(n));
  Index p0 = 0;
  for (Index k = 1; k < n; ++k) {
    const Index p1 = P * k / n;
    double* ac = scratch.data() + 2 * k * T;
    try {
      pool.emplace_back(probability_rows, std::cref(q), std::cref(a_poses), std::cref(a_size), std::cref(b_poses),
                        std::cref(b_size), std::cref(b_cov), T, per_plan, p0, p1, ac, ac + T, std::ref(out));
    } catch (const std::system_error&) {
      break;  // no thread to be had: the calling thread does the rest
    }
    p0 = p1;
  }
  probability_rows(q, a_poses, a_size, b_poses, b_size, b_cov, T, per_plan, p0, P, scratch.data(), scratch.data() + T,
                   out);
  for (auto& th : pool) th.join();
  return out;
}

std::string risk_path(const std::string& limit) {
  if (limit == "portable" || limit == "avx2")
    g_allow_avx2.store(limit == "avx2", std::memory_order_relaxed);
  else if (!limit.empty())
    fail("`limit` must be \"portable\" or \"avx2\", got \"", limit, "\"");
  return avx2_quadrature() ? "avx2" : "portable";
}

}  // namespace pip
