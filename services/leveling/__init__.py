"""Leveling service: the paper's body-leveling solver (a zenoh queryable comes in issue 3)."""

from services.leveling.plane import Leveling, fit_plane, level

__all__ = ["Leveling", "fit_plane", "level"]
