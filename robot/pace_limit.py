"""The fastest statically stable walk on flat ground the legs and the servos allow: the
physical limit a gait's pace is measured against (docs/tuning.md, "The pace limit").

A wave gait with duty factor beta moves a group of legs at a time, the groups in turn; each
foot's stance stroke, `stride_m` long along x in the body frame, is centred on its
standing point. The body's speed is stride * (1 - beta) / (beta * swing time). The stride
is bounded by reach (every point of the stroke and the swing within the joint limits) and
by static stability (the centre of gravity inside the feet down at every instant of the
cycle); the swing time by the no-load speed of the swinging leg's servos (it carries only
the leg); the stance by the torque-speed line of the servos that carry the body's weight.
Not counted: the motor's acceleration (milliseconds against a swing's tenths of a second),
touchdown sensing, leveling, the servo's tracking lag (its compliance slope).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from robot import ax12a
from robot.description import Robot
from robot.kinematics import (GRAVITY_M_S2, Unreachable, cog_body, ik, jacobian, leg_gravity_torques, stance_torques_nm,
                              total_mass_kg)
from robot.support import stability_margin_m

SWING_CLEARANCE_M = 0.02   # the paper's baseline lift: the least a swing over flat ground needs
STRIDE_STEP_M = 0.005      # the strides searched
PATH_SAMPLES = 16          # points along each part of a foot's path
CYCLE_SAMPLES = 48         # instants of the cycle checked for static stability
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PaceLimit:
    legs_in_flight: int
    duty_factor: float
    speed_m_s: float
    stride_m: float
    swing_time_s: float
    bound: str  # what holds the speed at that stride: "swing" or "stance"
    max_stride_m: float  # the longest stride reach and static stability allow


def _path_joints(robot: Robot, feet: np.ndarray) -> np.ndarray | None:
    """(k, 6, 3) joint angles along (k, 6, 3) foot positions; None if any is out of reach."""
    try:
        return np.stack([ik(robot, p) for p in feet])
    except Unreachable:
        return None


def _stroke(robot: Robot, home: np.ndarray, stride_m: float) -> np.ndarray:
    """Foot positions along the stance stroke, front to back (k, 6, 3)."""
    s = np.linspace(0.5, -0.5, PATH_SAMPLES)[:, None, None]
    return home[None] + s * stride_m * np.array([1.0, 0.0, 0.0])


def _swing(robot: Robot, home: np.ndarray, stride_m: float, clearance_m: float) -> np.ndarray:
    """Up from the back of the stroke, forward, and down at its front (k, 6, 3)."""
    back, front = home.copy(), home.copy()
    back[:, 0] -= stride_m / 2
    front[:, 0] += stride_m / 2
    lift = np.array([0.0, 0.0, clearance_m])
    parts = [(back, back + lift), (back + lift, front + lift), (front + lift, front)]
    u = np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None, None]
    return np.concatenate([a[None] + u * (b - a)[None] for a, b in parts])


def _stable(robot: Robot, home: np.ndarray, stride_m: float, groups: tuple[tuple[int, ...], ...]) -> bool:
    """The centre of gravity inside the feet down at every instant of the cycle: group g
    swings in [g/n, (g+1)/n) of it; a foot down goes back from the stroke's front to its back
    over the rest, at the body's steady speed."""
    n = len(groups)
    lag = np.zeros(6)
    for g, legs in enumerate(groups):
        lag[list(legs)] = g / n
    cog = cog_body(robot, ik(robot, home))[:2]
    for t in np.arange(CYCLE_SAMPLES) / CYCLE_SAMPLES:
        phase = (t - lag) % 1.0           # 0..1/n in the air, then 1/n..1 on the ground
        down = phase >= 1.0 / n
        along = (phase[down] - 1.0 / n) / (1.0 - 1.0 / n)
        x = home[down, 0] + stride_m * (0.5 - along)
        feet = np.stack([x, home[down, 1]], axis=1)
        if len(feet) < 3 or stability_margin_m(cog, feet) <= 0.0:
            return False
    return True


def _swing_time_s(robot: Robot, joints: np.ndarray, voltage_v: float) -> float:
    """The leg's joints at their speed carrying the leg's own weight: the slowest joint's
    travel over its speed."""
    travel = np.abs(np.diff(joints, axis=0)).sum(axis=0)  # (6, 3)
    tau = np.abs(np.stack([leg_gravity_torques(robot, q, UP) for q in joints])).max(axis=0)
    return float((travel / ax12a.max_speed_rad_s(tau, voltage_v)).max())


def _stance_speed_m_s(robot: Robot, joints: np.ndarray, n_down: int, voltage_v: float) -> float:
    """The body speed at which the servos of the feet down, each foot carrying an equal
    share of the weight, turn as fast as the torque-speed line lets them."""
    weight = np.array([0.0, 0.0, total_mass_kg(robot) * GRAVITY_M_S2 / n_down])
    best = np.inf
    for q in joints:
        j = jacobian(robot, q)                                      # (6, 3, 3)
        tau = np.abs(stance_torques_nm(robot, q, weight, UP))
        rate = np.abs(np.linalg.solve(j, np.broadcast_to([1.0, 0.0, 0.0], (6, 3))[..., None])[..., 0])
        with np.errstate(divide="ignore"):
            best = min(best, float((ax12a.max_speed_rad_s(tau, voltage_v) / rate).min()))
    return best


def pace_limit(robot: Robot, groups: tuple[tuple[int, ...], ...], voltage_v: float,
               height_m: float | None = None, clearance_m: float = SWING_CLEARANCE_M) -> PaceLimit:
    """The fastest statically stable wave gait on flat ground with these groups of legs in
    flight in turn (a partition of the six legs), at the servos' supply voltage."""
    if sorted(i for g in groups for i in g) != list(range(len(robot.legs))):
        raise ValueError(f"groups must take every leg once, got {groups!r}")
    k = len(groups[0])
    if any(len(g) != k for g in groups):
        raise ValueError(f"every group must move as many legs, got {groups!r}")
    beta = 1.0 - 1.0 / len(groups)
    home = robot.stance_feet(height_m)
    best: PaceLimit | None = None
    longest = 0.0
    for n in range(1, 1000):
        stride = n * STRIDE_STEP_M
        stroke = _path_joints(robot, _stroke(robot, home, stride))
        swing = _path_joints(robot, _swing(robot, home, stride, clearance_m))
        if stroke is None or swing is None or not _stable(robot, home, stride, groups):
            break
        longest = stride
        t_sw = _swing_time_s(robot, swing, voltage_v)
        by_swing = stride * (1.0 - beta) / (beta * t_sw)
        by_stance = _stance_speed_m_s(robot, stroke, len(robot.legs) - k, voltage_v)
        v = min(by_swing, by_stance)
        if best is None or v > best.speed_m_s:
            best = PaceLimit(k, beta, v, stride, t_sw, "swing" if by_swing <= by_stance else "stance", 0.0)
    if best is None:
        raise ValueError("no stride is reachable and statically stable at this stance")
    return replace(best, max_stride_m=longest)
