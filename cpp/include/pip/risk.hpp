// Collision probability of oriented boxes under a Gaussian uncertainty of the other box's centre.
#pragma once

#include "pip/types.hpp"

#include <string>

namespace pip {

//! [m] The longest box side collision_probability takes (longer ones: std::invalid_argument; its quadrature in
//! the Gaussian's whitened frame would overflow or lose all precision).
inline constexpr double kMaxBoxSize = 1e4;
//! The most threads collision_probability takes.
inline constexpr Index kMaxThreads = 256;

//! Per step, the probability that box a (at its pose) and box b (its centre bivariate Gaussian, its heading given)
//! overlap: the Gaussian mass of b's centre over the Minkowski sum of the two boxes about a's centre (an octagon,
//! the set where the separating-axis test finds no separating axis, as first_collision's closed boxes).
//!
//! a_poses: P x (T*3)      the P plans, step-major (x, y, heading per step)
//! a_size:  P x 2 or 1 x 2 (length, width) in [m], > 0 and at most kMaxBoxSize (10 km)
//! b_poses: M x (T*3)      others shared by every plan, or (P*M) x (T*3) when per_plan (row p*M + m): the mean
//!                         (mu_x, mu_y) and the heading of b per step
//! b_size:  M x 2          (length, width) in [m], > 0 and at most kMaxBoxSize (as a_size)
//! b_cov:   M x (T*3), or (P*M) x (T*3) when per_plan: (sigma_x, sigma_y, rho) per step, sigma >= 0 [m],
//!          rho in [-1, 1]; sigmas below 1e-6 m count as 1e-6 m, above 1e12 m as 1e12 m, |rho| above 1 - 1e-6
//!          as 1 - 1e-6
//! steps:   T >= 0
//! Returns P x (M*T): entry (p, m*T + t) the probability at step t, in [0, 1].
//!
//! Method (deterministic): in the whitened frame of b's Gaussian the octagon is a convex polygon; its mass is the
//! signed sum over its 8 edges of the mass of the triangle (mean, edge start, edge end), each a 1-D integral along
//! the edge of d g(d^2 + s^2) with g(x) = (1 - exp(-x/2)) / x (d: the mean's distance from the edge's line), by
//! 8-point Gauss-Legendre in s for |s| <= 2, in 1/s beyond, or in the angle when d >= 4 (a triangle's mass within
//! 2e-7 of the exact one, Owen's T). Edges at d >= 6 take their angle / 2 pi (error < 1e-8). A step whose mean lies
//! more than 6 standard deviations (along one of the four box axes) outside the octagon gives 0, more than that
//! inside on every axis 1 (error < 1e-8). The integrands' e^x - 1 and cos come from series of their own (within a
//! few ulp of libm's); where the CPU has AVX2 the 8 abscissas of a rule are evaluated in two vectors, the same
//! operations in the same order as the scalar path (the same bits; risk_path). All inputs finite, else
//! std::invalid_argument naming the argument.
//! On up to `threads` threads (1 .. kMaxThreads, else std::invalid_argument), each a block of plans: the result
//! does not depend on it; small problems use fewer.
MatD collision_probability(const RefMatD& a_poses, const RefMatD& a_size, const RefMatD& b_poses, const RefMatD& b_size,
                           const RefMatD& b_cov, Index steps, bool per_plan, Index threads = 1);

//! Test hook: the quadrature collision_probability uses, "avx2" (8 abscissas in two AVX2 vectors, where the CPU
//! and the build have them) or "portable" (scalar); a limit ("portable" or "avx2", else std::invalid_argument)
//! caps it first. Both compute the same operations in the same order: the same results, bit for bit.
std::string risk_path(const std::string& limit = "");

}  // namespace pip
