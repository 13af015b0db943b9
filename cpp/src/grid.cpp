#include "pip/grid.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <utility>
#include <vector>

#if defined(__linux__)
#include <sys/mman.h>
#endif

// The AVX-512 block evaluator: GCC or Clang on x86-64, chosen at run time when the CPU has it.
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(PIP_GRID_NO_SIMD)
#define PIP_GRID_AVX512 1
#include <immintrin.h>
#else
#define PIP_GRID_AVX512 0
#endif

namespace pip {
namespace {

using Row = std::uint32_t;  // rows and slots inside the index (N < 2^31 is checked)

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kMax = std::numeric_limits<double>::max();
constexpr Index kBlock = 8;        // slots evaluated at a time, and sentinels on either side of a frame's run
constexpr Index kMaskCells = 256;  // grids up to this many cells take the bit-set path for unique placement

void check_spec(const GridSpec& s) {
  for (const auto& [name, n] : {std::pair<const char*, Index>{"n_lon", s.n_lon}, {"n_lat", s.n_lat}})
    if (n < 1 || n % 2 == 0) fail("`", name, "` must be a positive odd number of cells, got ", n);
  if (s.n_lon > std::numeric_limits<std::int32_t>::max() / s.n_lat)
    fail("the grid has too many cells: n_lon (", s.n_lon, ") x n_lat (", s.n_lat, ") must be at most 2^31 - 1");
  require_positive("cell_lon", s.cell_lon);
  require_positive("cell_lat", s.cell_lat);
  if (!std::isfinite(0.5 * static_cast<double>(s.n_lon) * s.cell_lon))
    fail("the grid is too long: n_lon (", s.n_lon, ") x cell_lon (", s.cell_lon, ") overflows");
  if (!std::isfinite(0.5 * static_cast<double>(s.n_lat) * s.cell_lat))
    fail("the grid is too wide: n_lat (", s.n_lat, ") x cell_lat (", s.cell_lat, ") overflows");
}

// Asks Linux for transparent huge pages over the whole 2 MB pages inside [p, p + bytes): a hint, failure is
// harmless. Fresh memory costs a page fault per page on first touch; huge pages make those 512 times fewer.
void advise_huge_pages(void* p, std::size_t bytes) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr std::uintptr_t huge = std::uintptr_t{2} << 20;
  const std::uintptr_t a = (reinterpret_cast<std::uintptr_t>(p) + huge - 1) & ~(huge - 1);
  const std::uintptr_t b = (reinterpret_cast<std::uintptr_t>(p) + bytes) & ~(huge - 1);
  if (b > a) madvise(reinterpret_cast<void*>(a), b - a, MADV_HUGEPAGE);
#else
  (void)p;
  (void)bytes;
#endif
}

// Uninitialised, 64-byte aligned storage (every element is written before it is read, so std::vector's zero
// fill would be a wasted pass); large buffers are 2 MB aligned and ask for huge pages.
template <typename T>
class Buffer {
 public:
  Buffer() = default;
  explicit Buffer(Index n) {
    constexpr std::size_t huge = std::size_t{2} << 20;
    std::size_t bytes = static_cast<std::size_t>(std::max<Index>(n, 1)) * sizeof(T);
    const std::size_t align = bytes >= 2 * huge ? huge : 64;
    bytes = (bytes + align - 1) / align * align;
    void* m = std::aligned_alloc(align, bytes);
    if (!m) throw std::bad_alloc();
    if (align == huge) advise_huge_pages(m, bytes);
    p_.reset(static_cast<T*>(m));
  }
  T* data() { return p_.get(); }
  const T* data() const { return p_.get(); }
  T& operator[](Index i) { return p_.get()[i]; }
  const T& operator[](Index i) const { return p_.get()[i]; }

