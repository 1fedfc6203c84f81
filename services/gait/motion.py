"""What the gait is asked to do, in its own terms: a WalkCommand as a Motion. Pure.

Without any command the gait walks as configured (GaitConfig's direction and step
length, no turn): `configured()`. A command gives a speed and a turn rate instead; each gait
turns them into a step and a yaw per stance cycle from how long its own steps take,
clamped together so that no foot moves more than the configured step length (what the
legs reach with margin): Motion.stride().
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas import WalkCommand
from schemas.messages import WalkMode
from services.gait.config import GaitConfig

# Below these a walk command asks for nothing: the gait holds rather than step in place.
STILL_M_S = 1e-4
STILL_RAD_S = 1e-4


@dataclass(frozen=True)
class Motion:
    mode: WalkMode
    direction_rad: float          # of travel, body frame, 0 = forward, +pi/2 = left
    speed_m_s: float | None       # None: the configured step length (no command yet)
    turn_rad_s: float = 0.0       # + = left (counter-clockwise from above)

    @property
    def moving(self) -> bool:
        """A step to take: walking, at some speed or turn."""
        if self.mode != "walk":
            return False
        return self.speed_m_s is None or self.speed_m_s > STILL_M_S or abs(self.turn_rad_s) > STILL_RAD_S

    @property
    def heading(self) -> np.ndarray:
        """(3,) unit vector of travel in the body frame."""
        return np.array([math.cos(self.direction_rad), math.sin(self.direction_rad), 0.0])

    def stride(self, cfg: GaitConfig, cycle_s: float, radius_m: float) -> tuple[float, float]:
        """(step m, yaw rad) over one stance cycle of `cycle_s` (the time a foot spends
        carrying the body, in which the body travels one step and turns one yaw): the
        speed and turn asked, scaled down together, direction kept, until the foot that
        moves most (at `radius_m` from the body's centre) moves at most the configured
        step length, what the legs reach with margin. No command: the configured step."""
        if self.speed_m_s is None:
            return cfg.step_length_m, 0.0
        step, psi = self.speed_m_s * cycle_s, self.turn_rad_s * cycle_s
        worst = step + radius_m * abs(psi)
        k = min(1.0, cfg.step_length_m / worst) if worst > 0 else 1.0
        return step * k, psi * k

    def describe(self) -> str:
        if self.mode != "walk":
            return self.mode
        speed = "configured step" if self.speed_m_s is None else f"{self.speed_m_s * 100:.1f} cm/s"
        return (f"walk {speed} at {math.degrees(self.direction_rad):+.0f} deg, "
                f"turn {math.degrees(self.turn_rad_s):+.1f} deg/s")


def configured(cfg: GaitConfig) -> Motion:
    """The walk with no command ever received: as today, the configured step and direction."""
    return Motion("walk", cfg.direction_rad, None, 0.0)


STOP = Motion("stop", 0.0, 0.0, 0.0)


def from_command(cmd: WalkCommand) -> Motion:
    v = math.hypot(cmd.forward_m_s, cmd.sideways_m_s)
    direction = math.atan2(cmd.sideways_m_s, cmd.forward_m_s) if v > STILL_M_S else 0.0
    return Motion(cmd.mode, direction, v, math.radians(cmd.turn_deg_s))


def yaw(psi_rad: float) -> np.ndarray:
    """Rotation about the body's z axis by psi (3, 3)."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def turned(feet: np.ndarray, psi_rad: float) -> np.ndarray:
    """Points (n, 3) in the body frame rotated by psi about its z axis."""
    return np.asarray(feet) @ yaw(psi_rad).T
