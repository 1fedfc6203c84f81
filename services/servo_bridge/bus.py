"""The servo-bus seam: write goals, read state. The real AX-12A bus and MuJoCo backends
implement it; `checked_command` guards it, so no malformed command reaches a servo."""

from __future__ import annotations

from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

from robot import Robot, ax12a
from schemas import ServoCommand, ServoState, SimTruth


class ServoBus(Protocol):
    def write(self, cmd: ServoCommand) -> None:
        """Set Goal Position and Moving Speed of the servos named in cmd.ids."""

    def read(self) -> ServoState:
        """Registers 36..43 of every servo, with when each was read."""

    def close(self) -> None:
        """Release the bus (the real backend sits the robot down and turns torque off)."""


@runtime_checkable
class LimpBus(ServoBus, Protocol):
    """A bus that can start with every servo's torque off (the AX-12A backends)."""

    def torque_on(self) -> None:
        """Goal Position := Present Position, then torque on: the robot held where it lies."""


class World(Protocol):
    """The simulated world behind a bus, as the bridge sees it: its clock (lockstep and
    the paced sim advance it) and its ground truth (published for scoring and the
    dashboard, never read by the gait). A real robot has none."""

    def advance(self, dt_s: float) -> None:
        """Step the physics dt_s of simulated time."""

    def truth(self) -> SimTruth:
        """Ground truth now."""


@lru_cache(maxsize=8)
def tick_limits(robot: Robot) -> np.ndarray:
    """(18, 2) allowed Goal Position interval per servo, joint order, from the joint limits."""
    lim = robot.joint_limits_rad
    a = ax12a.angle_to_ticks(lim[:, 0], robot.directions, robot.zero_offsets_rad)
    b = ax12a.angle_to_ticks(lim[:, 1], robot.directions, robot.zero_offsets_rad)
    out = np.clip(np.stack([np.minimum(a, b), np.maximum(a, b)], 1), 0, 1023)
    out.setflags(write=False)  # cached: shared by every caller
    return out


def checked_command(robot: Robot, cmd: ServoCommand) -> tuple[np.ndarray, np.ndarray]:
    """Validate a command against the robot: right robot, every servo exactly once, goals
    within joint limits. Returns (goal_ticks, moving_speed) in joint order; ValueError
    names what is wrong."""
    if cmd.robot != robot.name:
        raise ValueError(f"command for robot {cmd.robot!r}, this bus drives {robot.name!r}")
    ids = robot.servo_ids
    idx = robot.joint_order(cmd.ids, "command")
    goal = np.asarray(cmd.goal_ticks)[idx]
    speed = np.asarray(cmd.moving_speed)[idx]
    lim = tick_limits(robot)
    bad = np.nonzero((goal < lim[:, 0]) | (goal > lim[:, 1]))[0]
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"goal {int(goal[j])} ticks for servo {int(ids[j])} ({robot.joint_names[j]}) "
                         f"is outside its joint limits [{int(lim[j, 0])}, {int(lim[j, 1])}]")
    return goal, speed
