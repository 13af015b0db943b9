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
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "pip/memory.hpp"

#if defined(__GNUC__) || defined(__clang__)
#define PIP_FLATTEN __attribute__((flatten))  // inline the helpers into each query loop
#define PIP_PREFETCH(p) __builtin_prefetch(p)
#define PIP_UNLIKELY(c) __builtin_expect(!!(c), 0)
#else
#define PIP_FLATTEN
#define PIP_PREFETCH(p) ((void)(p))
#define PIP_UNLIKELY(c) (c)
#endif

// The AVX2 and AVX-512 block evaluators: GCC or Clang on x86-64, chosen at run time by what the CPU has
// (-DPIP_GRID_NO_SIMD, or a build without dispatch, -DPIP_NO_MULTIVERSION, leaves them out: baseline x86-64).
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(PIP_GRID_NO_SIMD) && \
    !defined(PIP_NO_MULTIVERSION)
#define PIP_GRID_AVX512 1
#define PIP_GRID_AVX2 1
#include <immintrin.h>
#else
#define PIP_GRID_AVX512 0
#define PIP_GRID_AVX2 0
#endif

// The SSE2 block evaluator: SSE2 is part of every x86-64 CPU, so it needs no run-time dispatch and is in every
// x86-64 build, the portable one (PIP_PORTABLE) included; other CPUs take the plain C++ path.
#if defined(__x86_64__) && defined(__SSE2__) && (defined(__GNUC__) || defined(__clang__))
#define PIP_GRID_SSE2 1
#include <emmintrin.h>
#else
#define PIP_GRID_SSE2 0
#endif

namespace pip {
namespace {

using Row = std::uint32_t;  // rows and slots inside the index (N < 2^31 is checked)

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kMax = std::numeric_limits<double>::max();
constexpr Index kBlock = 8;         // slots evaluated at a time
constexpr Index kPad = 2 * kBlock;  // sentinels on either side of a frame's run
constexpr Index kMaskCells = 256;   // grids up to this many cells take the bit-set path for unique placement
constexpr Index kTrackHeads = 8;    // a table with at most N / kTrackHeads track heads is indexed track by track

void check_spec(const GridSpec& s) {
  for (const auto& [name, n] : {std::pair<const char*, Index>{"n_lon", s.n_lon}, {"n_lat", s.n_lat}})
    if (n < 1 || n % 2 == 0) fail("`", name, "` must be a positive odd number of cells, got ", n);
  if (s.n_lon > std::numeric_limits<std::int32_t>::max() / s.n_lat)
    fail("the grid has too many cells: n_lon (", s.n_lon, ") x n_lat (", s.n_lat, ") must be at most 2^31 - 1");
  require_positive("cell_lon", s.cell_lon);
  require_positive("cell_lat", s.cell_lat);
  // 1 / cell must be finite: the AVX-512 evaluator multiplies by it (a subnormal cell size would give inf).
  for (const auto& [name, c] : {std::pair<const char*, double>{"cell_lon", s.cell_lon}, {"cell_lat", s.cell_lat}})
    if (!std::isfinite(1.0 / c))
      fail("`", name, "` is too small: 1 / ", c, " overflows (at least ", 1.0 / std::numeric_limits<double>::max(),
           " m)");
  if (!std::isfinite(0.5 * static_cast<double>(s.n_lon) * s.cell_lon))
    fail("the grid is too long: n_lon (", s.n_lon, ") x cell_lon (", s.cell_lon, ") overflows");
  if (!std::isfinite(0.5 * static_cast<double>(s.n_lat) * s.cell_lat))
    fail("the grid is too wide: n_lat (", s.n_lat, ") x cell_lat (", s.cell_lat, ") overflows");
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
    capacity_ = static_cast<Index>(bytes / sizeof(T));
  }
  // Room for n elements: the storage kept when it has it (contents unspecified), else new storage.
  void ensure(Index n) {
    if (n > capacity_ || !p_) *this = Buffer(n);
  }
  std::size_t bytes() const { return static_cast<std::size_t>(capacity_) * sizeof(T); }
  void release() { *this = Buffer(); }
  T* data() { return p_.get(); }
  const T* data() const { return p_.get(); }
  T& operator[](Index i) { return p_.get()[i]; }
  const T& operator[](Index i) const { return p_.get()[i]; }

 private:
  struct Free {
    void operator()(T* q) const { std::free(q); }
  };
  std::unique_ptr<T, Free> p_;
  Index capacity_ = 0;
};

// Rows of a road grouped by frame, each frame sorted by y, stored contiguously (structure of arrays). Every
// frame's run has kPad sentinel slots on either side (y = -inf before, +inf after), and pos[row] is the slot of
// each row: a query starts at its centre's own slot and evaluates whole blocks of kBlock slots outwards until
// the longitudinal window is covered; the sentinels fall outside every grid, so blocks need no bounds.
struct RoadIndex {
  Buffer<double> y, x;
  Buffer<Index> lane;           // Lane mode, lane ids spanning 2^31 or more
  Buffer<std::int32_t> lane32;  // Lane mode otherwise: lane - lane_base, half the memory traffic
  Index lane_base = 0;

  template <typename LaneT>
  const LaneT* lanes() const {
    if constexpr (std::is_same_v<LaneT, std::int32_t>)
      return lane32.data();
    else
      return lane.data();
  }
  Buffer<Row> row;      // slot -> row
  Buffer<Row> pos;      // row -> slot
  bool narrow = false;  // Lane mode: lane32 in use

  std::size_t bytes() const {
    return y.bytes() + x.bytes() + lane.bytes() + lane32.bytes() + row.bytes() + pos.bytes();
  }
  void release() {
    for (auto* b : {&y, &x}) b->release();
    for (auto* b : {&row, &pos}) b->release();
    lane.release();
    lane32.release();
  }
};

// The index's storage is kept by each thread between calls up to this size: a road's index needs fresh pages
// (faulted in and zeroed by the kernel, a sizeable share of a call) only when it outgrows the last one.
constexpr std::size_t kKeepIndexBytes = std::size_t{192} << 20;

// One pass over the rows: the frame and y ranges, and whether every position is finite (exponent bits not all
// ones; branch-free, the precise message comes from require_finite afterwards).
struct RowScan {
  Index frame_lo = 0, frame_hi = 0;
  Index lane_lo = 0, lane_hi = 0;  // Lane mode
  double y_lo = 0.0, y_hi = 0.0;
  bool finite = true;
};

RowScan scan_rows(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, bool lane_mode) {
  RowScan r;
  const Index N = frame.size();
  if (N == 0) return r;
  if (lane_mode) {
    r.lane_lo = r.lane_hi = lane[0];
    for (Index i = 1; i < N; ++i) {
      r.lane_lo = std::min(r.lane_lo, lane[i]);
      r.lane_hi = std::max(r.lane_hi, lane[i]);
    }
  }
  constexpr std::uint64_t exponent = 0x7FF0000000000000ull;
  constexpr int kLanes = 4;  // independent accumulators: no loop-carried latency chain
  std::uint64_t bad[kLanes] = {};
  Index lo[kLanes], hi[kLanes];
  double ylo[kLanes], yhi[kLanes];
  for (int k = 0; k < kLanes; ++k) {
    lo[k] = hi[k] = frame[0];
    ylo[k] = yhi[k] = y[0];
  }
  const auto step = [&](int k, Index i) {
    const Index f = frame[i];
    lo[k] = f < lo[k] ? f : lo[k];
    hi[k] = f > hi[k] ? f : hi[k];
    const double u = x[i], v = y[i];
    ylo[k] = v < ylo[k] ? v : ylo[k];
    yhi[k] = v > yhi[k] ? v : yhi[k];
    std::uint64_t bx, by;
    std::memcpy(&bx, &u, sizeof bx);
    std::memcpy(&by, &v, sizeof by);
    bad[k] |= static_cast<std::uint64_t>((bx & exponent) == exponent) | ((by & exponent) == exponent);
  };
  Index i = 0;
  for (; i + kLanes <= N; i += kLanes)
    for (int k = 0; k < kLanes; ++k) step(k, i + k);
  for (; i < N; ++i) step(0, i);
  r.frame_lo = lo[0];
  r.frame_hi = hi[0];
  r.y_lo = ylo[0];
  r.y_hi = yhi[0];
  std::uint64_t any_bad = bad[0];
  for (int k = 1; k < kLanes; ++k) {
    r.frame_lo = std::min(r.frame_lo, lo[k]);
    r.frame_hi = std::max(r.frame_hi, hi[k]);
    r.y_lo = std::min(r.y_lo, ylo[k]);
    r.y_hi = std::max(r.y_hi, yhi[k]);
    any_bad |= bad[k];
  }
  r.finite = any_bad == 0;
  return r;
}

// Sorts a frame's run [a, b) of slots by y in place, carrying x, row and lane, and records each row's slot. The
// run (L1-sized) is distributed into buckets over the road's y range, then finished by insertion sort, which is
// linear when the buckets did their job; past a budget of moves std::sort takes over, which bounds the worst
// case (clustered positions) at O(n log n).
class RunSorter {
 public:
  RunSorter(double y_lo, double y_hi) : lo_(y_lo), span_(y_hi - y_lo) {}

  // lanes: the index's lane column (nullptr in Position mode).
  template <typename LaneT>
  void sort(RoadIndex& ix, LaneT* lanes, Index a, Index b) {
    const Index n = b - a;
    double* y = ix.y.data() + a;
    double* x = ix.x.data() + a;
    Row* row = ix.row.data() + a;
    LaneT* lane = lanes ? lanes + a : nullptr;
    rec_.resize(static_cast<std::size_t>(n));
    bucket_.resize(static_cast<std::size_t>(n));
    start_.assign(static_cast<std::size_t>(n) + 1, 0);
    double scale = static_cast<double>(n) / span_;
    // A span that overflows (positions near +-1e308) or is 0 puts every row into bucket 0: (y - lo) * scale
    // must stay a finite value in [0, n] before it is converted to an integer.
    if (!std::isfinite(scale) || !std::isfinite(span_)) scale = 0.0;
    for (Index i = 0; i < n; ++i) {
      const double u = scale == 0.0 ? 0.0 : (y[i] - lo_) * scale;
      const Row k = static_cast<Row>(u >= static_cast<double>(n - 1) ? n - 1 : u > 0.0 ? static_cast<Index>(u) : 0);
      bucket_[i] = k;
      ++start_[k + 1];
    }
    for (Index k = 0; k < n; ++k) start_[k + 1] += start_[k];
    for (Index i = 0; i < n; ++i)
      rec_[start_[bucket_[i]]++] = {y[i], x[i], lane ? static_cast<Index>(lane[i]) : 0, row[i]};
    insertion_sort();
    store(ix, lanes, a);
  }

