#include "pip/risk.hpp"

#include "bindings.hpp"

namespace pip::bindings {

void bind_risk(py::module_& m) {
  m.def("collision_probability", &collision_probability, py::arg("a_poses"), py::arg("a_size"), py::arg("b_poses"),
        py::arg("b_size"), py::arg("b_cov"), py::arg("steps"), py::arg("per_plan"), py::arg("threads") = 1,
        py::call_guard<py::gil_scoped_release>(),
        "P x (M*T) per-step probability that box a meets box b whose centre is a bivariate Gaussian.");
  m.def("_risk_path", &risk_path, py::arg("limit") = std::string(),
        "Test hook: the quadrature collision_probability uses (\"avx2\" or \"portable\", the same results); a limit "
        "caps it first.");
}

}  // namespace pip::bindings
