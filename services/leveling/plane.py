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
    if not np.isfinite(p).all():
        legs = sorted(set(np.nonzero(~np.isfinite(p))[0].tolist()))
        raise ValueError(f"feet hold NaN or inf (legs {legs})")
    return p


def _moments(p: np.ndarray) -> tuple[float, ...]:
    """Centred second moments of the points: Sxx, Sxy, Syy, Sxz, Syz (sums)."""
    c = p - p.mean(axis=0)
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    return float(x @ x), float(x @ y), float(y @ y), float(x @ z), float(y @ z)


def fit_plane(feet: np.ndarray) -> np.ndarray:
    """Least-squares z = a x + b y + c through (n, 3) points: (a, b, c).

    Closed form from centred moments (the 2x2 normal equations): the same solution as
    np.linalg.lstsq on [x y 1] (docs/bench.md times both), and the moments give the
    x-y spread check for free. ValueError when that spread cannot define a plane."""
    p = np.asarray(feet, dtype=float)
    sxx, sxy, syy, sxz, syz = _moments(p)
    n = len(p)
    half_tr, half_diff = (sxx + syy) / 2, (sxx - syy) / 2
    root = float(np.hypot(half_diff, sxy))
    along, across = np.sqrt(max(half_tr + root, 0.0) / n), np.sqrt(max(half_tr - root, 0.0) / n)
    if along < MIN_SPREAD_M:
        raise ValueError(f"feet are coincident in x-y (all within {along*1000:.2f} mm): "
                         "no plane through them")
    if across < MIN_SPREAD_M:
        raise ValueError(f"feet are collinear in x-y (spread across their line "
                         f"{across*1000:.2f} mm): the plane's tilt about that line is undefined")
    det = sxx * syy - sxy * sxy
    a = (sxz * syy - syz * sxy) / det
    b = (syz * sxx - sxz * sxy) / det
    mx, my, mz = p.mean(axis=0)
    return np.array([a, b, mz - a * mx - b * my])


def level(feet: object, height: float = 0.1, support: object = None) -> Leveling:
    """Re-pose the body parallel to the feet's plane, centred on them, `height` above it.

    support: (6,) bool, the feet on the ground (default all six). A foot that found no
    ground is left out of the fit and of the centring, and moves with the body; at least
    three must remain."""
    if not (isinstance(height, (int, float)) and np.isfinite(height) and height > 0):
        raise ValueError(f"height must be a positive finite number of metres, got {height!r}")
    every = _check(feet)
    on = np.ones(6, dtype=bool) if support is None else np.asarray(support, dtype=bool)
    if on.shape != (6,):
        raise ValueError(f"support must be 6 booleans, one per leg, got shape {on.shape}")
    if on.sum() < 3:
        raise ValueError(f"only {int(on.sum())} feet on the ground (legs {np.nonzero(on)[0].tolist()}): "
                         "a plane needs three")
    p = every[on]
    a, b, c = fit_plane(p)
    bx = np.array([1.0, 0.0, a])
    by = np.array([-a * b, a * a + 1.0, b])
    bz = np.array([-a, -b, 1.0])
    nx, ny, nz = np.linalg.norm(bx), np.linalg.norm(by), np.linalg.norm(bz)
    rot = np.column_stack([bx / nx, by / ny, bz / nz])  # eq. 3
    sx, sy, sz = p.sum(axis=0)
    n = len(p)
    # eq. 7. tz: the paper prints c/|bz| - h; the body must end `height` above the plane
    # with the feet below it (mean z' = -h), which needs + h (docs/design.md, "The method").
    t = np.array([(sx + a * sz) / (n * nx),
                  (-a * b * sx + (a * a + 1.0) * sy + b * sz) / (n * ny),
                  c / nz + height])
    return Leveling(plane=np.array([a, b, c]), rotation=rot, translation=t,
                    feet=every @ rot - t)  # rows: (R^T p_i)^T = p_i^T R