  // Sorts the rows that `list` names (calling its argument with each, every row of the run once), nearly in
  // order of y already (the previous frame's order), into the slots [a, b): reads their positions from the
  // table, fills the slots (y, x, lane - base, row) and pos. The same insertion sort with its budget: the order
  // listed changes only the time taken (and the order of rows with equal y, which no result depends on).
  template <typename LaneT, typename List>
  void sort_listed(RoadIndex& ix, LaneT* lanes, const RefVecD& x, const RefVecD& y, const RefVecI& lane, Index a,
                   Index b, List&& list) {
    rec_.resize(static_cast<std::size_t>(b - a));
    Rec* out = rec_.data();
    Rec* const end = out + (b - a);
    list([&](Row r) {
      if (PIP_UNLIKELY(out == end)) throw std::logic_error("place_on_grid: a frame lists more rows than it has");
      *out++ = {y[r], x[r], lanes ? lane[r] - ix.lane_base : 0, r};
    });
    if (out != end) throw std::logic_error("place_on_grid: a frame lists fewer rows than it has");
    insertion_sort();
    store(ix, lanes, a);
  }

 private:
  struct Rec {
    double y, x;
    Index lane;
    Row row;
    bool operator<(const Rec& o) const { return y < o.y; }
  };

  // Writes the sorted records to the slots from a and records each row's slot.
  template <typename LaneT>
  void store(RoadIndex& ix, LaneT* lanes, Index a) {
    const Index n = static_cast<Index>(rec_.size());
    double* y = ix.y.data() + a;
    double* x = ix.x.data() + a;
    Row* row = ix.row.data() + a;
    LaneT* lane = lanes ? lanes + a : nullptr;
    for (Index i = 0; i < n; ++i) {
      const Rec& v = rec_[i];
      y[i] = v.y;
      x[i] = v.x;
      row[i] = v.row;
      if (lane) lane[i] = static_cast<LaneT>(v.lane);
      ix.pos[v.row] = static_cast<Row>(a + i);
    }
  }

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

  const double lo_, span_;
  std::vector<Rec> rec_;
  std::vector<Row> bucket_;
  std::vector<Index> start_;
};

// Lane ids spanning less than 2^31 are stored as int32 offsets from the lowest: their differences are the same
// integers (no int64 arithmetic wraps at such a span).
bool narrow_lanes(const RowScan& scan) {
  return static_cast<std::uint64_t>(scan.lane_hi) - static_cast<std::uint64_t>(scan.lane_lo) < (std::uint64_t{1} << 31);
}

void build_index(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, bool lane_mode,
                 const RowScan& scan, RoadIndex& ix) {
  const Index N = frame.size();
  ix.narrow = false;
  ix.lane_base = 0;
  if (N == 0) return;
  const Index lo = scan.frame_lo;
  // Frame of each row as a key 0..F-1 in frame order: the offset from the first frame when frames span at most
  // about 2 N steps (a resampled table), else the rank among the distinct frames.
  const std::uint64_t range = static_cast<std::uint64_t>(scan.frame_hi) - static_cast<std::uint64_t>(lo);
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

  // Slots: the run of frame f occupies [first[f], first[f] + count[f]), kPad sentinels on either side. Heads:
  // the rows whose table predecessor is not at the frame before theirs (the first row of each track when the
  // table is in (vehicle, frame) order, as resample_tracks returns it); collected while there are few.
  std::vector<Index> first(static_cast<std::size_t>(F), 0);
  const Index max_heads = dense ? N / kTrackHeads : 0;
  std::vector<Row> heads;
  Index n_heads = 0;
  if (dense) {
    Index before = -2;  // key of the row before
    for (Index i = 0; i < N; ++i) {
      const Index k = key(i);
      ++first[k];
      if (k != before + 1 && ++n_heads <= max_heads) heads.push_back(static_cast<Row>(i));
      before = k;
    }
  } else {
    for (Index i = 0; i < N; ++i) ++first[key(i)];
  }
  const bool tracks = dense && n_heads <= max_heads;
  struct Run {
    Index frame, a, b;  // frame key, slots [a, b)
  };
  std::vector<Run> runs;
  Index slots = 0;
  for (Index f = 0; f < F; ++f) {
    const Index c = first[f];
    if (c == 0) continue;
    first[f] = slots + kPad;
    runs.push_back({f, slots + kPad, slots + kPad + c});
    slots += c + 2 * kPad;
  }
  ix.y.ensure(slots);
  ix.x.ensure(slots);
  ix.row.ensure(slots);
  ix.pos.ensure(N);
  const auto pad = [&](auto* lanes, Index a, Index b) {
    for (Index k = 1; k <= kPad; ++k) {
      ix.y[a - k] = -kInf;
      ix.y[b + k - 1] = kInf;
      ix.x[a - k] = ix.x[b + k - 1] = 0.0;
      ix.row[a - k] = ix.row[b + k - 1] = 0;
      if (lanes) lanes[a - k] = lanes[b + k - 1] = 0;
    }
  };
  RunSorter sorter(scan.y_lo, scan.y_hi);
  const auto fill_tracks = [&](auto* lanes) {
    // Frame by frame: a frame's rows are its heads, then the successors (row + 1) of the previous frame's rows
    // that are at this frame, in the previous frame's order of y: vehicles keep their order from one step to
    // the next but for overtaking, so the insertion sort has little to do. Every row is listed once: a row that
    // is not a head follows its predecessor, which is at the frame before. Heads are few: a counting sort.
    std::vector<Index> head_at(static_cast<std::size_t>(F) + 1, 0);
    std::vector<std::uint64_t> is_head(static_cast<std::size_t>(N / 64 + 1), 0);
    for (const Row h : heads) {
      ++head_at[key(h) + 1];
      is_head[h >> 6] |= std::uint64_t{1} << (h & 63);
    }
    for (Index f = 0; f < F; ++f) head_at[f + 1] += head_at[f];
    std::vector<Row> by_frame(heads.size());
    for (const Row h : heads) by_frame[head_at[key(h)]++] = h;  // head_at[f] now ends frame f's heads
    Index prev_a = 0, prev_b = 0, prev_f = -2;
    for (const Run& r : runs) {
      pad(lanes, r.a, r.b);
      const bool follows = prev_f == r.frame - 1;
      sorter.sort_listed(ix, lanes, x, y, lane, r.a, r.b, [&](auto&& emit) {
        for (Index h = r.frame == 0 ? 0 : head_at[r.frame - 1]; h < head_at[r.frame]; ++h) emit(by_frame[h]);
        if (follows)
          for (Index t = prev_a; t < prev_b; ++t) {
            const Row next = ix.row[t] + 1;  // at this frame unless it is a head (or past the table)
            if (next < N && !(is_head[next >> 6] >> (next & 63) & 1)) emit(next);
          }
      });
      prev_a = r.a;
      prev_b = r.b;
      prev_f = r.frame;
    }
  };
  const auto fill_scatter = [&](auto* lanes) {
    // Scatter in table order: consecutive rows of a track land in consecutive frames, so the write cursors in
    // use at any time are few and stay cached.
    for (Index i = 0; i < N; ++i) {
      const Index s = first[key(i)]++;
      ix.y[s] = y[i];
      ix.x[s] = x[i];
      ix.row[s] = static_cast<Row>(i);
      if (lanes) lanes[s] = static_cast<std::remove_pointer_t<decltype(lanes)>>(lane[i] - ix.lane_base);
    }
    for (const Run& r : runs) {
      pad(lanes, r.a, r.b);
      sorter.sort(ix, lanes, r.a, r.b);
    }
  };
  const auto fill = [&](auto* lanes) {  // lanes: the lane column of the index, nullptr in Position mode
    if (tracks)
      fill_tracks(lanes);
    else
      fill_scatter(lanes);
  };
  if (!lane_mode) {
    fill(static_cast<Index*>(nullptr));
  } else if (narrow_lanes(scan)) {
    ix.lane_base = scan.lane_lo;
    ix.narrow = true;
    ix.lane32.ensure(slots);
    fill(ix.lane32.data());
  } else {
    ix.lane.ensure(slots);
    fill(ix.lane.data());
  }
}

struct Geometry {
  double half_lon, half_lat, cell_lon, cell_lat, inv_cell_lon, inv_cell_lat, n_lon_d, n_lat_d;
  std::int32_t n_lon, n_lat, centre_cell;
  std::uint64_t lane_offset;

  explicit Geometry(const GridSpec& spec)
      : half_lon(0.5 * static_cast<double>(spec.n_lon) * spec.cell_lon),
        half_lat(0.5 * static_cast<double>(spec.n_lat) * spec.cell_lat),
        cell_lon(spec.cell_lon),
        cell_lat(spec.cell_lat),
        inv_cell_lon(1.0 / spec.cell_lon),
        inv_cell_lat(1.0 / spec.cell_lat),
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

// Whether q = v * (1 / c) may floor differently from the rounded quotient v / c that the NumPy twin floors: q
// is within 3 ulp of it, so only a q within that distance of an integer, in the range where the floor matters
// ([-2, n + 2]; the inside tests are decided elsewhere), can differ. The tolerance is far above 3 ulp there.
// Rounding to nearest by adding and subtracting 1.5 * 2^52 (exact for |q| < 2^51; beyond, q is out of range).
inline bool near_integer(double q, double n_d) {
  constexpr double kRound = 6755399441055744.0;  // 1.5 * 2^52
  const double gap = std::abs(q - ((q + kRound) - kRound));
  return (gap <= 1e-12 * (n_d + 2.0)) & (q >= -2.0) & (q <= n_d + 2.0);
}

// Evaluates the slots [s, s + kBlock) against one centre and appends those inside its grid to the candidates.
// The same expressions, in the same order, as the NumPy twin, so results agree bit for bit at cell borders:
// row = floor((dy + half_lon) / cell_lon) lies in [0, n_lon) exactly when the quotient does, and there floor
// is truncation. The quotients are products with 1 / cell, which floor like the divisions except next to an
// integer (near_integer): such a slot, rare, takes the divisions. Portable version: plain loops, the count
// advancing only for slots inside.
template <bool LaneMode, typename LaneT>
struct ScalarBlock {
  using Lane = LaneT;
  const double *y, *x;
  const LaneT* lane;
  const Row* row;
  const Geometry& g;

