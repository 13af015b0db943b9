#include "pip/collision.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "pip/simd.hpp"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace pip {
namespace {

// The bounding-circle and chunk-box rejects are padded so that they never drop a box pair that the separating-axis
// test accepts: the test's rounding is ~1e-16 relative to the offsets, extents and coordinates involved, far inside
// 1e-9; the absolute 1e-150 keeps squared radii clear of underflow. The NumPy twin runs the test alone, so the
// rejects change the speed, never the result.
constexpr double kPadRel = 1e-9;
constexpr double kPadAbs = 1e-150;
constexpr double kSqrt2 = 1.4142135623730951;
constexpr Index kChunk = 4;  // steps per chunk bounding box

inline double padded(double radius) { return radius * (1.0 + kPadRel) + kPadAbs; }

// |(a, b)| for the padded rejects: sqrt(a^2 + b^2) is within an ulp of std::hypot's (far inside the 1e-9 padding)
// at a fraction of its cost; a square that underflows leaves a radius below 1e-154, inside the absolute padding,
// and one that overflows an infinite radius, which rejects nothing.
inline double norm2(double a, double b) { return std::sqrt(a * a + b * b); }

using detail::cos_sin;

// Closed separating-axis test of two oriented boxes; (dx, dy) = centre of b - centre of a, (c, s) = cos and sin of
// the heading, (hl, hw) = half length and half width. With u = (c, s), v = (-s, c): |u_a.u_b| = |v_a.v_b| = K and
// |u_a.v_b| = |v_a.u_b| = J (exactly, in floating point too), so two products serve all eight projections of the
// extents. The NumPy twin evaluates the same expressions in the same order: bit-for-bit parity.
inline bool sat_overlap(double dx, double dy, double ca, double sa, double hla, double hwa, double cb, double sb,
                        double hlb, double hwb) {
  const double K = std::abs(ca * cb + sa * sb);
  const double J = std::abs(ca * sb - sa * cb);
  return std::abs(dx * ca + dy * sa) <= hla + (hlb * K + hwb * J) &&
         std::abs(dy * ca - dx * sa) <= hwa + (hlb * J + hwb * K) &&
         std::abs(dx * cb + dy * sb) <= hlb + (hla * K + hwa * J) &&
         std::abs(dy * cb - dx * sb) <= hwb + (hla * J + hwa * K);
}

// Per-step geometry of a set of box tracks, one block per track, structure of arrays: x, y, padded bounding
// radius, cos, sin, half length, half width (T each), then per chunk of kChunk steps the padded bounding box
// (x_lo, x_hi, y_lo, y_hi) of the step circles.
class Tracks {
 public:
  Tracks(Index count, Index steps)
      : T_(steps),
        chunks_((steps + kChunk - 1) / kChunk),
        stride_(checked_add("track geometry per box", checked_mul("track geometry per box", 7, T_),
                            checked_mul("track geometry per box", 4, chunks_))),
        data_(allocation(count, stride_)) {}

  static std::size_t allocation(Index count, Index stride) {
    require_allocatable("first_collision track geometry", count, stride, sizeof(double));
    return static_cast<std::size_t>(count * stride);
  }

  Index chunks() const { return chunks_; }
  Index steps() const { return T_; }
  const double* block(Index i) const { return data_.data() + i * stride_; }

