"""Static stability and foot slip from ground truth: for scoring walks, never for the gait.

The static stability margin is robot.support's (the geometry of a support polygon), fed
here with the true centre of gravity and the feet in contact.
"""

from __future__ import annotations

import numpy as np

from robot.support import convex_hull, stability_margin_m

__all__ = ["SlipMeter", "convex_hull", "stability_margin_m"]


class SlipMeter:
    """The largest horizontal motion of a foot while it stays in contact (ground truth)."""

    def __init__(self, n: int = 6) -> None:
        self.anchor = np.full((n, 2), np.nan)  # where each foot in contact touched down
        self.max_m = 0.0

    def observe(self, feet_xy: np.ndarray, contact: np.ndarray) -> None:
        xy = np.asarray(feet_xy, dtype=float)[:, :2]
        on = np.asarray(contact, dtype=bool)
        new = on & np.isnan(self.anchor[:, 0])
        self.anchor[new] = xy[new]
        self.anchor[~on] = np.nan
        if on.any():
            self.max_m = max(self.max_m, float(np.max(np.hypot(*(xy[on] - self.anchor[on]).T))))
