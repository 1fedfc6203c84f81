"""Static stability and foot slip from ground truth: for scoring walks, never for the gait.

The static stability margin is robot.support's (the geometry of a support polygon), fed
here with the true centre of gravity and the feet in contact.
"""

from __future__ import annotations

import math

import numpy as np

from robot.support import convex_hull, stability_margin_m

__all__ = ["SlipMeter", "convex_hull", "stability_margin_m"]


class SlipMeter:
    """The largest horizontal motion of a foot while it stays in contact (ground truth).
    Plain floats: it runs every control tick, on six feet."""

    def __init__(self, n: int = 6) -> None:
        self.anchor: list[tuple[float, float] | None] = [None] * n  # where each foot in contact touched down
        self.max_m = 0.0

    def observe(self, feet_xy: np.ndarray, contact: np.ndarray) -> None:
        xy = np.asarray(feet_xy, dtype=float)[:, :2].tolist()
        anchor, worst = self.anchor, self.max_m
        for i, on in enumerate(np.asarray(contact, dtype=bool).tolist()):
            if not on:
                anchor[i] = None
                continue
            a = anchor[i]
            if a is None:
                a = anchor[i] = (xy[i][0], xy[i][1])
            worst = max(worst, math.hypot(xy[i][0] - a[0], xy[i][1] - a[1]))
        self.max_m = worst
