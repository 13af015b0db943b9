// pip_driver: every kernel of pip_core (no Python) against the golden outputs of the NumPy twins in
// tests/data/golden/kernels.txt (written by tools/golden_fixture.py on x86-64), so that a build for another CPU
// (aarch64 under qemu, a portable x86-64 build: tools/cross_aarch64.sh) is checked against an independent
// implementation, not against itself. Then a few bad inputs, which must throw std::invalid_argument naming the
// argument. Prints one line per kernel; exits 1 naming the kernel, case and output on any mismatch.
//
//   pip_driver tests/data/golden/kernels.txt
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "pip/collision.hpp"
#include "pip/grid.hpp"
#include "pip/lattice.hpp"
#include "pip/polynomial.hpp"
#include "pip/resample.hpp"
#include "pip/risk.hpp"
#include "pip/samples.hpp"
#include "pip/simd.hpp"

namespace {

using pip::Index;
using pip::MatD;
using pip::MatF;
using pip::MatI;
using pip::VecD;
using pip::VecI;

// An array of the fixture: float64 or int64, row-major.
struct Array {
  char kind = 'f';
  Index rows = 0, cols = 0;
  std::vector<double> f;
  std::vector<std::int64_t> i;
};

struct Case {
  std::string kernel, label;
  std::map<std::string, Array> arrays;

  const Array& get(const std::string& name, char kind) const {
    const auto it = arrays.find(name);
    if (it == arrays.end()) throw std::runtime_error("the fixture's case has no array `" + name + "`");
    if (it->second.kind != kind) throw std::runtime_error("array `" + name + "` has the wrong type");
    return it->second;
  }
  MatD matd(const std::string& name) const {
    const Array& a = get(name, 'f');
    MatD m(a.rows, a.cols);
    for (Index k = 0; k < a.rows * a.cols; ++k) m.data()[k] = a.f[static_cast<std::size_t>(k)];
    return m;
  }
  MatI mati(const std::string& name) const {
    const Array& a = get(name, 'i');
    MatI m(a.rows, a.cols);
    for (Index k = 0; k < a.rows * a.cols; ++k) m.data()[k] = a.i[static_cast<std::size_t>(k)];
    return m;
  }
  VecD vecd(const std::string& name) const {
    const MatD m = matd(name);
    return Eigen::Map<const VecD>(m.data(), m.size());
  }
  VecI veci(const std::string& name) const {
    const MatI m = mati(name);
    return Eigen::Map<const VecI>(m.data(), m.size());
  }
  double real(const std::string& name) const { return scalar(get(name, 'f').f, name); }
  Index integer(const std::string& name) const { return scalar(get(name, 'i').i, name); }
  template <typename T>
  static T scalar(const std::vector<T>& v, const std::string& name) {
    if (v.size() != 1) throw std::runtime_error("array `" + name + "` is not a scalar");
    return v[0];
  }
  template <typename T>
  std::vector<T> list(const std::string& name) const {
    std::vector<T> out;
    if constexpr (std::is_same_v<T, double>)
      out = get(name, 'f').f;
    else
      for (std::int64_t v : get(name, 'i').i) out.push_back(static_cast<T>(v));
    return out;
  }
};

std::vector<Case> read_fixture(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read the fixture " + path);
  std::vector<Case> cases;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream is(line);
    std::string head;
    is >> head;
    if (head == "case") {
      cases.emplace_back();
      is >> cases.back().kernel >> cases.back().label;
      continue;
    }
    if (line == "end") continue;  // an array may be called `end` (quintic_bvp's): it has a type and a shape
    if (cases.empty()) throw std::runtime_error("array before the first case in " + path);
    Array a;
    is >> a.kind >> a.rows >> a.cols;
    const Index n = a.rows * a.cols;
    std::string tok;
    for (Index k = 0; k < n; ++k) {
      if (!(is >> tok)) throw std::runtime_error("array `" + head + "` is short in " + path);
      if (a.kind == 'f')
        a.f.push_back(std::strtod(tok.c_str(), nullptr));  // repr: nan, inf and exact round-trip decimals
      else
        a.i.push_back(std::stoll(tok));
    }
    cases.back().arrays[head] = std::move(a);
  }
  return cases;
}

