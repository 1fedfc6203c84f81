"""The body's attitude from the legs alone, with no IMU: leg odometry over the stance feet.

The robot starts standing on level ground, so at the start the world frame is the body
frame. A foot on the ground does not move in the world; each update finds the rigid
motion that best maps the measured stance feet (body frame, from the servos' positions)
onto their world positions (a least-squares fit, Kabsch), and a foot that has just
touched down takes its world position from that motion. This composes the fitted
support planes with the body motions the gait commanded, as they were carried out (a
commanded rotation the compliant legs did not follow is not counted, which is why the
sum of the leveling rotations drifts).

What it cannot see: a foot that slides, and the quantum of the servos' readout. The
uncertainty grows with each update by the fit's own residual over the feet's spread.

What bounds that drift: the vertical the servos weigh. While a leg swings the stance legs
stand still, and their feet's forces (Present Load through each leg's Jacobian, the legs'
own weight taken out: robot.kinematics.foot_forces) add up to the robot's weight pushed
back up; at each touchdown the estimate leans part of the way toward the last swing's
mean (LegOdometry.lean, the gait's gravity_lean). Weighed only while a leg swings, with
the legs' weight taken out: the moments a leg moves are not the moments to weigh
(docs/tuning.md, "gravity_lean").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot import Robot
from robot.kinematics import cog_body, ik_unchecked, tilt_pitch_roll_deg

# A fit through fewer feet cannot fix a rotation; three not on one line can.
MIN_FEET = 3


@dataclass(frozen=True)
class Attitude:
    roll_deg: float    # left side up +
    pitch_deg: float   # nose up +
    sigma_deg: float   # one standard deviation of the tilt, accumulated over the updates


def rigid_fit(p_body: np.ndarray, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, rms) with R p_body + t ~ p_world in least squares (Kabsch); (n, 3) each, n >= 3.
    ValueError when the points are too few or on one line."""
    p, w = np.asarray(p_body, dtype=float), np.asarray(p_world, dtype=float)
    if p.shape != w.shape or p.ndim != 2 or p.shape[1] != 3 or len(p) < MIN_FEET:
        raise ValueError(f"rigid fit needs two (n >= {MIN_FEET}, 3) arrays, got {p.shape} and {w.shape}")
    pc, wc = p.mean(axis=0), w.mean(axis=0)
    h = (p - pc).T @ (w - wc)
    u, s, vt = np.linalg.svd(h)
    if s[1] < 1e-6 * max(s[0], 1e-12):
        raise ValueError("rigid fit: the feet are on one line, the rotation about it is undefined")
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = wc - r @ pc
    rms = float(np.sqrt(np.mean(np.sum((p @ r.T + t - w) ** 2, axis=1))))
    return r, t, rms


def pitch_roll_deg(r_world_body: np.ndarray) -> tuple[float, float]:
    """Pitch (nose up +) and roll (left up +): robot.kinematics.tilt_pitch_roll_deg's, the scorer's."""
    _, pitch, roll = tilt_pitch_roll_deg(r_world_body)
    return pitch, roll


def up_from_pitch_roll(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The world's vertical in the body frame (3,) for a pitch and roll (pitch_roll_deg's)."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return np.array([math.sin(p), math.cos(p) * math.sin(r), math.cos(p) * math.cos(r)])


