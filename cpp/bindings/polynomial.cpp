#include "pip/polynomial.hpp"

#include "bindings.hpp"

namespace pip::bindings {

void bind_polynomial(py::module_& m) {
  const auto nogil = py::call_guard<py::gil_scoped_release>();
  m.def("quintic_fit_matrix", &quintic_fit_matrix, py::arg("knot_times"), py::arg("eval_times"), py::arg("derivative"),
        nogil, "T x K map from waypoints to the pinned least-squares quintic's values.");
  // Outputs are allocated by the caller (NumPy, which asks for transparent huge pages on large arrays).
  using FitD = void (*)(const RefVecD&, const RefMatD&, Index, const RefVecD&, int, Eigen::Ref<MatD>);
  using FitF = void (*)(const RefVecD&, const RefMatD&, Index, const RefVecD&, int, Eigen::Ref<MatF>);
  m.def("quintic_fit_into", static_cast<FitD>(&quintic_fit), py::arg("knot_times"), py::arg("waypoints"),
        py::arg("dims"), py::arg("eval_times"), py::arg("derivative"), py::arg("out").noconvert(), nogil,
        "Batch pinned least-squares quintic fit into a float64 (B, T*D) array.");
  m.def("quintic_fit_into", static_cast<FitF>(&quintic_fit), py::arg("knot_times"), py::arg("waypoints"),
        py::arg("dims"), py::arg("eval_times"), py::arg("derivative"), py::arg("out").noconvert(), nogil,
        "Batch pinned least-squares quintic fit into a float32 (B, T*D) array.");
  m.def("quintic_bvp", &quintic_bvp, py::arg("start"), py::arg("end"), py::arg("duration"), nogil,
        "Quintic coefficients from (p, v, a) at both ends.");
  m.def("quartic_bvp", &quartic_bvp, py::arg("start"), py::arg("end"), py::arg("duration"), nogil,
        "Quartic coefficients from (p, v, a) at the start and (v, a) at the end.");
  m.def("poly_eval", &poly_eval, py::arg("coeffs"), py::arg("times"), py::arg("derivative"), py::arg("duration"), nogil,
        "Evaluate polynomials, optionally continued past their duration.");
}

}  // namespace pip::bindings
