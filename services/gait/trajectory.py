"""Foot trajectory shapes: smooth, pure functions of normalized time."""

from __future__ import annotations

import numpy as np


def ease(u: float) -> float:
    """Smoothstep on [0, 1]: zero velocity at both ends (no jerk spike at phase changes)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def lerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    return a + (b - a) * u
