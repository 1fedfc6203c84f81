"""The support polygon: where the feet hold the body up, seen along the vertical.

Static stability margin: the distance from the centre of gravity's vertical projection to
the nearest edge of the support polygon (the convex hull of the feet on the ground),
positive inside, negative outside. Fewer than three feet, or feet on one line, make no
polygon: the margin is then minus the distance to them (0 on the line). Pure geometry: the
scorer feeds it ground truth (blindhex.stability), the adaptive gait its own estimate.
"""

from __future__ import annotations

import math

import numpy as np


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(n, 2) -> the hull's vertices (m, 2), counter-clockwise (Andrew's monotone chain);
    collinear points are dropped, so m < 3 means no polygon."""
    return np.array(_hull(_points(points)), dtype=float).reshape(-1, 2)


Point = tuple[float, float]


def _points(xy: np.ndarray) -> list[Point]:
    """Distinct points (to 1e-12 m), sorted: plain floats, as this runs every control tick."""
    return sorted({(round(x, 12), round(y, 12)) for x, y in np.asarray(xy, dtype=float).reshape(-1, 2).tolist()})


def _cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _hull(pts: list[Point]) -> list[Point]:
    if len(pts) < 3:
        return pts
    lower: list[Point] = []
    for p in pts:
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], p) <= 1e-15:
            lower.pop()
        lower.append(p)
    upper: list[Point] = []
    for p in reversed(pts):
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], p) <= 1e-15:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    den = abx * abx + aby * aby
    u = 0.0 if den == 0.0 else min(1.0, max(0.0, ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / den))
    return math.hypot(p[0] - (a[0] + u * abx), p[1] - (a[1] + u * aby))


def stability_margin_m(cog_xy: np.ndarray, feet_xy: np.ndarray) -> float:
    """Signed distance (m) of the point cog_xy (2,) to the hull of feet_xy (n, 2): positive
    inside the support polygon. No feet at all: -inf."""
    cx, cy = (float(v) for v in np.asarray(cog_xy, dtype=float)[:2])
    p = (cx, cy)
    pts = _points(feet_xy)
    if not pts:
        return -math.inf
    hull = _hull(pts)
    if len(hull) == 1:
        return -math.hypot(p[0] - hull[0][0], p[1] - hull[0][1])
    if len(hull) == 2:
        return -_segment_distance(p, hull[0], hull[1])
    edges = list(zip(hull, hull[1:] + hull[:1], strict=True))
    dist = min(_segment_distance(p, a, b) for a, b in edges)
    inside = all(_cross(a, b, p) >= 0.0 for a, b in edges)
    return dist if inside else -dist
