// pip_native._core: a thin map of the pip core library. Argument conversion happens with the GIL held; every
// kernel runs with it released. std::invalid_argument becomes ValueError, std::overflow_error OverflowError,
// pip::allocation_error (an output larger than the machine's memory) MemoryError.
#include "bindings.hpp"

#include "pip/checked.hpp"

namespace py = pybind11;

PYBIND11_MODULE(_core, m) {
  m.doc() =
      "pip_native C++ core: resampling, sample index, labels, grids, quintic plans, collision checking, plan lattice, "
      "collision probability";
  m.attr("__version__") = PIP_NATIVE_VERSION;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const pip::allocation_error& e) {
      PyErr_SetString(PyExc_MemoryError, e.what());
    }
  });
  pip::bindings::bind_resample(m);
  pip::bindings::bind_samples(m);
  pip::bindings::bind_polynomial(m);
  pip::bindings::bind_collision(m);
  pip::bindings::bind_grid(m);
  pip::bindings::bind_lattice(m);
  pip::bindings::bind_risk(m);
}
