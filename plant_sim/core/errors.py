"""Errors of plant_sim: one base class, carrying the offending field or value."""

from __future__ import annotations


class PlantSimError(ValueError):
    """Base class of every plant_sim error."""


class PlantConfigError(PlantSimError):
    """A PlantConfig or CameraConfig field is invalid (named in the message)."""


class WorldError(PlantSimError):
    """The scenario's obstacles cannot be simulated or monitored (the obstacle is named)."""
