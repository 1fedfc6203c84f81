"""The regular baseline: the same leg order with fixed foot trajectories for flat ground.

A classic ripple (wave) gait: each leg in turn lifts, swings to half a stride ahead of its
stance point and lowers to the nominal stance height, while the five others slide back
with the body's motion, so the body moves at stride / (5 T) with T = lift + swing +
lower (with n groups of legs swinging together, stride / ((n - 1) T): TripodGait's n is 2). No touchdown detection, no leveling: every foot goes where a flat floor would put
it. Lift, swing and lower use the same times and speeds as the adaptive gait.

The feet move with the asked motion each tick: the stance feet by the body's velocity and
turn (backwards, in the body frame), the swinging one from where it lifted to where the
stance ahead will carry it through its stance point. With no command that is the
configured step along the configured direction, as the fixed pattern it replaces.
"""

from __future__ import annotations

import numpy as np

from robot import Robot
from schemas.messages import GaitName
from services.gait.config import GaitConfig
from services.gait.motion import turned
from services.gait.planner import GaitBase
from services.gait.servo_io import Feedback
from services.gait.trajectory import ease


class RegularGait(GaitBase):
    name: GaitName = "regular"
    feels_touchdown = False  # open loop: every foot goes where a flat floor would put it
    # The legs that swing together, in turn: one at a time in the paper's order.
    groups: tuple[tuple[int, ...], ...] = tuple((i,) for i in range(6))

    def __init__(self, robot: Robot, cfg: GaitConfig = GaitConfig()) -> None:
        super().__init__(robot, cfg)
        self.tau_s = 0.0  # the ripple's clock: runs while stepping (0 = first lift of LF)
        self.home_start = self.initial_pose()  # stand up into the ripple's first pose
        self.lift_off = self.home_start.copy()  # where each leg's swing began
        self._swing_leg: int | None = None  # the group swinging (None: between steps)
        self._group = 0
        self.legs_per_step = len(self.groups[0])

    @property
    def lower_time_s(self) -> float:
        return self.cfg.step_height_m / self.cfg.descend_speed_m_s

    @property
    def leg_period_s(self) -> float:
        c = self.cfg
        return c.lift_time_s + c.swing_time_s + self.lower_time_s

    @property
    def stance_s(self) -> float:
        """How long each foot carries the body: while the other groups swing."""
        return (len(self.groups) - 1) * self.leg_period_s

    def stance_cycle_s(self) -> float:
        return self.stance_s

    def velocity(self) -> tuple[np.ndarray, float]:
        """The body's velocity (3,) in its frame and turn rate (rad/s) the motion asks,
        clamped together so that no foot's stride passes the configured step."""
        stance_s = self.stance_s
        step, psi = self.motion.stride(self.cfg, stance_s, self.stance_radius_m)
        return self.heading * step / stance_s, psi / stance_s

    def initial_pose(self) -> np.ndarray:
        """Feet at the start of the first step (tau = 0): group 0 about to lift at the end
        of its stance, group g (n - g) / (n - 1) of its stance on from where it landed."""
        T, n = self.leg_period_s, len(self.groups)
        v, w = self.velocity()
        feet = self.home.copy()
        for g, legs in enumerate(self.groups):
            local = (-g * T) % (n * T)
            in_stance = local - T if local >= T else self.stance_s  # group 0: its stance just ended
            for k in legs:
                feet[k] = turned(self.landing(k, v, w), -w * in_stance) - v * in_stance
        return feet

    def landing(self, k: int, v: np.ndarray, w: float) -> np.ndarray:
        """Where leg k's swing ends: half a stance ahead of its stance point, so that the
        stance carries it through the stance point to as far behind."""
        half = self.stance_s / 2
        return turned(self.home[k], w * half) + v * half

    def in_flight(self) -> list[int]:
        return list(self.groups[self._group]) if self.phase in ("lift", "swing", "depress") else []

    def plan(self, t_s: float, fb: Feedback) -> None:
        if self.phase == "stand":
            if self.stand(t_s):
                self.step_done(t_s, fb)
            return
        if self.phase == "hold":
            self.hold(t_s, fb)
            return
        if self.phase == "sit":
            self.sit(t_s, fb)
            return
        self._ripple(t_s, fb)

    def step_begins(self, t_s: float, fb: Feedback) -> None:
        self._ripple(t_s, fb, advance=False)

    def _ripple(self, t_s: float, fb: Feedback, advance: bool = True) -> None:
        c, T = self.cfg, self.leg_period_s
        if advance:
            self.tau_s += self.dt_s
        group = int(self.tau_s // T) % len(self.groups)
        legs = self.groups[group]
        if self._swing_leg is not None and group != self._swing_leg:
            # The step of the swinging legs is done: the next group's, or a stop here.
            self.leg_steps += len(self.groups[self._swing_leg])
            self._swing_leg = None
            if not self.motion.moving:
                self.tau_s = (self.tau_s // T) * T  # the next step starts from its beginning
                self.contact[:] = True
                self.step_done(t_s, fb)
                return
        v, w = self.velocity()
        dt = self.dt_s if advance else 0.0
        for k in range(6):  # the stance feet move with the body, the other way
            if k not in legs:
                self.goal[k] = turned(self.goal[k], -w * dt) - v * dt
                self.goal[k, 2] = self.home[k, 2]
        if self._swing_leg != group:
            self._swing_leg = group
            for leg in legs:
                self.lift_off[leg] = self.goal[leg].copy()
        local = self.tau_s % T
        for leg in legs:
            land = self.landing(leg, v, w)
            p0 = self.lift_off[leg]
            if local < c.lift_time_s:
                xy, z = p0, ease(local / c.lift_time_s)
                self.phase = "lift"
            elif local < c.lift_time_s + c.swing_time_s:
                xy, z = p0 + (land - p0) * ease((local - c.lift_time_s) / c.swing_time_s), 1.0
                self.phase = "swing"
            else:
                xy, z = land, 1.0 - ease((local - c.lift_time_s - c.swing_time_s) / self.lower_time_s)
                self.phase = "depress"
            self.goal[leg, :2] = xy[:2]
            self.goal[leg, 2] = self.home[leg, 2] + c.step_height_m * z
        self._group = group
        self.leg = legs[0]
        self.contact[:] = True
        self.contact[list(legs)] = False


class TripodGait(RegularGait):
    """The speed anchor: a fixed tripod, open loop, no touchdown sensing, no leveling (as
    the PhantomX firmwares' gaits users run today): LF, LR and RM swing together, then
    RF, RR and LM, each foot half a cycle in the air. Flat ground only."""

    name: GaitName = "tripod"
    groups = ((0, 4, 5), (3, 1, 2))
