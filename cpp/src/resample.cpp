#include "pip/resample.hpp"

#include <cmath>
#include <vector>

namespace pip {

Resampled resample_tracks(const RefVecI& vehicle, const RefVecD& time, const RefMatD& values, const RefMatI& discrete,
                          const ResampleOptions& options) {
  require_positive("dt", options.dt);
  require_positive("max_gap", options.max_gap);
  const Index N = vehicle.size();
  require_size("time", time.size(), N);
  require_size("values", values.rows(), N, "rows");
  require_size("discrete", discrete.rows(), N, "rows");
  require_finite("time", time);
  require_finite("values", values);
  const Index C = values.cols(), D = discrete.cols();
  const double dt = options.dt;
  // Grid times within 1e-6 s of a sample count as inside it (NGSIM frame * 0.1 is not exact in binary).
  const double eps = 1e-6;

  // Pass 1: validate ordering, find segments and their grid ranges.
  struct Segment {
    Index first, last;      // sample rows, inclusive
    Index k_first, k_last;  // grid indices, inclusive
  };
  std::vector<Segment> segments;
  Index total = 0;
  Index seg_start = 0;
  // Grid indices are int64 and k * dt must be a time near a sample: |time / dt| below 2^53 (exact integers in a
  // double), checked before the float -> int conversion (a value out of int64's range would be undefined).
  constexpr double kMaxGrid = 9007199254740992.0;  // 2^53
  auto grid_index = [&](double q, Index row) {
    if (!(std::abs(q) < kMaxGrid))
      fail("`time` ", time[row], " at row ", row, " is ", q, " grid steps of dt = ", dt,
           " from 0; at most 2^53 are supported (|time / dt| < 2^53)");
    return static_cast<Index>(q);
  };
  auto close_segment = [&](Index first, Index last) {
    const Index k0 = grid_index(std::ceil((time[first] - eps) / dt), first);
    const Index k1 = grid_index(std::floor((time[last] + eps) / dt), last);
    if (k1 >= k0) {
      segments.push_back({first, last, k0, k1});
      total = checked_add("resampled rows", total, k1 - k0 + 1);
    }
  };
  for (Index i = 1; i <= N; ++i) {
    const bool end = (i == N);
    if (!end) {
      if (vehicle[i] < vehicle[i - 1])
        fail("rows are not sorted by vehicle id: row ", i, " (vehicle ", vehicle[i], ") follows vehicle ",
             vehicle[i - 1], "; sort by (vehicle, time)");
      if (vehicle[i] == vehicle[i - 1]) {
        if (time[i] == time[i - 1])
          fail("vehicle ", vehicle[i], " has a duplicate time ", time[i], " at rows ", i - 1, " and ", i);
        if (time[i] < time[i - 1])
          fail("vehicle ", vehicle[i], " has unsorted times: row ", i, " (t=", time[i], ") follows t=", time[i - 1]);
      }
    }
    if (end || vehicle[i] != vehicle[i - 1] || time[i] - time[i - 1] > options.max_gap) {
      close_segment(seg_start, i - 1);
      seg_start = i;
    }
  }

  require_allocatable("resampled rows", total, checked_add("resampled columns", 3, checked_add("columns", C, D)),
                      sizeof(double));
  Resampled out;
  out.track.resize(total);
  out.vehicle.resize(total);
  out.frame.resize(total);
  out.values.resize(total, C);
  out.discrete.resize(total, D);
  // Pass 2: interpolate. One forward walk per segment: grid times and samples both increase.
  Index r = 0;
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const Segment& seg = segments[s];
    Index i = seg.first;
    for (Index k = seg.k_first; k <= seg.k_last; ++k, ++r) {
      const double g = static_cast<double>(k) * dt;
      while (i + 1 < seg.last && time[i + 1] <= g) ++i;
      out.track[r] = static_cast<Index>(s);
      out.vehicle[r] = vehicle[seg.first];
      out.frame[r] = k;
      if (seg.first == seg.last) {
        out.values.row(r) = values.row(i);
        out.discrete.row(r) = discrete.row(i);
        continue;
      }
      double w = (g - time[i]) / (time[i + 1] - time[i]);
      w = w < 0.0 ? 0.0 : (w > 1.0 ? 1.0 : w);
      for (Index c = 0; c < C; ++c) out.values(r, c) = values(i, c) + w * (values(i + 1, c) - values(i, c));
      const Index nearest = (w <= 0.5) ? i : i + 1;
      for (Index d = 0; d < D; ++d) out.discrete(r, d) = discrete(nearest, d);
    }
  }
  return out;
}

}  // namespace pip
