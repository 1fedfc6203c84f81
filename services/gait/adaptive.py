"""The paper's adaptive gait: pentapod ripple, tactile touchdown, body leveling per step.

Per leg, in the order LF, RR, LM, RF, LR, RM: lift, swing forward, depress in 1 mm
increments until the touchdown detector fires (or the search depth is reached: no
ground), then level: fit the plane of the six measured feet, and move all six feet by
the inverse body motion (eq. 2), interpolated.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from robot import Robot
from robot.kinematics import reachability
from services.gait.config import GaitConfig, TouchdownConfig
from services.gait.planner import GaitBase
from services.gait.servo_io import Feedback
from services.gait.touchdown import TouchdownDetector, femur_signals
from services.gait.trajectory import ease, lerp
from services.leveling import Leveling

# feet (6, 3), height -> Leveling; raises ValueError or TimeoutError on failure.
Leveler = Callable[[np.ndarray, float], Leveling]

# Steady-state swing target, as a fraction of the step length ahead of the stance point:
# each leveling moves every foot back by about step/6, so a foot placed 7/12 of a step
# ahead spends its stance cycle centred on its stance point.
SWING_TARGET_FRACTION = 7.0 / 12.0


class AdaptiveGait(GaitBase):
    name = "adaptive"

    def __init__(self, robot: Robot, leveler: Leveler, cfg: GaitConfig = GaitConfig(),
                 touchdown: TouchdownConfig = TouchdownConfig()) -> None:
        super().__init__(robot, cfg)
        self.leveler = leveler
        self.detector = TouchdownDetector(touchdown)
        self._femur_read_ns = -1                # the read time of the last femur sample fed to it
        self.stale_samples = 0                   # femur readings skipped as not newer
        self.phase_t0 = 0.0
        self.p_from = self.goal.copy()
        self.p_to = self.goal.copy()
        self.feet_from = self.goal.copy()
        self.feet_to = self.goal.copy()
        self.level_time_s = cfg.level_min_time_s
        self.floor_z = -cfg.body_height_m - cfg.search_depth_m
        # Stand up into the ripple's steady state: leg k last swung 6 - k levelings ago,
        # so it starts (6 - k) * step/6 behind its swing target. Starting from the plain
        # stance instead leaves every later swing short: the stagger is a neutral mode.
        k = np.arange(6)[:, None]
        self.home_start = self.home + self.heading * cfg.step_length_m * (
            SWING_TARGET_FRACTION - (6 - k) / 6.0)

    def _begin(self, phase: str, t_s: float) -> None:
        self.phase = phase
        self.phase_t0 = t_s

    def _reachable(self, leg: int, p: np.ndarray) -> bool:
        test = self.goal.copy()
        test[leg] = p
        return reachability(self.robot, test)[leg] is None

    def _lift_target(self, leg: int, p: np.ndarray) -> np.ndarray:
        """step_height above the foothold, or as high as the leg reaches (>= 1 cm)."""
        for h in np.arange(self.cfg.step_height_m, 0.0099, -0.005):
            tgt = p + np.array([0.0, 0.0, h])
            if self._reachable(leg, tgt):
                return tgt
        return p + np.array([0.0, 0.0, 0.01])

    def _swing_target(self, leg: int, lifted: np.ndarray) -> np.ndarray:
        """Where the swing goes: 7/12 of a step ahead of the stance point at the lifted
        height; shortened, then lowered, if the leg cannot reach it."""
        for dz in (0.0, -0.01, -0.02):
            for frac in (1.0, 0.75, 0.5, 0.25, 0.0):
                tgt = self.home[leg] + self.heading * self.cfg.step_length_m * SWING_TARGET_FRACTION * frac
                tgt = np.array([tgt[0], tgt[1], lifted[2] + dz])
                if self._reachable(leg, tgt):
                    return tgt
        return lifted.copy()

    def plan(self, t_s: float, fb: Feedback) -> None:
        cfg = self.cfg
        i = self.leg
        u_t = t_s - self.phase_t0
        if self.phase == "stand":
            if self.stand(t_s):
                self._start_lift(t_s)
            return
        if self.phase == "lift":
            u = u_t / cfg.lift_time_s
            self.goal[i] = lerp(self.p_from, self.p_to, ease(u))
            if u >= 1.0:
                self.p_from = self.goal[i].copy()
                self.p_to = self._swing_target(i, self.p_from)
                self._begin("swing", t_s)
            return
        if self.phase == "swing":
            u = u_t / cfg.swing_time_s
            self.goal[i] = lerp(self.p_from, self.p_to, ease(u))
            if u >= 1.0:
                self.detector.reset()
                self._femur_read_ns = int(fb.read_ns[i, 1])  # the first sample must be newer too
                self._begin("depress", t_s)
            return
        if self.phase == "depress":
            assert self.goal_q is not None and self.prev_goal_q is not None
            # A femur reading no newer than the last one fed (its status packet lost on the
            # bus) is not a sample: against a goal that moved on it would look like a lag,
            # and two in a row like a touchdown. The foot goes on down; the next fresh
            # reading is checked.
            fresh = fb.read_ns[i, 1] > self._femur_read_ns
            if fresh:
                self._femur_read_ns = int(fb.read_ns[i, 1])
            else:
                self.stale_samples += 1
            if fresh and self.detector.update(*femur_signals(fb.q_rad, fb.speed_rad_s, i, self.goal_q,
                                                             self.prev_goal_q, self.dt_s)):
                self.touchdowns += 1
                self.contact[i] = True
                rise, ratio = self.detector.last
                self.event(fb.stamp_ns, "touchdown", i, self.detector.reason,
                           z_m=float(fb.p_body_foot_m[i, 2]), residual_rise_ticks=rise,
                           speed_ratio=ratio, femur_load=float(fb.load[i, 1]),
                           depth_m=float(self.p_from[2] - self.goal[i, 2]))
                self._start_level(t_s, fb)
                return
            nxt = self.goal[i].copy()
            nxt[2] -= cfg.descend_speed_m_s * self.dt_s
            test = self.goal.copy()
            test[i] = nxt
            why = reachability(self.robot, test)[i]
            if nxt[2] < self.floor_z or why is not None:
                self.event(fb.stamp_ns, "no_ground", i,
                           why or f"no touchdown down to the search depth z={self.floor_z:.3f} m",
                           z_m=float(self.goal[i, 2]))
                self._start_level(t_s, fb)
                return
            self.goal[i] = nxt
            return
        if self.phase == "level":
            u = u_t / self.level_time_s
            self.goal = lerp(self.feet_from, self.feet_to, ease(u))
            if u >= 1.0:
                self.goal = self.feet_to.copy()
                self.leg_steps += 1
                self.leg = (self.leg + 1) % 6
                self._start_lift(t_s)
            return
        raise RuntimeError(f"adaptive gait in unknown phase {self.phase!r}")

    def _start_lift(self, t_s: float) -> None:
        i = self.leg
        self.contact[i] = False
        self.p_from = self.goal[i].copy()
        self.p_to = self._lift_target(i, self.p_from)
        self._begin("lift", t_s)

    def _start_level(self, t_s: float, fb: Feedback) -> None:
        self.feet_from = self.goal.copy()
        try:
            lev = self.leveler(fb.p_body_foot_m, self.cfg.body_height_m)
        except (ValueError, TimeoutError) as e:
            # Safe fallback: keep every foot where it is; the next step tries again.
            self.event(fb.stamp_ns, "leveling_failed", self.leg, str(e))
            self.feet_to = self.goal.copy()
        else:
            # Apply the rigid body motion to the goals (eq. 2): goals keep each servo's
            # compliance offset, the measured feet defined the motion.
            self.feet_to = self.goal @ lev.rotation - lev.translation
            a, b, _ = lev.plane
            self.event(fb.stamp_ns, "leveled", self.leg, "",
                       pitch_deg=float(np.degrees(np.arctan(a))),
                       roll_deg=float(np.degrees(np.arctan(b))),
                       shift_x_m=float(lev.translation[0]), shift_z_m=float(lev.translation[2]))
        move = float(np.max(np.linalg.norm(self.feet_to - self.feet_from, axis=1)))
        self.level_time_s = max(self.cfg.level_min_time_s, move / self.cfg.level_speed_m_s)
        self._begin("level", t_s)