// One failure message per mismatching output (its first differing entry); counted per kernel.
struct Report {
  std::map<std::string, std::pair<int, int>> per_kernel;  // (cases, failures)
  std::vector<std::string> failures;

  void fail(const Case& c, const std::string& what) {
    failures.push_back(c.kernel + " [" + c.label + "]: " + what);
    ++per_kernel[c.kernel].second;
  }
};

template <typename Got, typename Want>
bool same_shape(Report& r, const Case& c, const std::string& name, const Got& got, const Want& want) {
  if (got.rows() == want.rows() && got.cols() == want.cols()) return true;
  std::ostringstream os;
  os << name << " has shape " << got.rows() << " x " << got.cols() << ", expected " << want.rows() << " x "
     << want.cols();
  r.fail(c, os.str());
  return false;
}

// |got - want| <= atol + rtol |want| (NaN matches NaN, an infinity itself).
template <typename Got>
void check_float(Report& r, const Case& c, const std::string& name, const Got& got, double rtol, double atol) {
  const MatD want = c.matd(name);
  if (!same_shape(r, c, name, got, want)) return;
  for (Index i = 0; i < want.rows(); ++i)
    for (Index j = 0; j < want.cols(); ++j) {
      const double g = static_cast<double>(got(i, j)), w = want(i, j);
      const bool ok = (std::isnan(g) && std::isnan(w)) || g == w || std::abs(g - w) <= atol + rtol * std::abs(w);
      if (!ok) {
        std::ostringstream os;
        os.precision(17);
        os << name << " differs at [" << i << ", " << j << "]: got " << g << ", expected " << w << " (rtol " << rtol
           << ", atol " << atol << ")";
        r.fail(c, os.str());
        return;
      }
    }
}

void check_float(Report& r, const Case& c, const std::string& name, const MatD& got) {
  const MatD tol = c.matd("tol");
  check_float(r, c, name, got, tol(0), tol(1));
}

// Exact; an expected `skip` (first_collision's undecided pairs) matches anything.
template <typename Got>
void check_int(Report& r, const Case& c, const std::string& name, const Got& got, std::int64_t skip = INT64_MIN) {
  const MatI want = c.mati(name);
  if (!same_shape(r, c, name, got, want)) return;
  for (Index i = 0; i < want.rows(); ++i)
    for (Index j = 0; j < want.cols(); ++j)
      if (want(i, j) != skip && got(i, j) != want(i, j)) {
        std::ostringstream os;
        os << name << " differs at [" << i << ", " << j << "]: got " << got(i, j) << ", expected " << want(i, j);
        r.fail(c, os.str());
        return;
      }
}

MatD col(const VecD& v) { return v; }
MatI col(const VecI& v) { return v; }

void run_resample(Report& r, const Case& c) {
  pip::ResampleOptions o;
  o.dt = c.real("dt");
  o.max_gap = c.real("max_gap");
  const auto out = pip::resample_tracks(c.veci("vehicle"), c.vecd("time"), c.matd("values"), c.mati("discrete"), o);
  check_int(r, c, "want_track", col(out.track));
  check_int(r, c, "want_vehicle", col(out.vehicle));
  check_int(r, c, "want_frame", col(out.frame));
  check_float(r, c, "want_values", out.values);
  check_int(r, c, "want_discrete", out.discrete);
}

void run_track_extent(Report& r, const Case& c) {
  const auto e = pip::track_extent(c.veci("track"), c.veci("frame"));
  check_int(r, c, "want_before", col(e.before));
  check_int(r, c, "want_after", col(e.after));
}

void run_sample_index(Report& r, const Case& c) {
  const VecI rows = pip::sample_index(c.veci("track"), c.veci("frame"), c.integer("history"), c.integer("future"),
                                      c.integer("stride"));
  check_int(r, c, "want_rows", col(rows));
}

