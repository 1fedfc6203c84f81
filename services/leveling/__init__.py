"""Leveling: the paper's body-leveling solver, and its zenoh queryable service (service.py)."""

from services.leveling.plane import Leveling, fit_plane, level

__all__ = ["Leveling", "fit_plane", "level"]
