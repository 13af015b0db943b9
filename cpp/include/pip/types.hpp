// Row-major Eigen aliases shared by every stage, and the checks that turn bad input into std::invalid_argument.
// Nothing here knows of Python: the binding maps std::invalid_argument to ValueError.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>

#include "pip/checked.hpp"

namespace pip {

using Index = std::int64_t;

using VecD = Eigen::Matrix<double, Eigen::Dynamic, 1>;
using VecI = Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1>;
using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatI = Eigen::Matrix<std::int64_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatF = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Zero-copy views of C-contiguous float64 / int64 arrays.
using RefVecD = Eigen::Ref<const VecD>;
using RefVecI = Eigen::Ref<const VecI>;
using RefMatD = Eigen::Ref<const MatD>;
using RefMatI = Eigen::Ref<const MatI>;

//! Builds an error message from streamable pieces: fail("`x` has ", n, " rows").
template <typename... Parts>
[[noreturn]] inline void fail(const Parts&... parts) {
  std::ostringstream os;
  (os << ... << parts);
  throw std::invalid_argument(os.str());
}

inline void require_size(const char* name, Index actual, Index expected, const char* what = "entries") {
  if (actual != expected) fail("`", name, "` has ", actual, " ", what, "; expected ", expected);
}

template <typename Derived>
inline void require_finite(const char* name, const Eigen::DenseBase<Derived>& a) {
  // Fast pass: x * 0 is NaN exactly when x is NaN or infinite; eight independent lanes vectorise. The slow pass
  // below only runs to name the first bad entry.
  double probe[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  const Index rows = a.rows(), cols = a.cols();
  for (Index i = 0; i < rows; ++i) {
    Index j = 0;
    for (; j + 8 <= cols; j += 8)
      for (int q = 0; q < 8; ++q) probe[q] += static_cast<double>(a(i, j + q)) * 0.0;
    for (; j < cols; ++j) probe[0] += static_cast<double>(a(i, j)) * 0.0;
  }
  double total = 0.0;
  for (double p : probe) total += p;
  if (total == 0.0) return;
  for (Index i = 0; i < rows; ++i)
    for (Index j = 0; j < cols; ++j)
      if (!std::isfinite(a(i, j))) {
        if (cols == 1) fail("`", name, "` has a non-finite value (", a(i, j), ") at index ", i);
        fail("`", name, "` has a non-finite value (", a(i, j), ") at [", i, ", ", j, "]");
      }
}

inline void require_positive(const char* name, double v) {
  if (!(v > 0.0) || !std::isfinite(v)) fail("`", name, "` must be a positive finite number, got ", v);
}

}  // namespace pip
