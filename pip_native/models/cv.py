"""The constant-velocity baseline: the target keeps the velocity of its last observed step."""

from __future__ import annotations

import torch

from ..spec import SPEC
from .common import FUT_LEN, Prediction
from .predictor import FixedPredictor, Observation


class ConstantVelocity(FixedPredictor):
    """Extrapolates each target's mean velocity over its last ``window`` history steps. Its sigma grows
    linearly with time (``sigma0 + sigma_rate * t``, metres, both axes) so that an NLL can be computed; the
    defaults are placeholders that :meth:`calibrate` replaces by the RMS error on training data."""

    name = "CV"

    def __init__(self, window: int = 1, dt: float = SPEC.dt, sigma0: float = 0.1, sigma_rate: float = 1.0):
        super().__init__()
        if window < 1:
            raise ValueError(f"`window` must be >= 1; got {window}")
        self.window, self.dt = window, dt
        self.register_buffer(
            "sigma",
            torch.stack(
                [
                    torch.full((FUT_LEN,), float(sigma0)) + sigma_rate * dt * torch.arange(1, FUT_LEN + 1),
                ]
                * 2,
                dim=-1,
            ),
        )  # (25, 2)

    def encode(self, batch) -> Observation:
        """Nothing to encode: the prediction reads the targets' histories."""
        return Observation(batch)

    def decode(self, observation: Observation, modes: str = "all", min_prob: float = 0.0) -> Prediction:
        h = observation.batch.target_hist
        v = (h[:, -1] - h[:, -1 - self.window]) / (self.window * self.dt)  # (Nt, 2) m/s
        t = self.dt * torch.arange(1, FUT_LEN + 1, device=h.device, dtype=h.dtype)
        mu = h[:, -1, None, :] + v[:, None, :] * t[None, :, None]
        sig = self.sigma.to(h.dtype).expand(h.shape[0], -1, -1)
        traj = torch.cat([mu, sig, torch.zeros_like(mu[..., :1])], dim=-1).unsqueeze(1)
        return Prediction(traj, h.new_ones(h.shape[0], 1))

    @torch.no_grad()
    def calibrate(self, batches) -> None:
        """Sets sigma(t) per axis to the RMS error of the mean on the given batches (training data)."""
        se, n = 0.0, 0.0
        for batch in batches:
            pred = self.forward(batch).mean[:, 0]
            batch.need("labels", self.name)
            m = batch.fut_mask.to(pred.dtype)[..., None]
            se = se + (((pred - batch.fut) ** 2) * m).sum(0)
            n = n + m.sum(0)
        self.sigma.copy_(torch.sqrt(se / n.clamp(min=1.0)).clamp(min=1e-3))
