// Collision checking of oriented boxes over time with the separating-axis test.
#pragma once

#include "pip/types.hpp"

namespace pip {

//! Poses are (x, y, heading) per step, heading in [rad] from the +x axis toward +y; a box's length lies along its
//! heading, its width across. Boxes that touch count as colliding (closed boxes, as shapely's intersects).
//!
//! a:        P x (T*3)      the P plans (e.g. ego candidates), step-major
//! a_size:   P x 2 or 1 x 2 (length, width) in [m]
//! b:        M x (T*3)      others shared by every plan, or (P*M) x (T*3) when per_plan (row p*M + m)
//! b_size:   M x 2          (length, width) in [m]
//! b_inflate: M x T, or (P*M) x T when per_plan, or empty: grows b's box by that margin on every side, in [m]
//! Returns P x M: the first step at which a[p] and b[m] overlap, or -1.
MatI first_collision(const RefMatD& a, const RefMatD& a_size, const RefMatD& b, const RefMatD& b_size,
                     const RefMatD& b_inflate, Index steps, bool per_plan);

}  // namespace pip