  //! Track i from a row of T poses, the half extents and, if not null, the margins: T added to both extents, or
  //! (per_axis) 2T, (length margin, width margin) per step.
  void set(Index i, const double* pose, double hl0, double hw0, const double* margin, bool per_axis) {
    double* x = data_.data() + i * stride_;
    double *y = x + T_, *r = x + 2 * T_, *c = x + 3 * T_, *s = x + 4 * T_, *hl = x + 5 * T_, *hw = x + 6 * T_;
    double* box = x + 7 * T_;
    for (Index t = 0; t < T_; ++t) {
      const double ml = margin ? margin[per_axis ? 2 * t : t] : 0.0;
      const double mw = margin ? margin[per_axis ? 2 * t + 1 : t] : 0.0;
      x[t] = pose[3 * t];
      y[t] = pose[3 * t + 1];
      cos_sin(pose[3 * t + 2], c[t], s[t]);
      hl[t] = hl0 + ml;
      hw[t] = hw0 + mw;
      r[t] = padded(norm2(hl[t], hw[t]));
    }
    for (Index k = 0; k < chunks_; ++k) {
      double xl = std::numeric_limits<double>::infinity(), xh = -xl, yl = xl, yh = -xl;
      for (Index t = k * kChunk; t < std::min(T_, (k + 1) * kChunk); ++t) {
        xl = std::min(xl, x[t] - r[t]);
        xh = std::max(xh, x[t] + r[t]);
        yl = std::min(yl, y[t] - r[t]);
        yh = std::max(yh, y[t] + r[t]);
      }
      // Widen by the rounding of the coordinates themselves (large map coordinates, small boxes).
      const double wx = kPadRel * std::max(std::abs(xl), std::abs(xh)) + kPadAbs;
      const double wy = kPadRel * std::max(std::abs(yl), std::abs(yh)) + kPadAbs;
      box[4 * k] = xl - wx;
      box[4 * k + 1] = xh + wx;
      box[4 * k + 2] = yl - wy;
      box[4 * k + 3] = yh + wy;
    }
  }

