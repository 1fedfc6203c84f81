"""The tactile terrain map: where the feet found ground, and where they found none.

Built only from what the gait knows through its servos, in the leg odometry's frame
(attitude.LegOdometry: the body frame at the start pose, x forward, y left, z up):
- a touchdown: ground at the foot;
- a search that found none: no ground above the lowest point the foot reached;
- the stance feet's tracks: where each foot on the ground is now, as the odometry sees it.
Pure: no clock, no bus. The gait feeds it and asks it; gait/map carries it (TerrainMap).

The ground is a grid of square cells (CELL_M), each felt or not. A ground cell holds a
height and its uncertainty; a no-ground cell the depth its search reached. Heights are the
gait's own: of the foot point of the kinematics (the centre of the foot's sphere), so the
surface lies the robot file's foot_radius_m below them.

Uncertainty, one standard deviation of a cell's height as the odometry sees it now:
    sigma^2 = sigma_felt^2 + (drift_m_per_m * (walked - walked_felt))^2
sigma_felt is the touch's own (touch_sigma_m: the servos' quantum through the leg, and what
a foot presses past first contact before the detector confirms it); the second term is the
leg odometry's drift between the place the cell was felt and where the body is now, which
grows with the distance walked between them (walked: the body's odometer, the length of
its path in the map frame). Both values are measured (docs/tuning.md, "The tactile map").
A cell felt again by another touch fuses the two by inverse variance, each grown to now
(unless the two disagree by more than SURPRISE_SIGMAS: then the newest replaces it); a
stance foot's track refreshes the cell it stands on (the same contact, not a new one).
A cell whose sigma passes forget_sigma_m is forgotten: it no longer says anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.kinematics import matrix_to_quat
from schemas import TerrainMap

CELL_M = 0.02
TOUCH_SIGMA_M = 0.004
DRIFT_M_PER_M = 0.04
FORGET_SIGMA_M = 0.05
# How far from the aimed point a foot may come down (its rubber tip's radius and where the
# swing puts it): the cells within it are those a touchdown there may land on.
FOOT_REACH_M = 0.012
# A touch this many sigmas (the cell's and its own) off what the cell held is not the same
# ground seen again but ground that is not where it was felt: it replaces the cell.
SURPRISE_SIGMAS = 3.0


@dataclass
class Cell:
    ground: bool        # True: ground felt at z_m; False: none down to z_m
    z_m: float
    var_m2: float       # sigma_felt^2 (the touch's own, or the fusion's)
    walked_m: float     # the odometer when felt


@dataclass(frozen=True)
class Plane:
    """The map's ground about a place, as a plane z = a x + b y + c (map frame), with the
    RMS of its cells off it, how many ground cells it rests on and how many cells of no
    ground lie among them."""

    a: float
    b: float
    c: float
    rms_m: float
    cells: int
    no_ground: int

    def z_at(self, xy: np.ndarray) -> float:
        return float(self.a * xy[0] + self.b * xy[1] + self.c)


@dataclass(frozen=True)
class Expected:
    """Ground the map expects at a place: its height and one standard deviation."""

    z_m: float
    sigma_m: float


class TactileMap:
    def __init__(self, cell_m: float = CELL_M, touch_sigma_m: float = TOUCH_SIGMA_M,
                 drift_m_per_m: float = DRIFT_M_PER_M, forget_sigma_m: float = FORGET_SIGMA_M) -> None:
        for name, v in (("cell_m", cell_m), ("touch_sigma_m", touch_sigma_m), ("forget_sigma_m", forget_sigma_m)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"TactileMap {name} must be a positive number of metres, got {v!r}")
        if not (drift_m_per_m >= 0 and math.isfinite(drift_m_per_m)):
            raise ValueError(f"TactileMap drift_m_per_m must be >= 0, got {drift_m_per_m!r}")
        self.cell_m = cell_m
        self.touch_var_m2 = touch_sigma_m ** 2
        self.drift_m_per_m = drift_m_per_m
        self.forget_sigma_m = forget_sigma_m
        self.cells: dict[tuple[int, int], Cell] = {}
        self.walked_m = 0.0
        self.body_m = np.zeros(3)   # the body's pose in the map frame (the odometry's)
        self.body_rot = np.eye(3)
        self.changed = False  # since the last message()

    # ---- geometry ----
    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        return int(math.floor(xy[0] / self.cell_m + 0.5)), int(math.floor(xy[1] / self.cell_m + 0.5))

    def centre(self, key: tuple[int, int]) -> np.ndarray:
        return np.array(key, dtype=float) * self.cell_m

    def cells_near(self, xy: np.ndarray, radius_m: float) -> list[tuple[int, int]]:
        """The cells a disc of radius_m about xy overlaps."""
        x, y = float(xy[0]), float(xy[1])
        h = self.cell_m / 2
        lo = self.cell_of(np.array([x - radius_m, y - radius_m]))
        hi = self.cell_of(np.array([x + radius_m, y + radius_m]))
        out = []
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                cx, cy = i * self.cell_m, j * self.cell_m
                dx, dy = max(abs(x - cx) - h, 0.0), max(abs(y - cy) - h, 0.0)
                if dx * dx + dy * dy <= radius_m * radius_m:
                    out.append((i, j))
        return out

    # ---- uncertainty ----
    def var_m2(self, cell: Cell) -> float:
        return cell.var_m2 + (self.drift_m_per_m * (self.walked_m - cell.walked_m)) ** 2

    def sigma_m(self, key: tuple[int, int]) -> float:
        return math.sqrt(self.var_m2(self.cells[key]))

    # ---- what the feet felt ----
    def moved(self, rot: np.ndarray, p_body_m: np.ndarray) -> None:
        """The body is now at p_body_m, turned by rot (map frame): the odometer runs on by
        the distance, and cells grown past forget_sigma_m are forgotten."""
        p = np.asarray(p_body_m, dtype=float)
        self.walked_m += float(np.linalg.norm(p - self.body_m))
        self.body_m = p.copy()
        self.body_rot = np.asarray(rot, dtype=float).copy()
        forget = self.forget_sigma_m ** 2
        gone = [k for k, c in self.cells.items() if self.var_m2(c) > forget]
        for k in gone:
            del self.cells[k]
        self.changed |= bool(gone)

    def expected(self, xy: np.ndarray, radius_m: float = FOOT_REACH_M) -> Expected | None:
        """The ground a foot coming down at xy may meet: the highest of the cells within
        radius_m, with its sigma; None unless every one of them is known ground."""
        best: Expected | None = None
        for k in self.cells_near(xy, radius_m):
            c = self.cells.get(k)
            if c is None or not c.ground:
                return None
            s = math.sqrt(self.var_m2(c))
            if best is None or c.z_m + s > best.z_m + best.sigma_m:
                best = Expected(c.z_m, s)
        return best

    def plane_near(self, xy: np.ndarray, radius_m: float, max_sigma_m: float = math.inf,
                   min_cells: int = 6) -> Plane | None:
        """The least-squares plane of the ground cells within radius_m of xy whose sigma is
        at most max_sigma_m; None with fewer than min_cells of them (or all on a line)."""
        x0, y0 = float(xy[0]), float(xy[1])
        pts, holes = [], 0
        for k, c in self.cells.items():
            cx, cy = k[0] * self.cell_m, k[1] * self.cell_m
            if (cx - x0) ** 2 + (cy - y0) ** 2 > radius_m ** 2 or self.var_m2(c) > max_sigma_m ** 2:
                continue
            if c.ground:
                pts.append((cx, cy, c.z_m))
            else:
                holes += 1
        if len(pts) < min_cells:
            return None
        p = np.array(pts)
        a_mat = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
        sol, _, rank, _ = np.linalg.lstsq(a_mat, p[:, 2], rcond=None)
        if rank < 3:
            return None
        rms = float(np.sqrt(np.mean((a_mat @ sol - p[:, 2]) ** 2)))
        return Plane(float(sol[0]), float(sol[1]), float(sol[2]), rms, len(p), holes)

    def no_ground_near(self, xy: np.ndarray, radius_m: float = FOOT_REACH_M) -> bool:
        """Whether any cell a foot at xy may come down on holds no ground."""
        return any((c := self.cells.get(k)) is not None and not c.ground for k in self.cells_near(xy, radius_m))

    def highest_along(self, a_xy: np.ndarray, b_xy: np.ndarray, radius_m: float = FOOT_REACH_M) -> Expected | None:
        """The highest ground (z + sigma) a foot passing from a_xy to b_xy could meet, over
        the cells within radius_m of the segment; None if any of them is unknown. A
        no-ground cell has nothing to clear above its depth."""
        a, b = np.asarray(a_xy, dtype=float)[:2], np.asarray(b_xy, dtype=float)[:2]
        n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / (self.cell_m / 2))))
        seen: set[tuple[int, int]] = set()
        best: Expected | None = None
        for u in np.linspace(0.0, 1.0, n + 1):
            for k in self.cells_near(a + (b - a) * u, radius_m):
                if k in seen:
                    continue
                seen.add(k)
                c = self.cells.get(k)
                if c is None:
                    return None
                s = math.sqrt(self.var_m2(c))
                if best is None or c.z_m + s > best.z_m + best.sigma_m:
                    best = Expected(c.z_m, s)
        return best

    def touched(self, p_m: np.ndarray) -> float | None:
        """A touchdown found ground at p_m (map frame). Returns the surprise: how far, in
        the map's own sigmas, the ground was from what the map expected at that cell
        (None where it expected nothing)."""
        key = self.cell_of(p_m)
        z = float(p_m[2])
        c = self.cells.get(key)
        surprise, var = None, 0.0
        if c is not None and c.ground:
            var = self.var_m2(c)
            surprise = abs(z - c.z_m) / math.sqrt(var + self.touch_var_m2)
        if c is not None and surprise is not None and surprise <= SURPRISE_SIGMAS:
            w_old, w_new = 1.0 / var, 1.0 / self.touch_var_m2
            c.z_m = (c.z_m * w_old + z * w_new) / (w_old + w_new)
            c.var_m2 = 1.0 / (w_old + w_new)
            c.walked_m = self.walked_m
        else:  # unknown, no ground found there, or not the ground it was: the newest says
            self.cells[key] = Cell(True, z, self.touch_var_m2, self.walked_m)
        self.changed = True
        return surprise

    def tracked(self, p_m: np.ndarray) -> None:
        """A stance foot is at p_m now (map frame): its cell is felt afresh, at the height
        the odometry now gives the contact (the same contact as its touchdown's, so not
        fused with it as another one: it keeps the sharper of its sigma and a touch's)."""
        key = self.cell_of(p_m)
        c = self.cells.get(key)
        var = min(self.var_m2(c), self.touch_var_m2) if c is not None and c.ground else self.touch_var_m2
        self.cells[key] = Cell(True, float(p_m[2]), var, self.walked_m)
        self.changed = True

    def probed(self, p_m: np.ndarray) -> None:
        """A search came down to p_m (map frame) and found no ground: its cell holds no
        ground down to that depth. Ground felt there before, higher than that, was not there
        (the newest wins); ground known below it is consistent and stays."""
        key = self.cell_of(p_m)
        z = float(p_m[2])
        c = self.cells.get(key)
        if c is not None and c.ground and c.z_m < z:
            return
        self.cells[key] = Cell(False, z, self.touch_var_m2, self.walked_m)
        self.changed = True

    def turn(self, rotation: np.ndarray, about_m: np.ndarray) -> None:
        """The odometry's frame turned by `rotation` about the point about_m (a lean toward
        the vertical the servos weighed): each cell's height turns with it (its place in
        the grid stays; the shift across is well under a cell)."""
        r = np.asarray(rotation, dtype=float)
        o = np.asarray(about_m, dtype=float)
        for k, c in self.cells.items():
            p = np.array([*self.centre(k), c.z_m]) - o
            c.z_m = float(r[2] @ p + o[2])
        self.body_rot = r @ self.body_rot
        self.changed |= bool(self.cells)

    # ---- the message ----
    def message(self, robot: str, stamp_ns: int) -> TerrainMap:
        keys = sorted(self.cells)
        cells = [self.cells[k] for k in keys]
        self.changed = False
        return TerrainMap(robot=robot, stamp_ns=stamp_ns, cell_m=self.cell_m, walked_m=self.walked_m,
                          p_body_m=[float(v) for v in self.body_m], q_body=matrix_to_quat(self.body_rot),
                          ix=[k[0] for k in keys], iy=[k[1] for k in keys], z_m=[c.z_m for c in cells],
                          sigma_m=[math.sqrt(self.var_m2(c)) for c in cells], ground=[c.ground for c in cells],
                          felt_walked_m=[c.walked_m for c in cells])

    def __len__(self) -> int:
        return len(self.cells)