 private:
  struct Free {
    void operator()(T* q) const { std::free(q); }
  };
  std::unique_ptr<T, Free> p_;
};

// Rows of a road grouped by frame, each frame sorted by y, stored contiguously (structure of arrays). Every
// frame's run has kBlock sentinel slots on either side (y = -inf before, +inf after), and pos[row] is the slot of
// each row: a query starts at its centre's own slot and evaluates whole blocks of kBlock slots outwards until
// the longitudinal window is covered; the sentinels fall outside every grid, so blocks need no bounds.
struct RoadIndex {
  Buffer<double> y, x;
  Buffer<Index> lane;  // Lane mode only
  Buffer<Row> row;     // slot -> row
  Buffer<Row> pos;     // row -> slot
};

// Fills a frame's run [a, b) of slots from its rows (order[a..b), any order), sorted by y, and records each row's
// slot. The rows are distributed into buckets over the road's y range, gathered into records (cache-friendly in
// table order: the next frame's rows are mostly the next rows of the same tracks), and finished by insertion
// sort, which is linear when the buckets did their job; past a budget of moves std::sort takes over, which
// bounds the worst case (clustered positions) at O(n log n).
class RunFiller {
 public:
  RunFiller(const RefVecD& x, const RefVecD& y, const RefVecI& lane, bool lane_mode, double y_lo, double y_hi)
      : x_(x), y_(y), lane_(lane), lane_mode_(lane_mode), lo_(y_lo), span_(y_hi - y_lo) {}

  void fill(RoadIndex& ix, const Row* order, Index a, Index b) {
    const Index n = b - a;
    rec_.resize(static_cast<std::size_t>(n));
    bucket_.resize(static_cast<std::size_t>(n));
    start_.assign(static_cast<std::size_t>(n) + 1, 0);
    double scale = static_cast<double>(n) / span_;
    if (!std::isfinite(scale)) scale = 0.0;
    const Row* rows = order + a;
    for (Index i = 0; i < n; ++i) {
      const Row k = static_cast<Row>(std::min<Index>(n - 1, static_cast<Index>((y_[rows[i]] - lo_) * scale)));
      bucket_[i] = k;
      ++start_[k + 1];
    }
    for (Index k = 0; k < n; ++k) start_[k + 1] += start_[k];
    for (Index i = 0; i < n; ++i) {
      const Row r = rows[i];
      rec_[start_[bucket_[i]]++] = {y_[r], x_[r], lane_mode_ ? lane_[r] : 0, r};
    }
    insertion_sort();
    for (Index i = 0; i < n; ++i) {
      const Rec& v = rec_[i];
      ix.y[a + i] = v.y;
      ix.x[a + i] = v.x;
      ix.row[a + i] = v.row;
      if (lane_mode_) ix.lane[a + i] = v.lane;
      ix.pos[v.row] = static_cast<Row>(a + i);
    }
  }

 private:
  struct Rec {
    double y, x;
    Index lane;
    Row row;
    bool operator<(const Rec& o) const { return y < o.y || (y == o.y && row < o.row); }
  };

  void insertion_sort() {
    const Index n = static_cast<Index>(rec_.size());
    const Index budget = 8 * n + 64;
    Index moves = 0;
    for (Index i = 1; i < n; ++i) {
      if (!(rec_[i] < rec_[i - 1])) continue;
      const Rec v = rec_[i];
      Index j = i;
      do {
        rec_[j] = rec_[j - 1];
        --j;
      } while (j > 0 && v < rec_[j - 1]);
      rec_[j] = v;
      moves += i - j;
      if (moves > budget) {
        std::sort(rec_.begin(), rec_.end());
        return;
      }
    }
  }

