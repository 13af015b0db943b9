"""The interface every model implements, and the planner calls: encode the observation once, then predict the
targets' futures for N candidate ego plans.

    obs = model.encode(batch)                 # the histories and grids: what does not depend on the plan
    pred = model.predict(obs, plans)          # plans (N, Nt, F, 2) -> traj (N, Nt, M, F, 5), mode_prob (N, Nt, M)
    model(batch) == model.predict(model.encode(batch), batch.plan[None]).candidate(0)

A plan-conditioned model (PiP) runs its plan-dependent part for all N candidates in one batch. The others
(PiP-noPlan, CS-LSTM, S-LSTM, constant velocity: ``plan_conditioned`` False) ignore the plans: their prediction
is computed once and shared by every candidate (a broadcast view, no copy)."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import torch
from torch import nn

from .common import Prediction

if TYPE_CHECKING:
    from ..data.batch import Batch

__all__ = ["Observation", "Predictor", "FixedPredictor"]


@dataclass
class Observation:
    """What :meth:`Predictor.encode` made of a batch: the model's encodings of it (per target, by name) and the
    batch itself (its cells and labels, for the plan-dependent part)."""

    batch: "Batch"
    features: dict = field(default_factory=dict)  #: name -> tensor, the model's own


def _mark(stage: "Callable[[str], None] | None", name: str) -> None:
    if stage is not None:
        stage(name)


class Predictor(nn.Module, abc.ABC):
    """A trajectory predictor: :meth:`encode` once per batch, :meth:`predict` for N candidate plans.

    ``forward(batch, modes, min_prob)`` is the prediction under the batch's own plan (``batch.plan``; training
    and evaluation), with ``modes`` "all" (every maneuver mode) or "truth" (teacher forcing: the true maneuver,
    from ``batch.lat`` and ``batch.lon``)."""

    #: whether the prediction depends on the ego's plan
    plan_conditioned: bool = False

    @property
    def n_modes(self) -> int:
        """Modes M of a prediction with ``modes="all"`` (6 maneuvers, or 1 for a uni-modal model)."""
        dec = getattr(self, "decoder", None)
        return 6 if dec is not None and getattr(dec, "maneuvers", False) else 1

    @abc.abstractmethod
    def encode(self, batch: "Batch") -> Observation:
        """The observation side of ``batch``, which does not depend on the plan."""

    @abc.abstractmethod
    def predict(
        self,
        observation: Observation,
        plans: "torch.Tensor | None",
        *,
        modes: str = "all",
        min_prob: float = 0.0,
        stage: "Callable[[str], None] | None" = None,
    ) -> Prediction:
        """The prediction under each of N plans, ``plans`` (N, Nt, F, 2) the ego's positions t + dt ... relative
        to each target (as ``batch.plan``); a model that is not plan-conditioned accepts None (N = 1).

        Returns a :class:`Prediction` with a leading candidate axis: ``traj`` (N, Nt, M, F, 5), ``mode_prob``
        (N, Nt, M). ``min_prob``: modes below it are not decoded (see
        :class:`~pip_native.models.common.ManeuverDecoder`). ``stage``: called with the name of each stage as it
        ends ("plan", "fusion", "decode"), for profiles."""

    def forward(self, batch: "Batch", modes: str = "all", min_prob: float = 0.0) -> Prediction:
        """The prediction (Nt, M, F, 5) under the batch's own plan."""
        plans = None
        if self.plan_conditioned:
            batch.need("plan", self.name)
            plans = batch.plan[None]
        return self.predict(self.encode(batch), plans, modes=modes, min_prob=min_prob).candidate(0)


class FixedPredictor(Predictor):
    """A predictor that ignores the plan: :meth:`decode` predicts once from the observation, and :meth:`predict`
    shares that prediction among the N candidates (an expanded view)."""

    plan_conditioned = False

    @abc.abstractmethod
    def decode(self, observation: Observation, modes: str = "all", min_prob: float = 0.0) -> Prediction:
        """The prediction (Nt, M, F, 5) from the observation."""

    def predict(
        self,
        observation: Observation,
        plans: "torch.Tensor | None" = None,
        *,
        modes: str = "all",
        min_prob: float = 0.0,
        stage: "Callable[[str], None] | None" = None,
    ) -> Prediction:
        pred = self.decode(observation, modes=modes, min_prob=min_prob)
        _mark(stage, "decode")
        return pred.expand(1 if plans is None else int(plans.shape[0]))
