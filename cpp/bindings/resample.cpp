#include "pip/resample.hpp"

#include "bindings.hpp"

namespace pip::bindings {

void bind_resample(py::module_& m) {
  m.def(
      "resample_tracks",
      [](const RefVecI& vehicle, const RefVecD& time, const RefMatD& values, const RefMatI& discrete, double dt,
         double max_gap) {
        Resampled r;
        {
          py::gil_scoped_release release;
          r = resample_tracks(vehicle, time, values, discrete, ResampleOptions{dt, max_gap});
        }
        return py::make_tuple(std::move(r.track), std::move(r.vehicle), std::move(r.frame), std::move(r.values),
                              std::move(r.discrete));
      },
      py::arg("vehicle"), py::arg("time"), py::arg("values"), py::arg("discrete"), py::arg("dt"), py::arg("max_gap"),
      "Resample tracks onto the grid k*dt; returns (track, vehicle, frame, values, discrete).");
}

}  // namespace pip::bindings