  const RefVecD& x_;
  const RefVecD& y_;
  const RefVecI& lane_;
  const bool lane_mode_;
  const double lo_, span_;
  std::vector<Rec> rec_;
  std::vector<Row> bucket_;
  std::vector<Index> start_;
};

RoadIndex build_index(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                      bool lane_mode) {
  const Index N = frame.size();
  RoadIndex ix;
  if (N == 0) return ix;
  Index lo = frame[0], hi = frame[0];
  double y_lo = y[0], y_hi = y[0];
  for (Index i = 1; i < N; ++i) {
    lo = std::min(lo, frame[i]);
    hi = std::max(hi, frame[i]);
    y_lo = std::min(y_lo, y[i]);
    y_hi = std::max(y_hi, y[i]);
  }
  // Frame of each row as a key 0..F-1 in frame order: the offset from the first frame when frames span at most
  // about 2 N steps (a resampled table), else the rank among the distinct frames.
  const std::uint64_t range = static_cast<std::uint64_t>(hi) - static_cast<std::uint64_t>(lo);
  const bool dense = range < static_cast<std::uint64_t>(2 * N + 1024);
  Buffer<Row> ranked;
  Index F;
  if (dense) {
    F = static_cast<Index>(range) + 1;
  } else {
    std::vector<Index> distinct(frame.data(), frame.data() + N);
    std::sort(distinct.begin(), distinct.end());
    distinct.erase(std::unique(distinct.begin(), distinct.end()), distinct.end());
    F = static_cast<Index>(distinct.size());
    ranked = Buffer<Row>(N);
    for (Index i = 0; i < N; ++i)
      ranked[i] = static_cast<Row>(std::lower_bound(distinct.begin(), distinct.end(), frame[i]) - distinct.begin());
  }
  const auto key = [&](Index i) -> Index {
    return dense ? static_cast<Index>(static_cast<std::uint64_t>(frame[i]) - static_cast<std::uint64_t>(lo))
                 : static_cast<Index>(ranked[i]);
  };

  // Slots: the run of frame f occupies [first[f], first[f] + count[f]), kBlock sentinels on either side.
  std::vector<Index> first(static_cast<std::size_t>(F), 0);
  for (Index i = 0; i < N; ++i) ++first[key(i)];
  std::vector<std::pair<Index, Index>> runs;
  Index slots = 0;
  for (Index f = 0; f < F; ++f) {
    const Index c = first[f];
    if (c == 0) continue;
    first[f] = slots + kBlock;
    runs.emplace_back(slots + kBlock, slots + kBlock + c);
    slots += c + 2 * kBlock;
  }
  // Rows by frame (a counting sort of row indices only; the runs gather their values below).
  Buffer<Row> order(slots);
  for (Index i = 0; i < N; ++i) order[first[key(i)]++] = static_cast<Row>(i);

  ix.y = Buffer<double>(slots);
  ix.x = Buffer<double>(slots);
  ix.row = Buffer<Row>(slots);
  if (lane_mode) ix.lane = Buffer<Index>(slots);
  ix.pos = Buffer<Row>(N);
  RunFiller filler(x, y, lane, lane_mode, y_lo, y_hi);
  for (const auto& [a, b] : runs) {
    for (Index k = 1; k <= kBlock; ++k) {
      ix.y[a - k] = -kInf;
      ix.y[b + k - 1] = kInf;
      ix.x[a - k] = ix.x[b + k - 1] = 0.0;
      ix.row[a - k] = ix.row[b + k - 1] = 0;
      if (lane_mode) ix.lane[a - k] = ix.lane[b + k - 1] = 0;
    }
    filler.fill(ix, order.data(), a, b);
  }
  return ix;
}

struct Geometry {
  double half_lon, half_lat, cell_lon, cell_lat, n_lon_d, n_lat_d;
  std::int32_t n_lon, n_lat, centre_cell;
  std::uint64_t lane_offset;

  explicit Geometry(const GridSpec& spec)
      : half_lon(0.5 * static_cast<double>(spec.n_lon) * spec.cell_lon),
        half_lat(0.5 * static_cast<double>(spec.n_lat) * spec.cell_lat),
        cell_lon(spec.cell_lon),
        cell_lat(spec.cell_lat),
        n_lon_d(static_cast<double>(spec.n_lon)),
        n_lat_d(static_cast<double>(spec.n_lat)),
        n_lon(static_cast<std::int32_t>(spec.n_lon)),
        n_lat(static_cast<std::int32_t>(spec.n_lat)),
        centre_cell(spec.exclude_centre_cell ? (n_lat / 2) * n_lon + n_lon / 2 : -1),
        lane_offset(static_cast<std::uint64_t>(spec.n_lat / 2)) {}
};

// The candidates of one query as parallel arrays: cell, row, squared distance.
struct Candidates {
  std::vector<std::int32_t> cell;
  std::vector<Row> row;
  std::vector<double> d2;
  Index size = 0;

  void ensure(Index n) {  // room for n more, plus a block's worth of overrun for unmasked stores
    const Index need = size + n + kBlock;
    if (need <= static_cast<Index>(cell.size())) return;
    const std::size_t cap = static_cast<std::size_t>(2 * need);
    cell.resize(cap);
    row.resize(cap);
    d2.resize(cap);
  }
};

// Each query loop is flattened: the block evaluator and the helpers are inlined into it, so the AVX-512 loop is
// compiled for AVX-512 as a whole.
#define PIP_FLATTEN __attribute__((flatten))

// Evaluates the slots [s, s + kBlock) against one centre and appends those inside its grid to the candidates.
// The same expressions, in the same order, as the NumPy twin, so results agree bit for bit at cell borders:
// row = floor((dy + half_lon) / cell_lon) lies in [0, n_lon) exactly when the quotient does, and there floor
// is truncation. Portable version: plain loops, the count advancing only for slots inside.
template <bool LaneMode>
struct ScalarBlock {
  const double *y, *x;
  const Index* lane;
  const Row* row;
  const Geometry& g;

