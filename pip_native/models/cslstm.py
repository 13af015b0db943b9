"""CS-LSTM (Deo & Trivedi, 2018): convolutional social pooling over a 13 x 3 lane grid, maneuver decoder."""

from __future__ import annotations

import torch
from torch import nn

from .common import LANE_GRID, ManeuverDecoder, Prediction, TrajectoryEncoder, after_first, grid_conv
from .predictor import FixedPredictor, Observation


class CSLSTM(FixedPredictor):
    """Linear(2 -> 32) embedding, LSTM(32 -> 64); the 13 x 3 social tensor of neighbour encodings through
    conv 64 -> 64 (3 x 3), conv 64 -> 16 (3 x 1), MaxPool (2, 1) pad (1, 0) -> 80, with the 32-d dynamics ->
    112; maneuver heads and decoder LSTM(117 -> 128)."""

    name = "CS-LSTM"

    def __init__(self, maneuvers: bool = True):
        super().__init__()
        self.encoder = TrajectoryEncoder(temporal_conv=False)
        self.dyn = nn.Sequential(nn.Linear(64, 32), nn.LeakyReLU(0.1))
        self.social = nn.Sequential(
            nn.Conv2d(64, 64, 3),
            nn.LeakyReLU(0.1),
            nn.Conv2d(64, 16, (3, 1)),
            nn.LeakyReLU(0.1),
            nn.MaxPool2d((2, 1), padding=(1, 0)),
        )
        self.decoder = ManeuverDecoder(112, maneuvers=maneuvers)

    def encode(self, batch) -> Observation:
        batch.need("lane", self.name)
        nt = batch.n_targets
        enc = self.encoder(torch.cat([batch.target_hist, batch.lane_nbr_hist], dim=0))
        first = grid_conv(self.social[0], enc[nt:], batch.lane_nbr_target, batch.lane_nbr_cell, nt, *LANE_GRID)
        x = torch.cat([after_first(self.social, first).flatten(1), self.dyn(enc[:nt])], dim=1)
        return Observation(batch, {"enc": x})

    def decode(self, observation: Observation, modes: str = "all", min_prob: float = 0.0) -> Prediction:
        batch = observation.batch
        return self.decoder(observation.features["enc"], batch.lat, batch.lon, modes=modes, min_prob=min_prob)
