"""S-LSTM (Alahi et al., 2016) as the CS-LSTM paper uses it: social pooling of neighbour LSTM states on the
13 x 3 grid through a fully connected layer, uni-modal decoder."""

from __future__ import annotations

import torch
from torch import nn

from .common import LANE_GRID, ManeuverDecoder, Prediction, TrajectoryEncoder, scatter_to_grid
from .predictor import FixedPredictor, Observation


class SLSTM(FixedPredictor):
    """LSTM(32 -> 64) encoder; the 64 x 13 x 3 social tensor flattened through Linear(2496 -> 80) + LReLU;
    with the 32-d dynamics -> 112; a single-mode LSTM(112 -> 128) decoder."""

    name = "S-LSTM"

    def __init__(self):
        super().__init__()
        self.encoder = TrajectoryEncoder(temporal_conv=False)
        self.dyn = nn.Sequential(nn.Linear(64, 32), nn.LeakyReLU(0.1))
        self.social = nn.Sequential(nn.Flatten(), nn.Linear(64 * LANE_GRID[0] * LANE_GRID[1], 80), nn.LeakyReLU(0.1))
        self.decoder = ManeuverDecoder(112, maneuvers=False)

    def encode(self, batch) -> Observation:
        batch.need("lane", self.name)
        nt = batch.n_targets
        enc = self.encoder(torch.cat([batch.target_hist, batch.lane_nbr_hist], dim=0))
        grid = scatter_to_grid(enc[nt:], batch.lane_nbr_target, batch.lane_nbr_cell, nt, *LANE_GRID)
        return Observation(batch, {"enc": torch.cat([self.social(grid), self.dyn(enc[:nt])], dim=1)})

    def decode(self, observation: Observation, modes: str = "all", min_prob: float = 0.0) -> Prediction:
        """Uni-modal: one mode whatever ``modes`` and ``min_prob``."""
        return self.decoder(observation.features["enc"])