  void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    std::int32_t* oc = c.cell.data() + c.size;
    Row* orow = c.row.data() + c.size;
    double* od = c.d2.data() + c.size;
    Index n = 0;
    for (Index t = s; t < s + kBlock; ++t) {
      const double dy = y[t] - yc, dx = x[t] - xc;
      const double r = (dy + g.half_lon) / g.cell_lon;
      bool inside = (r >= 0.0) & (r < g.n_lon_d);
      std::int32_t col;
      if constexpr (LaneMode) {
        // lane[other] - lane[centre] + n_lat // 2 in wrapping (NumPy int64) arithmetic: below 0 wraps to huge.
        const std::uint64_t cu = static_cast<std::uint64_t>(lane[t]) - lc;
        inside &= cu < static_cast<std::uint64_t>(g.n_lat);
        col = static_cast<std::int32_t>(std::min<std::uint64_t>(cu, static_cast<std::uint64_t>(g.n_lat)));
      } else {
        const double k = (dx + g.half_lat) / g.cell_lat;
        inside &= (k >= 0.0) & (k < g.n_lat_d);
        col = static_cast<std::int32_t>(std::min(std::max(k, 0.0), g.n_lat_d));  // clamped: a defined cast
      }
      const std::int32_t cell = col * g.n_lon + static_cast<std::int32_t>(std::min(std::max(r, 0.0), g.n_lon_d));
      inside &= cell != g.centre_cell;
      oc[n] = cell;
      orow[n] = row[t];
      od[n] = dx * dx + dy * dy;
      n += inside;
    }
    c.size += n;
  }
};

#if PIP_GRID_AVX512
#define PIP_AVX512 __attribute__((target("avx512f,avx512vl,avx512dq,avx2,popcnt")))

// The same evaluation with AVX-512: eight slots per instruction, masks for the inside tests, compress to append
// (IEEE arithmetic lane by lane: results identical to the portable version).
template <bool LaneMode>
struct Avx512Block {
  const double *y, *x;
  const Index* lane;
  const Row* row;
  const Geometry& g;

  PIP_AVX512 void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    const __m512d zero = _mm512_setzero_pd();
    const __m512d dy = _mm512_sub_pd(_mm512_loadu_pd(y + s), _mm512_set1_pd(yc));
    const __m512d dx = _mm512_sub_pd(_mm512_loadu_pd(x + s), _mm512_set1_pd(xc));
    const __m512d r = _mm512_div_pd(_mm512_add_pd(dy, _mm512_set1_pd(g.half_lon)), _mm512_set1_pd(g.cell_lon));
    __mmask8 inside = _mm512_cmp_pd_mask(r, zero, _CMP_GE_OQ) &
                      _mm512_cmp_pd_mask(r, _mm512_set1_pd(g.n_lon_d), _CMP_LT_OQ);
    __m256i col;
    if constexpr (LaneMode) {
      const __m512i cu = _mm512_sub_epi64(_mm512_loadu_si512(lane + s), _mm512_set1_epi64(static_cast<long long>(lc)));
      inside &= _mm512_cmplt_epu64_mask(cu, _mm512_set1_epi64(g.n_lat));
      col = _mm512_cvtepi64_epi32(cu);
    } else {
      const __m512d k = _mm512_div_pd(_mm512_add_pd(dx, _mm512_set1_pd(g.half_lat)), _mm512_set1_pd(g.cell_lat));
      inside &= _mm512_cmp_pd_mask(k, zero, _CMP_GE_OQ) & _mm512_cmp_pd_mask(k, _mm512_set1_pd(g.n_lat_d), _CMP_LT_OQ);
      col = _mm512_cvttpd_epi32(k);  // out-of-range lanes convert to a defined indefinite value, masked off
    }
    const __m256i cell =
        _mm256_add_epi32(_mm256_mullo_epi32(col, _mm256_set1_epi32(g.n_lon)), _mm512_cvttpd_epi32(r));
    inside &= _mm256_cmpneq_epi32_mask(cell, _mm256_set1_epi32(g.centre_cell));
    const __m512d d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
    const Index n = c.size;
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(c.cell.data() + n), _mm256_maskz_compress_epi32(inside, cell));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(c.row.data() + n),
                        _mm256_maskz_compress_epi32(inside, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + s))));
    _mm512_storeu_pd(c.d2.data() + n, _mm512_maskz_compress_pd(inside, d2));
    c.size = n + _mm_popcnt_u32(inside);
  }
};
#endif

