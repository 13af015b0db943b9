// Grid placement: for many centre rows, every other vehicle at the same frame inside the centre's grid, with its
// cell. O(N log N) over a road: rows are bucketed by frame and sorted by longitudinal position once (a table in
// (vehicle, frame) order frame by frame, each frame listed in the previous frame's order and finished by
// insertion sort; any other table by a counting sort by frame, then a bucket + insertion sort of each frame's
// run; std::sort past a budget of moves), then each query evaluates blocks of 8 slots outwards from its centre's
// own slot until its longitudinal window is covered (AVX-512 or AVX2 where the CPU has it, else SSE2 on any
// x86-64 CPU, plain C++ otherwise; identical results).
#pragma once

#include <string>

#include "pip/types.hpp"

namespace pip {

enum class GridMode {
  Position,  //!< lateral column from the lateral offset (PiP)
  Lane,      //!< lateral column from the lane-id difference (CS-LSTM)
};

//! The grid's size comes from the caller (the protocol's grids are pip_native.spec.SPEC.pip_grid and lane_grid):
//! left at 0 it is refused.
struct GridSpec {
  Index n_lon = 0;        //!< cells along the road (rows); odd
  Index n_lat = 0;        //!< cells across the road (columns); odd
  double cell_lon = 0.0;  //!< cell length along the road in [m]
  double cell_lat = 0.0;  //!< cell width across the road in [m]; unused in Lane mode
  GridMode mode = GridMode::Position;
  bool exclude_centre_cell = true;  //!< the centre vehicle's own cell stays empty
  bool unique = true;               //!< at most one vehicle per cell: the one nearest to the centre vehicle
};

//! Flat placement: entry k says row other[k] lies in cell[k] of the grid of centres[query[k]].
//! With dy = y[other] - y[centre] and half_lon = 0.5 * n_lon * cell_lon, row = floor((dy + half_lon) / cell_lon);
//! column = floor((dx + half_lat) / cell_lat) (Position mode, dx = x[other] - x[centre]) or
//! lane[other] - lane[centre] + n_lat / 2 (Lane mode); inside when 0 <= row < n_lon and 0 <= column < n_lat.
//! cell = column * n_lon + row; row 0 is the rearmost (most negative longitudinal offset), column 0 the leftmost
//! (most negative lateral offset, or lowest lane id). The centre row itself is never placed. With unique, each
//! cell keeps the row with the least dx^2 + dy^2, then the lower row index. Ordered by query, then cell, then
//! distance, then row.
struct GridPlacement {
  VecI query;
  VecI other;
  VecI cell;
};

//! frame, x (lateral, [m]), y (longitudinal, [m]), lane: one entry per row of a road's resampled table (any
//! order; lane may be empty in Position mode). centres: row indices of the grid centres. Single-threaded.
//! Throws std::invalid_argument on mismatched sizes, non-finite positions, centres outside [0, N), a missing
//! lane in Lane mode, even or non-positive grid sizes (or more than 2^31 - 1 cells), non-positive cell sizes,
//! or more than 2^31 - 1 rows.
GridPlacement place_on_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec);

//! The caller's output arrays for place_on_grid_into: capacity entries each, not overlapping one another or the
//! inputs.
struct GridBuffers {
  Index* query = nullptr;
  Index* other = nullptr;
  Index* cell = nullptr;
  Index capacity = 0;
};

//! What place_on_grid_into wrote: `size` entries, in the caller's arrays (their first `size` entries) when
//! `in_buffers`, else in its `grown` argument.
struct GridInto {
  Index size = 0;
  bool in_buffers = false;
};

//! place_on_grid writing into the caller's arrays, whose memory is reused (fresh output memory is faulted in and
//! zeroed by the kernel: 2-12 % of a large call's time in benchmarks/kernels_grid.py). The K entries are in the
//! first K entries of `into` whenever K <= into.capacity (in_buffers; `grown` left empty); otherwise in `grown`
//! (arrays of its own) and `into` holds an unspecified prefix.
GridInto place_on_grid_into(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec, const GridBuffers& into,
                            GridPlacement& grown);

//! The checks place_on_grid runs first (the NumPy twin calls them too): std::invalid_argument naming the argument
//! or the grid field and its limit.
void check_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane, const RefVecI& centres,
                const GridSpec& spec);

//! Allows (default) or forbids the SIMD evaluation of place_on_grid (AVX-512, else AVX2, else SSE2); returns
//! whether one is now in use (AVX-512 and AVX2 need a CPU that has them and a build with dispatch; SSE2 is in
//! every x86-64 build). All paths give identical results; this exists so tests can check that.
bool set_grid_simd(bool enabled);

//! The evaluation path place_on_grid uses now: "avx512", "avx2", "sse2" or "portable" (the best the CPU and build have,
//! up to the limit). A non-empty limit (one of those names) first caps it there, for tests and benchmarks;
//! anything else is refused with std::invalid_argument.
std::string grid_path(const std::string& limit);

}  // namespace pip