  void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    std::int32_t* oc = c.cell.data() + c.size;
    Row* orow = c.row.data() + c.size;
    double* od = c.d2.data() + c.size;
    Index n = 0;
    for (Index t = s; t < s + kBlock; ++t) {
      const double dy = y[t] - yc, dx = x[t] - xc;
      const double vr = dy + g.half_lon;
      double r = vr * g.inv_cell_lon;
      bool near = near_integer(r, g.n_lon_d);
      double k = 0.0, vk = 0.0;
      if constexpr (!LaneMode) {
        vk = dx + g.half_lat;
        k = vk * g.inv_cell_lat;
        near |= near_integer(k, g.n_lat_d);
      }
      if (PIP_UNLIKELY(near)) {
        r = vr / g.cell_lon;
        if constexpr (!LaneMode) k = vk / g.cell_lat;
      }
      bool inside = (r >= 0.0) & (r < g.n_lon_d);
      std::int32_t col;
      if constexpr (LaneMode) {
        // lane[other] - lane[centre] + n_lat // 2 in wrapping (NumPy int64) arithmetic: below 0 wraps to huge.
        const std::uint64_t cu = static_cast<std::uint64_t>(static_cast<Index>(lane[t])) - lc;
        inside &= cu < static_cast<std::uint64_t>(g.n_lat);
        col = static_cast<std::int32_t>(std::min<std::uint64_t>(cu, static_cast<std::uint64_t>(g.n_lat)));
      } else {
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
#define PIP_AVX512 __attribute__((target("avx512f,avx512vl,avx512dq,avx512bw,avx2,popcnt")))

// The same evaluation with AVX-512: eight slots per instruction, masks for the inside tests (IEEE arithmetic lane
// by lane: results identical to the portable version).
template <bool LaneMode, typename LaneT>
struct Avx512Block {
  using Lane = LaneT;
  const double *y, *x;
  const LaneT* lane;
  const Row* row;
  const Geometry& g;

  struct Lanes {
    __m256i cell;     // cell of each slot (meaningless where not inside)
    __mmask8 inside;  // inside the grid, and not in an excluded centre cell
    __m512d dx, dy;
  };

  // floor(v / c) decides the cell; v * (1 / c) is within 3 ulp of the rounded quotient, so the two floors (and
  // the inside tests) can differ only where the product lies within that distance of an integer. Those lanes
  // are rare (never in practice, except at exact borders) and take the division: exact and cheap.
  PIP_AVX512 static __m512d quotient(__m512d v, double c, double inv_c, double n_d) {
    const __m512d q = _mm512_mul_pd(v, _mm512_set1_pd(inv_c));
    const __m512d gap = _mm512_abs_pd(_mm512_sub_pd(q, _mm512_roundscale_pd(q, _MM_FROUND_TO_NEAREST_INT)));
    const __mmask8 near = _mm512_cmp_pd_mask(gap, _mm512_set1_pd(1e-12 * (n_d + 2.0)), _CMP_LE_OQ) &
                          _mm512_cmp_pd_mask(q, _mm512_set1_pd(-2.0), _CMP_GE_OQ) &
                          _mm512_cmp_pd_mask(q, _mm512_set1_pd(n_d + 2.0), _CMP_LE_OQ);
    if (PIP_UNLIKELY(near != 0)) return _mm512_div_pd(v, _mm512_set1_pd(c));
    return q;
  }

  PIP_AVX512 Lanes eval(Index s, double yc, double xc, std::uint64_t lc) const {
    const __m512d zero = _mm512_setzero_pd();
    Lanes v;
    v.dy = _mm512_sub_pd(_mm512_loadu_pd(y + s), _mm512_set1_pd(yc));
    v.dx = _mm512_sub_pd(_mm512_loadu_pd(x + s), _mm512_set1_pd(xc));
    const __m512d r = quotient(_mm512_add_pd(v.dy, _mm512_set1_pd(g.half_lon)), g.cell_lon, g.inv_cell_lon, g.n_lon_d);
    v.inside = _mm512_cmp_pd_mask(r, zero, _CMP_GE_OQ) & _mm512_cmp_pd_mask(r, _mm512_set1_pd(g.n_lon_d), _CMP_LT_OQ);
    __m256i col;
    if constexpr (LaneMode) {
      __m512i lv;
      if constexpr (std::is_same_v<LaneT, std::int32_t>)
        lv = _mm512_cvtepi32_epi64(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(lane + s)));
      else
        lv = _mm512_loadu_si512(lane + s);
      const __m512i cu = _mm512_sub_epi64(lv, _mm512_set1_epi64(static_cast<long long>(lc)));
      v.inside &= _mm512_cmplt_epu64_mask(cu, _mm512_set1_epi64(g.n_lat));
      col = _mm512_cvtepi64_epi32(cu);
    } else {
      const __m512d k =
          quotient(_mm512_add_pd(v.dx, _mm512_set1_pd(g.half_lat)), g.cell_lat, g.inv_cell_lat, g.n_lat_d);
      v.inside &=
          _mm512_cmp_pd_mask(k, zero, _CMP_GE_OQ) & _mm512_cmp_pd_mask(k, _mm512_set1_pd(g.n_lat_d), _CMP_LT_OQ);
      col = _mm512_cvttpd_epi32(k);  // out-of-range lanes convert to a defined indefinite value, masked off
    }
    v.cell = _mm256_add_epi32(_mm256_mullo_epi32(col, _mm256_set1_epi32(g.n_lon)), _mm512_cvttpd_epi32(r));
    v.inside &= _mm256_cmpneq_epi32_mask(v.cell, _mm256_set1_epi32(g.centre_cell));
    return v;
  }

  // Appends the slots inside to the candidates (compress).
  PIP_AVX512 void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    const Lanes v = eval(s, yc, xc, lc);
    const __m512d d2 = _mm512_add_pd(_mm512_mul_pd(v.dx, v.dx), _mm512_mul_pd(v.dy, v.dy));
    const Index n = c.size;
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(c.cell.data() + n), _mm256_maskz_compress_epi32(v.inside, v.cell));
    _mm256_storeu_si256(
        reinterpret_cast<__m256i*>(c.row.data() + n),
        _mm256_maskz_compress_epi32(v.inside, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + s))));
    _mm512_storeu_pd(c.d2.data() + n, _mm512_maskz_compress_pd(v.inside, d2));
    c.size = n + _mm_popcnt_u32(v.inside);
  }
};

#endif

#if PIP_GRID_AVX512 || PIP_GRID_AVX2
// Bitonic sorting network for the 16 int32 lanes of a register: 10 steps of (partner permutation, lanes that take
// the maximum).
struct SortNet16 {
  std::int32_t perm[10][16] = {};
  std::uint16_t takes_max[10] = {};
  constexpr SortNet16() {
    int step = 0;
    for (int k = 2; k <= 16; k *= 2)
      for (int j = k / 2; j >= 1; j /= 2, ++step)
        for (int i = 0; i < 16; ++i) {
          perm[step][i] = i ^ j;
          if (((i & j) != 0) != ((i & k) != 0)) takes_max[step] |= static_cast<std::uint16_t>(1u << i);
        }
  }
};
constexpr SortNet16 kSortNet16{};
#endif

#if PIP_GRID_AVX2
#define PIP_AVX2 __attribute__((target("avx2,popcnt")))

// Compression tables: for each mask of 8 int32 lanes, the indices of the lanes set, in order, packed 4 bits
// each (the unused ones 0); for each mask of 4 double lanes, the int32 lane pairs that move them.
struct Compress {
  std::uint32_t lanes8[256] = {};
  std::int32_t pairs4[16][8] = {};
  constexpr Compress() {
    for (int m = 0; m < 256; ++m)
      for (int i = 0, k = 0; i < 8; ++i)
        if (m >> i & 1) lanes8[m] |= static_cast<std::uint32_t>(i) << (4 * k++);
    for (int m = 0; m < 16; ++m)
      for (int i = 0, k = 0; i < 4; ++i)
        if (m >> i & 1) {
          pairs4[m][2 * k] = 2 * i;
          pairs4[m][2 * k + 1] = 2 * i + 1;
          ++k;
        }
  }
};
constexpr Compress kCompress{};

// The same evaluation with AVX2: four slots per instruction, two halves per block (IEEE arithmetic lane by lane:
// results identical to the portable version).
template <bool LaneMode, typename LaneT>
struct Avx2Block {
  using Lane = LaneT;
  const double *y, *x;
  const LaneT* lane;
  const Row* row;
  const Geometry& g;

  // Named registers, no arrays, and one object built along one path: the compiler keeps them in registers (an
  // array member, or a second object returned on the rare path, made GCC copy the struct through the stack,
  // with 128-bit loads of 32-bit stores that cannot be forwarded: a fifth of the query loop's time).
  struct Lanes {
    __m256i cell;                // cell of each slot (meaningless where not inside)
    unsigned inside;             // bit i: slot s + i inside the grid, and not in an excluded centre cell
    __m256d dx0, dx1, dy0, dy1;  // offsets of slots s..s+3 and s+4..s+7
  };

  // Lanes where the product q = v * (1 / c) lies next to an integer (as near_integer, without its range test: a
  // block with any such lane takes the divisions, which are exact, so a lane far outside the grid that triggers
  // it costs time only).
  PIP_AVX2 static __m256d near_integer(__m256d q, double n_d) {
    const __m256d gap = _mm256_andnot_pd(
        _mm256_set1_pd(-0.0), _mm256_sub_pd(q, _mm256_round_pd(q, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC)));
    return _mm256_cmp_pd(gap, _mm256_set1_pd(1e-12 * (n_d + 2.0)), _CMP_LE_OQ);
  }

  PIP_AVX2 static __m256d in_range(__m256d v, double n_d) {
    return _mm256_and_pd(_mm256_cmp_pd(v, _mm256_setzero_pd(), _CMP_GE_OQ),
                         _mm256_cmp_pd(v, _mm256_set1_pd(n_d), _CMP_LT_OQ));
  }

