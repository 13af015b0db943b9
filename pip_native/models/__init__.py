"""Predictors behind one interface (:class:`Predictor`): ``model(batch, modes="all"|"truth") -> Prediction``
under the batch's own plan, and ``model.predict(model.encode(batch), plans)`` under N candidate plans."""

from __future__ import annotations

from torch import nn

from .common import N_MANEUVERS, Prediction, maneuver_index
from .cslstm import CSLSTM
from .cv import ConstantVelocity
from .losses import FT2_OFFSET, ManeuverNLL, MaskedMSE, bivariate_log_density, mixture_nll, squared_error
from .pip import PiP
from .predictor import FixedPredictor, Observation, Predictor
from .slstm import SLSTM

#: model names accepted by :func:`build_model` (and the command line), with their constructors
MODELS = {
    "pip": lambda **kw: PiP(**kw),
    "pip-noplan": lambda **kw: PiP(use_plan=False, **kw),
    "pip-nofusion": lambda **kw: PiP(use_fusion=False, **kw),
    "cslstm": lambda **kw: CSLSTM(**kw),
    "slstm": lambda **kw: SLSTM(**kw),
    "cv": lambda **kw: ConstantVelocity(**kw),
}


def build_model(name: str, **kwargs) -> Predictor:
    key = name.lower().replace("_", "-")
    if key not in MODELS:
        raise ValueError(f"unknown model {name!r}; choose from {sorted(MODELS)}")
    return MODELS[key](**kwargs)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


__all__ = [
    "MODELS",
    "build_model",
    "count_parameters",
    "Prediction",
    "Predictor",
    "FixedPredictor",
    "Observation",
    "PiP",
    "CSLSTM",
    "SLSTM",
    "ConstantVelocity",
    "MaskedMSE",
    "ManeuverNLL",
    "mixture_nll",
    "squared_error",
    "bivariate_log_density",
    "FT2_OFFSET",
    "N_MANEUVERS",
    "maneuver_index",
]