void run_labels(Report& r, const Case& c) {
  pip::LabelOptions o;
  o.lateral_window = c.integer("lateral_window");
  o.history = c.integer("history");
  o.future = c.integer("future");
  o.brake_ratio = c.real("brake_ratio");
  const auto l =
      pip::maneuver_labels(c.veci("track"), c.veci("frame"), c.veci("lane"), c.vecd("lon"), c.veci("rows"), o);
  check_int(r, c, "want_lateral", col(l.lateral));
  check_int(r, c, "want_longitudinal", col(l.longitudinal));
}

void run_fit_matrix(Report& r, const Case& c) {
  const MatD m = pip::quintic_fit_matrix(c.vecd("knots"), c.vecd("eval"), static_cast<int>(c.integer("derivative")));
  check_float(r, c, "want", m);
}

void run_fit(Report& r, const Case& c) {
  const VecD knots = c.vecd("knots"), eval = c.vecd("eval");
  const MatD w = c.matd("waypoints");
  const Index dims = c.integer("dims");
  const int d = static_cast<int>(c.integer("derivative"));
  check_float(r, c, "want", pip::quintic_fit(knots, w, dims, eval, d));
  // The caller-owned outputs: float64, and float32 (the test's tolerance for a cast result).
  MatD o64(w.rows(), eval.size() * dims);
  pip::quintic_fit(knots, w, dims, eval, d, Eigen::Ref<MatD>(o64));
  check_float(r, c, "want", o64);
  MatF o32(w.rows(), eval.size() * dims);
  pip::quintic_fit(knots, w, dims, eval, d, Eigen::Ref<MatF>(o32));
  check_float(r, c, "want_f32", o32, 1e-6, 1e-5);
}

void run_bvp(Report& r, const Case& c, bool quintic) {
  const MatD out = quintic ? pip::quintic_bvp(c.matd("start"), c.matd("end"), c.vecd("duration"))
                           : pip::quartic_bvp(c.matd("start"), c.matd("end"), c.vecd("duration"));
  check_float(r, c, "want", out);
}

void run_poly_eval(Report& r, const Case& c) {
  const MatD out =
      pip::poly_eval(c.matd("coeffs"), c.vecd("times"), static_cast<int>(c.integer("derivative")), c.vecd("duration"));
  check_float(r, c, "want", out);
}

void run_collision(Report& r, const Case& c) {
  const MatI out = pip::first_collision(c.matd("a_poses"), c.matd("a_size"), c.matd("b_poses"), c.matd("b_size"),
                                        c.matd("b_inflate"), c.integer("steps"), c.integer("per_plan") != 0);
  check_int(r, c, "want", out, -2);  // -2: undecided in the fixture (tools/golden_fixture.py)
}

void run_probability(Report& r, const Case& c) {
  // Both quadratures where the CPU has the AVX2 one (the same bits); the portable one everywhere.
  for (const char* limit : {"avx2", "portable"}) {
    if (pip::risk_path(limit) != limit) continue;
    const MatD out =
        pip::collision_probability(c.matd("a_poses"), c.matd("a_size"), c.matd("b_poses"), c.matd("b_size"),
                                   c.matd("b_cov"), c.integer("steps"), c.integer("per_plan") != 0);
    check_float(r, c, "want", out);
  }
  pip::risk_path("avx2");
}

pip::GridSpec grid_spec(const Case& c) {
  pip::GridSpec s;
  s.n_lon = c.integer("n_lon");
  s.n_lat = c.integer("n_lat");
  s.cell_lon = c.real("cell_lon");
  s.cell_lat = c.real("cell_lat");
  s.mode = c.integer("lane_mode") ? pip::GridMode::Lane : pip::GridMode::Position;
  s.exclude_centre_cell = c.integer("exclude_centre_cell") != 0;
  s.unique = c.integer("unique") != 0;
  return s;
}

