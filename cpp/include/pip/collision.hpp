// Collision checking of oriented boxes over time with the separating-axis test.
#pragma once

#include <cmath>

#include "pip/types.hpp"

namespace pip {

//! Poses are (x, y, heading) per step, heading in [rad] from the +x axis toward +y; a box's length lies along its
//! heading, its width across. Boxes that touch count as colliding (closed boxes, as shapely's intersects): a and b
//! overlap at a step iff |d . n| <= r_a(n) + r_b(n) on all four box axes n (d the centre offset, r the projected
//! half extents).
//!
//! a_poses:   P x (T*3)      the P plans (e.g. ego candidates), step-major (x, y, heading per step)
//! a_size:    P x 2 or 1 x 2 (length, width) in [m], > 0; one row is shared by every plan
//! b_poses:   M x (T*3)      others shared by every plan, or (P*M) x (T*3) when per_plan (row p*M + m)
//! b_size:    M x 2          (length, width) in [m], > 0
//! b_inflate: M x T, or (P*M) x T when per_plan, or empty (0 x 0): grows b's box by that margin on every side at
//!            that step (length + 2 margin, width + 2 margin), in [m], >= 0; or M x 2T / (P*M) x 2T, per step
//!            (length margin, width margin): length + 2 length margin, width + 2 width margin
//! steps:     T >= 0
//! Returns P x M: the first step at which a[p] and b[m] overlap, or -1. All inputs finite, else
//! std::invalid_argument naming the argument.
//!
//! Single thread. cos/sin once per box-step, a padded bounding-circle reject before the separating-axis test (it
//! never rejects a pair the test accepts), per-chunk bounding boxes of whole step ranges for shared b, and an
//! early exit at the first colliding step.
MatI first_collision(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                     const RefMatD& b_inflate, Index steps, bool per_plan);

namespace detail {
//! cos and sin of h from libm, as the NumPy twins' math.cos and math.sin (glibc's sincos computes both with the
//! same code as cos and sin); shared by the box-pair kernels.
inline void cos_sin(double h, double& c, double& s) {
#if defined(__GLIBC__)
  sincos(h, &s, &c);
#else
  c = std::cos(h);
  s = std::sin(h);
#endif
}

//! The checks every box-pair kernel (first_collision, collision_probability) makes of its common arguments, as
//! documented above: steps, the shapes of a_poses, a_size, b_poses and b_size, finite poses, sizes > 0. Returns the
//! number of b rows (M, or P*M when per_plan); std::invalid_argument naming the argument otherwise.
Index check_box_pairs(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                      Index steps, bool per_plan);
}  // namespace detail

}  // namespace pip