  // The lateral column of slots t..t+3 in Lane mode (int32 in the low half), and whether each is in [0, n_lat).
  PIP_AVX2 __m128i lane_column(Index t, std::uint64_t lc, __m256d& inside) const {
    __m256i lv;
    if constexpr (std::is_same_v<LaneT, std::int32_t>)
      lv = _mm256_cvtepi32_epi64(_mm_loadu_si128(reinterpret_cast<const __m128i*>(lane + t)));
    else
      lv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(lane + t));
    // Unsigned cu < n_lat as a signed comparison of both with the sign bit flipped.
    const __m256i cu = _mm256_sub_epi64(lv, _mm256_set1_epi64x(static_cast<long long>(lc)));
    const __m256i sign = _mm256_set1_epi64x(std::numeric_limits<long long>::min());
    const __m256i in_lane =
        _mm256_cmpgt_epi64(_mm256_xor_si256(_mm256_set1_epi64x(g.n_lat), sign), _mm256_xor_si256(cu, sign));
    inside = _mm256_and_pd(inside, _mm256_castsi256_pd(in_lane));
    return _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(cu, _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6)));
  }

  // The slots' quotients are the products with 1 / cell; a block with a lane next to an integer takes the
  // divisions instead (one test and branch for the whole block).
  PIP_AVX2 Lanes eval(Index s, double yc, double xc, std::uint64_t lc) const {
    Lanes v;
    v.dy0 = _mm256_sub_pd(_mm256_loadu_pd(y + s), _mm256_set1_pd(yc));
    v.dy1 = _mm256_sub_pd(_mm256_loadu_pd(y + s + 4), _mm256_set1_pd(yc));
    v.dx0 = _mm256_sub_pd(_mm256_loadu_pd(x + s), _mm256_set1_pd(xc));
    v.dx1 = _mm256_sub_pd(_mm256_loadu_pd(x + s + 4), _mm256_set1_pd(xc));
    const __m256d vr0 = _mm256_add_pd(v.dy0, _mm256_set1_pd(g.half_lon));
    const __m256d vr1 = _mm256_add_pd(v.dy1, _mm256_set1_pd(g.half_lon));
    __m256d r0 = _mm256_mul_pd(vr0, _mm256_set1_pd(g.inv_cell_lon));
    __m256d r1 = _mm256_mul_pd(vr1, _mm256_set1_pd(g.inv_cell_lon));
    __m256d near = _mm256_or_pd(near_integer(r0, g.n_lon_d), near_integer(r1, g.n_lon_d));
    __m256d vk0, vk1, k0, k1;
    if constexpr (!LaneMode) {
      vk0 = _mm256_add_pd(v.dx0, _mm256_set1_pd(g.half_lat));
      vk1 = _mm256_add_pd(v.dx1, _mm256_set1_pd(g.half_lat));
      k0 = _mm256_mul_pd(vk0, _mm256_set1_pd(g.inv_cell_lat));
      k1 = _mm256_mul_pd(vk1, _mm256_set1_pd(g.inv_cell_lat));
      near = _mm256_or_pd(near, _mm256_or_pd(near_integer(k0, g.n_lat_d), near_integer(k1, g.n_lat_d)));
    }
    if (PIP_UNLIKELY(_mm256_movemask_pd(near) != 0)) {
      r0 = _mm256_div_pd(vr0, _mm256_set1_pd(g.cell_lon));
      r1 = _mm256_div_pd(vr1, _mm256_set1_pd(g.cell_lon));
      if constexpr (!LaneMode) {
        k0 = _mm256_div_pd(vk0, _mm256_set1_pd(g.cell_lat));
        k1 = _mm256_div_pd(vk1, _mm256_set1_pd(g.cell_lat));
      }
    }
    __m256d in0 = in_range(r0, g.n_lon_d), in1 = in_range(r1, g.n_lon_d);
    __m128i col0, col1;
    if constexpr (LaneMode) {
      col0 = lane_column(s, lc, in0);
      col1 = lane_column(s + 4, lc, in1);
    } else {
      in0 = _mm256_and_pd(in0, in_range(k0, g.n_lat_d));
      in1 = _mm256_and_pd(in1, in_range(k1, g.n_lat_d));
      col0 = _mm256_cvttpd_epi32(k0);  // out-of-range lanes convert to a defined indefinite value, masked off
      col1 = _mm256_cvttpd_epi32(k1);
    }
    const __m128i n_lon = _mm_set1_epi32(g.n_lon);
    const __m128i cell0 = _mm_add_epi32(_mm_mullo_epi32(col0, n_lon), _mm256_cvttpd_epi32(r0));
    const __m128i cell1 = _mm_add_epi32(_mm_mullo_epi32(col1, n_lon), _mm256_cvttpd_epi32(r1));
    v.cell = _mm256_inserti128_si256(_mm256_castsi128_si256(cell0), cell1, 1);
    const __m256i centre = _mm256_cmpeq_epi32(v.cell, _mm256_set1_epi32(g.centre_cell));
    v.inside = (static_cast<unsigned>(_mm256_movemask_pd(in0)) | static_cast<unsigned>(_mm256_movemask_pd(in1)) << 4) &
               ~static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(centre)));
    return v;
  }

  // The permutation that packs the lanes set in `inside` to the front, in order.
  PIP_AVX2 static __m256i packing(unsigned inside) {
    return _mm256_and_si256(_mm256_srlv_epi32(_mm256_set1_epi32(static_cast<int>(kCompress.lanes8[inside])),
                                              _mm256_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28)),
                            _mm256_set1_epi32(15));
  }

  // Appends the slots inside to the candidates (compressed by table; the stores run up to a block past the end).
  PIP_AVX2 void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    const Lanes v = eval(s, yc, xc, lc);
    const __m256i perm = packing(v.inside);
    const Index n = c.size;
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(c.cell.data() + n), _mm256_permutevar8x32_epi32(v.cell, perm));
    _mm256_storeu_si256(
        reinterpret_cast<__m256i*>(c.row.data() + n),
        _mm256_permutevar8x32_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + s)), perm));
    Index m = n;
    const auto half = [&](unsigned bits, __m256d dx, __m256d dy) PIP_AVX2 {
      const __m256d d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
      const __m256i pairs = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(kCompress.pairs4[bits]));
      _mm256_storeu_pd(c.d2.data() + m, _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(d2), pairs)));
      m += _mm_popcnt_u32(bits);
    };
    half(v.inside & 15u, v.dx0, v.dy0);
    half(v.inside >> 4, v.dx1, v.dy1);
    c.size = m;
  }
};
#endif

#if PIP_GRID_SSE2
// The same evaluation with SSE2, part of every x86-64 CPU (no dispatch, so also in a build without it): two
// slots per instruction, four pairs per block, the same expressions as ScalarBlock (near_integer's rounding by
// 1.5 * 2^52, which SSE2 has no instruction for) and IEEE arithmetic lane by lane: identical results.
template <bool LaneMode, typename LaneT>
struct Sse2Block {
  using Lane = LaneT;
  const double *y, *x;
  const LaneT* lane;
  const Row* row;
  const Geometry& g;

  struct Lanes {
    __m128i cell[2];  // cells of slots s..s+3 and s+4..s+7 (meaningless where not inside)
    unsigned inside;  // bit i: slot s + i inside the grid, and not in an excluded centre cell
    __m128d dx[4], dy[4];
  };

  // The quotient v / c as the product with inv_c = 1 / c, and in `near` the lanes where it lies next to an integer
  // (as near_integer, without its range test: a block with any such lane takes the divisions, which are exact,
  // so a lane far outside the grid that triggers it costs time only).
  static __m128d product(__m128d v, double inv_c, double n_d, __m128d& near) {
    const __m128d q = _mm_mul_pd(v, _mm_set1_pd(inv_c));
    const __m128d round = _mm_set1_pd(6755399441055744.0);  // 1.5 * 2^52
    const __m128d gap = _mm_andnot_pd(_mm_set1_pd(-0.0), _mm_sub_pd(q, _mm_sub_pd(_mm_add_pd(q, round), round)));
    near = _mm_or_pd(near, _mm_cmple_pd(gap, _mm_set1_pd(1e-12 * (n_d + 2.0))));
    return q;
  }

  static __m128d in_range(__m128d v, double n_d) {
    return _mm_and_pd(_mm_cmpge_pd(v, _mm_setzero_pd()), _mm_cmplt_pd(v, _mm_set1_pd(n_d)));
  }