void run_grid(Report& r, const Case& c) {
  const pip::GridSpec s = grid_spec(c);
  // Both evaluators where the CPU has the AVX-512 one; the portable one everywhere.
  for (const bool simd : {true, false}) {
    if (simd && !pip::set_grid_simd(true)) continue;
    pip::set_grid_simd(simd);
    const auto g = pip::place_on_grid(c.veci("frame"), c.vecd("x"), c.vecd("y"), c.veci("lane"), c.veci("centres"), s);
    check_int(r, c, "want_query", col(g.query));
    check_int(r, c, "want_other", col(g.other));
    check_int(r, c, "want_cell", col(g.cell));
  }
  pip::set_grid_simd(true);
}

void run_lattice(Report& r, const Case& c) {
  pip::LatticeOptions o;
  o.lane_offsets = c.list<Index>("lane_offsets");
  o.lateral_durations = c.list<double>("lateral_durations");
  o.speed_offsets = c.list<double>("speed_offsets");
  o.longitudinal_durations = c.list<double>("longitudinal_durations");
  const VecD lim = c.vecd("limits");  // the order of tools/golden_fixture.py
  o.speed_max = lim(0);
  o.lon_accel_min = lim(1);
  o.lon_accel_max = lim(2);
  o.lat_accel_max = lim(3);
  o.lon_jerk_max = lim(4);
  o.lat_jerk_max = lim(5);
  o.road_margin = lim(6);
  o.dt = lim(7);
  o.steps = c.integer("steps");
  o.include_t0 = c.integer("include_t0") != 0;
  const auto l = pip::plan_lattice(c.matd("state"), c.veci("current_lane"), c.vecd("lanes"), c.real("road_left"),
                                   c.real("road_right"), o);
  check_float(r, c, "want_times", col(l.times));
  check_float(r, c, "want_position", l.position);
  check_float(r, c, "want_velocity", l.velocity);
  check_float(r, c, "want_acceleration", l.acceleration);
  check_float(r, c, "want_jerk", l.jerk);
  check_float(r, c, "want_heading", l.heading);
  check_int(r, c, "want_state", col(VecI(l.state)));
  check_int(r, c, "want_lane_offset", col(VecI(l.lane_offset)));
  check_int(r, c, "want_target_lane", col(VecI(l.target_lane)));
  check_float(r, c, "want_target_lateral", col(VecD(l.target_lateral)));
  check_float(r, c, "want_lateral_duration", col(VecD(l.lateral_duration)));
  check_float(r, c, "want_target_speed", col(VecD(l.target_speed)));
  check_float(r, c, "want_longitudinal_duration", col(VecD(l.longitudinal_duration)));
  check_int(r, c, "want_rejected", l.rejected);
}

// Bad input: std::invalid_argument whose message names the argument (the Python layer turns it into ValueError).
void check_throws(Report& r, const Case& c, const std::string& what, const std::string& needle,
                  const std::function<void()>& call) {
  ++r.per_kernel[c.kernel].first;
  try {
    call();
  } catch (const std::invalid_argument& e) {
    if (std::string(e.what()).find(needle) == std::string::npos)
      r.fail(c, what + ": the message \"" + e.what() + "\" does not name " + needle);
    return;
  } catch (const std::exception& e) {
    r.fail(c, what + ": threw something else than std::invalid_argument: " + e.what());
    return;
  }
  r.fail(c, what + ": no exception");
}

