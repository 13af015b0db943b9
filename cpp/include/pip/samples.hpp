// Sample index and maneuver labels over a resampled track table (rows sorted by track, then frame, one row per
// grid step: what resample_tracks returns).
#pragma once

#include "pip/types.hpp"

namespace pip {

struct TrackExtent {
  VecI before;  //!< grid steps of the same track before each row
  VecI after;   //!< grid steps of the same track after each row
};

//! Checks the table layout (sorted by track, consecutive frames within a track) and counts steps.
TrackExtent track_extent(const RefVecI& track, const RefVecI& frame);

//! Rows that can be a sample's ego: >= history steps before, >= future steps after, frame % stride == 0.
VecI sample_index(const RefVecI& track, const RefVecI& frame, Index history = 15, Index future = 25, Index stride = 1);

struct LabelOptions {
  Index lateral_window = 20;  //!< steps before and after t whose lane ids decide the lateral label (4 s at 5 Hz)
  Index history = 15;         //!< steps of the past speed window (3 s)
  Index future = 25;          //!< steps of the future speed window (5 s)
  double brake_ratio = 0.8;   //!< brake when future mean speed < brake_ratio * past mean speed
};

struct Labels {
  VecI lateral;       //!< 0 keep, 1 left (lane id decreases), 2 right (lane id increases)
  VecI longitudinal;  //!< 0 normal, 1 brake
};

//! Labels for the given rows. lane: lane id per row (1 = leftmost); lon: longitudinal position per row in [m].
Labels maneuver_labels(const RefVecI& track, const RefVecI& frame, const RefVecI& lane, const RefVecD& lon,
                       const RefVecI& rows, const LabelOptions& options);

}  // namespace pip