inline bool before(std::int32_t ca, double da, Row ra, std::int32_t cb, double db, Row rb) {
  if (ca != cb) return ca < cb;
  if (da != db) return da < db;
  return ra < rb;
}

struct Candidate {
  std::int32_t cell;
  Row row;
  double d2;
  bool operator<(const Candidate& o) const { return before(cell, d2, row, o.cell, o.d2, o.row); }
};

// By cell, then distance, then row: insertion sort for the handful of a query, std::sort for crowds.
void sort_candidates(Candidate* c, Index n) {
  if (n > 32) {
    std::sort(c, c + n);
    return;
  }
  for (Index i = 1; i < n; ++i) {
    const Candidate v = c[i];
    Index j = i;
    for (; j > 0 && v < c[j - 1]; --j) c[j] = c[j - 1];
    c[j] = v;
  }
}

inline int count_trailing_zeros(std::uint64_t v) { return __builtin_ctzll(v); }

// Output arrays grown geometrically (realloc: large buffers move by remapping, not copying), trimmed at the end.
struct Output {
  GridPlacement p;
  Index size = 0, capacity = 0;

  void reserve(Index n) {
    if (n <= capacity) return;
    capacity = std::max(n, 2 * capacity);
    for (VecI* v : {&p.query, &p.other, &p.cell}) {
      v->conservativeResize(capacity);
      advise_huge_pages(v->data(), static_cast<std::size_t>(capacity) * sizeof(Index));
    }
  }
  GridPlacement finish() {
    p.query.conservativeResize(size);
    p.other.conservativeResize(size);
    p.cell.conservativeResize(size);
    return std::move(p);
  }
};

// The query loop, shared by both block evaluators.
template <bool LaneMode, typename Block>
void place_queries(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec,
                                     Output& out) {
  const Index Q = centres.size();
  const Geometry g(spec);
  const Block block{ix.y.data(), ix.x.data(), ix.lane.data(), ix.row.data(), g};
  const bool unique = spec.unique;
  const Index n_cells = static_cast<Index>(g.n_lon) * g.n_lat;
  const bool use_mask = unique && n_cells <= kMaskCells;
  const Index words = (n_cells + 63) / 64;
  std::uint64_t mask[kMaskCells / 64] = {};
  std::vector<Candidate> best(use_mask ? static_cast<std::size_t>(n_cells) : 0);
  std::vector<Candidate> sorted;
  Candidates c;
  c.ensure(4 * kBlock);
  const double* sy = ix.y.data();
  constexpr Index kAhead = 8;  // queries whose slots are prefetched ahead of use

  for (Index q = 0; q < Q; ++q) {
    if (q + kAhead < Q) {
      const Index a = ix.pos[centres[q + kAhead]];
      __builtin_prefetch(sy + a - kBlock);
      __builtin_prefetch(sy + a + kBlock);
      __builtin_prefetch(ix.x.data() + a - kBlock);
      __builtin_prefetch(ix.x.data() + a + kBlock);
      __builtin_prefetch(ix.row.data() + a);
      if constexpr (LaneMode) {
        __builtin_prefetch(ix.lane.data() + a - kBlock);
        __builtin_prefetch(ix.lane.data() + a + kBlock);
      }
    }
    const Index p = ix.pos[centres[q]];
    const double yc = sy[p], xc = ix.x[p];
    const std::uint64_t lc = LaneMode ? static_cast<std::uint64_t>(ix.lane[p]) - g.lane_offset : 0;
    // Blocks cover a slight superset of [yc - half_lon, yc + half_lon): the exact row test decides, and the
    // margin (far above rounding error, far below a vehicle's length) keeps a border row from being skipped.
    // Clamping to the finite range keeps the sentinels outside it even for extreme positions.
    const double margin = 1e-9 * (std::abs(yc) + g.half_lon);
    const double ylo = std::max(yc - g.half_lon - margin, -kMax);
    const double yhi = std::min(yc + g.half_lon + margin, kMax);
    c.size = 0;
    Index s = p + 1;  // forward from the centre, while the last slot evaluated is still inside the window
    do {
      c.ensure(kBlock);
      block(s, yc, xc, lc, c);
      s += kBlock;
    } while (sy[s - 1] <= yhi);
    s = p - kBlock;  // backward, while the first slot evaluated is still inside
    do {
      c.ensure(kBlock);
      block(s, yc, xc, lc, c);
      s -= kBlock;
    } while (sy[s + kBlock] >= ylo);

    const Index n = c.size;
    out.reserve(out.size + n);
    Index* oq = out.p.query.data() + out.size;
    Index* oo = out.p.other.data() + out.size;
    Index* oc = out.p.cell.data() + out.size;
    Index m = 0;
    if (use_mask) {
      // One row per cell, in cell order, without sorting: the nearest row of each occupied cell is kept in
      // best[cell], the occupied cells are marked in a bit set and read back in increasing order.
      for (Index k = 0; k < n; ++k) {
        const Candidate v{c.cell[k], c.row[k], c.d2[k]};
        std::uint64_t& word = mask[v.cell >> 6];
        const std::uint64_t bit = std::uint64_t{1} << (v.cell & 63);
        if (!(word & bit)) {
          word |= bit;
          best[v.cell] = v;
        } else if (v < best[v.cell]) {
          best[v.cell] = v;
        }
      }
      for (Index wd = 0; wd < words; ++wd) {
        for (std::uint64_t bits = mask[wd]; bits; bits &= bits - 1) {
          const std::int32_t cell = static_cast<std::int32_t>(wd * 64 + count_trailing_zeros(bits));
          oq[m] = q;
          oo[m] = best[cell].row;
          oc[m] = cell;
          ++m;
        }
        mask[wd] = 0;
      }
    } else {
      sorted.resize(static_cast<std::size_t>(n));
      for (Index k = 0; k < n; ++k) sorted[k] = Candidate{c.cell[k], c.row[k], c.d2[k]};
      sort_candidates(sorted.data(), n);
      std::int32_t last = -1;
      for (Index k = 0; k < n; ++k) {
        oq[m] = q;
        oo[m] = sorted[k].row;
        oc[m] = sorted[k].cell;
        m += !unique | (sorted[k].cell != last);
        last = sorted[k].cell;
      }
    }
    out.size += m;
  }
}

