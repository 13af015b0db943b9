// pip_native._core: a thin map of the pip core library. Argument conversion happens with the GIL held; every
// kernel runs with it released. std::invalid_argument becomes ValueError.
#include "bindings.hpp"

namespace py = pybind11;

PYBIND11_MODULE(_core, m) {
  m.doc() = "pip_native C++ core: resampling, sample index, labels, grids, quintic plans, collision checking, plan lattice";
  m.attr("__version__") = PIP_NATIVE_VERSION;
  pip::bindings::bind_resample(m);
  pip::bindings::bind_samples(m);
  pip::bindings::bind_polynomial(m);
  pip::bindings::bind_collision(m);
  pip::bindings::bind_grid(m);
  pip::bindings::bind_lattice(m);
}
