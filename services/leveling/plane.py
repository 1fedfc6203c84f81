"""The paper's body leveling (Mrva, section 3): plane fit, rotation (eq. 3), translation (eq. 7).

Body frame: x forward, y left, z up. Feet: (6, 3) in metres, any fixed leg order (the
solver is symmetric in the legs; the gait uses LF, RR, LM, RF, LR, RM).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Feet closer together than this in x-y cannot define a plane (a 1 mm spread would turn
# a 0.29 deg servo quantum into degrees of tilt).
MIN_SPREAD_M = 1e-3


@dataclass(frozen=True)
class Leveling:
    plane: np.ndarray        # (3,) a, b, c of z = a x + b y + c, body frame before the move
    rotation: np.ndarray     # (3, 3) R, columns bx/|bx|, by/|by|, bz/|bz|
    translation: np.ndarray  # (3,) t, in the rotated frame
    feet: np.ndarray         # (6, 3) p' = R^T p - t: where the feet must go (eq. 2)


def _check(feet: object) -> np.ndarray:
    try:
        p = np.asarray(feet, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"feet must be a (6, 3) array of numbers: {e}") from None
    if p.shape != (6, 3):
        raise ValueError(f"feet must have shape (6, 3), got {p.shape}")
    bad = ~np.isfinite(p)
    if bad.any():
        legs = sorted(set(np.nonzero(bad)[0].tolist()))
        raise ValueError(f"feet hold NaN or inf (legs {legs})")
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    spread = np.sqrt(np.linalg.eigvalsh(xy.T @ xy / 6.0))  # ascending: across, along the line
    if spread[1] < MIN_SPREAD_M:
        raise ValueError(f"feet are coincident in x-y (all within {spread[1]*1000:.2f} mm): "
                         "no plane through them")
    if spread[0] < MIN_SPREAD_M:
        raise ValueError(f"feet are collinear in x-y (spread across their line "
                         f"{spread[0]*1000:.2f} mm): the plane's tilt about that line is undefined")
    return p


def fit_plane(feet: np.ndarray) -> np.ndarray:
    """Least-squares z = a x + b y + c through (n, 3) points: (a, b, c)."""
    a_mat = np.column_stack([feet[:, 0], feet[:, 1], np.ones(len(feet))])
    # Normal equations: a 3x3 solve is ~5x cheaper than lstsq's SVD for 6 points and
    # exact enough here (the collinearity check above bounds its condition number).
    return np.linalg.solve(a_mat.T @ a_mat, a_mat.T @ feet[:, 2])


def level(feet: object, height: float = 0.1) -> Leveling:
    """Re-pose the body parallel to the feet's plane, centred on them, `height` above it."""
    if not (isinstance(height, (int, float)) and np.isfinite(height) and height > 0):
        raise ValueError(f"height must be a positive finite number of metres, got {height!r}")
    p = _check(feet)
    a, b, c = fit_plane(p)
    bx = np.array([1.0, 0.0, a])
    by = np.array([-a * b, a * a + 1.0, b])
    bz = np.array([-a, -b, 1.0])
    nx, ny, nz = np.linalg.norm(bx), np.linalg.norm(by), np.linalg.norm(bz)
    rot = np.column_stack([bx / nx, by / ny, bz / nz])  # eq. 3
    sx, sy, sz = p.sum(axis=0)
    n = len(p)
    # eq. 7. tz: the paper prints c/|bz| - h; the body must end `height` above the plane
    # with the feet below it (mean z' = -h), which needs + h (DESIGN.md section 1).
    t = np.array([(sx + a * sz) / (n * nx),
                  (-a * b * sx + (a * a + 1.0) * sy + b * sz) / (n * ny),
                  c / nz + height])
    return Leveling(plane=np.array([a, b, c]), rotation=rot, translation=t,
                    feet=p @ rot - t)  # rows: (R^T p_i)^T = p_i^T R
