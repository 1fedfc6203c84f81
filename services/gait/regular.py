"""The regular baseline: the same leg order with fixed foot trajectories for flat ground.

A classic ripple (wave) gait: each leg in turn lifts, swings from -step/2 to +step/2 and
lowers to the nominal stance height, while the five others slide back continuously, so
the body moves at step / (5 T) with T = lift + swing + lower. No touchdown detection, no
leveling: every foot goes where a flat floor would put it. Lift, swing and lower use the
same times and speeds as the adaptive gait.
"""

from __future__ import annotations

import numpy as np

from robot import Robot
from services.gait.config import GaitConfig
from services.gait.planner import GaitBase
from services.gait.servo_io import Feedback
from services.gait.trajectory import ease


class RegularGait(GaitBase):
    name = "regular"

    def __init__(self, robot: Robot, cfg: GaitConfig = GaitConfig()) -> None:
        super().__init__(robot, cfg)
        self.home_start = self.pattern(0.0)  # stand up into the pattern's first pose

    @property
    def lower_time_s(self) -> float:
        return self.cfg.step_height_m / self.cfg.descend_speed_m_s

    @property
    def leg_period_s(self) -> float:
        c = self.cfg
        return c.lift_time_s + c.swing_time_s + self.lower_time_s

    def pattern(self, tau_s: float) -> np.ndarray:
        """Feet (6, 3) at time tau_s into the walk (0 = first lift of LF)."""
        c = self.cfg
        T = self.leg_period_s
        s = c.step_length_m
        feet = self.home.copy()
        for k in range(6):
            local = (tau_s - k * T) % (6 * T)
            lift_z = 0.0
            if local < T:  # swing phase of leg k
                if local < c.lift_time_s:
                    off, lift_z = -0.5, ease(local / c.lift_time_s)
                elif local < c.lift_time_s + c.swing_time_s:
                    off = -0.5 + ease((local - c.lift_time_s) / c.swing_time_s)
                    lift_z = 1.0
                else:
                    off, lift_z = 0.5, 1.0 - ease((local - c.lift_time_s - c.swing_time_s) / self.lower_time_s)
            else:  # stance: slide back from +s/2 to -s/2 over 5 T
                off = 0.5 - (local - T) / (5 * T)
            feet[k] = self.home[k] + self.heading * s * off
            feet[k, 2] += c.step_height_m * lift_z
        return feet

    def plan(self, t_s: float, fb: Feedback) -> None:
        c = self.cfg
        if t_s < c.stand_time_s:
            self.stand(t_s)
            self.phase = "stand"
            return
        tau = t_s - c.stand_time_s
        T = self.leg_period_s
        self.goal = self.pattern(tau)
        leg = int(tau // T) % 6
        if leg != self.leg:
            self.leg_steps += 1
        self.leg = leg
        local = tau % T
        self.phase = ("lift" if local < c.lift_time_s else
                      "swing" if local < c.lift_time_s + c.swing_time_s else "depress")
        self.contact[:] = True
        self.contact[leg] = False
