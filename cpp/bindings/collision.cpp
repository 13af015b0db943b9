#include "pip/collision.hpp"

#include "bindings.hpp"

namespace pip::bindings {

void bind_collision(py::module_& m) {
  m.def("first_collision", &first_collision, py::arg("a_poses"), py::arg("a_size"), py::arg("b_poses"),
        py::arg("b_size"), py::arg("b_inflate"), py::arg("steps"), py::arg("per_plan"),
        py::call_guard<py::gil_scoped_release>(),
        "P x M first step at which oriented box tracks overlap (separating axes, touching counts), or -1.");
}

}  // namespace pip::bindings