class LegOdometry:
    """Pose of the body in a world frame fixed at the start pose, from the stance feet."""

    def __init__(self) -> None:
        self.R = np.eye(3)
        self.t = np.zeros(3)
        self.world_feet = np.zeros((6, 3))
        self.anchored = np.zeros(6, dtype=bool)  # feet whose world position is known and held
        self.var_rad2 = 0.0
        self.feet_used = 0  # anchored feet the last update rested on

    def start(self, p_body_feet: np.ndarray) -> None:
        """All six feet on level ground: the world frame is the body frame now."""
        self.R, self.t = np.eye(3), np.zeros(3)
        self.world_feet = np.asarray(p_body_feet, dtype=float).copy()
        self.anchored[:] = True
        self.var_rad2 = 0.0

    def release(self, leg: int) -> None:
        """A foot leaves its foothold: its world position is no longer known."""
        self.anchored[leg] = False

    def update(self, p_body_feet: np.ndarray, down: np.ndarray) -> Attitude:
        """The pose from the anchored feet that are still down (down: (6,) bool, the feet
        the gait believes on the ground); feet down but not anchored (just touched down)
        are anchored at the pose found. With fewer than three anchored feet the pose is
        kept. Returns the attitude."""
        p = np.asarray(p_body_feet, dtype=float)
        down = np.asarray(down, dtype=bool)
        use = self.anchored & down
        self.feet_used = int(use.sum())
        if self.feet_used >= MIN_FEET:
            try:
                r, t, rms = rigid_fit(p[use], self.world_feet[use])
            except ValueError:
                pass
            else:
                self.R, self.t = r, t
                spread = float(np.sqrt(np.mean(np.sum((p[use] - p[use].mean(axis=0)) ** 2, axis=1))))
                self.var_rad2 += (rms / max(spread, 1e-3)) ** 2
        new = down & ~self.anchored
        self.world_feet[new] = p[new] @ self.R.T + self.t
        self.anchored = down.copy()
        return self.attitude()

    def lean(self, up_body: np.ndarray, gain: float, sigma_rad: float) -> float:
        """Tilt the world frame a `gain` part of the way to making `up_body` (a measured
        vertical, body frame, e.g. weigh's) its z axis, about the body's place: the pose and
        the anchored feet turn together, so later fits keep the correction. The variance
        blends with the measurement's (sigma_rad). Returns the tilt between the two, rad."""
        v = self.R @ (np.asarray(up_body, dtype=float) / np.linalg.norm(up_body))  # in the world
        axis = np.cross(v, [0.0, 0.0, 1.0])
        s, c = float(np.linalg.norm(axis)), float(v[2])
        angle = math.atan2(s, c)
        if s < 1e-12:
            return angle
        k = axis / s
        a = gain * angle
        kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        turn = np.eye(3) + math.sin(a) * kx + (1.0 - math.cos(a)) * (kx @ kx)  # Rodrigues
        self.R = turn @ self.R
        self.world_feet = (self.world_feet - self.t) @ turn.T + self.t
        self.var_rad2 = (1.0 - gain) ** 2 * self.var_rad2 + gain ** 2 * sigma_rad ** 2
        return angle

    def attitude(self) -> Attitude:
        pitch, roll = pitch_roll_deg(self.R)
        return Attitude(roll_deg=roll, pitch_deg=pitch, sigma_deg=math.degrees(math.sqrt(self.var_rad2)))


def uphill_offset_m(robot: Robot, p_body_feet: np.ndarray, support: np.ndarray, up_body: np.ndarray,
                    max_m: float) -> np.ndarray:
    """The body's shift (x, y in the body frame, metres) within the feet's plane that undoes
    what the tilt does to the robot's centre of gravity (robot.kinematics.cog_body, its legs
    reaching the shifted feet): with it, the centre of gravity's vertical `up_body` meets
    the feet's plane where, untilted, the body's own z axis through it would, relative to
    the centre of the `support` feet. Level ground: no shift. Clamped to max_m in length.
    p_body_feet (6, 3): the feet after the leveling, the body parallel to their plane
    (shifting the body by d moves them by -d).

    OpenSHC's form with an IMU's tilt is h * tan(tilt): right for a body that carries all
    the mass. The PhantomX's legs carry more than half of it (twelve of its eighteen
    servos and every bracket), and the parts near the feet stay with the feet when the
    body moves, so the centre of gravity moves less than the body (docs/tuning.md,
    "body_offset_mode"). What the feet's own asymmetry does to it is left to eq. 7, as on
    level ground: centring that as well moved the body to and fro on stairs. Solved by
    fixed-point iteration: each pass moves the body by the centre of gravity's miss, which
    shrinks by the fraction of the mass that stays with the feet."""
    u = np.asarray(up_body, dtype=float)
    if u[2] <= 0.1:  # tilted past 84 deg: no meaningful uphill shift
        return np.zeros(2)
    feet = np.asarray(p_body_feet, dtype=float)
    on = np.asarray(support, dtype=bool)
    level_miss = cog_miss_m(robot, feet, on, np.array([0.0, 0.0, 1.0]))
    d = np.zeros(2)
    for _ in range(COG_ITERATIONS):
        d = d - (cog_miss_m(robot, feet - np.array([d[0], d[1], 0.0]), on, u) - level_miss)
    n = float(np.hypot(*d))
    return d * (max_m / n) if n > max_m else d


def cog_miss_m(robot: Robot, p_body_feet: np.ndarray, support: np.ndarray, up_body: np.ndarray) -> np.ndarray:
    """(2,) body frame, m: where the vertical `up_body` through the robot's centre of
    gravity (robot.kinematics.cog_body, its legs reaching p_body_feet) meets the height of
    the `support` feet's centre, less that centre."""
    u = np.asarray(up_body, dtype=float)
    cog = cog_body(robot, ik_unchecked(robot, p_body_feet)[0])
    centre = p_body_feet[support].mean(axis=0)
    hit = cog - u * (cog[2] - centre[2]) / u[2]  # down the vertical to the feet's height
    return hit[:2] - centre[:2]


# Passes of uphill_offset_m: the miss shrinks by the fraction of the mass that moves with
# the feet each pass (under a half for the PhantomX); six leave under 1 % of the shift.
COG_ITERATIONS = 6