void run_bad_inputs(Report& r, const std::vector<Case>& cases) {
  const double nan = std::nan("");
  for (const Case& c : cases) {
    if (c.kernel == "place_on_grid" && c.label == "pip") {
      VecD x = c.vecd("x");
      x(3) = nan;
      check_throws(r, c, "a NaN in x", "`x`", [&] {
        pip::place_on_grid(c.veci("frame"), x, c.vecd("y"), c.veci("lane"), c.veci("centres"), grid_spec(c));
      });
      VecI centres = c.veci("centres");
      centres(0) = -1;
      check_throws(r, c, "a centre outside the rows", "`centres`", [&] {
        pip::place_on_grid(c.veci("frame"), c.vecd("x"), c.vecd("y"), c.veci("lane"), centres, grid_spec(c));
      });
    } else if (c.kernel == "first_collision" && c.label == "shared") {
      MatD a = c.matd("a_poses");
      a(1, 4) = nan;
      check_throws(r, c, "a NaN in a_poses", "`a_poses`", [&] {
        pip::first_collision(a, c.matd("a_size"), c.matd("b_poses"), c.matd("b_size"), c.matd("b_inflate"),
                             c.integer("steps"), false);
      });
    } else if (c.kernel == "quintic_fit" && c.label == "pip_plan") {
      MatD w = c.matd("waypoints");
      w(2, 5) = nan;
      check_throws(r, c, "a NaN waypoint", "`waypoints`",
                   [&] { pip::quintic_fit(c.vecd("knots"), w, c.integer("dims"), c.vecd("eval"), 0); });
    } else if (c.kernel == "resample_tracks" && c.label == "10hz") {
      VecD t = c.vecd("time");
      std::swap(t(1), t(2));
      check_throws(r, c, "unsorted times", "unsorted", [&] {
        pip::ResampleOptions o;
        o.dt = c.real("dt");
        pip::resample_tracks(c.veci("vehicle"), t, c.matd("values"), c.mati("discrete"), o);
      });
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s tests/data/golden/kernels.txt\n", argv[0]);
    return 2;
  }
  pip::set_grid_simd(true);  // the best grid path the CPU and build have (avx512, avx2, sse2 or portable)
  std::printf("pip_driver: %s; grid evaluator %s; collision probability quadrature %s\n", pip::kSimdBuild,
              pip::grid_path("").c_str(), pip::risk_path("avx2").c_str());
  Report r;
  std::vector<Case> cases;
  try {
    cases = read_fixture(argv[1]);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pip_driver: %s\n", e.what());
    return 2;
  }
  const std::map<std::string, std::function<void(Report&, const Case&)>> kernels{
      {"resample_tracks", run_resample},
      {"track_extent", run_track_extent},
      {"sample_index", run_sample_index},
      {"maneuver_labels", run_labels},
      {"quintic_fit_matrix", run_fit_matrix},
      {"quintic_fit", run_fit},
      {"quintic_bvp", [](Report& rr, const Case& c) { run_bvp(rr, c, true); }},
      {"quartic_bvp", [](Report& rr, const Case& c) { run_bvp(rr, c, false); }},
      {"poly_eval", run_poly_eval},
      {"first_collision", run_collision},
      {"collision_probability", run_probability},
      {"place_on_grid", run_grid},
      {"plan_lattice", run_lattice},
  };
  for (const Case& c : cases) {
    ++r.per_kernel[c.kernel].first;
    const auto it = kernels.find(c.kernel);
    if (it == kernels.end()) {
      r.fail(c, "no such kernel in the driver");
      continue;
    }
    try {
      it->second(r, c);
    } catch (const std::exception& e) {
      r.fail(c, std::string("threw: ") + e.what());
    }
  }
  run_bad_inputs(r, cases);
  for (const auto& [kernel, counts] : r.per_kernel)
    std::printf("  %-20s %3d checks  %s\n", kernel.c_str(), counts.first, counts.second ? "FAILED" : "ok");
  for (const std::string& f : r.failures) std::fprintf(stderr, "MISMATCH %s\n", f.c_str());
  for (const auto& [kernel, run] : kernels)
    if (!r.per_kernel.count(kernel)) {
      std::fprintf(stderr, "pip_driver: the fixture has no case of %s\n", kernel.c_str());
      return 1;
    }
  if (!r.failures.empty()) {
    std::fprintf(stderr, "pip_driver: %zu mismatches\n", r.failures.size());
    return 1;
  }
  std::printf("pip_driver: all %zu cases match the NumPy twins\n", cases.size());
  return 0;
}
