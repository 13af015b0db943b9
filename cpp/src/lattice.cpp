#include "pip/lattice.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <utility>
#include <vector>

#include "pip/memory.hpp"

#include "pip/polynomial.hpp"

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

template <typename M>
void allocate(M& m, Index rows, Index cols) {
  m.resize(rows, cols);
  advise_huge_pages(m.data(), static_cast<std::size_t>(rows * cols) * sizeof(typename M::Scalar));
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

// Position, velocity, acceleration (poly_eval, held past the duration) and jerk (0 once held) at `times`.
struct Profiles {
  MatD coeffs, p, v, a, j;
};

Profiles evaluate(MatD coeffs, const VecD& duration, const VecD& times) {
  Profiles out;
  out.p = poly_eval(coeffs, times, 0, duration);
  out.v = poly_eval(coeffs, times, 1, duration);
  out.a = poly_eval(coeffs, times, 2, duration);
  const Index R = coeffs.rows(), T = times.size();
  const int n = static_cast<int>(coeffs.cols());
  out.j.resize(R, T);
  for (Index r = 0; r < R; ++r)
    for (Index t = 0; t < T; ++t)
      out.j(r, t) = times[t] > duration[r] ? 0.0 : horner(coeffs.row(r).data(), n, times[t], 3);
  out.coeffs = std::move(coeffs);
  return out;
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
  const Profiles lat = evaluate(std::move(lat_coeffs), lat_dur, out.times);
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
  const Profiles lon = evaluate(std::move(lon_coeffs), lon_dur, out.times);
  for (Index r = 0; r < RS; ++r) {
    int& reason = lon_reason[static_cast<std::size_t>(r)];
    if (reason != kOk) continue;
    const double* c = lon.coeffs.row(r).data();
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
  require_allocatable("lattice candidates (kept x steps)", checked_mul("lattice candidates", N, 9 * T), sizeof(double));
  for (MatD* m : {&out.position, &out.velocity, &out.acceleration, &out.jerk}) allocate(*m, N, 2 * T);
  allocate(out.heading, N, T);
  for (VecI* v : {&out.state, &out.lane_offset, &out.target_lane}) v->resize(N);
  for (VecD* v : {&out.target_lateral, &out.lateral_duration, &out.target_speed, &out.longitudinal_duration})
    v->resize(N);
  Index n = 0;
  for (Index b = 0; b < B; ++b)
    for (Index rl = b * nO * nLD; rl < (b + 1) * nO * nLD; ++rl) {
      if (lat_reason[static_cast<std::size_t>(rl)] != kOk) continue;
      for (Index rs = b * nS * nTD; rs < (b + 1) * nS * nTD; ++rs) {
        if (lon_reason[static_cast<std::size_t>(rs)] != kOk) continue;
        double* pos = out.position.row(n).data();
        double* vel = out.velocity.row(n).data();
        double* acc = out.acceleration.row(n).data();
        double* jrk = out.jerk.row(n).data();
        double* hdg = out.heading.row(n).data();
        for (Index t = 0; t < T; ++t) {
          const double vx = lat.v(rl, t), vy = lon.v(rs, t);
          pos[2 * t] = lat.p(rl, t);
          pos[2 * t + 1] = lon.p(rs, t);
          vel[2 * t] = vx;
          vel[2 * t + 1] = vy;
          acc[2 * t] = lat.a(rl, t);
          acc[2 * t + 1] = lon.a(rs, t);
          jrk[2 * t] = lat.j(rl, t);
          jrk[2 * t + 1] = lon.j(rs, t);
          hdg[t] = vx * vx + vy * vy < kStill2 ? kHalfPi : std::atan2(vy, vx);
        }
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
  return out;
}

}  // namespace pip