 private:
  Index T_, chunks_, stride_;
  std::vector<double> data_;
};

// First overlapping step of two tracks within chunk k, or -1: step circles, then the separating-axis test.
PIP_ALWAYS_INLINE Index first_hit_in_chunk(const double* a, const double* b, Index T, Index k) {
  const double *ax = a, *ay = a + T, *ar = a + 2 * T, *ac = a + 3 * T, *as = a + 4 * T, *ahl = a + 5 * T,
               *ahw = a + 6 * T;
  const double *bx = b, *by = b + T, *br = b + 2 * T, *bc = b + 3 * T, *bs = b + 4 * T, *bhl = b + 5 * T,
               *bhw = b + 6 * T;
  const Index end = std::min(T, (k + 1) * kChunk);
  for (Index t = k * kChunk; t < end; ++t) {
    const double dx = bx[t] - ax[t], dy = by[t] - ay[t], R = ar[t] + br[t];
    if (dx * dx + dy * dy > R * R) continue;
    if (sat_overlap(dx, dy, ac[t], as[t], ahl[t], ahw[t], bc[t], bs[t], bhl[t], bhw[t])) return t;
  }
  return -1;
}

// The chunk boxes of the shared tracks by chunk, structure of arrays: x_lo, x_hi, y_lo, y_hi of chunk k of track m
// at [k * M + m] of each.
struct ChunkBoxes {
  std::vector<double> xl, xh, yl, yh;
  ChunkBoxes(const Tracks& b, Index M) {
    const Index C = b.chunks();
    for (std::vector<double>* v : {&xl, &xh, &yl, &yh}) v->resize(static_cast<std::size_t>(C * M));
    for (Index m = 0; m < M; ++m) {
      const double* box = b.block(m) + b.steps() * 7;
      for (Index k = 0; k < C; ++k) {
        const std::size_t i = static_cast<std::size_t>(k * M + m);
        xl[i] = box[4 * k];
        xh[i] = box[4 * k + 1];
        yl[i] = box[4 * k + 2];
        yh[i] = box[4 * k + 3];
      }
    }
  }
};

// mask[m] gets bit (k - k0) for every chunk k in [k0, k1) (k1 - k0 <= 64) whose box, (x_lo, x_hi, y_lo, y_hi) of
// plan a at abox + 4k, meets track m's: one branch-free pass over the M tracks per chunk, which vectorises.
PIP_MULTIVERSION void chunk_masks(const double* __restrict abox, const ChunkBoxes& cb, Index M, Index k0, Index k1,
                                  std::uint64_t* __restrict mask) {
  for (Index m = 0; m < M; ++m) mask[m] = 0;
  for (Index k = k0; k < k1; ++k) {
    const double pxl = abox[4 * k], pxh = abox[4 * k + 1], pyl = abox[4 * k + 2], pyh = abox[4 * k + 3];
    const double* __restrict xl = cb.xl.data() + k * M;
    const double* __restrict xh = cb.xh.data() + k * M;
    const double* __restrict yl = cb.yl.data() + k * M;
    const double* __restrict yh = cb.yh.data() + k * M;
    const std::uint64_t bit = std::uint64_t{1} << (k - k0);
    for (Index m = 0; m < M; ++m) {
      const bool meet = (pxh >= xl[m]) & (xh[m] >= pxl) & (pyh >= yl[m]) & (yh[m] >= pyl);
      mask[m] |= meet ? bit : std::uint64_t{0};
    }
  }
}

#if defined(__SSE2__)
// chunk_masks with SSE2 intrinsics, two tracks a step (the compiler leaves the baseline version scalar): the same
// masks.
void chunk_masks_sse2(const double* __restrict abox, const ChunkBoxes& cb, Index M, Index k0, Index k1,
                      std::uint64_t* __restrict mask) {
  for (Index m = 0; m < M; ++m) mask[m] = 0;
  const Index M2 = M - M % 2;
  for (Index k = k0; k < k1; ++k) {
    const double pxl = abox[4 * k], pxh = abox[4 * k + 1], pyl = abox[4 * k + 2], pyh = abox[4 * k + 3];
    const __m128d vxl = _mm_set1_pd(pxl), vxh = _mm_set1_pd(pxh), vyl = _mm_set1_pd(pyl), vyh = _mm_set1_pd(pyh);
    const double* __restrict xl = cb.xl.data() + k * M;
    const double* __restrict xh = cb.xh.data() + k * M;
    const double* __restrict yl = cb.yl.data() + k * M;
    const double* __restrict yh = cb.yh.data() + k * M;
    const std::uint64_t bit = std::uint64_t{1} << (k - k0);
    const __m128i vbit = _mm_set1_epi64x(static_cast<long long>(bit));
    for (Index m = 0; m < M2; m += 2) {
      const __m128d meet =
          _mm_and_pd(_mm_and_pd(_mm_cmpge_pd(vxh, _mm_loadu_pd(xl + m)), _mm_cmpge_pd(_mm_loadu_pd(xh + m), vxl)),
                     _mm_and_pd(_mm_cmpge_pd(vyh, _mm_loadu_pd(yl + m)), _mm_cmpge_pd(_mm_loadu_pd(yh + m), vyl)));
      __m128i* out = reinterpret_cast<__m128i*>(mask + m);
      _mm_storeu_si128(out, _mm_or_si128(_mm_loadu_si128(out), _mm_and_si128(_mm_castpd_si128(meet), vbit)));
    }
    for (Index m = M2; m < M; ++m) {
      const bool meet = (pxh >= xl[m]) & (xh[m] >= pxl) & (pyh >= yl[m]) & (yh[m] >= pyl);
      mask[m] |= meet ? bit : std::uint64_t{0};
    }
  }
}
#endif

using ChunkMasksFn = void (*)(const double*, const ChunkBoxes&, Index, Index, Index, std::uint64_t*);

// The compiler's vectorised chunk_masks where AVX2 (or better) runs it, else the SSE2 one on x86-64.
ChunkMasksFn pick_chunk_masks() {
#if PIP_HAVE_X86_DISPATCH
  if (__builtin_cpu_supports("avx2")) return chunk_masks;
#endif
#if defined(__SSE2__)
  return chunk_masks_sse2;
#else
  return chunk_masks;
#endif
}

void check_inputs(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                  const RefMatD& b_inflate, Index steps, bool per_plan) {
  const Index rows = detail::check_box_pairs(a_poses, a_size, b_poses, b_size, steps, per_plan);
  if (b_inflate.rows() != 0 || b_inflate.cols() != 0) {
    require_size("b_inflate", b_inflate.rows(), rows, "rows");
    if (b_inflate.cols() != steps && b_inflate.cols() != 2 * steps)
      fail("`b_inflate` has ", b_inflate.cols(), " columns; expected ", steps, " (one margin per step) or ", 2 * steps,
           " (length and width margins per step)");
  }
  require_finite("b_inflate", b_inflate);
  for (Index i = 0; i < b_inflate.rows(); ++i)
    for (Index j = 0; j < b_inflate.cols(); ++j)
      if (!(b_inflate(i, j) >= 0.0)) fail("`b_inflate` must be >= 0, got ", b_inflate(i, j), " at [", i, ", ", j, "]");
}

}  // namespace