  // The two int64 lane offsets lane - lc, and whether each is in [0, n_lat) as an unsigned number (SSE2 has no
  // 64-bit comparison: the high half must be 0 and the low half, read as int32, in [0, n_lat) since n_lat < 2^31).
  __m128i lane_offsets(Index t, std::uint64_t lc, __m128d& inside) const {
    __m128i lv;
    if constexpr (std::is_same_v<LaneT, std::int32_t>) {
      const __m128i v = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(lane + t));
      lv = _mm_unpacklo_epi32(v, _mm_srai_epi32(v, 31));
    } else {
      lv = _mm_loadu_si128(reinterpret_cast<const __m128i*>(lane + t));
    }
    const __m128i cu = _mm_sub_epi64(lv, _mm_set1_epi64x(static_cast<long long>(lc)));
    const __m128i lo_ok =
        _mm_and_si128(_mm_cmpgt_epi32(_mm_set1_epi32(g.n_lat), cu), _mm_cmpgt_epi32(cu, _mm_set1_epi32(-1)));
    const __m128i hi_ok = _mm_cmpeq_epi32(cu, _mm_setzero_si128());
    const __m128i ok = _mm_and_si128(_mm_shuffle_epi32(lo_ok, _MM_SHUFFLE(2, 2, 0, 0)),
                                     _mm_shuffle_epi32(hi_ok, _MM_SHUFFLE(3, 3, 1, 1)));
    inside = _mm_and_pd(inside, _mm_castsi128_pd(ok));
    return _mm_shuffle_epi32(cu, _MM_SHUFFLE(3, 1, 2, 0));  // the low halves in lanes 0, 1
  }

  // One test and branch for the whole block: the products, unless a lane of them is next to an integer, then the
  // divisions. One object along one path (a second one returned on the rare path made GCC copy the struct
  // through the stack).
  Lanes eval(Index s, double yc, double xc, std::uint64_t lc) const {
    Lanes v;
    __m128d vr[4], vk[4], r[4], k[4];
    __m128d near = _mm_setzero_pd();
    for (int h = 0; h < 4; ++h) {
      const Index t = s + 2 * h;
      v.dy[h] = _mm_sub_pd(_mm_loadu_pd(y + t), _mm_set1_pd(yc));
      v.dx[h] = _mm_sub_pd(_mm_loadu_pd(x + t), _mm_set1_pd(xc));
      vr[h] = _mm_add_pd(v.dy[h], _mm_set1_pd(g.half_lon));
      r[h] = product(vr[h], g.inv_cell_lon, g.n_lon_d, near);
      if constexpr (!LaneMode) {
        vk[h] = _mm_add_pd(v.dx[h], _mm_set1_pd(g.half_lat));
        k[h] = product(vk[h], g.inv_cell_lat, g.n_lat_d, near);
      }
    }
    if (PIP_UNLIKELY(_mm_movemask_pd(near) != 0)) {
      for (int h = 0; h < 4; ++h) {
        r[h] = _mm_div_pd(vr[h], _mm_set1_pd(g.cell_lon));
        if constexpr (!LaneMode) k[h] = _mm_div_pd(vk[h], _mm_set1_pd(g.cell_lat));
      }
    }
    __m128i pair[4];
    v.inside = 0;
    for (int h = 0; h < 4; ++h) {
      __m128d inside = in_range(r[h], g.n_lon_d);
      __m128i col;
      if constexpr (LaneMode) {
        col = lane_offsets(s + 2 * h, lc, inside);
      } else {
        inside = _mm_and_pd(inside, in_range(k[h], g.n_lat_d));
        col = _mm_cvttpd_epi32(k[h]);  // out-of-range lanes convert to a defined indefinite value, masked off
      }
      // col * n_lon in lanes 0, 1 (no 32-bit multiply in SSE2: the unsigned 32 x 32 -> 64 one, low halves kept).
      const __m128i prod = _mm_mul_epu32(_mm_shuffle_epi32(col, _MM_SHUFFLE(1, 1, 0, 0)), _mm_set1_epi32(g.n_lon));
      pair[h] = _mm_add_epi32(_mm_shuffle_epi32(prod, _MM_SHUFFLE(3, 1, 2, 0)), _mm_cvttpd_epi32(r[h]));
      v.inside |= static_cast<unsigned>(_mm_movemask_pd(inside)) << (2 * h);
    }
    const __m128i centre = _mm_set1_epi32(g.centre_cell);
    for (int h = 0; h < 2; ++h) {
      v.cell[h] = _mm_unpacklo_epi64(pair[2 * h], pair[2 * h + 1]);
      const unsigned in_centre =
          static_cast<unsigned>(_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(v.cell[h], centre))));
      v.inside &= ~(in_centre << (4 * h));
    }
    return v;
  }

  // Appends the slots inside to the candidates (branch-free: every slot is written, the count advances only for
  // those inside).
  void operator()(Index s, double yc, double xc, std::uint64_t lc, Candidates& c) const {
    const Lanes v = eval(s, yc, xc, lc);
    alignas(16) std::int32_t cell[kBlock];
    alignas(16) double d2[kBlock];
    _mm_store_si128(reinterpret_cast<__m128i*>(cell), v.cell[0]);
    _mm_store_si128(reinterpret_cast<__m128i*>(cell + 4), v.cell[1]);
    for (int h = 0; h < 4; ++h)
      _mm_store_pd(d2 + 2 * h, _mm_add_pd(_mm_mul_pd(v.dx[h], v.dx[h]), _mm_mul_pd(v.dy[h], v.dy[h])));
    std::int32_t* oc = c.cell.data() + c.size;
    Row* orow = c.row.data() + c.size;
    double* od = c.d2.data() + c.size;
    Index n = 0;
    for (Index i = 0; i < kBlock; ++i) {
      oc[n] = cell[i];
      orow[n] = row[s + i];
      od[n] = d2[i];
      n += (v.inside >> i) & 1u;
    }
    c.size += n;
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

inline int count_trailing_zeros(std::uint64_t v) {
#if defined(__GNUC__) || defined(__clang__)
  return __builtin_ctzll(v);
#else
  int k = 0;
  for (; !(v & 1); v >>= 1) ++k;
  return k;
#endif
}

// The output arrays. Writers reserve room first (the fast paths write full-width blocks up to 16 entries past
// the result's end), then write at q(), o(), c(). Arrays of its own are grown geometrically (realloc: large
// buffers move by remapping, not copying) and trimmed at the end. Into the caller's arrays (GridBuffers): while
// they have room; past that, the entries from `base` on go to arrays of its own (nothing is copied then), and at
// the end they are copied back behind the caller's entries if the whole result fits there, else the two parts
// are joined into arrays of its own.
struct Output {
  Index size = 0;

  Output() = default;
  explicit Output(const GridBuffers& into) : ext_(into), external_(true) {
    at_[0] = into.query;
    at_[1] = into.other;
    at_[2] = into.cell;
    capacity_ = into.capacity;
  }

  // Before the first entry: `hint` is the least capacity of arrays of its own (at least 1024), reserved now
  // unless it writes into the caller's arrays.
  void begin(Index hint) {
    hint_ = std::max<Index>(1024, hint);
    if (!external_) reserve(hint_);
  }

  Index* q() { return at_[0] + (size - base_); }
  Index* o() { return at_[1] + (size - base_); }
  Index* c() { return at_[2] + (size - base_); }

  void reserve(Index n) {
    if (n <= base_ + capacity_) return;
    if (external_) {
      base_ = size;  // the caller's arrays hold entries [0, size); the rest goes to arrays of its own
      external_ = false;
      capacity_ = 0;
    }
    const Index grown = std::max({n - base_, 2 * capacity_, hint_});
    for (int k = 0; k < 3; ++k) {
      own_[k].conservativeResize(grown);
      advise_huge_pages(own_[k].data(), static_cast<std::size_t>(grown) * sizeof(Index));
      at_[k] = own_[k].data();
    }
    capacity_ = grown;
  }

  // Whether the result is in the caller's arrays (their first `size` entries) after finish().
  bool in_buffers() const { return in_buffers_; }

  // The result: in the caller's arrays whenever they can hold it (in_buffers(); the entries that went to arrays
  // of its own are copied back; the GridPlacement returned is empty), else in arrays of its own (the caller's
  // entries first, where it began in them). Without the caller's arrays (capacity 0) only an empty result is
  // "in" them.
  GridPlacement finish() {
    Index* ext[3] = {ext_.query, ext_.other, ext_.cell};
    if (size <= ext_.capacity) {
      if (!external_ && size > base_)
        for (int k = 0; k < 3; ++k)
          std::memcpy(ext[k] + base_, own_[k].data(), static_cast<std::size_t>(size - base_) * sizeof(Index));
      in_buffers_ = true;
      return GridPlacement{};
    }
    VecI out[3];
    for (int k = 0; k < 3; ++k) {
      if (base_ == 0) {
        own_[k].conservativeResize(size);
        out[k] = std::move(own_[k]);
      } else {  // the caller's entries, then the rest
        out[k].resize(size);
        std::memcpy(out[k].data(), ext[k], static_cast<std::size_t>(base_) * sizeof(Index));
        std::memcpy(out[k].data() + base_, own_[k].data(), static_cast<std::size_t>(size - base_) * sizeof(Index));
      }
    }
    return GridPlacement{std::move(out[0]), std::move(out[1]), std::move(out[2])};
  }

 private:
  GridBuffers ext_{};
  bool external_ = false;  // writing into the caller's arrays (base_ is 0 while it is)
  bool in_buffers_ = false;
  Index hint_ = 1024;
  Index base_ = 0;      // entries before the arrays written now
  Index capacity_ = 0;  // of the arrays written now
  Index* at_[3] = {nullptr, nullptr, nullptr};
  VecI own_[3];
};

// A query's centre and the longitudinal window its blocks must cover: a slight superset of
// [yc - half_lon, yc + half_lon) (the exact row test decides; the margin, far above rounding error and far below
// a vehicle's length, keeps a border row from being skipped; clamping to the finite range keeps the sentinels
// outside it even for extreme positions).
struct Centre {
  Index p;
  double yc, xc, ylo, yhi;
  std::uint64_t lc;  // lane[centre] - n_lat // 2 (Lane mode)

  template <typename LaneT>
  Centre(const RoadIndex& ix, const Geometry& g, const LaneT* lanes, Index slot)
      : p(slot), yc(ix.y[slot]), xc(ix.x[slot]) {
    const double margin = 1e-9 * (std::abs(yc) + g.half_lon);
    ylo = std::max(yc - g.half_lon - margin, -kMax);
    yhi = std::min(yc + g.half_lon + margin, kMax);
    lc = lanes ? static_cast<std::uint64_t>(static_cast<Index>(lanes[slot])) - g.lane_offset : 0;
  }
};

// Places one query: evaluates blocks outwards from the centre until the window is covered, then orders the
// candidates (a bit set over the cells for unique placement on small grids, a sort otherwise).
template <bool LaneMode, typename Block>
class QueryPlacer {
 public:
  QueryPlacer(const RoadIndex& ix, const GridSpec& spec)
      : ix_(ix),
        g_(spec),
        block_{ix.y.data(), ix.x.data(), ix.lanes<typename Block::Lane>(), ix.row.data(), g_},
        unique_(spec.unique),
        n_cells_(static_cast<Index>(g_.n_lon) * g_.n_lat),
        use_mask_(unique_ && n_cells_ <= kMaskCells),
        words_((n_cells_ + 63) / 64),
        best_(use_mask_ ? static_cast<std::size_t>(n_cells_) : 0) {
    c_.ensure(4 * kBlock);
  }

  const Geometry& geometry() const { return g_; }
  const Block& block() const { return block_; }

  void place(Index q, const Centre& w, Output& out) {
    collect(w);
    emit(q, out);
  }

  // The candidates of one query: the slots inside its grid, in slot order of the blocks evaluated.
  void collect(const Centre& w) {
    const double* sy = ix_.y.data();
    c_.size = 0;
    Index s = w.p + 1;  // forward from the centre, while the last slot evaluated is still inside the window
    do {
      c_.ensure(kBlock);
      block_(s, w.yc, w.xc, w.lc, c_);
      s += kBlock;
    } while (sy[s - 1] <= w.yhi);
    s = w.p - kBlock;  // backward, while the first slot evaluated is still inside
    do {
      c_.ensure(kBlock);
      block_(s, w.yc, w.xc, w.lc, c_);
      s -= kBlock;
    } while (sy[s + kBlock] >= w.ylo);
  }

  const Candidates& candidates() const { return c_; }

  // Appends the placement of query q from the candidates collected: ordered by cell, one per cell if unique.
  void emit(Index q, Output& out) {
    const Index n = c_.size;
    out.reserve(out.size + n);
    Index* oq = out.q();
    Index* oo = out.o();
    Index* oc = out.c();
    Index m = 0;
    if (use_mask_) {
      // One row per cell, in cell order, without sorting: the nearest row of each occupied cell is kept in
      // best[cell], the occupied cells are marked in a bit set and read back in increasing order.
      for (Index k = 0; k < n; ++k) {
        const Candidate v{c_.cell[k], c_.row[k], c_.d2[k]};
        std::uint64_t& word = mask_[v.cell >> 6];
        const std::uint64_t bit = std::uint64_t{1} << (v.cell & 63);
        if (!(word & bit)) {
          word |= bit;
          best_[v.cell] = v;
        } else if (v < best_[v.cell]) {
          best_[v.cell] = v;
        }
      }
      for (Index wd = 0; wd < words_; ++wd) {
        for (std::uint64_t bits = mask_[wd]; bits; bits &= bits - 1) {
          const std::int32_t cell = static_cast<std::int32_t>(wd * 64 + count_trailing_zeros(bits));
          oq[m] = q;
          oo[m] = best_[cell].row;
          oc[m] = cell;
          ++m;
        }
        mask_[wd] = 0;
      }
    } else {
      sorted_.resize(static_cast<std::size_t>(n));
      for (Index k = 0; k < n; ++k) sorted_[k] = Candidate{c_.cell[k], c_.row[k], c_.d2[k]};
      sort_candidates(sorted_.data(), n);
      std::int32_t last = -1;
      for (Index k = 0; k < n; ++k) {
        oq[m] = q;
        oo[m] = sorted_[k].row;
        oc[m] = sorted_[k].cell;
        m += !unique_ | (sorted_[k].cell != last);
        last = sorted_[k].cell;
      }
    }
    out.size += m;
  }

 private:
  const RoadIndex& ix_;
  const Geometry g_;
  const Block block_;
  const bool unique_;
  const Index n_cells_;
  const bool use_mask_;
  const Index words_;
  std::uint64_t mask_[kMaskCells / 64] = {};
  std::vector<Candidate> best_;
  std::vector<Candidate> sorted_;
  Candidates c_;
};

constexpr Index kAhead = 16;  // queries whose slots are prefetched ahead of use

// Prefetches the slots a query may read, [a - kPad, a + kPad].
template <typename LaneT>
inline void prefetch_centre(const RoadIndex& ix, const LaneT* lanes, Index a) {
  for (Index d = -kPad; d <= kPad; d += 8) {
    PIP_PREFETCH(ix.y.data() + a + d);
    PIP_PREFETCH(ix.x.data() + a + d);
    if (lanes && (sizeof(LaneT) == 8 || d % 16 == 0)) PIP_PREFETCH(lanes + a + d);
  }
  PIP_PREFETCH(ix.row.data() + a - kPad);
  PIP_PREFETCH(ix.row.data() + a);
  PIP_PREFETCH(ix.row.data() + a + kPad);
}

template <bool LaneMode, typename LaneT>
PIP_FLATTEN void place_portable(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec, Output& out) {
  QueryPlacer<LaneMode, ScalarBlock<LaneMode, LaneT>> placer(ix, spec);
  const LaneT* lanes = LaneMode ? ix.lanes<LaneT>() : nullptr;
  const Index Q = centres.size();
  for (Index q = 0; q < Q; ++q) {
    if (q + kAhead < Q) prefetch_centre(ix, lanes, ix.pos[centres[q + kAhead]]);
    placer.place(q, Centre(ix, placer.geometry(), lanes, ix.pos[centres[q]]), out);
  }
}

#if PIP_GRID_AVX512
// Appends the lanes of `lanes` selected by `inside` to `acc`, into the lanes `to` (the next free ones).
PIP_AVX512 inline __m512i pack(__m512i acc, __mmask16 to, __mmask8 inside, __m256i lanes) {
  return _mm512_mask_expand_epi32(acc, to, _mm512_castsi256_si512(_mm256_maskz_compress_epi32(inside, lanes)));
}

// The AVX-512 query loop. The common case, a window within two blocks on either side of the centre with at most
// 16 candidates, stays in registers: the candidates are packed into one register as keys cell * 16 + lane (free
// lanes: INT32_MAX) and sorted by a bitonic network; with no two candidates in one cell the first n keys are the
// answer in order, written with full-width stores (the output keeps 16 entries of slack). Cells shared by
// several rows are settled by the distance rule on the spot; wider windows go through the general path.
template <bool LaneMode, typename LaneT>
PIP_AVX512 PIP_FLATTEN void place_avx512(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec,
                                         Output& out) {
  QueryPlacer<LaneMode, Avx512Block<LaneMode, LaneT>> placer(ix, spec);
  const Geometry& g = placer.geometry();
  const Avx512Block<LaneMode, LaneT>& block = placer.block();
  const LaneT* lanes = LaneMode ? ix.lanes<LaneT>() : nullptr;
  const bool fast = static_cast<Index>(g.n_lon) * g.n_lat < (Index{1} << 27);  // cell * 16 + 15 < INT32_MAX
  __m512i net_perm[10];
  for (int k = 0; k < 10; ++k) net_perm[k] = _mm512_loadu_si512(kSortNet16.perm[k]);
  const __m512i lane_id = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i previous = _mm512_setr_epi32(0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14);
  const __m512i none = _mm512_set1_epi32(std::numeric_limits<std::int32_t>::max());
  const double* sy = ix.y.data();
  const Row* srow = ix.row.data();
  const __m256i lane8 = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const bool unique = spec.unique;
  const Index Q = centres.size();
  for (Index q = 0; q < Q; ++q) {
    if (q + kAhead < Q) prefetch_centre(ix, lanes, ix.pos[centres[q + kAhead]]);
    const Centre w(ix, g, lanes, ix.pos[centres[q]]);
    if (fast && sy[w.p + 2 * kBlock] > w.yhi && sy[w.p - 2 * kBlock] < w.ylo) {
      // Two blocks either side; the lanes inside are packed into one register (compress, then expand into the
      // next free lanes), up to 16 of them.
      __m512i cells = none, rows = _mm512_setzero_si512(), slots = _mm512_setzero_si512();
      unsigned n = 0;
      const auto add = [&](Index s) PIP_AVX512 {
        const auto v = block.eval(s, w.yc, w.xc, w.lc);
        const __mmask16 to = static_cast<__mmask16>(((std::uint64_t{1} << _mm_popcnt_u32(v.inside)) - 1) << n);
        cells = pack(cells, to, v.inside, v.cell);
        rows = pack(rows, to, v.inside, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(srow + s)));
        slots = pack(slots, to, v.inside, _mm256_add_epi32(_mm256_set1_epi32(static_cast<std::int32_t>(s)), lane8));
        n += _mm_popcnt_u32(v.inside);
      };
      add(w.p + 1);
      if (sy[w.p + kBlock] <= w.yhi) add(w.p + 1 + kBlock);
      add(w.p - kBlock);
      if (sy[w.p - kBlock] >= w.ylo) add(w.p - 2 * kBlock);
      if (n > 16) {
        placer.place(q, w, out);
        continue;
      }
      const __mmask16 inside = static_cast<__mmask16>((1u << n) - 1);
      __m512i key = _mm512_mask_mov_epi32(none, inside, _mm512_add_epi32(_mm512_slli_epi32(cells, 4), lane_id));
      // The first 6 steps sort lanes 0-7, which is all there is to sort for up to 8 candidates (most queries).
      const int steps = n > 8 ? 10 : 6;
      for (int k = 0; k < steps; ++k) {
        const __m512i other = _mm512_permutexvar_epi32(net_perm[k], key);
        key =
            _mm512_mask_mov_epi32(_mm512_min_epi32(key, other), kSortNet16.takes_max[k], _mm512_max_epi32(key, other));
      }
      const __m512i sorted_cells = _mm512_srai_epi32(key, 4);
      const __m512i other = _mm512_permutexvar_epi32(_mm512_and_si512(key, _mm512_set1_epi32(15)), rows);
      out.reserve(out.size + 16);
      Index* oq = out.q();
      Index* oo = out.o();
      Index* oc = out.c();
      const __mmask16 later = static_cast<__mmask16>(((1u << n) - 1) & ~1u);
      if (!PIP_UNLIKELY(
              _mm512_mask_cmpeq_epi32_mask(later, sorted_cells, _mm512_permutexvar_epi32(previous, sorted_cells)))) {
        // One row per cell: the sorted keys are the answer.
        const __m512i qv = _mm512_set1_epi64(q);
        _mm512_storeu_si512(oq, qv);
        _mm512_storeu_si512(oq + 8, qv);
        _mm512_storeu_si512(oo, _mm512_cvtepu32_epi64(_mm512_castsi512_si256(other)));
        _mm512_storeu_si512(oo + 8, _mm512_cvtepu32_epi64(_mm512_extracti64x4_epi64(other, 1)));
        _mm512_storeu_si512(oc, _mm512_cvtepi32_epi64(_mm512_castsi512_si256(sorted_cells)));
        _mm512_storeu_si512(oc + 8, _mm512_cvtepi32_epi64(_mm512_extracti64x4_epi64(sorted_cells, 1)));
        out.size += n;
        continue;
      }
      // Some cells hold several rows: order each such group by distance, then row (the same d2 as the general
      // path, from the same copies of x and y).
      alignas(64) std::int32_t cs[16];
      alignas(64) Row rs[16];
      alignas(64) std::int32_t ss[16];
      _mm512_store_si512(cs, sorted_cells);
      _mm512_store_si512(rs, other);
      _mm512_store_si512(ss, _mm512_permutexvar_epi32(_mm512_and_si512(key, _mm512_set1_epi32(15)), slots));
      Index m = 0;
      for (unsigned i = 0, j; i < n; i = j) {
        for (j = i + 1; j < n && cs[j] == cs[i];) ++j;
        Candidate group[16];
        for (unsigned k = i; k < j; ++k) {
          const double dx = ix.x[ss[k]] - w.xc, dy = sy[ss[k]] - w.yc;
          group[k - i] = Candidate{cs[k], rs[k], dx * dx + dy * dy};
        }
        sort_candidates(group, j - i);
        for (unsigned k = 0; k < (unique ? 1u : j - i); ++k) {
          oq[m] = q;
          oo[m] = group[k].row;
          oc[m] = group[k].cell;
          ++m;
        }
      }
      out.size += m;
      continue;
    }
    placer.place(q, w, out);
  }
}

bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
         __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx2") &&
         __builtin_cpu_supports("popcnt");
}
#else
bool cpu_has_avx512() { return false; }
#endif

#if PIP_GRID_AVX2
// One step of the bitonic network on 8 int32 lanes: each lane meets its partner lane ^ J and keeps the minimum,
// or the maximum in the lanes set in TakesMax (immediate shuffles and blends: no constant registers).
template <int J, int TakesMax>
PIP_AVX2 inline __m256i sort8_step(__m256i key) {
  __m256i other;
  if constexpr (J == 1)
    other = _mm256_shuffle_epi32(key, _MM_SHUFFLE(2, 3, 0, 1));
  else if constexpr (J == 2)
    other = _mm256_shuffle_epi32(key, _MM_SHUFFLE(1, 0, 3, 2));
  else
    other = _mm256_permute2x128_si256(key, key, 0x01);
  return _mm256_blend_epi32(_mm256_min_epi32(key, other), _mm256_max_epi32(key, other), TakesMax);
}

// The bitonic network for 8 int32 lanes, ascending: steps (k, j) = (2, 1), (4, 2), (4, 1), (8, 4), (8, 2),
// (8, 1); lane i takes the maximum where (i & j != 0) != (i & k != 0).
// Descending: lanes 8-15 of the 16-lane network, whose (8, j) steps take the other side.
template <bool Descending = false>
PIP_AVX2 inline __m256i sort8(__m256i key) {
  key = sort8_step<1, 0x66>(key);
  key = sort8_step<2, 0x3C>(key);
  key = sort8_step<1, 0x5A>(key);
  key = sort8_step<4, Descending ? 0x0F : 0xF0>(key);
  key = sort8_step<2, Descending ? 0x33 : 0xCC>(key);
  return sort8_step<1, Descending ? 0x55 : 0xAA>(key);
}

// The bitonic network for 16 int32 lanes in two registers (lanes 0-7 in a, 8-15 in b), ascending: a sorted up
// and b down make a bitonic sequence, merged by the steps (16, 8) (a keeps the minima), (16, 4), (16, 2), (16, 1).
PIP_AVX2 inline void sort16(__m256i& a, __m256i& b) {
  a = sort8(a);
  b = sort8<true>(b);
  const __m256i lo = _mm256_min_epi32(a, b);
  b = _mm256_max_epi32(a, b);
  a = lo;
  a = sort8_step<1, 0xAA>(sort8_step<2, 0xCC>(sort8_step<4, 0xF0>(a)));
  b = sort8_step<1, 0xAA>(sort8_step<2, 0xCC>(sort8_step<4, 0xF0>(b)));
}

// Writes entries [0, 8) of query q at o: the rows (uint32) and cells (int32) of two 4-lane halves.
PIP_AVX2 inline void store8(Index q, __m256i other, __m256i cells, Index* oq, Index* oo, Index* oc) {
  const __m256i qv = _mm256_set1_epi64x(q);
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oq), qv);
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oq + 4), qv);
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oo), _mm256_cvtepu32_epi64(_mm256_castsi256_si128(other)));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oo + 4), _mm256_cvtepu32_epi64(_mm256_extracti128_si256(other, 1)));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oc), _mm256_cvtepi32_epi64(_mm256_castsi256_si128(cells)));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(oc + 4), _mm256_cvtepi32_epi64(_mm256_extracti128_si256(cells, 1)));
}