template <bool LaneMode>
PIP_FLATTEN void place_portable(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec, Output& out) {
  place_queries<LaneMode, ScalarBlock<LaneMode>>(ix, centres, spec, out);
}

#if PIP_GRID_AVX512
template <bool LaneMode>
PIP_AVX512 PIP_FLATTEN void place_avx512(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec, Output& out) {
  place_queries<LaneMode, Avx512Block<LaneMode>>(ix, centres, spec, out);
}

bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
         __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx2") &&
         __builtin_cpu_supports("popcnt");
}
#else
bool cpu_has_avx512() { return false; }
#endif

std::atomic<bool> g_simd_allowed{true};

bool use_simd() {
  static const bool has = cpu_has_avx512();
  return has && g_simd_allowed.load(std::memory_order_relaxed);
}

}  // namespace

GridPlacement place_on_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec) {
  check_spec(spec);
  const Index N = frame.size();
  if (N > std::numeric_limits<std::int32_t>::max())
    fail("`frame` has ", N, " rows; at most ", std::numeric_limits<std::int32_t>::max(), " are supported");
  require_size("x", x.size(), N);
  require_size("y", y.size(), N);
  const bool lane_mode = spec.mode == GridMode::Lane;
  if (lane_mode && lane.size() != N)
    fail("`lane` has ", lane.size(), " entries; expected ", N, " (one lane id per row, required in Lane mode)");
  if (!lane_mode && lane.size() != 0) require_size("lane", lane.size(), N);
  require_finite("x", x);
  require_finite("y", y);
  for (Index q = 0; q < centres.size(); ++q)
    if (centres[q] < 0 || centres[q] >= N)
      fail("`centres` holds ", centres[q], " at index ", q, "; expected row indices in [0, ", N, ")");
  if (centres.size() == 0) return GridPlacement{VecI(0), VecI(0), VecI(0)};

  const RoadIndex ix = build_index(frame, x, y, lane, lane_mode);
  Output out;
  out.reserve(std::max<Index>(1024, 8 * centres.size()));
#if PIP_GRID_AVX512
  if (use_simd()) {
    if (lane_mode) place_avx512<true>(ix, centres, spec, out);
    else place_avx512<false>(ix, centres, spec, out);
    return out.finish();
  }
#endif
  if (lane_mode) place_portable<true>(ix, centres, spec, out);
  else place_portable<false>(ix, centres, spec, out);
  return out.finish();
}

bool set_grid_simd(bool enabled) {
  g_simd_allowed.store(enabled, std::memory_order_relaxed);
  return use_simd();
}

}  // namespace pip