namespace detail {

namespace {
void check_sizes(const char* name, const RefMatD& size) {
  require_finite(name, size);
  for (Index i = 0; i < size.rows(); ++i)
    for (Index j = 0; j < 2; ++j)
      if (!(size(i, j) > 0.0)) fail("`", name, "` must be > 0, got ", size(i, j), " at [", i, ", ", j, "]");
}
}  // namespace

Index check_box_pairs(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                      Index steps, bool per_plan) {
  constexpr Index kMax = std::numeric_limits<Index>::max();
  if (steps < 0 || steps > kMax / 3) fail("`steps` must be in [0, ", kMax / 3, "], got ", steps);
  const Index P = a_poses.rows(), M = b_size.rows();
  if (a_poses.cols() != 3 * steps)
    fail("`a_poses` has ", a_poses.cols(), " columns; expected ", steps, " steps x 3 (x, y, heading) = ", 3 * steps);
  if (a_size.cols() != 2) fail("`a_size` has ", a_size.cols(), " columns; expected 2 (length, width)");
  if (a_size.rows() != 1 && a_size.rows() != P)
    fail("`a_size` has ", a_size.rows(), " rows; expected 1 (shared) or ", P, " (one per plan)");
  if (b_size.cols() != 2) fail("`b_size` has ", b_size.cols(), " columns; expected 2 (length, width)");
  if (per_plan && M != 0 && P > kMax / M) fail("P x M = ", P, " x ", M, " is too large");
  const Index rows = per_plan ? P * M : M;
  if (b_poses.rows() != rows) {
    if (per_plan) fail("`b_poses` has ", b_poses.rows(), " rows; expected P x M = ", P, " x ", M, " = ", rows);
    fail("`b_poses` has ", b_poses.rows(), " rows; expected M = ", M, " (one per row of `b_size`)");
  }
  if (b_poses.cols() != 3 * steps)
    fail("`b_poses` has ", b_poses.cols(), " columns; expected ", steps, " steps x 3 (x, y, heading) = ", 3 * steps);
  require_finite("a_poses", a_poses);
  require_finite("b_poses", b_poses);
  check_sizes("a_size", a_size);
  check_sizes("b_size", b_size);
  return rows;
}

}  // namespace detail