// The AVX2 query loop. The common case, a window within two blocks on either side of the centre with at most 8
// candidates a side, stays in registers: each side's cells and rows are packed into two registers block by block;
// up to 8 in all are ordered in one register (keys cell * 8 + lane, free lanes INT32_MAX, the 8-lane bitonic
// network), 9 to 16 in two (keys cell * 16 + lane, the 16-lane network). With no two candidates in one cell the
// first n keys are the answer, written with full-width stores (the output keeps 16 entries of slack); cells
// shared by several rows are settled by the distance rule on the spot. Wider windows, or more candidates, go
// through the general path.
template <bool LaneMode, typename LaneT>
PIP_AVX2 PIP_FLATTEN void place_avx2(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec, Output& out) {
  QueryPlacer<LaneMode, Avx2Block<LaneMode, LaneT>> placer(ix, spec);
  const Geometry& g = placer.geometry();
  const Avx2Block<LaneMode, LaneT>& block = placer.block();
  const LaneT* lanes = LaneMode ? ix.lanes<LaneT>() : nullptr;
  const bool fast = static_cast<Index>(g.n_lon) * g.n_lat < (Index{1} << 27);  // cell * 16 + 15 < INT32_MAX
  const __m256i lane_id = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const __m256i lane_bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
  const __m256i nibble = _mm256_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28);
  const __m256i previous = _mm256_setr_epi32(0, 0, 1, 2, 3, 4, 5, 6);
  const __m256i none = _mm256_set1_epi32(std::numeric_limits<std::int32_t>::max());
  const double* sy = ix.y.data();
  const Row* srow = ix.row.data();
  const bool unique = spec.unique;
  // The slot of a candidate row: one of the slots [p - 2 kBlock, p + 2 kBlock] the fast path evaluates, found by
  // comparing their rows with it (in cache; pos[row] is a cache miss per row); the sentinels among them (row 0,
  // y infinite) are passed over.
  const auto local_slot = [&](const Centre& w, Row r) PIP_AVX2 -> Index {
    const Index a = w.p - 2 * kBlock;
    const __m256i key = _mm256_set1_epi32(static_cast<int>(r));
    std::uint64_t hits = static_cast<std::uint64_t>(srow[a + 4 * kBlock] == r) << (4 * kBlock);
    for (Index k = 0; k < 4; ++k) {
      const __m256i rows8 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(srow + a + kBlock * k));
      const auto eq = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(rows8, key))));
      hits |= static_cast<std::uint64_t>(eq) << (kBlock * k);
    }
    for (; hits; hits &= hits - 1) {
      const Index t = a + count_trailing_zeros(hits);
      if (std::isfinite(sy[t])) return t;
    }
    return ix.pos[r];
  };
  // Up to 16 candidates sorted by cell, some cells shared by several rows: each such group ordered by distance,
  // then row (the same d2 as the general path, from the same copies of x and y), the first kept if unique.
  struct {
    alignas(32) std::int32_t cell[16];
    alignas(32) Row row[16];
  } sorted;
  const auto settle = [&](Index q, const Centre& w, unsigned n) {
    Index* oq = out.q();
    Index* oo = out.o();
    Index* oc = out.c();
    Index m = 0;
    for (unsigned i = 0, j; i < n; i = j) {
      for (j = i + 1; j < n && sorted.cell[j] == sorted.cell[i];) ++j;
      Candidate group[16];
      for (unsigned k = i; k < j; ++k) {
        const Index slot = local_slot(w, sorted.row[k]);
        const double dx = ix.x[slot] - w.xc, dy = sy[slot] - w.yc;
        group[k - i] = Candidate{sorted.cell[k], sorted.row[k], dx * dx + dy * dy};
      }
      sort_candidates(group, j - i);
      for (unsigned k = 0; k < (unique ? 1u : j - i); ++k) {
        oq[m] = q;
        oo[m] = group[k].row;
        oc[m] = group[k].cell;
        ++m;
      }
    }
    out.size += m;
  };
  const Index Q = centres.size();
  for (Index q = 0; q < Q; ++q) {
    if (q + kAhead < Q) prefetch_centre(ix, lanes, ix.pos[centres[q + kAhead]]);
    const Centre w(ix, g, lanes, ix.pos[centres[q]]);
    if (!fast || sy[w.p + 2 * kBlock] <= w.yhi || sy[w.p - 2 * kBlock] >= w.ylo) {
      placer.place(q, w, out);
      continue;
    }
    // Two blocks either side at most. The cells and rows of the slots inside are packed into the next free
    // lanes of two registers per side (the block's packing permutation shifted by the lanes in use, then a
    // blend), while they fit: up to 8 a side.
    const __m256i zero = _mm256_setzero_si256();
    __m256i cells[2] = {zero, zero}, rows[2] = {zero, zero};
    unsigned used[2] = {0, 0};
    const auto add = [&](int side, Index s) PIP_AVX2 {
      const auto v = block.eval(s, w.yc, w.xc, w.lc);
      const unsigned n = used[side], k = static_cast<unsigned>(_mm_popcnt_u32(v.inside));
      if (n + k > 8) return false;
      const auto shifted = static_cast<std::uint32_t>(std::uint64_t{kCompress.lanes8[v.inside]} << (4 * n));
      const __m256i perm = _mm256_and_si256(_mm256_srlv_epi32(_mm256_set1_epi32(static_cast<int>(shifted)), nibble),
                                            _mm256_set1_epi32(15));
      const unsigned to = ((1u << (n + k)) - 1) ^ ((1u << n) - 1);
      const __m256i sel =
          _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(static_cast<int>(to)), lane_bit), lane_bit);
      cells[side] = _mm256_blendv_epi8(cells[side], _mm256_permutevar8x32_epi32(v.cell, perm), sel);
      rows[side] = _mm256_blendv_epi8(
          rows[side], _mm256_permutevar8x32_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(srow + s)), perm),
          sel);
      used[side] = n + k;
      return true;
    };
    bool fits = add(0, w.p + 1) && add(1, w.p - kBlock);
    if (fits && sy[w.p + kBlock] <= w.yhi) fits = add(0, w.p + 1 + kBlock);
    if (fits && sy[w.p - kBlock] >= w.ylo) fits = add(1, w.p - 2 * kBlock);
    const unsigned n = used[0] + used[1];
    if (fits && n <= 8) {
      // One register: the backward side's lanes moved behind the forward side's; keys cell * 8 + lane.
      const __m256i from = _mm256_sub_epi32(lane_id, _mm256_set1_epi32(static_cast<int>(used[0])));
      const __m256i forward = _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(used[0])), lane_id);
      const __m256i c = _mm256_blendv_epi8(_mm256_permutevar8x32_epi32(cells[1], from), cells[0], forward);
      const __m256i r = _mm256_blendv_epi8(_mm256_permutevar8x32_epi32(rows[1], from), rows[0], forward);
      const __m256i in_use = _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(n)), lane_id);
      const __m256i key = sort8(_mm256_blendv_epi8(none, _mm256_add_epi32(_mm256_slli_epi32(c, 3), lane_id), in_use));
      const __m256i sorted_cells = _mm256_srai_epi32(key, 3);
      const unsigned later = ((1u << n) - 1) & ~1u;
      const __m256i same = _mm256_cmpeq_epi32(sorted_cells, _mm256_permutevar8x32_epi32(sorted_cells, previous));
      const __m256i other = _mm256_permutevar8x32_epi32(r, _mm256_and_si256(key, _mm256_set1_epi32(7)));
      out.reserve(out.size + 16);
      if (!PIP_UNLIKELY(static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(same))) & later)) {
        // One row per cell: the sorted keys are the answer.
        store8(q, other, sorted_cells, out.q(), out.o(), out.c());
        out.size += n;
      } else {
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.cell), sorted_cells);
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.row), other);
        settle(q, w, n);
      }
      continue;
    } else if (fits) {
      // 9 to 16: keys cell * 16 + lane over both registers (the backward side's lanes 8-15), the 16-lane network.
      const auto keys = [&](int side) PIP_AVX2 {
        const __m256i in_use = _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(used[side])), lane_id);
        const __m256i lane = _mm256_add_epi32(lane_id, _mm256_set1_epi32(8 * side));
        return _mm256_blendv_epi8(none, _mm256_add_epi32(_mm256_slli_epi32(cells[side], 4), lane), in_use);
      };
      __m256i ka = keys(0), kb = keys(1);
      sort16(ka, kb);
      const __m256i ca = _mm256_srai_epi32(ka, 4), cb = _mm256_srai_epi32(kb, 4);
      const __m256i before_b = _mm256_blend_epi32(_mm256_permutevar8x32_epi32(cb, previous),
                                                  _mm256_permutevar8x32_epi32(ca, _mm256_set1_epi32(7)), 0x01);
      const unsigned same =
          static_cast<unsigned>(_mm256_movemask_ps(
              _mm256_castsi256_ps(_mm256_cmpeq_epi32(ca, _mm256_permutevar8x32_epi32(ca, previous))))) |
          static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(cb, before_b)))) << 8;
      const unsigned later = ((1u << n) - 1) & ~1u;
      // The row of key lane l: lane l & 7 of the forward (l < 8) or backward register.
      const auto row_of = [&](__m256i key) PIP_AVX2 {
        const __m256i lane = _mm256_and_si256(key, _mm256_set1_epi32(15));
        return _mm256_blendv_epi8(_mm256_permutevar8x32_epi32(rows[0], lane),
                                  _mm256_permutevar8x32_epi32(rows[1], lane),
                                  _mm256_cmpgt_epi32(lane, _mm256_set1_epi32(7)));
      };
      const __m256i ra = row_of(ka), rb = row_of(kb);
      out.reserve(out.size + 16);
      if (!PIP_UNLIKELY(same & later)) {
        Index* oq = out.q();
        Index* oo = out.o();
        Index* oc = out.c();
        store8(q, ra, ca, oq, oo, oc);
        store8(q, rb, cb, oq + 8, oo + 8, oc + 8);
        out.size += n;
      } else {
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.cell), ca);
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.cell + 8), cb);
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.row), ra);
        _mm256_store_si256(reinterpret_cast<__m256i*>(sorted.row + 8), rb);
        settle(q, w, n);
      }
      continue;
    }
    placer.place(q, w, out);  // more than 8 candidates a side: the general path
  }
}

bool cpu_has_avx2() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("popcnt");
}
#else
bool cpu_has_avx2() { return false; }
#endif

#if PIP_GRID_SSE2
// One step of the bitonic network on 8 int32 keys held in a (lanes 0-3) and b (lanes 4-7): each lane meets its
// partner lane ^ j and keeps the minimum, or the maximum where takes_max is set. SSE2 has no 32-bit min / max:
// a lane takes its partner's key exactly where (key > partner) differs from takes_max.
template <int J>
inline void sort_step(__m128i& a, __m128i& b, __m128i max_a, __m128i max_b) {
  if constexpr (J == 4) {  // partners across the registers: a keeps the minima, b the maxima
    const __m128i gt = _mm_cmpgt_epi32(a, b);
    const __m128i lo = _mm_or_si128(_mm_and_si128(gt, b), _mm_andnot_si128(gt, a));
    b = _mm_or_si128(_mm_and_si128(gt, a), _mm_andnot_si128(gt, b));
    a = lo;
  } else {
    constexpr int kSwap = J == 1 ? _MM_SHUFFLE(2, 3, 0, 1) : _MM_SHUFFLE(1, 0, 3, 2);
    const auto step = [](__m128i key, __m128i max) {
      const __m128i other = _mm_shuffle_epi32(key, kSwap);
      const __m128i take = _mm_xor_si128(_mm_cmpgt_epi32(key, other), max);
      return _mm_or_si128(_mm_and_si128(take, other), _mm_andnot_si128(take, key));
    };
    a = step(a, max_a);
    b = step(b, max_b);
  }
}

// The lanes of step (k, j) of the 8-key network that take the maximum, as all-ones int32 lanes.
inline __m128i takes_max(int k, int j, int first) {
  alignas(16) std::int32_t m[4];
  for (int i = 0; i < 4; ++i) m[i] = (((first + i) & j) != 0) != (((first + i) & k) != 0) ? -1 : 0;
  return _mm_load_si128(reinterpret_cast<const __m128i*>(m));
}

