"""Static stability and foot slip from ground truth: for scoring walks, never for the gait.

Static stability margin: the distance from the centre of gravity's vertical projection to
the nearest edge of the support polygon (the convex hull of the feet in contact, seen from
above), positive inside, negative outside. Fewer than three feet, or feet on one line,
make no polygon: the margin is then minus the distance to them (0 on the line).
"""

from __future__ import annotations

import math

import numpy as np


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(n, 2) -> the hull's vertices (m, 2), counter-clockwise (Andrew's monotone chain);
    collinear points are dropped, so m < 3 means no polygon."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=float).round(12).tolist())))
    if len(pts) < 3:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-15:
            lower.pop()
        lower.append(p)
    upper: list[tuple] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-15:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    den = float(ab @ ab)
    u = 0.0 if den == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
    return float(np.hypot(*(p - (a + u * ab))))


def stability_margin_m(cog_xy: np.ndarray, feet_xy: np.ndarray) -> float:
    """Signed distance (m) of the point cog_xy (2,) to the hull of feet_xy (n, 2): positive
    inside the support polygon. No feet at all: -inf."""
    p = np.asarray(cog_xy, dtype=float)
    feet = np.asarray(feet_xy, dtype=float).reshape(-1, 2)
    if len(feet) == 0:
        return -math.inf
    hull = convex_hull(feet)
    if len(hull) == 1:
        return -float(np.hypot(*(p - hull[0])))
    if len(hull) == 2:
        return -_segment_distance(p, hull[0], hull[1])
    edges = list(zip(hull, np.roll(hull, -1, axis=0), strict=True))
    dist = min(_segment_distance(p, a, b) for a, b in edges)
    inside = all((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0.0 for a, b in edges)
    return dist if inside else -dist


class SlipMeter:
    """Foot slip from ground truth: the largest horizontal motion of a foot while it stays
    in contact (max_m), and the horizontal distance the feet travelled while in contact,
    summed over the walk and averaged over the feet (travel_m: how far the robot slid
    rather than stepped; the foot sphere's rolling adds about a centimetre per step)."""

    def __init__(self, n: int = 6) -> None:
        self.anchor = np.full((n, 2), np.nan)  # where each foot in contact touched down
        self.last = np.full((n, 2), np.nan)    # each foot in contact at the last sample
        self.max_m = 0.0
        self.travel_sum_m = 0.0
        self.n = n

    @property
    def travel_m(self) -> float:
        return self.travel_sum_m / self.n

    def observe(self, feet_xy: np.ndarray, contact: np.ndarray) -> None:
        xy = np.asarray(feet_xy, dtype=float)[:, :2]
        on = np.asarray(contact, dtype=bool)
        new = on & np.isnan(self.anchor[:, 0])
        self.anchor[new] = xy[new]
        self.anchor[~on] = np.nan
        held = on & ~np.isnan(self.last[:, 0])
        if held.any():
            self.travel_sum_m += float(np.sum(np.hypot(*(xy[held] - self.last[held]).T)))
        self.last[:] = np.nan
        self.last[on] = xy[on]
        if on.any():
            self.max_m = max(self.max_m, float(np.max(np.hypot(*(xy[on] - self.anchor[on]).T))))
