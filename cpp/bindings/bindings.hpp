// One registration function per area of the core; module.cpp calls them all.
#pragma once

#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

namespace pip::bindings {

namespace py = pybind11;

void bind_resample(py::module_& m);
void bind_samples(py::module_& m);
void bind_polynomial(py::module_& m);
void bind_collision(py::module_& m);
void bind_grid(py::module_& m);
void bind_lattice(py::module_& m);
void bind_risk(py::module_& m);

}  // namespace pip::bindings