MatI first_collision(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                     const RefMatD& b_inflate, Index steps, bool per_plan) {
  check_inputs(a_poses, a_size, b_poses, b_size, b_inflate, steps, per_plan);
  const Index P = a_poses.rows(), M = b_size.rows(), T = steps;
  const bool inflate = b_inflate.size() > 0;
  const bool per_axis = inflate && b_inflate.cols() == 2 * T && T > 0;
  require_allocatable("first_collision output (P x M)", P, M, sizeof(Index));
  MatI out = MatI::Constant(P, M, -1);
  if (P == 0 || M == 0 || T == 0) return out;

  // cos/sin, half extents and radii once per box-step of the plans.
  Tracks a(P, T);
  for (Index p = 0; p < P; ++p) {
    const Index s = a_size.rows() == 1 ? 0 : p;
    a.set(p, a_poses.row(p).data(), 0.5 * a_size(s, 0), 0.5 * a_size(s, 1), nullptr, false);
  }

  if (!per_plan) {
    // Shared others: their geometry once too; then plan-major, vehicle by vehicle over the steps (the M tracks,
    // 7 doubles per step, stay in cache while one plan's block is reused M times).
    Tracks b(M, T);
    for (Index m = 0; m < M; ++m)
      b.set(m, b_poses.row(m).data(), 0.5 * b_size(m, 0), 0.5 * b_size(m, 1),
            inflate ? b_inflate.row(m).data() : nullptr, per_axis);
    // Per plan and group of up to 64 chunks, the chunk boxes against all M tracks at once (a bit mask per track);
    // the steps of meeting chunks only then, in time order, first hit kept.
    const ChunkBoxes cb(b, M);
    static const ChunkMasksFn masks = pick_chunk_masks();
    std::vector<std::uint64_t> mask(static_cast<std::size_t>(M));
    const Index C = a.chunks();
    for (Index p = 0; p < P; ++p) {
      const double* ap = a.block(p);
      for (Index k0 = 0; k0 < C; k0 += 64) {
        const Index k1 = std::min(C, k0 + 64);
        masks(ap + 7 * T, cb, M, k0, k1, mask.data());
        for (Index m = 0; m < M; ++m) {
          std::uint64_t bits = mask[static_cast<std::size_t>(m)];
          if (bits == 0 || out(p, m) >= 0) continue;
          const double* bm = b.block(m);
          for (; bits != 0; bits &= bits - 1) {
            const Index hit = first_hit_in_chunk(ap, bm, T, k0 + __builtin_ctzll(bits));
            if (hit >= 0) {
              out(p, m) = hit;
              break;
            }
          }
        }
      }
    }
    return out;
  }

  // Per-plan others: every box-step of b is seen once, so its cos/sin is computed only where the bounding circles
  // meet; the inflated radius is bounded by |(hl, hw)| + |(length margin, width margin)| (triangle inequality).
  std::vector<double> hl0(M), hw0(M), r0(M);
  for (Index m = 0; m < M; ++m) {
    hl0[m] = 0.5 * b_size(m, 0);
    hw0[m] = 0.5 * b_size(m, 1);
    r0[m] = norm2(hl0[m], hw0[m]);
  }
  for (Index p = 0; p < P; ++p) {
    const double* ap = a.block(p);
    const double *ax = ap, *ay = ap + T, *ar = ap + 2 * T, *ac = ap + 3 * T, *as = ap + 4 * T, *ahl = ap + 5 * T,
                 *ahw = ap + 6 * T;
    for (Index m = 0; m < M; ++m) {
      const Index row = p * M + m;
      const double* pose = b_poses.row(row).data();
      const double* margin = inflate ? b_inflate.row(row).data() : nullptr;
      for (Index t = 0; t < T; ++t) {
        const double ml = margin ? margin[per_axis ? 2 * t : t] : 0.0;
        const double mw = margin ? margin[per_axis ? 2 * t + 1 : t] : 0.0;
        const double dx = pose[3 * t] - ax[t], dy = pose[3 * t + 1] - ay[t];
        const double R = ar[t] + padded(r0[m] + (per_axis ? norm2(ml, mw) : kSqrt2 * ml));
        if (dx * dx + dy * dy > R * R) continue;
        const double h = pose[3 * t + 2];
        double ch, sh;
        cos_sin(h, ch, sh);
        if (sat_overlap(dx, dy, ac[t], as[t], ahl[t], ahw[t], ch, sh, hl0[m] + ml, hw0[m] + mw)) {
          out(p, m) = t;
          break;
        }
      }
    }
  }
  return out;
}

}  // namespace pip
