#include "pip/grid.hpp"

#include "bindings.hpp"

namespace pip::bindings {

void bind_grid(py::module_& m) {
  m.def(
      "place_on_grid",
      [](const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const RefVecI& centres,
         Index n_lon, Index n_lat, double cell_lon, double cell_lat, bool lane_mode, bool exclude_centre_cell,
         bool unique) {
        const GridSpec spec{n_lon, n_lat, cell_lon, cell_lat, lane_mode ? GridMode::Lane : GridMode::Position,
                            exclude_centre_cell, unique};
        GridPlacement g;
        {
          py::gil_scoped_release release;
          g = place_on_grid(frame, x, y, lane, centres, spec);
        }
        return py::make_tuple(std::move(g.query), std::move(g.other), std::move(g.cell));
      },
      py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("lane"), py::arg("centres"), py::arg("n_lon"),
      py::arg("n_lat"), py::arg("cell_lon"), py::arg("cell_lat"), py::arg("lane_mode"),
      py::arg("exclude_centre_cell"), py::arg("unique"),
      "Rows at each centre's frame inside its grid; returns (query, other, cell).");
  m.def("_grid_simd", &set_grid_simd, py::arg("enabled"),
        "Test hook: allow or forbid the AVX-512 path of place_on_grid; returns whether it is in use.");
}

}  // namespace pip::bindings
