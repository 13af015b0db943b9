// Grid placement: for many centre rows, every other vehicle at the same frame inside the centre's grid, with its
// cell. O(N log N) over a road: rows are bucketed by frame and sorted by longitudinal position once, then each
// query binary-searches its longitudinal window.
#pragma once

#include "pip/types.hpp"

namespace pip {

enum class GridMode {
  Position,  //!< lateral column from the lateral offset (PiP)
  Lane,      //!< lateral column from the lane-id difference (CS-LSTM)
};

struct GridSpec {
  Index n_lon = 25;           //!< cells along the road (rows)
  Index n_lat = 5;            //!< cells across the road (columns)
  double cell_lon = 2.4384;   //!< cell length along the road in [m] (8 ft)
  double cell_lat = 2.1336;   //!< cell width across the road in [m] (7 ft); unused in Lane mode
  GridMode mode = GridMode::Position;
  bool exclude_centre_cell = true;  //!< the centre vehicle's own cell stays empty
  bool unique = true;               //!< at most one vehicle per cell: the one nearest to the centre vehicle
};

//! Flat placement: entry k says row other[k] lies in cell[k] of the grid of centres[query[k]].
//! cell = column * n_lon + row; row 0 is the rearmost (most negative longitudinal offset), column 0 the leftmost
//! (most negative lateral offset, or lowest lane id). Ordered by query, then cell, then distance, then row.
struct GridPlacement {
  VecI query;
  VecI other;
  VecI cell;
};

//! frame, x (lateral, [m]), y (longitudinal, [m]), lane: one entry per row of a road's resampled table (any
//! order; lane may be empty in Position mode). centres: row indices of the grid centres.
GridPlacement place_on_grid(const RefVecI& frame, const RefVecD& x, const RefVecD& y, const RefVecI& lane,
                            const RefVecI& centres, const GridSpec& spec);

}  // namespace pip