// The SSE2 query loop, as the AVX2 one: up to 8 candidates, the common case, are ordered in two registers (keys
// cell * 8 + lane, free lanes INT32_MAX, the 6 steps of the bitonic network for 8); with no two in one cell the
// first n keys are the answer, written with full-width stores (the output keeps 8 entries of slack). More
// candidates, or cells shared by several rows, take the general ordering.
template <bool LaneMode, typename LaneT>
PIP_FLATTEN void place_sse2(const RoadIndex& ix, const RefVecI& centres, const GridSpec& spec, Output& out) {
  QueryPlacer<LaneMode, Sse2Block<LaneMode, LaneT>> placer(ix, spec);
  const Geometry& g = placer.geometry();
  const Candidates& c = placer.candidates();
  const LaneT* lanes = LaneMode ? ix.lanes<LaneT>() : nullptr;
  const bool fast = static_cast<Index>(g.n_lon) * g.n_lat < (Index{1} << 27);  // cell * 8 + 7 < INT32_MAX
  // takes_max of the steps (k, j) = (2, 1), (4, 2), (4, 1), (8, 2), (8, 1) for lanes 0-3 and 4-7; (8, 4) is fixed.
  const __m128i m21a = takes_max(2, 1, 0), m21b = takes_max(2, 1, 4);
  const __m128i m42a = takes_max(4, 2, 0), m42b = takes_max(4, 2, 4);
  const __m128i m41a = takes_max(4, 1, 0), m41b = takes_max(4, 1, 4);
  const __m128i m82a = takes_max(8, 2, 0), m82b = takes_max(8, 2, 4);
  const __m128i m81a = takes_max(8, 1, 0), m81b = takes_max(8, 1, 4);
  const __m128i lane_a = _mm_setr_epi32(0, 1, 2, 3), lane_b = _mm_setr_epi32(4, 5, 6, 7);
  const __m128i none = _mm_set1_epi32(std::numeric_limits<std::int32_t>::max());
  const __m128i zero = _mm_setzero_si128();
  const Index Q = centres.size();
  for (Index q = 0; q < Q; ++q) {
    if (q + kAhead < Q) prefetch_centre(ix, lanes, ix.pos[centres[q + kAhead]]);
    placer.collect(Centre(ix, g, lanes, ix.pos[centres[q]]));
    const Index n = c.size;
    if (fast && n <= 8) {
      const __m128i count = _mm_set1_epi32(static_cast<int>(n));
      const auto keys = [&](const std::int32_t* cells, __m128i lane_id) {
        const __m128i used = _mm_cmpgt_epi32(count, lane_id);
        const __m128i key =
            _mm_add_epi32(_mm_slli_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(cells)), 3), lane_id);
        return _mm_or_si128(_mm_and_si128(used, key), _mm_andnot_si128(used, none));
      };
      __m128i a = keys(c.cell.data(), lane_a), b = keys(c.cell.data() + 4, lane_b);
      sort_step<1>(a, b, m21a, m21b);
      sort_step<2>(a, b, m42a, m42b);
      sort_step<1>(a, b, m41a, m41b);
      sort_step<4>(a, b, zero, zero);
      sort_step<2>(a, b, m82a, m82b);
      sort_step<1>(a, b, m81a, m81b);
      const __m128i ca = _mm_srai_epi32(a, 3), cb = _mm_srai_epi32(b, 3);
      // Each sorted cell against the one before it (lane 0 has none; lanes from n on are unused).
      const __m128i prev_a = _mm_slli_si128(ca, 4);
      const __m128i prev_b = _mm_or_si128(_mm_slli_si128(cb, 4), _mm_srli_si128(ca, 12));
      const unsigned same = static_cast<unsigned>(_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(ca, prev_a)))) |
                            static_cast<unsigned>(_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(cb, prev_b)))) << 4;
      const unsigned later = ((1u << n) - 1) & ~1u;
      if (!PIP_UNLIKELY(same & later)) {
        // One row per cell: the sorted keys are the answer.
        out.reserve(out.size + 8);
        Index* oq = out.q();
        Index* oo = out.o();
        Index* oc = out.c();
        const __m128i qv = _mm_set1_epi64x(q);
        for (int k = 0; k < 8; k += 2) _mm_storeu_si128(reinterpret_cast<__m128i*>(oq + k), qv);
        // Cells are non-negative: zero extension.
        _mm_storeu_si128(reinterpret_cast<__m128i*>(oc), _mm_unpacklo_epi32(ca, zero));
        _mm_storeu_si128(reinterpret_cast<__m128i*>(oc + 2), _mm_unpackhi_epi32(ca, zero));
        _mm_storeu_si128(reinterpret_cast<__m128i*>(oc + 4), _mm_unpacklo_epi32(cb, zero));
        _mm_storeu_si128(reinterpret_cast<__m128i*>(oc + 6), _mm_unpackhi_epi32(cb, zero));
        alignas(16) std::int32_t key[8];
        _mm_store_si128(reinterpret_cast<__m128i*>(key), a);
        _mm_store_si128(reinterpret_cast<__m128i*>(key + 4), b);
        const Row* rows = c.row.data();
        for (int k = 0; k < 8; ++k) oo[k] = rows[key[k] & 7];
        out.size += n;
        continue;
      }
    }
    placer.emit(q, out);
  }
}
#endif

// The evaluation paths, slowest first; the best one the CPU has, up to a limit the tests may lower, is used.
enum class Path { Portable = 0, Sse2 = 1, Avx2 = 2, Avx512 = 3 };
constexpr const char* kPathNames[] = {"portable", "sse2", "avx2", "avx512"};

std::atomic<int> g_path_limit{static_cast<int>(Path::Avx512)};

Path best_path() {
  static const Path best = cpu_has_avx512() ? Path::Avx512
                           : cpu_has_avx2() ? Path::Avx2
                                            : (PIP_GRID_SSE2 ? Path::Sse2 : Path::Portable);
  return best;
}

Path active_path() {
  return static_cast<Path>(std::min(static_cast<int>(best_path()), g_path_limit.load(std::memory_order_relaxed)));
}

// The calling thread's index storage, kept between calls. Reached through this function, not named in
// place_on_grid: GCC would otherwise specialise the query loops on the thread-local's address and look it up
// (a call to __tls_get_addr in a shared library) once per query.
#if defined(__GNUC__) || defined(__clang__)
__attribute__((noinline))
#endif
RoadIndex& thread_index() {
  thread_local RoadIndex kept;
  return kept;
}

// The checks of place_on_grid before its row scan (which also tells whether the positions are finite).
void check_sizes(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const GridSpec& spec) {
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
}

void check_centres(const RefVecI& centres, Index N) {
  for (Index q = 0; q < centres.size(); ++q)
    if (centres[q] < 0 || centres[q] >= N)
      fail("`centres` holds ", centres[q], " at index ", q, "; expected row indices in [0, ", N, ")");
}

}  // namespace

void check_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const RefVecI& centres,
                const GridSpec& spec) {
  check_sizes(frame, x, y, lane, spec);
  require_finite("x", x);
  require_finite("y", y);
  check_centres(centres, frame.size());
}

namespace {

// The whole placement into `out`: checks, index, queries.
void place(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const RefVecI& centres,
           const GridSpec& spec, Output& out) {
  check_sizes(frame, x, y, lane, spec);
  const Index N = frame.size();
  const bool lane_mode = spec.mode == GridMode::Lane;
  const RowScan scan = scan_rows(frame, x, y, lane, lane_mode);
  if (!scan.finite) {
    require_finite("x", x);
    require_finite("y", y);
  }
  check_centres(centres, N);
  if (centres.size() == 0) return;

  RoadIndex& ix = thread_index();
  struct Keep {  // the storage stays for the thread's next call unless it is large
    RoadIndex& ix;
    ~Keep() {
      if (ix.bytes() > kKeepIndexBytes) ix.release();
    }
  } keep{ix};
  build_index(frame, x, y, lane, lane_mode, scan, ix);
  out.begin(8 * centres.size());
  const bool narrow = lane_mode && ix.narrow;
  const Path path = active_path();
#if PIP_GRID_AVX512
  if (path == Path::Avx512) {
    if (!lane_mode)
      place_avx512<false, Index>(ix, centres, spec, out);
    else if (narrow)
      place_avx512<true, std::int32_t>(ix, centres, spec, out);
    else
      place_avx512<true, Index>(ix, centres, spec, out);
    return;
  }
#endif
#if PIP_GRID_AVX2
  if (path == Path::Avx2) {
    if (!lane_mode)
      place_avx2<false, Index>(ix, centres, spec, out);
    else if (narrow)
      place_avx2<true, std::int32_t>(ix, centres, spec, out);
    else
      place_avx2<true, Index>(ix, centres, spec, out);
    return;
  }
#endif
#if PIP_GRID_SSE2
  if (path == Path::Sse2) {
    if (!lane_mode)
      place_sse2<false, Index>(ix, centres, spec, out);
    else if (narrow)
      place_sse2<true, std::int32_t>(ix, centres, spec, out);
    else
      place_sse2<true, Index>(ix, centres, spec, out);
    return;
  }
#endif
  (void)path;
  if (!lane_mode)
    place_portable<false, Index>(ix, centres, spec, out);
  else if (narrow)
    place_portable<true, std::int32_t>(ix, centres, spec, out);
  else
    place_portable<true, Index>(ix, centres, spec, out);
}

}  // namespace

GridPlacement place_on_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec) {
  Output out;
  place(frame, x, y, lane, centres, spec, out);
  return out.finish();
}

GridInto place_on_grid_into(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec, const GridBuffers& into,
                            GridPlacement& grown) {
  if (into.capacity < 0 || (into.capacity > 0 && (!into.query || !into.other || !into.cell)))
    fail("the output buffers must hold capacity >= 0 entries each; got ", into.capacity);
  // The outputs are written while the inputs are read: apart from them and from one another.
  const Index C = into.capacity;
  const ByteRange outs[] = {byte_range("query", into.query, C, sizeof(Index)),
                            byte_range("other", into.other, C, sizeof(Index)),
                            byte_range("cell", into.cell, C, sizeof(Index))};
  const ByteRange ins[] = {byte_range("frame", frame.data(), frame.size(), sizeof(Index)),
                           byte_range("x", x.data(), x.size(), sizeof(double)),
                           byte_range("y", y.data(), y.size(), sizeof(double)),
                           byte_range("lane", lane.data(), lane.size(), sizeof(Index)),
                           byte_range("centres", centres.data(), centres.size(), sizeof(Index))};
  for (int i = 0; i < 3; ++i) {
    for (int j = i + 1; j < 3; ++j)
      if (ranges_overlap(outs[i], outs[j]))
        fail("the output arrays `", outs[i].name, "` and `", outs[j].name, "` overlap");
    for (const ByteRange& v : ins)
      if (ranges_overlap(outs[i], v))
        fail("the output array `", outs[i].name, "` shares memory with the input `", v.name, "`");
  }
  Output out(into);
  place(frame, x, y, lane, centres, spec, out);
  GridPlacement result = out.finish();
  if (!out.in_buffers()) grown = std::move(result);
  return GridInto{out.size, out.in_buffers()};
}

bool set_grid_simd(bool enabled) {
  g_path_limit.store(static_cast<int>(enabled ? Path::Avx512 : Path::Portable), std::memory_order_relaxed);
  return active_path() != Path::Portable;
}

std::string grid_path(const std::string& limit) {
  if (!limit.empty()) {
    const auto* end = std::end(kPathNames);
    const auto* it = std::find(std::begin(kPathNames), end, limit);
    if (it == end) fail("`limit` must be \"portable\", \"sse2\", \"avx2\" or \"avx512\", got \"", limit, "\"");
    g_path_limit.store(static_cast<int>(it - std::begin(kPathNames)), std::memory_order_relaxed);
  }
  return kPathNames[static_cast<int>(active_path())];
}

}  // namespace pip
