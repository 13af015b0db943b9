"""Readers of raw trajectory data: every one returns a :class:`Tracks` table."""

from .tracks import VEHICLE_CLASSES, Tracks

__all__ = ["Tracks", "VEHICLE_CLASSES"]
