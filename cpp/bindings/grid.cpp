#include "pip/grid.hpp"

#include <sstream>
#include <stdexcept>
#include <string>

#include "bindings.hpp"

namespace pip::bindings {

void bind_grid(py::module_& m) {
  py::enum_<GridMode>(m, "GridMode", "How a row's lateral column is found.")
      .value("Position", GridMode::Position, "from the lateral offset (PiP)")
      .value("Lane", GridMode::Lane, "from the lane-id difference (CS-LSTM)");
  py::class_<GridSpec>(m, "GridSpec",
                       "A grid around each centre row (pip::GridSpec); every field required. Checked by "
                       "place_on_grid and check_grid, not on assignment.")
      .def(py::init([](Index n_lon, Index n_lat, double cell_lon, double cell_lat, GridMode mode,
                       bool exclude_centre_cell, bool unique) {
             return GridSpec{n_lon, n_lat, cell_lon, cell_lat, mode, exclude_centre_cell, unique};
           }),
           py::kw_only(), py::arg("n_lon"), py::arg("n_lat"), py::arg("cell_lon"), py::arg("cell_lat"), py::arg("mode"),
           py::arg("exclude_centre_cell"), py::arg("unique"))
      .def_readwrite("n_lon", &GridSpec::n_lon, "cells along the road; odd, >= 1")
      .def_readwrite("n_lat", &GridSpec::n_lat, "cells across the road; odd, >= 1")
      .def_readwrite("cell_lon", &GridSpec::cell_lon, "[m] > 0")
      .def_readwrite("cell_lat", &GridSpec::cell_lat, "[m] > 0; unused in Lane mode")
      .def_readwrite("mode", &GridSpec::mode)
      .def_readwrite("exclude_centre_cell", &GridSpec::exclude_centre_cell, "the centre's own cell stays empty")
      .def_readwrite("unique", &GridSpec::unique, "at most one row per cell: the nearest")
      .def("__repr__", [](const GridSpec& s) {
        std::ostringstream os;
        os.precision(17);
        os << "GridSpec(n_lon=" << s.n_lon << ", n_lat=" << s.n_lat << ", cell_lon=" << s.cell_lon
           << ", cell_lat=" << s.cell_lat << ", mode=" << (s.mode == GridMode::Lane ? "Lane" : "Position")
           << ", exclude_centre_cell=" << (s.exclude_centre_cell ? "True" : "False")
           << ", unique=" << (s.unique ? "True" : "False") << ")";
        return os.str();
      });
  // NumPy views of the C++ result (writeable; they keep it alive): no copy.
  const auto view = py::return_value_policy::reference_internal;
  py::class_<GridPlacement>(m, "GridPlacement",
                            "Entry k: row other[k] lies in cell[k] of the grid of centres[query[k]] (int64, (K,)).")
      .def_property_readonly(
          "query", [](GridPlacement& g) -> VecI& { return g.query; }, view)
      .def_property_readonly(
          "other", [](GridPlacement& g) -> VecI& { return g.other; }, view)
      .def_property_readonly(
          "cell", [](GridPlacement& g) -> VecI& { return g.cell; }, view)
      .def("__repr__",
           [](const GridPlacement& g) { return "GridPlacement(entries=" + std::to_string(g.query.size()) + ")"; });
  m.def("check_grid", &check_grid, py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("lane"), py::arg("centres"),
        py::arg("spec"), py::call_guard<py::gil_scoped_release>(),
        "The checks place_on_grid runs first: ValueError naming the argument or grid field and its limit.");
  m.def("place_on_grid", &place_on_grid, py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("lane"),
        py::arg("centres"), py::arg("spec"), py::call_guard<py::gil_scoped_release>(),
        "Rows at each centre's frame inside its grid; returns a GridPlacement.");
  m.def(
      "place_on_grid_into",
      [](const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const RefVecI& centres,
         const GridSpec& spec, Eigen::Ref<VecI> query, Eigen::Ref<VecI> other, Eigen::Ref<VecI> cell) -> py::object {
        if (other.size() != query.size() || cell.size() != query.size())
          throw std::invalid_argument("the output arrays must have the same length; got " +
                                      std::to_string(query.size()) + ", " + std::to_string(other.size()) + ", " +
                                      std::to_string(cell.size()));
        GridPlacement grown;
        GridInto wrote;
        {
          py::gil_scoped_release release;
          wrote = place_on_grid_into(frame, x, y, lane, centres, spec,
                                     GridBuffers{query.data(), other.data(), cell.data(), query.size()}, grown);
        }
        if (wrote.in_buffers) return py::make_tuple(wrote.size, py::none());
        return py::make_tuple(wrote.size, py::cast(std::move(grown)));
      },
      py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("lane"), py::arg("centres"), py::arg("spec"),
      py::arg("query"), py::arg("other"), py::arg("cell"),
      "place_on_grid writing into the given int64 arrays (equal lengths, writeable, not overlapping one another or "
      "the inputs): returns (K, None) with the result in their first K entries, or (K, GridPlacement) where K "
      "exceeds their length.");
  m.def("_grid_simd", &set_grid_simd, py::arg("enabled"),
        "Test hook: allow or forbid the SIMD paths (AVX-512, AVX2, SSE2) of place_on_grid; returns whether one is "
        "in use.");
  m.def("_grid_path", &grid_path, py::arg("limit") = std::string(),
        "Test hook: the path place_on_grid uses (\"avx512\", \"avx2\", \"sse2\" or \"portable\"); a limit caps it "
        "first.");
}

}  // namespace pip::bindings
