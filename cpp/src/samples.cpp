#include "pip/samples.hpp"

#include <algorithm>
#include <limits>
#include <vector>

namespace pip {

namespace {

// Calls f(start, end) for every run [start, end) of one track, after checking the table layout.
template <typename F>
void for_each_track(const RefVecI& track, const RefVecI& frame, F&& f) {
  const Index N = track.size();
  require_size("frame", frame.size(), N);
  Index start = 0;
  for (Index i = 1; i <= N; ++i) {
    if (i < N && track[i] == track[i - 1]) {
      // frame[i - 1] + 1 without wrapping at INT64_MAX
      if (frame[i - 1] == std::numeric_limits<Index>::max() || frame[i] != frame[i - 1] + 1)
        fail("track ", track[i], ": frame ", frame[i], " at row ", i, " does not follow frame ", frame[i - 1],
             "; expected one row per grid step (the output of resample_tracks)");
      continue;
    }
    if (i < N && track[i] < track[i - 1])
      fail("rows are not sorted by track: row ", i, " (track ", track[i], ") follows track ", track[i - 1]);
    f(start, i);
    start = i;
  }
}

}  // namespace

TrackExtent track_extent(const RefVecI& track, const RefVecI& frame) {
  TrackExtent e;
  e.before.resize(track.size());
  e.after.resize(track.size());
  for_each_track(track, frame, [&](Index start, Index end) {
    for (Index j = start; j < end; ++j) {
      e.before[j] = j - start;
      e.after[j] = end - 1 - j;
    }
  });
  return e;
}

VecI sample_index(const RefVecI& track, const RefVecI& frame, Index history, Index future, Index stride) {
  if (history < 0) fail("`history` must be >= 0, got ", history);
  if (future < 0) fail("`future` must be >= 0, got ", future);
  if (stride < 1) fail("`stride` must be >= 1, got ", stride);
  // Within a run of one track, the valid rows are [start + history, end - 1 - future]; two passes (count, fill)
  // write the result without reallocation.
  Index count = 0;
  VecI rows;
  for (int pass = 0; pass < 2; ++pass) {
    if (pass == 1) rows.resize(count);
    Index r = 0;
    for_each_track(track, frame, [&](Index start, Index end) {
      // A run of n rows has valid rows only when history + future < n; compared without forming the sum (any
      // int64 history and future are accepted, the loop bounds below then stay inside [start, end)).
      const Index n = end - start;
      if (history >= n || future >= n - history) return;
      for (Index i = start + history; i <= end - 1 - future; ++i) {
        if (stride > 1 && frame[i] % stride != 0) continue;
        if (pass == 0)
          ++count;
        else
          rows[r++] = i;
      }
    });
  }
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
  require_finite("lon", lon);
  const TrackExtent e = track_extent(track, frame);
  Labels out;
  out.lateral.resize(rows.size());
  out.longitudinal.resize(rows.size());
  for (Index q = 0; q < rows.size(); ++q) {
    const Index i = rows[q];
    if (i < 0 || i >= N) fail("`rows` entry ", q, " is ", i, "; expected a row index in [0, ", N, ")");
    // Lateral (CS-LSTM rule): right when the lane id increases over the 4 s before or after t, else left when
    // it decreases, else keep. Windows are clipped to the track.
    const Index lb = i - std::min(options.lateral_window, e.before[i]);
    const Index ub = i + std::min(options.lateral_window, e.after[i]);
    if (lane[ub] > lane[i] || lane[i] > lane[lb])
      out.lateral[q] = 2;
    else if (lane[ub] < lane[i] || lane[i] < lane[lb])
      out.lateral[q] = 1;
    else
      out.lateral[q] = 0;
    // Longitudinal: mean speeds from displacement over the clipped windows; brake when the future mean speed is
    // below brake_ratio times the past mean speed (normal when a window is empty or the past speed is not > 0).
    const Index hb = std::min(options.history, e.before[i]);
    const Index fa = std::min(options.future, e.after[i]);
    out.longitudinal[q] = 0;
    if (hb > 0 && fa > 0) {
      const double v_hist = (lon[i] - lon[i - hb]) / static_cast<double>(hb);
      const double v_fut = (lon[i + fa] - lon[i]) / static_cast<double>(fa);
      if (v_hist > 0.0 && v_fut < options.brake_ratio * v_hist) out.longitudinal[q] = 1;
    }
  }
  return out;
}

}  // namespace pip
