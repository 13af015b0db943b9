"""Losses and their per-step metrics, all masked by the valid future points; positions in metres."""

from __future__ import annotations

import math

import torch
from torch import nn

from ..spec import FT
from .common import Prediction, maneuver_index

LOG_2PI = math.log(2 * math.pi)
FT2_OFFSET = 2 * math.log(1 / FT)  #: nats to add to a per-m^2 NLL for a density per ft^2 (= 2.3762)


def bivariate_log_density(traj: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """log N(y; mu, Sigma) for traj (..., 5) = (mu_x, mu_y, sigma_x, sigma_y, rho), y (..., 2):
    -ln(2 pi sx sy sqrt(1 - rho^2)) - z / (2 (1 - rho^2)), z = dx^2/sx^2 + dy^2/sy^2 - 2 rho dx dy / (sx sy)."""
    dx, dy = y[..., 0] - traj[..., 0], y[..., 1] - traj[..., 1]
    sx, sy, rho = traj[..., 2], traj[..., 3], traj[..., 4]
    one_m_r2 = (1 - rho**2).clamp(min=1e-6)
    z = (dx / sx) ** 2 + (dy / sy) ** 2 - 2 * rho * dx * dy / (sx * sy)
    return -(LOG_2PI + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one_m_r2)) - z / (2 * one_m_r2)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


class MaskedMSE(nn.Module):
    """Mean squared displacement error of the (teacher-forced) mode's mean over valid points."""

    def forward(self, pred: Prediction, fut: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return masked_mean(((pred.traj[:, 0, :, :2] - fut) ** 2).sum(-1), mask)


class ManeuverNLL(nn.Module):
    """Masked NLL of the future under the true maneuver's Gaussians (teacher forcing, mode 0), plus the
    cross-entropy of both maneuver heads (the protocol's 'BCE on both heads')."""

    def forward(
        self, pred: Prediction, fut: torch.Tensor, mask: torch.Tensor, lat: torch.Tensor, lon: torch.Tensor
    ) -> torch.Tensor:
        nll = masked_mean(-bivariate_log_density(pred.traj[:, 0], fut), mask)
        if pred.lat_logits is None:
            return nll
        ce = nn.functional.cross_entropy(pred.lat_logits, lat) + nn.functional.cross_entropy(pred.lon_logits, lon)
        return nll + ce


def mixture_nll(pred: Prediction, fut: torch.Tensor) -> torch.Tensor:
    """(Nt, 25) -log sum_m P(m) N(y_t; mu_m,t, Sigma_m,t), nats for a density per m^2 (log-sum-exp)."""
    logp = bivariate_log_density(pred.traj, fut[:, None]) + torch.log(pred.mode_prob.clamp(min=1e-12))[:, :, None]
    return -torch.logsumexp(logp, dim=1)


def squared_error(pred: Prediction, fut: torch.Tensor) -> torch.Tensor:
    """(Nt, 25) squared distance of the most probable mode's mean to the truth, m^2."""
    return ((pred.most_probable() - fut) ** 2).sum(-1)


__all__ = [
    "bivariate_log_density",
    "masked_mean",
    "MaskedMSE",
    "ManeuverNLL",
    "mixture_nll",
    "squared_error",
    "FT2_OFFSET",
    "maneuver_index",
]
