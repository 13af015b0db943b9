#include "pip/risk.hpp"

#include "pip/collision.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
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

// The 8-point Gauss-Legendre rule for the integral of f over [lo, hi] (0 when the interval is empty).
template <class F>
double gauss_legendre(double lo, double hi, F f) {
  if (!(hi > lo)) return 0.0;
  const double half = 0.5 * (hi - lo), mid = 0.5 * (hi + lo);
  double sum = 0.0;
  for (int i = 0; i < 8; ++i) sum += kWeight[i] * f(half * kNode[i] + mid);
  return half * sum;
}

// g(d^2 + s^2) = (1 - exp(-(d^2 + s^2) / 2)) / (d^2 + s^2), integrated over s in [lo, hi].
double inner(double d2, double lo, double hi) {
  return gauss_legendre(lo, hi, [d2](double s) {
    const double x = d2 + s * s;
    return x > 0.0 ? -std::expm1(-0.5 * x) / x : 0.5;
  });
}

// The same integral over s in [1 / hi, 1 / lo] (0 < lo < hi: 1 / s in [lo, hi]), in w = 1 / s.
double outer(double d2, double lo, double hi) {
  return gauss_legendre(lo, hi,
                        [d2](double w) { return -std::expm1(-0.5 * (d2 + 1.0 / (w * w))) / (d2 * w * w + 1.0); });
}

// 1 - exp(-d^2 / (2 cos^2 psi)) integrated over psi in [lo, hi].
double angular(double d2, double lo, double hi) {
  return gauss_legendre(lo, hi, [d2](double psi) {
    const double c = std::cos(psi);
    return -std::expm1(-0.5 * d2 / (c * c));
  });
}

// Standard normal mass of the triangle (0, d n + a t, d n + b t), a < b, d >= 0: the origin at distance d from
// the edge's line, a and b the edge's ends along it.
double triangle(double d, double a, double b) {
  const double d2 = d * d;
  if (d >= kAngle) {  // (the angles only here: near the edge they are not needed)
    const double pa = std::atan2(a, d), pb = std::atan2(b, d);
    if (d >= kFar) return (pb - pa) / kTwoPi;
    if (pa < 0.0 && pb > 0.0) return (angular(d2, pa, 0.0) + angular(d2, 0.0, pb)) / kTwoPi;
    return angular(d2, pa, pb) / kTwoPi;
  }
  double sum = inner(d2, std::max(a, -kInner), std::min(b, kInner));
  if (b > kInner) sum += outer(d2, 1.0 / b, 1.0 / std::max(a, kInner));
  if (a < -kInner) sum += outer(d2, -1.0 / a, -1.0 / std::min(b, -kInner));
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
double edges(const Whiten& g, double mx, double my, double wx, double wy, double h, double h2, const Box& y,
             double tie) {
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
    const double m = triangle(d, a, b);
    sum += cross > 0.0 ? m : cross < 0.0 ? -m : 0.0;
  }
  return sum;
}

// Probability that b's centre, N((mx, my), cov) relative to a's centre, puts the boxes in overlap.
double pair_probability(const Box& a, const Box& b, double mx, double my, const Whiten& g) {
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
  double p = edges(g, mx, my, a.c, a.s, a.hl, a.hw, b, -1.0) + edges(g, mx, my, -a.s, a.c, a.hw, a.hl, b, -1.0) +
             edges(g, mx, my, b.c, b.s, b.hl, b.hw, a, 1.0) + edges(g, mx, my, -b.s, b.c, b.hw, b.hl, a, 1.0);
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

// Rows [p0, p1) of collision_probability's output (the plans p0 .. p1 - 1), written into `out`; `ac` and `as`:
// room for T values each (allocated by the caller: nothing here throws, as a thread of its own must not).
void probability_rows(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                      const RefMatD& b_cov, Index T, bool per_plan, Index p0, Index p1, double* ac, double* as,
                      MatD& out) noexcept {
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
        out(p, m * T + t) = pair_probability({ac[t], as[t], hla, hwa}, {bc, bs, hlb, hwb}, mx, my, g);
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
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(n));
  Index p0 = 0;
  for (Index k = 1; k < n; ++k) {
    const Index p1 = P * k / n;
    double* ac = scratch.data() + 2 * k * T;
    try {
      pool.emplace_back(probability_rows, std::cref(a_poses), std::cref(a_size), std::cref(b_poses), std::cref(b_size),
                        std::cref(b_cov), T, per_plan, p0, p1, ac, ac + T, std::ref(out));
    } catch (const std::system_error&) {
      break;  // no thread to be had: the calling thread does the rest
    }
    p0 = p1;
  }
  probability_rows(a_poses, a_size, b_poses, b_size, b_cov, T, per_plan, p0, P, scratch.data(), scratch.data() + T,
                   out);
  for (auto& th : pool) th.join();
  return out;
}

}  // namespace pip
