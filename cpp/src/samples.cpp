#include "pip/samples.hpp"

#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

#include "pip/memory.hpp"
#include "pip/resample.hpp"
#include "pip/simd.hpp"

namespace pip {

namespace {

// The first row that breaks the table layout, named (the slow path of track_runs: only runs on bad input).
[[noreturn]] void fail_layout(const Index* track, const Index* frame, Index N) {
  for (Index i = 1; i < N; ++i) {
    if (track[i] == track[i - 1]) {
      // frame[i - 1] + 1 without wrapping at INT64_MAX
      if (frame[i - 1] == std::numeric_limits<Index>::max() || frame[i] != frame[i - 1] + 1)
        fail("track ", track[i], ": frame ", frame[i], " at row ", i, " does not follow frame ", frame[i - 1],
             "; expected one row per grid step (the output of resample_tracks)");
    } else if (track[i] < track[i - 1]) {
      fail("rows are not sorted by track: row ", i, " (track ", track[i], ") follows track ", track[i - 1]);
    }
  }
  fail("the track table breaks its layout");  // not reached: the caller found a bad row
}

// The first block of kBlock rows, from `begin` (>= 1) on, holding a row that does not continue the track of the
// row before it one frame later (a track starts there, or the layout is broken); N when there is none. The test
// of a block uses XOR and subtraction only (a frame step of 1 modulo 2^64), which vectorise on every x86-64 and
// ARM; steps that wrap past INT64_MAX are caught by the block's first and last frames.
constexpr Index kBlock = 32;

PIP_MULTIVERSION Index next_odd_block(const Index* track, const Index* frame, Index begin, Index N) {
  Index b = begin;
  for (; b + kBlock <= N; b += kBlock) {
    std::uint64_t diff = 0;
    for (Index i = b; i < b + kBlock; ++i) {
      const std::uint64_t t0 = static_cast<std::uint64_t>(track[i - 1]), t1 = static_cast<std::uint64_t>(track[i]);
      const std::uint64_t f0 = static_cast<std::uint64_t>(frame[i - 1]), f1 = static_cast<std::uint64_t>(frame[i]);
      diff |= (t1 ^ t0) | ((f1 - f0) ^ 1u);
    }
    if (diff != 0 || frame[b + kBlock - 1] < frame[b - 1]) return b;
  }
  return b < N ? b : N;  // a last partial block is checked row by row
}

// Checks the table layout (sorted by track, consecutive frames within a track) and calls on_run(start, end) for
// each run [start, end) of one track, in order, as soon as its end is found (the caller may write its output while
// the rest is read). Blocks of rows that only continue a track pass a quick vectorised test; the others (where a
// track starts, or something is wrong) are checked row by row.
template <typename F>
void for_each_run(const RefVecI& track_ref, const RefVecI& frame_ref, F&& on_run) {
  const Index N = track_ref.size();
  require_size("frame", frame_ref.size(), N);
  const Index* track = track_ref.data();
  const Index* frame = frame_ref.data();
  Index start = 0;
  for (Index b = next_odd_block(track, frame, 1, N); b < N; b = next_odd_block(track, frame, b + kBlock, N)) {
    const Index e = std::min(N, b + kBlock);
    for (Index i = b; i < e; ++i) {
      if (track[i] == track[i - 1]) {
        if (frame[i - 1] == std::numeric_limits<Index>::max() || frame[i] != frame[i - 1] + 1)
          fail_layout(track, frame, N);
      } else if (track[i] < track[i - 1]) {
        fail_layout(track, frame, N);
      } else {
        on_run(start, i);
        start = i;
      }
    }
  }
  if (N > 0) on_run(start, N);
}

// Where each run of one track starts, with N appended: run r is rows [runs[r], runs[r + 1]).
std::vector<Index> track_runs(const RefVecI& track, const RefVecI& frame) {
  std::vector<Index> runs{0};
  for_each_run(track, frame, [&](Index, Index end) { runs.push_back(end); });
  if (runs.size() == 1) runs.push_back(0);  // no rows: one empty run
  return runs;
}

// An output vector of n (<= the table's rows) entries, uninitialised (every entry is written), on huge pages where
// it is large.
void allocate(VecI& v, Index n) {
  v.resize(n);
  advise_huge_pages(v.data(), static_cast<std::size_t>(n) * sizeof(Index));
}

// floor(x / s) for s >= 1.
inline Index floor_div(Index x, Index s) {
  const Index q = x / s;
  return (x % s < 0) ? q - 1 : q;
}

// The labels of the samples at rows i0, i0 + 1, ..., i0 + m - 1 of one track whose windows are all inside the
// track (i0 - max(window, history) and i0 + m - 1 + max(window, future) in its run): the windows are then the
// same for every sample, so the loads are contiguous and the loop vectorises (the row-by-row loop of
// maneuver_labels, with the clipping gone; the same operations, so the same results).
PIP_MULTIVERSION void label_stretch(const Index* __restrict ln, const double* __restrict x, Index i0, Index m,
                                    Index window, Index history, Index future, double ratio, Index* __restrict lat_out,
                                    Index* __restrict lon_out) {
  const Index* l = ln + i0;
  const Index* lb = ln + i0 - window;
  const Index* la = ln + i0 + window;
  const double* xi = x + i0;
  const double* xb = x + i0 - history;
  const double* xf = x + i0 + future;
  const double hb = static_cast<double>(history), fa = static_cast<double>(future);
  for (Index k = 0; k < m; ++k) {
    const Index l_i = l[k], l_b = lb[k], l_a = la[k];
    const Index right = (l_a > l_i) | (l_i > l_b);
    const Index left = (l_a < l_i) | (l_i < l_b);
    lat_out[k] = right ? 2 : left;
    const double v_hist = (xi[k] - xb[k]) / hb;
    const double v_fut = (xf[k] - xi[k]) / fa;
    lon_out[k] = (v_hist > 0.0) & (v_fut < ratio * v_hist);
  }
}

}  // namespace

TrackExtent track_extent(const RefVecI& track, const RefVecI& frame) {
  const std::vector<Index> runs = track_runs(track, frame);
  TrackExtent e;
  allocate(e.before, track.size());
  allocate(e.after, track.size());
  Index* before = e.before.data();
  Index* after = e.after.data();
  for (std::size_t r = 0; r + 1 < runs.size(); ++r) {
    const Index start = runs[r], last = runs[r + 1] - 1;
    for (Index j = start; j <= last; ++j) {
      before[j] = j - start;
      after[j] = last - j;
    }
  }
  return e;
}

VecI sample_index(const RefVecI& track, const RefVecI& frame, Index history, Index future, Index stride) {
  if (history < 0) fail("`history` must be >= 0, got ", history);
  if (future < 0) fail("`future` must be >= 0, got ", future);
  if (stride < 1) fail("`stride` must be >= 1, got ", stride);
  const Index* f = frame.data();
  // Within a run [start, end) the valid rows are [start + history, end - 1 - future], present only when
  // history + future < end - start (compared without forming the sum: any int64 history and future are accepted).
  // Frames step by one inside a run, so the rows with frame % stride == 0 are counted and placed by arithmetic.
  // They are written run by run while the table is read (at most one per row), then the output is trimmed.
  VecI rows;
  allocate(rows, track.size());
  Index* out = rows.data();
  Index total = 0;
  for_each_run(track, frame, [&](Index start, Index end) {
    const Index n = end - start;
    if (history >= n || future >= n - history) return;
    const Index lo = start + history, hi = end - 1 - future;
    if (stride == 1) {
      for (Index i = lo; i <= hi; ++i) out[total++] = i;
      return;
    }
    // multiples of stride among the frames f[lo] .. f[hi] (consecutive)
    const Index count = floor_div(f[hi], stride) - floor_div(f[lo], stride) + (f[lo] % stride == 0 ? 1 : 0);
    if (count == 0) return;          // (then `first` below could lie beyond int64)
    const Index m = f[lo] % stride;  // in (-stride, stride)
    const Index first = lo + (m == 0 ? 0 : (m > 0 ? stride - m : -m));
    for (Index j = 0; j < count; ++j) out[total++] = first + j * stride;  // <= hi: no overflow
  });
  rows.conservativeResize(total);  // shrinks in place (realloc)
  return rows;
}

Labels maneuver_labels(const RefVecI& track, const RefVecI& frame, const RefVecI& lane, const RefVecD& lon,
                       const RefVecI& rows, const LabelOptions& options) {
  if (options.lateral_window < 1) fail("`lateral_window` must be >= 1, got ", options.lateral_window);
  if (options.history < 1) fail("`history` must be >= 1, got ", options.history);
  if (options.future < 1) fail("`future` must be >= 1, got ", options.future);
  require_positive("brake_ratio", options.brake_ratio);
  const Index N = track.size();
  require_size("lane", lane.size(), N);
  require_size("lon", lon.size(), N);
  if (!all_finite(lon.data(), N)) require_finite("lon", lon);
  const std::vector<Index> runs = track_runs(track, frame);
  const Index S = rows.size();
  Labels out;
  allocate(out.lateral, S);
  allocate(out.longitudinal, S);
  const Index* ln = lane.data();
  const double* x = lon.data();
  const Index* row = rows.data();
  Index* lat_out = out.lateral.data();
  Index* lon_out = out.longitudinal.data();
  const Index window = options.lateral_window, history = options.history, future = options.future;
  const double ratio = options.brake_ratio;
  const Index reach_back = std::max(window, history), reach_ahead = std::max(window, future);
  constexpr Index kStretch = 8;  // shorter stretches go row by row
  // The run holding the previous row: rows usually come sorted, so the next one mostly falls in the same run.
  Index run_start = runs[0], run_end = runs[1];
  for (Index q = 0; q < S; ++q) {
    const Index i = row[q];
    // one unsigned comparison each: i in [0, N), i in [run_start, run_end)
    if (static_cast<std::uint64_t>(i) >= static_cast<std::uint64_t>(N))
      fail("`rows` entry ", q, " is ", i, "; expected a row index in [0, ", N, ")");
    if (static_cast<std::uint64_t>(i - run_start) >= static_cast<std::uint64_t>(run_end - run_start)) {
      const auto it = std::upper_bound(runs.begin(), runs.end(), i);  // runs[0] = 0 <= i < N = runs.back()
      run_start = *(it - 1);
      run_end = *it;
    }
    const Index before = i - run_start, after = run_end - 1 - i;
    if (before >= reach_back && after >= reach_ahead) {
      // Rows i, i + 1, ... (as sample_index gives them) whose windows all lie inside this run: labelled together.
      const Index limit = std::min(S - q, after - reach_ahead + 1);
      Index m = 1;
      while (m < limit && row[q + m] == i + m) ++m;
      if (m >= kStretch) {
        label_stretch(ln, x, i, m, window, history, future, ratio, lat_out + q, lon_out + q);
        q += m - 1;
        continue;
      }
    }
    // Lateral (CS-LSTM rule): right when the lane id increases over the 4 s before or after t, else left when
    // it decreases, else keep. Windows are clipped to the track.
    const Index l_i = ln[i], l_b = ln[i - std::min(window, before)], l_a = ln[i + std::min(window, after)];
    const bool right = (l_a > l_i) | (l_i > l_b);
    const bool left = (l_a < l_i) | (l_i < l_b);
    lat_out[q] = right ? 2 : static_cast<Index>(left);
    // Longitudinal: mean speeds from displacement over the clipped windows; brake when the future mean speed is
    // below brake_ratio times the past mean speed (normal when a window is empty or the past speed is not > 0).
    const Index hb = std::min(history, before);
    const Index fa = std::min(future, after);
    Index brake = 0;
    if (hb > 0 && fa > 0) {
      const double v_hist = (x[i] - x[i - hb]) / static_cast<double>(hb);
      const double v_fut = (x[i + fa] - x[i]) / static_cast<double>(fa);
      brake = (v_hist > 0.0) & (v_fut < ratio * v_hist);
    }
    lon_out[q] = brake;
  }
  return out;
}

}  // namespace pip
