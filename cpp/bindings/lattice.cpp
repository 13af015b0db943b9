#include "pip/lattice.hpp"

#include <utility>

#include "bindings.hpp"

namespace pip::bindings {

void bind_lattice(py::module_& m) {
  m.def(
      "plan_lattice",
      [](const RefMatD& states, const RefVecI& current_lane, const RefVecD& lanes, double road_left,
         double road_right, const RefVecI& lane_offsets, const RefVecD& lateral_durations,
         const RefVecD& speed_offsets, const RefVecD& longitudinal_durations, double speed_max,
         double lon_accel_min, double lon_accel_max, double lat_accel_max, double lon_jerk_max,
         double lat_jerk_max, double road_margin, double dt, Index steps, bool include_t0) {
        LatticeOptions o;
        o.lane_offsets.assign(lane_offsets.data(), lane_offsets.data() + lane_offsets.size());
        o.lateral_durations.assign(lateral_durations.data(), lateral_durations.data() + lateral_durations.size());
        o.speed_offsets.assign(speed_offsets.data(), speed_offsets.data() + speed_offsets.size());
        o.longitudinal_durations.assign(longitudinal_durations.data(),
                                        longitudinal_durations.data() + longitudinal_durations.size());
        o.speed_max = speed_max;
        o.lon_accel_min = lon_accel_min;
        o.lon_accel_max = lon_accel_max;
        o.lat_accel_max = lat_accel_max;
        o.lon_jerk_max = lon_jerk_max;
        o.lat_jerk_max = lat_jerk_max;
        o.road_margin = road_margin;
        o.dt = dt;
        o.steps = steps;
        o.include_t0 = include_t0;
        Lattice r;
        {
          py::gil_scoped_release release;
          r = plan_lattice(states, current_lane, lanes, road_left, road_right, o);
        }
        return py::make_tuple(std::move(r.times), std::move(r.position), std::move(r.velocity),
                              std::move(r.acceleration), std::move(r.jerk), std::move(r.heading),
                              std::move(r.state), std::move(r.lane_offset), std::move(r.target_lane),
                              std::move(r.target_lateral), std::move(r.lateral_duration),
                              std::move(r.target_speed), std::move(r.longitudinal_duration),
                              std::move(r.rejected));
      },
      py::arg("states"), py::arg("current_lane"), py::arg("lanes"), py::arg("road_left"), py::arg("road_right"),
      py::arg("lane_offsets"), py::arg("lateral_durations"), py::arg("speed_offsets"),
      py::arg("longitudinal_durations"), py::arg("speed_max"), py::arg("lon_accel_min"), py::arg("lon_accel_max"),
      py::arg("lat_accel_max"), py::arg("lon_jerk_max"), py::arg("lat_jerk_max"), py::arg("road_margin"),
      py::arg("dt"), py::arg("steps"), py::arg("include_t0"),
      "Candidate-plan lattice; returns (times, position, velocity, acceleration, jerk, heading, state, lane_offset, "
      "target_lane, target_lateral, lateral_duration, target_speed, longitudinal_duration, rejected).");
}

}  // namespace pip::bindings
