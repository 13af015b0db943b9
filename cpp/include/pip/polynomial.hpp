// Quintic plans: least-squares quintics through waypoints (the PiP test-time plan) and boundary-value
// polynomials (the candidate-plan lattice).
#pragma once

#include "pip/types.hpp"

namespace pip {

//! Linear map from K waypoint values to T evaluated values of the least-squares quintic through them with the
//! first waypoint pinned: values(T) = M(T x K) * waypoints(K). `derivative` 0 (position), 1 or 2.
//! knot_times in [s], strictly increasing, K >= 6; eval_times in [s].
MatD quintic_fit_matrix(const RefVecD& knot_times, const RefVecD& eval_times, int derivative = 0);

//! Batch fit: waypoints is B x (K*D) (row b holds K points of D coordinates, point-major), result B x (T*D).
MatD quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative = 0);

//! The same fit into a caller-owned B x (T*D) output, float64 or float32 (the model's input type, half the
//! memory traffic). Callers that fit plans every cycle reuse one buffer.
void quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative, Eigen::Ref<MatD> out);
void quintic_fit(const RefVecD& knot_times, const RefMatD& waypoints, Index dims, const RefVecD& eval_times,
                 int derivative, Eigen::Ref<MatF> out);

//! Quintic p(t) = sum c_i t^i on [0, T] with p, p', p'' given at both ends. start, end: B x 3 (p, v, a) in
//! [m], [m/s], [m/s^2]; duration: B, in [s], > 0. Returns B x 6 coefficients, ascending powers.
MatD quintic_bvp(const RefMatD& start, const RefMatD& end, const RefVecD& duration);

//! Quartic with p, p', p'' at the start and p', p'' at the end (free end position). end: B x 2 (v, a).
//! Returns B x 5 coefficients, ascending powers.
MatD quartic_bvp(const RefMatD& start, const RefMatD& end, const RefVecD& duration);

//! Evaluates B polynomials (B x n coefficients, ascending powers) at T times; derivative 0, 1 or 2.
//! With `duration` (B entries, or empty), row b is continued past duration[b] at its end velocity with zero
//! acceleration: position p(D) + p'(D)(t - D), velocity p'(D), acceleration 0.
MatD poly_eval(const RefMatD& coeffs, const RefVecD& times, int derivative, const RefVecD& duration);

}  // namespace pip
