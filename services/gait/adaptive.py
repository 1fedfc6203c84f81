"""The paper's adaptive gait: pentapod ripple, tactile touchdown, body leveling per step.

Per leg, in the order LF, RR, LM, RF, LR, RM: lift, swing forward, depress in 1 mm
increments until the touchdown detector fires, then level: ask for the plane of the feet
on the ground (a LevelingRequest in the tick's output; the feet hold until the answer is
handed back with leveled()), and move all six feet by the inverse body motion (eq. 2),
interpolated, with the body shifted by its offset (paper section 4; auto: uphill from the
legs' attitude estimate). The gait never calls the solver and never waits: the leveling
service answers over the bus, or tick_inline() solves it in this process. No touchdown down to the search depth (a hole, an edge): the foot searches
again nearer the foothold it left, which was ground; if that fails too it is left out of
the plane fit.

Beyond the paper, before each lift (phase press): a foot believed down that the ground
does not push up (Present Load through the leg's Jacobian, foot_load_n) is lowered in
small probes until it does, when the feet that carry weight would leave too little margin
without it (press_margin_m), so the next leg does not lift off a body that would tip. While
the leg lifts, the lift guard (_guard_lift) watches the same loads: a robot tipping off its
feet sends the leg back to its foothold (phase replant), and the feet that lost their load
are pressed before the lift is tried again (none lost it: the body moves onto them first,
margin_abort). A first touchdown far below the other feet
is not loaded but tried again half a step back (LOW_TOUCH_M), and a foot the press found
slid off an edge steps again before the next lift (_resettle_next). While a leg swings,
the stance legs' loads weigh the vertical (_weigh), and each touchdown leans the attitude
estimate toward it (_lean; attitude.py says why). With sway (GaitConfig.sway) the body moves
toward the feet that stay down before a lift, most of it within the leveling before
(sway_for, _before_lift; phase sway for the rest).
"""

from __future__ import annotations

import math

from collections import deque
from typing import Callable

import numpy as np

from robot import Robot, ax12a
from robot.kinematics import (GRAVITY_M_S2, extension, foot_forces, ik_unchecked, reachability, tilt_pitch_roll_deg,
                              total_mass_kg)
from robot.support import stability_margin_m
from schemas import AttitudeEstimate, LevelingRequest, TerrainMap, TouchdownSignals
from schemas.messages import Phase
from services.gait.attitude import LegOdometry, uphill_offset_m
from services.gait.config import GaitConfig, TouchdownConfig
from services.gait.motion import turned
from services.gait.planner import MOVING_PHASES, GaitBase
from services.gait.servo_io import Feedback
from services.gait.tactile_map import Expected, Plane, TactileMap
from services.gait.touchdown import TouchdownDetector, femur_signals
from services.gait.trajectory import ease, lerp
from services.leveling import Leveling
from services.leveling.plane import fit_plane

# The answer to a leveling request: the solver's, or why there is none (ValueError: no
# plane in those feet; TimeoutError: the leveling service did not answer in time).
LevelingReply = Leveling | ValueError | TimeoutError

# The legs each step moves, by how many are in flight at once: one at a time in the
# paper's order (LF, RR, LM, RF, LR, RM), two (consecutive in that order: diagonal and
# side pairs), or the two tripods. Robot file order is the gait order.
GROUPS: dict[int, tuple[tuple[int, ...], ...]] = {
    1: ((0,), (1,), (2,), (3,), (4,), (5,)),
    2: ((0, 1), (2, 3), (4, 5)),
    3: ((0, 4, 5), (3, 1, 2)),
}


def swing_target_fraction(steps_per_cycle: int) -> float:
    """Where a swing lands, as a fraction of the step length ahead of the stance point:
    each of a cycle's n levelings moves every foot back by step/n, so a foot placed
    (n + 1)/(2n) of a step ahead spends its stance cycle centred on its stance point
    (7/12 one leg at a time, 3/4 on tripods)."""
    return (steps_per_cycle + 1) / (2 * steps_per_cycle)

# No ground: search again at these fractions of the way from the foothold the foot left
# (ground a moment ago) to its first target: half a step, then the foothold itself
# (docs/tuning.md, "Searching again").
SEARCH_AGAIN_FRACTIONS = (0.5, 0.0)
# In a search again, a touchdown further than this below the foothold the foot left is the
# hole's edge or wall, not a foothold (a tibia caught on a trench's edge read as ground
# 4 cm down, and the robot pitched in): it counts as no ground too.
SEARCH_DROP_M = 0.02
# A first touchdown further than this below the plane of the stance feet (and more than
# SEARCH_DROP_M below the foothold it left) is not loaded: a tibia caught on an edge reads
# as ground 4-6 cm down. The foothold is chosen again half a
# step back; it is ground if it lands near the stance plane, or agrees with the first
# touch to LOW_AGREE_M (a real step down), else it is the edge (docs/tuning.md, "Low
# touchdowns").
LOW_TOUCH_M = 0.025
LOW_AGREE_M = 0.01
# A foot the press lowered further than LOW_TOUCH_M to load (or found nothing under) slid
# off an edge: before the next lift it steps again, this part of a step back toward the
# body, onto ground it walked over (docs/tuning.md, "Low touchdowns").
SLID_BACK_STEPS = 0.5
# An offset (or a turn) that leaves a foot unreachable is shrunk to the largest part of it
# that is not, found to this many halvings (1/64 of it): in quarters, up to a quarter of
# the offset was given away on 30 deg.
OFFSET_SHRINK_STEPS = 6
# The automatic offset is faded out while the feet are not on one plane: by the largest
# RMS distance of the stance feet from their fitted plane over the last cycle, full below
# PLANAR_RMS_M[0], none above PLANAR_RMS_M[1] (docs/tuning.md, "PLANAR_RMS_M").
PLANAR_RMS_M = (0.003, 0.008)
# Phase press: each turn lowers an unloaded stance foot this far, then holds this long
# before its loads are read as weight; a leg settles within a few control periods of its
# goal stopping (test_press fails with no settle).
PRESS_PROBE_M = 0.002
PRESS_SETTLE_S = 0.03
# Unloaded feet are pressed only while the loaded ones, without the leg about to lift,
# would leave the gait's own margin below this off a plane (0 on one, planar_weight
# between): the body would tip off them (docs/tuning.md, "PRESS_MARGIN_M").
PRESS_MARGIN_M = 0.03
# The lift guard (with the press): while a leg lifts, the stance feet carrying more than
# press_loaded_n must number three and leave the gait's own margin above this, else the
# leg goes back to its foothold (docs/tuning.md, "LIFT_GUARD_MARGIN_M").
LIFT_GUARD_MARGIN_M = -0.02
# The level guard (level_guard, with the press): while a leveling moves the body, the feet
# believed down that carry more than press_loaded_n must number three and leave the gait's
# own margin above this, else the motion holds while the others are pressed (phase press),
# once a leveling (docs/tuning.md, "The level guard").
LEVEL_GUARD_MARGIN_M = 0.0
# Sway (docs/tuning.md, "Sway"): the body moves SWAY_FRACTION of the way to the centroid of
# the feet that stay down before a lift (after the lift guard stopped one, the whole way),
# at most SWAY_MAX_M; less than SWAY_MIN_M is not worth a motion. With sway the guard may
# stop LIFT_GUARD_TRIES lifts of a leg step before one is tried unguarded.
SWAY_FRACTION = 0.5
SWAY_MAX_M = 0.04
SWAY_MIN_M = 0.003
LIFT_GUARD_TRIES = 2
# Rough's sway waits SWAY_EDGE_LEGS touchdowns after a search again or a foot that slid off
# an edge: near an edge the centroid it moves toward may be a foot on the edge.
SWAY_EDGE_LEGS = 6
# The vertical from the servos (_weigh, _lean): a sample counts when the stance feet's
# forces add up to the robot's weight within WEIGH_TOLERANCE; a swing's mean with at least
# WEIGH_MIN_SAMPLES, its uncertainty no less than WEIGH_BIAS_DEG (docs/tuning.md).
WEIGH_TOLERANCE = 0.3
WEIGH_MIN_SAMPLES = 10
WEIGH_BIAS_DEG = 1.5
# Several legs in flight (legs_per_step_now, benign; docs/tuning.md, "Legs in flight"):
# only while the feet left on the ground by every step of the cycle keep the gait's own
# margin above MARGIN_FLOOR_M; only on benign ground: the last BENIGN_CALM_LEGS touchdowns
# within SURPRISE_M of the map's plane about the body, and the map's fresh ground (sigma at
# most BENIGN_SIGMA_M) within BENIGN_RADIUS_M on a plane within BENIGN_RMS_M.
MARGIN_FLOOR_M = 0.04
# Tripods only below this tilt, two legs at a time above it (with three feet down, a slope
# left some on a tripod's feet unloaded: docs/tuning.md).
TRIPOD_TILT_DEG = 5.0
BENIGN_CALM_LEGS = 6
SURPRISE_M = 0.01
BENIGN_RADIUS_M = 0.35
BENIGN_SIGMA_M = 0.01
BENIGN_RMS_M = 0.003
# Pace from the map (docs/tuning.md, "Pace from the map"): a foot descends fast to
# EXPECT_SIGMAS sigmas and EXPECT_CLEARANCE_M above the ground the map expects, then feels
# for it; the map's plane on benign ground stands PLANE_SIGMA_M off (the spread of the
# touchdowns about it on flat ground).
# A swing's joints at most SWING_SPEED_FRACTION of the no-load speed at their peak (the
# torque-speed line leaves the rest of the stall torque to carry and speed up the leg),
# in at least MIN_SWING_TIME_S (docs/tuning.md, "Nothing the servos cannot do").
SWING_SPEED_FRACTION = 0.8
MIN_SWING_TIME_S = 0.1
# A foot descending fast, up to speed after FAST_SETTLE_SAMPLES readings: its femur's
# lag-compensated error (the touchdown detector's residual, flat in free air under either
# servo law, where the foot's lag in z is not) risen FAST_BLOCKED_TICKS over its value at
# the reading after, it has met ground higher than expected; or its femur turning at
# under FAST_HELD_RATIO of its goal's speed for FAST_HELD_SAMPLES readings.
FAST_SETTLE_SAMPLES = 4
FAST_BLOCKED_TICKS = 8.0
FAST_HELD_RATIO = 0.5
FAST_HELD_SAMPLES = 2
EXPECT_SIGMAS = 3.0
EXPECT_CLEARANCE_M = 0.005
PLANE_SIGMA_M = 0.003
# Touchdown by load (touchdown_load): the foot load is passed to the detector only while the
# leg is short of LOAD_TOUCH_MAX_EXTENSION of its full extension; nearer straight its
# Jacobian is nearly singular and a foot in free air read up to 25 N (docs/tuning.md).
LOAD_TOUCH_MAX_EXTENSION = 0.93
# The leg step's duration is averaged with this weight for the newest (about the last
# cycle of six steps).
LEG_STEP_SMOOTHING = 0.2


class AdaptiveGait(GaitBase):
    name = "adaptive"

    def __init__(self, robot: Robot, cfg: GaitConfig = GaitConfig(),
                 touchdown: TouchdownConfig = TouchdownConfig()) -> None:
        super().__init__(robot, cfg)
        self.request_id = 0
        self._awaiting: LevelingRequest | None = None  # asked, not yet answered
        self._reply: LevelingReply | None = None        # answered, not yet taken
        # The phase machine: phase -> handler(t_s, time in phase, feedback).
        self._phases: dict[Phase, Callable[[float, float, Feedback], None]] = {
            "stand": self._stand, "lift": self._lift, "swing": self._swing, "depress": self._depress,
            "level": self._level, "press": self._press, "replant": self._replant, "sway": self._sway, "hold": lambda t, u, fb: self.hold(t, fb), "sit": lambda t, u, fb: self.sit(t, fb)}
        n = len(robot.legs)
        # The step: the legs it moves (group), the cycle's groups (legs_per_step at a time),
        # and those of them still in the air (flying: lifting, swinging, searching); legs
        # that found no ground and search again wait for the others (again). legs_per_step
        # starts at GaitBase's 1.
        self.group_index = 0
        self.group: tuple[int, ...] = GROUPS[1][0]
        self.flying: list[int] = []
        self.again: list[int] = []
        self.calm_legs = 0          # touchdowns in a row with no surprise, search or press (benign)
        self.edge_legs = SWAY_EDGE_LEGS  # touchdowns since a search again or a foot slid off an edge
        self.step_plane: Plane | None = None  # the map's plane of benign ground, for this step
        self.swing_time_s = cfg.swing_time_s
        self.slow_from_z = np.full(n, math.inf)  # each descending leg's fast descent ends here
        self._fast_read_ns = np.zeros(n, dtype=np.int64)  # _held_up's: the femur's last fresh reading
        self._fast_samples = np.zeros(n, dtype=int)       # fresh readings into the fast descent
        self._fast_held = np.zeros(n, dtype=int)          # of them in a row under FAST_HELD_RATIO
        self._fast_base = np.zeros(n)                     # the femur's residual, up to speed (ticks)
        self._after_fast = np.zeros(n, dtype=bool)        # the search begun, the femur's goal catching up
        self._motion_done_ns: int | None = None           # a leveling's body motion at its goal, since
        self.mode_reason = "the paper's ripple"
        self.detectors = [TouchdownDetector(touchdown) for _ in range(n)]
        self._femur_read_ns = np.full(n, -1, dtype=np.int64)  # each leg's last femur sample fed to its detector
        self._load_read_ns = np.full(n, -1, dtype=np.int64)  # and its last whole leg's, for its foot load
        self._stance_read_ns = np.full(n, -1, dtype=np.int64)  # and the stance legs' oldest, for their weight
        self.stale_samples = 0                   # femur readings skipped as not newer
        self.p_from = self.goal.copy()           # each flying leg's move, from and to
        self.p_to = self.goal.copy()
        self.feet_from = self.goal.copy()
        self.feet_to = self.goal.copy()
        self.level_time_s = cfg.level_min_time_s
        self.floor_z = -cfg.body_height_m - cfg.search_depth_m
        self.odometry = LegOdometry()
        self.tactile = TactileMap()  # what the feet felt, in the odometry's frame
        self.offset_xy = np.zeros(2)   # the body's offset from the feet's centre, body frame
        self.plane_rms_m: deque[float] = deque(maxlen=len(robot.legs))  # feet off their plane, last cycle
        self.searches = np.zeros(n, dtype=int)  # searches again of each flying leg (no ground, or low)
        self.resettling: list[int] = []  # legs stepping again after they slid off an edge (not the group's step)
        # The feet this press lowered past LOW_TOUCH_M to load, or found nothing under
        # (slid off an edge), and how far it lowered them; those that stepped again since
        # the ripple's last step (one step again each), those still to, and when it began.
        self.slid = np.zeros(n, dtype=bool)
        self.slid_m = np.zeros(n)
        self.slid_unloaded = np.zeros(n, dtype=bool)  # of them, those it found nothing under
        self._resettled: set[int] = set()
        self._to_resettle: list[int] = []
        self._resettle_t_s = 0.0
        self.low_m = np.full(n, math.nan)  # a flying leg's first touch below its stance plane, if low
        self.void_m = np.zeros(n)  # how far below its foothold a flying leg's searches found no ground
        # A leg that found no ground ahead (every search but the one at its own foothold):
        # the step ends back on proven ground and the gait refuses to go on (refuse()).
        self._no_way: tuple[int, str] | None = None
        self.foothold = self.goal.copy()         # where each flying leg lifted from
        self.first_target = self.goal.copy()     # and its first swing target
        # How long a leg's step takes (lift to lift), averaged: turns a commanded speed into
        # a step length and a turn rate into a yaw per step. Before the first: lift, swing,
        # a descent of the lift height and the shortest leveling.
        self.leg_step_s = cfg.lift_time_s + cfg.swing_time_s + cfg.step_height_m / cfg.descend_speed_m_s \
            + cfg.level_min_time_s
        self._lift_t_s: float | None = None
        self._lift_read_ns = np.zeros((len(robot.legs), 3), dtype=np.int64)  # per joint, at the lift's start
        self._lift_grounded = np.zeros(n, dtype=bool)  # each lifting leg was believed down when it lifted
        self._guard_aborts = 0  # lifts the lift guard stopped this leg step
        self.margin_abort = False  # the last it stopped, with every foot down loaded (nothing to press)
        self.sway_xyz = np.zeros(3)  # the body's sway since the last leveling (body frame)
        self.sway_legs: list[int] | None = None  # the lift a sway is for (None: the group's)
        self.tipped = np.zeros(len(robot.legs), dtype=bool)  # the feet it saw lose their load
        self.pressing = np.zeros(len(robot.legs), dtype=bool)  # feet lowered in phase press
        self.press_blocked = np.zeros(len(robot.legs), dtype=bool)  # those a probe could not lower
        self.press_from_z = np.zeros(len(robot.legs))
        self._level_held = False     # the press under way is the level guard's
        self._level_guarded = True   # the leveling under way was held once (none yet: nothing to hold)
        self._level_read_ns = np.zeros((len(robot.legs), 3), dtype=np.int64)  # readings when its motion began
        # Each joint's acceleration from its last two fresh Present Speed readings (_track_accel).
        self.accel_rad_s2 = np.zeros((len(robot.legs), 3))
        self._speed_read = np.zeros((len(robot.legs), 3))
        self._speed_read_ns = np.full((len(robot.legs), 3), -1, dtype=np.int64)
        self._press_read_ns = np.zeros(len(robot.legs), dtype=np.int64)  # per leg, its oldest joint's
        self.press_lowered = 0.0  # how far this turn's probe has lowered the feet
        self.press_t0 = 0.0  # the time in phase press at which it stopped (the settle began)
        self._odometry_started = False
        self._weighed: list[np.ndarray] = []   # verticals weighed in this swing (_weigh)
        self._weigh_read_ns = -1
        self.weight_n = total_mass_kg(robot) * GRAVITY_M_S2
        # Each leg's stance direction in the body's plane, outward: the squeeze's (commanded_feet).
        self._outward = self.home[:, :2] / np.linalg.norm(self.home[:, :2], axis=1, keepdims=True)
        # Stand up into the first cycle's steady state (one leg at a time, or tripods when
        # the gait may choose them): a leg of the cycle's group g last swung n - g levelings
        # ago, so it starts (n - g) * step/n behind its swing target. Starting from the
        # plain stance instead leaves every later swing short.
        self.legs_per_step = 3 if cfg.legs_in_flight == "auto" else int(cfg.legs_in_flight)
        self.group = GROUPS[self.legs_per_step][0]
        self.leg = self.group[0]
        groups = GROUPS[self.legs_per_step]
        n_steps = len(groups)
        since = np.zeros((6, 1))
        for g, legs in enumerate(groups):
            since[list(legs)] = n_steps - g
        self.home_start = self.home + self.heading * cfg.step_length_m * (
            swing_target_fraction(n_steps) - since / n_steps)

    def start_over(self) -> None:
        super().start_over()
        self._no_way = None
        self.resettling, self._to_resettle = [], []
        self.sway_xyz = np.zeros(3)
        self._resettled.clear()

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
        """Where the swing goes: swing_target_fraction of a step ahead of the stance point
        (7/12 one leg at a time; shifted with the body's offset) at the lifted height; shortened, then lowered, if the leg cannot
        reach it. A search again goes part of the way from the foothold instead."""
        if leg in self.resettling and not self.searches[leg]:
            back = self.heading * self.cfg.step_length_m * SLID_BACK_STEPS
            for frac in (1.0, 0.5, 0.0):
                tgt = self.foothold[leg] - back * frac
                tgt = np.array([tgt[0], tgt[1], lifted[2]])
                if self._reachable(leg, tgt):
                    return tgt
            return lifted.copy()
        if self.searches[leg]:
            frac = SEARCH_AGAIN_FRACTIONS[self.searches[leg] - 1]
            tgt = self.foothold[leg] + (self.first_target[leg] - self.foothold[leg]) * frac
            tgt = np.array([tgt[0], tgt[1], lifted[2]])
            return tgt if self._reachable(leg, tgt) else lifted.copy()
        # A leg's stance cycle is a cycle's steps: the body travels a step and turns a yaw
        # over it, and the foot lands swing_target_fraction of that ahead of its stance point.
        step, psi = self.stride()
        ahead = swing_target_fraction(self.steps_per_cycle)
        shift = self.offset_xy + self.sway_xyz[:2]  # the body's, off its feet's centre
        stance = turned(self.home[leg], psi * ahead) - np.array([shift[0], shift[1], 0.0])
        for dz in (0.0, -0.01, -0.02):
            for frac in (1.0, 0.75, 0.5, 0.25, 0.0):
                tgt = stance + self.heading * step * ahead * frac
                tgt = np.array([tgt[0], tgt[1], lifted[2] + dz])
                if self._reachable(leg, tgt):
                    return tgt
        return lifted.copy()

    def plan(self, t_s: float, fb: Feedback) -> None:
        """One tick of the phase machine: each phase's handler sets the goals and, when
        its phase is done, begins the next (stand -> lift -> swing -> depress -> level ->
        press, when the stance asks for it, -> sway, when the body is not yet where the lift
        wants it, -> lift of the next leg; depress may go back to lift to search again, and
        the lift guard sends a lift to replant -> press -> sway -> lift)."""
        handler = self._phases.get(self.phase)
        if handler is None:
            raise RuntimeError(f"adaptive gait in unknown phase {self.phase!r}")
        self._track_accel(fb)
        handler(t_s, t_s - self.phase_t0, fb)

    def _track_accel(self, fb: Feedback) -> None:
        """accel_rad_s2: each joint's change of Present Speed between its last two fresh
        readings over the time between them (a reading no newer keeps the last)."""
        ns = np.asarray(fb.read_ns, dtype=np.int64)
        fresh = ns > self._speed_read_ns
        seen = fresh & (self._speed_read_ns >= 0)
        dt = (ns - self._speed_read_ns)[seen] * 1e-9
        self.accel_rad_s2[seen] = (fb.speed_rad_s[seen] - self._speed_read[seen]) / dt
        self._speed_read[fresh] = fb.speed_rad_s[fresh]
        self._speed_read_ns[fresh] = ns[fresh]

    def _stand(self, t_s: float, u_t: float, fb: Feedback) -> None:
        if self.stand(t_s):
            if not self._odometry_started:
                # Standing on the level start: the world frame of the attitude estimate.
                self._odometry_started = True
                self.odometry.start(fb.p_body_foot_m)
                for p in self.odometry.world_feet:  # six feet on the ground it stands on
                    self.tactile.touched(p)
                self._say_attitude(fb.stamp_ns)
                # Six feet down on a plane count as a calm cycle: the first steps may be
                # several legs at once (legs_per_step_now), and the first surprise ends it.
                start = self.tactile.plane_near(self.odometry.t[:2], BENIGN_RADIUS_M)
                self.calm_legs = BENIGN_CALM_LEGS if start is not None and start.rms_m <= BENIGN_RMS_M else 0
                n = self.legs_per_step_now(fb)
                if n != self.legs_per_step or n > 1:  # said when not the paper's one at a time
                    self.event(fb.stamp_ns, "mode", None, f"{n} leg{'s' if n > 1 else ''} in flight at once "
                               f"({self.mode_reason})", legs_in_flight=n)
                    self.legs_per_step = n
                    self.group = GROUPS[n][0]
                    self.leg = self.group[0]
            self.step_done(t_s, fb)

    def step_begins(self, t_s: float, fb: Feedback) -> None:
        """Before the next step's legs lift: if the other feet believed down that carry
        weight would leave the gait's own margin below press_margin_m, those that carry none
        are pressed until they do (phase press); then the lift."""
        c = self.cfg
        self._guard_aborts, self.margin_abort = 0, False
        if c.press_depth_m > 0:
            others = self.contact.copy()
            others[list(self.group)] = False
            unloaded = others & (foot_load_n(self.robot, fb) < c.press_unloaded_n)
            if unloaded.any() and self.own_margin_m(fb.p_body_foot_m, others & ~unloaded) < self.press_margin_m():
                self._start_press(t_s, fb, unloaded)
                return
        self._before_lift(t_s, fb)

    def _start_press(self, t_s: float, fb: Feedback, feet: np.ndarray, level_held: bool = False) -> None:
        """Phase press for `feet` (6,) bool: out of the support and the fit while lowered.
        level_held: the level guard's, within a leveling, which goes on after it; the feet
        marked as slid off an edge stay marked (the steps again still to come need them)."""
        self.calm_legs = 0
        self.pressing = feet.copy()
        self.press_blocked = np.zeros(len(self.robot.legs), dtype=bool)
        self.press_from_z = self.goal[:, 2].copy()
        self._press_read_ns = fb.read_ns.min(axis=1).astype(np.int64)
        self.press_lowered = 0.0
        self._level_held = level_held
        if not level_held:
            self.slid[:] = False
            self.slid_m[:] = 0.0
            self.slid_unloaded[:] = False
        for j in np.flatnonzero(feet):
            self.contact[j] = False
            self.odometry.release(int(j))
        self._begin("press", t_s)

    def press_margin_m(self) -> float:
        """PRESS_MARGIN_M off a plane, 0 on one (planar_weight between)."""
        return PRESS_MARGIN_M * (1.0 - self.planar_weight())

    def own_margin_m(self, p_body_feet: np.ndarray, feet: np.ndarray) -> float:
        """The static stability margin the gait can see: the body's origin (about its centre
        of gravity) and `feet` (6,) bool of p_body_feet (6, 3), projected along the vertical
        of the attitude estimate (robot.support; below 3 feet, negative)."""
        up = self.odometry.R[2]
        e1 = np.cross(up, [0.0, 1.0, 0.0])
        if np.linalg.norm(e1) < 1e-6:  # on its side: any axis across the vertical will do
            e1 = np.cross(up, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(up, e1)
        p = np.asarray(p_body_feet, dtype=float)[np.asarray(feet, dtype=bool)]
        return stability_margin_m(np.zeros(2), np.column_stack([p @ e1, p @ e2])) if len(p) else -math.inf

    def _press(self, t_s: float, u_t: float, fb: Feedback) -> None:
        """Probe, then settle, in turns: each foot in `pressing` goes PRESS_PROBE_M down at
        descend_speed, then every foot holds PRESS_SETTLE_S (a leg moving, or just stopped,
        reads the drive that moves it, not weight); a fresh reading of more than
        press_loaded_n then ends that foot's press. One that reaches press_depth, or the end
        of its leg's reach, without goes back to where it was, believed down as before. Then
        the lift."""
        c = self.cfg
        if self.press_lowered < PRESS_PROBE_M - 1e-12:
            dz = min(c.descend_speed_m_s * self.dt_s, PRESS_PROBE_M - self.press_lowered)
            self.press_lowered += dz
            for j in np.flatnonzero(self.pressing):
                lower = self.goal[j] - np.array([0.0, 0.0, dz])
                if self._reachable(int(j), lower):
                    self.goal[j] = lower
                else:
                    self.press_blocked[j] = True
            self.press_t0 = u_t
            return
        if u_t - self.press_t0 < PRESS_SETTLE_S - 1e-9:
            return
        self.press_lowered = 0.0  # the turn is over: judge each foot, then the next probe
        force = foot_load_n(self.robot, fb)
        for j in np.flatnonzero(self.pressing):
            depth = float(self.press_from_z[j] - self.goal[j, 2])
            if fb.read_ns[j].min() > self._press_read_ns[j] and force[j] > c.press_loaded_n:
                self.pressing[j] = False
                self.contact[j] = True
                self.slid[j], self.slid_m[j] = depth > LOW_TOUCH_M, depth
                self.event(fb.stamp_ns, "pressed", int(j),
                           f"carried no weight; lowered {depth * 1000:.0f} mm until it did",
                           depth_m=depth, force_n=float(force[j]))
            elif self.press_blocked[j] or depth + PRESS_PROBE_M > c.press_depth_m + 1e-9:
                # Nothing within reach of a press: the foot goes back where it was and is
                # believed down as before. Leaving it out of the support instead centres the
                # next leveling on the others: on stairs:-3 a body shifted 15 cm that way
                # left three legs out of reach and the robot tumbled.
                self.pressing[j] = False
                self.contact[j] = True
                self.slid[j], self.slid_m[j], self.slid_unloaded[j] = True, depth, True
                self.goal[j, 2] = self.press_from_z[j]
                reach = " (as far as the leg reaches)" if self.press_blocked[j] else ""
                self.event(fb.stamp_ns, "pressed", int(j),
                           f"carried no weight down to {depth * 1000:.0f} mm{reach}; put back where it was",
                           depth_m=depth, force_n=float(force[j]))
        self._press_read_ns = np.maximum(self._press_read_ns, fb.read_ns.min(axis=1).astype(np.int64))
        if not self.pressing.any():
            self._odometry_update(fb)  # anchors the pressed feet
            self._say_attitude(fb.stamp_ns)
            if self._level_held:  # the leveling goes on from here, the pressed feet kept as low
                self._level_held = False
                self.feet_to[:, 2] += self.goal[:, 2] - self.press_from_z
                self.feet_from = self.goal.copy()
                self.level_time_s = self._level_motion_time()
                self._begin("level", t_s)
                return
            if self.resettling:  # a step again the lift guard sent back down: again
                self._before_lift(t_s, fb, self.resettling)
                return
            self._to_resettle = [int(j) for j in np.flatnonzero(self.slid)
                                 if int(j) not in self.group and int(j) not in self._resettled]
            self._resettle_t_s = t_s
            if not self._resettle_next(t_s, fb):
                self._before_lift(t_s, fb)

    def _resettle_next(self, t_s: float, fb: Feedback) -> bool:
        """The next foot that slid off an edge (slid) steps again, before the group's
        lift, back toward the body by SLID_BACK_STEPS of a step: a step of its own,
        searched for and levelled as any. One at a time, once each between two of the
        ripple's steps, and only while the feet that held keep the margin the gait sees
        above 0. False when none does."""
        held = self.contact & ~self.slid
        if not self._to_resettle or self.own_margin_m(fb.p_body_foot_m, held) <= 0:
            self._to_resettle = []
            return False
        j = self._to_resettle.pop(0)
        depth = float(self.slid_m[j])
        found = f"carried no weight down to {depth * 1000:.0f} mm" if self.slid_unloaded[j] else \
            f"carried weight only {depth * 1000:.0f} mm below where it stood"
        self.edge_legs = 0
        self.event(fb.stamp_ns, "slid_off", j,
                   f"{found}: off an edge; stepping it again {SLID_BACK_STEPS:.0%} of a step back before the "
                   "next lift", depth_m=depth)
        self.resettling = [j]
        self._resettled.add(j)
        self.leg = j
        self._guard_aborts, self.margin_abort = 0, False  # the guard watches this lift too
        self._before_lift(t_s, fb, [j])
        return True

    @property
    def steps_per_cycle(self) -> int:
        """The steps of a cycle, in which every leg steps once: 6 one leg at a time."""
        return len(GROUPS[self.legs_per_step])

    def stance_cycle_s(self) -> float:
        return self.steps_per_cycle * self.leg_step_s

    def stride(self) -> tuple[float, float]:
        """(step, yaw) per stance cycle: steps_per_cycle steps, each one leveling that
        carries the body that part of the step and turns it that part of the yaw."""
        return self.motion.stride(self.cfg, self.stance_cycle_s(), self.stance_radius_m)

    def _swing_time(self, fb: Feedback) -> float:
        """The swing's duration: swing_time_s; on benign ground (step_plane) shorter, as far
        as the servos' speed allows: the largest joint travel of the flying legs, at the
        smoothstep's peak of 1.5 times the mean rate, at SWING_SPEED_FRACTION of the no-load
        speed at the lowest Present Voltage of those legs; at least MIN_SWING_TIME_S. (On
        rough ground a quick swing rocked feet off edges: docs/tuning.md.)"""
        c = self.cfg
        legs = self.flying
        if self.step_plane is None or not c.fast_swing:
            return c.swing_time_s
        q0, _ = ik_unchecked(self.robot, self.p_from)
        q1, _ = ik_unchecked(self.robot, self.p_to)
        travel = float(np.max(np.abs(q1[legs] - q0[legs])))
        rate = SWING_SPEED_FRACTION * float(ax12a.no_load_speed_rad_s(float(fb.voltage_v[legs].min())))
        return float(np.clip(1.5 * travel / rate, MIN_SWING_TIME_S, c.swing_time_s))

    def in_flight(self) -> list[int]:
        """The legs in the air: those of the step not yet down (lift, swing, depress), or
        going back to their footholds (replant)."""
        return list(self.flying) if self.phase in MOVING_PHASES or self.phase == "replant" else []

    def _move_flying(self, u: float) -> None:
        """Each flying leg a part u (0..1, eased) of the way from p_from to p_to."""
        for i in self.flying:
            self.goal[i] = lerp(self.p_from[i], self.p_to[i], ease(u))

    def _lift(self, t_s: float, u_t: float, fb: Feedback) -> None:
        if self._guard_lift(t_s, fb):
            return
        u = u_t / self.cfg.lift_time_s
        self._move_flying(u)
        if u >= 1.0:
            for i in self.flying:
                self.p_from[i] = self.goal[i].copy()
                self.p_to[i] = self._swing_target(i, self.p_from[i])
                if not self.searches[i]:
                    self.first_target[i] = self.p_to[i].copy()
            self.swing_time_s = self._swing_time(fb)
            self._begin("swing", t_s)

    def _guard_lift(self, t_s: float, fb: Feedback) -> bool:
        """The lift guard (LIFT_GUARD_MARGIN_M): True when it stopped this lift, once a leg
        step, and sent the leg back down (phase replant)."""
        c = self.cfg
        # Off with the press; not for a search again, a retried lift, or legs that stood on
        # nothing (they hand no load on).
        flying = self.flying
        if c.press_depth_m <= 0 or self.searches[flying].any() or self._guard_aborts >= self.guard_tries() \
                or not self._lift_grounded[flying].any():
            return False
        stance = self.contact.copy()
        if not (fb.read_ns[stance] > self._lift_read_ns[stance]).all():
            return False  # not every stance joint read since the lift began
        loaded = stance & (foot_load_n(self.robot, fb) > c.press_loaded_n)
        margin = self.own_margin_m(fb.p_body_foot_m, loaded)
        if loaded.sum() >= 3 and margin >= LIFT_GUARD_MARGIN_M:
            return False
        self._guard_aborts += 1
        self.calm_legs = 0
        self.tipped = stance & ~loaded
        self.margin_abort = not self.tipped.any() and loaded.sum() >= 3
        names = ", ".join(self.robot.legs[j].name for j in np.flatnonzero(self.tipped))
        detail = (f"the robot tipped off {names or 'its feet'} as the leg lifted; back to its foothold"
                  if not self.margin_abort else
                  f"the body's centre was {-margin * 100:.1f} cm outside the feet that stay down as the leg "
                  "lifted; back to its foothold, and the body moves onto them")
        for i in flying:
            self.event(fb.stamp_ns, "lift_aborted", i, detail,
                       margin_m=max(margin, -1.0), loaded_feet=int(loaded.sum()),
                       height_m=float(self.goal[i, 2] - self.foothold[i, 2]))
            self.p_from[i] = self.goal[i].copy()
            self.p_to[i] = self.foothold[i].copy()
        self._begin("replant", t_s)
        return True

    def _guard_level(self, t_s: float, fb: Feedback) -> bool:
        """The level guard (level_guard, LEVEL_GUARD_MARGIN_M): True when it held this
        leveling's motion where it is, once a leveling, and began pressing the feet believed
        down that carry no weight (_press goes on with the leveling after them)."""
        c = self.cfg
        if not c.level_guard or c.press_depth_m <= 0 or self._level_guarded or not self._one_at_a_time():
            return False
        on = self.contact
        if not (fb.read_ns[on] > self._level_read_ns[on]).all():
            return False  # not every stance joint read since the motion began
        loaded = on & (foot_load_n(self.robot, fb, self.accel_rad_s2) > c.press_loaded_n)
        margin = self.own_margin_m(fb.p_body_foot_m, loaded)
        light = on & ~loaded
        if (loaded.sum() >= 3 and margin >= LEVEL_GUARD_MARGIN_M) or not light.any():
            return False
        self._level_guarded = True
        names = ", ".join(self.robot.legs[j].name for j in np.flatnonzero(light))
        self.event(fb.stamp_ns, "level_held", self.leg,
                   f"{int(loaded.sum())} feet carry the robot; the leveling holds while {names} are pressed",
                   margin_m=max(margin, -1.0), loaded_feet=int(loaded.sum()))
        self._start_press(t_s, fb, light, level_held=True)
        return True

    def _replant(self, t_s: float, u_t: float, fb: Feedback) -> None:
        """The guarded legs back to their footholds in a lift's time, believed down again;
        then the feet that lost their load are pressed (phase press), and the lift again.
        The feet that tipped are out of the odometry's fit from here until they are felt
        again (pressed): where they are now is not where they stood."""
        u = u_t / self.cfg.lift_time_s
        self._move_flying(u)
        if u >= 1.0:
            self.contact[[i for i in self.flying if self._lift_grounded[i]]] = True
            self.flying = []
            self.contact[self.tipped] = False
            self._odometry_update(fb)  # anchors it again, on the feet that kept their load
            if self.tipped.any():
                self._start_press(t_s, fb, self.tipped)
            else:
                self._before_lift(t_s, fb, self.resettling or None)

    def _swing(self, t_s: float, u_t: float, fb: Feedback) -> None:
        u = u_t / self.swing_time_s
        self._move_flying(u)
        self._weigh(fb)
        if u >= 1.0:
            for i in self.flying:
                self.detectors[i].reset()
                self._femur_read_ns[i] = int(fb.read_ns[i, 1])  # the first sample must be newer too
                self._load_read_ns[i] = int(fb.read_ns[i].min())
                self._stance_read_ns[i] = int(fb.read_ns[self.contact].min()) if self.contact.any() else -1
                e = self.expected_ground(self.goal[i]) if self.cfg.map_descent else None
                self._fast_read_ns[i], self._fast_samples[i], self._fast_held[i] = int(fb.read_ns[i, 1]), 0, 0
                self._after_fast[i] = False
                self.slow_from_z[i] = math.inf if e is None else \
                    e.z_m + EXPECT_SIGMAS * e.sigma_m + EXPECT_CLEARANCE_M
            self._begin("depress", t_s)

    def _depress(self, t_s: float, u_t: float, fb: Feedback) -> None:
        """Each flying leg down at descend_speed until its detector says touchdown, or no
        ground within reach (_no_ground); the step levels once none is left in the air."""
        for i in list(self.flying):
            self._descend(t_s, fb, i)
        if not self.flying:
            self._flight_done(t_s, fb)

    def _descend(self, t_s: float, fb: Feedback, i: int) -> None:
        """Leg i's descent, one tick: fast to just above the ground the map expects (not
        felt for: a servo getting up to that speed reads as a foot held back), then at
        touchdown speed, felt for by its detector from a fresh free-air baseline."""
        fast = self.goal[i, 2] > self.slow_from_z[i]
        if not fast and self._joint_goal_catching_up(i):
            self.detectors[i].reset()  # not a search yet: the femur's goal still at the fast pace
            self._femur_read_ns[i] = int(fb.read_ns[i, 1])
        elif not fast and self._felt_ground(fb, i):
            drop = float(self.foothold[i, 2] - fb.p_body_foot_m[i, 2])
            # Below the other feet's plane and the foothold it left both: the plane alone
            # puts the foot of a slope below it.
            low = self.below_stance_m(fb.p_body_foot_m, i)
            if not self.searches[i] and low > LOW_TOUCH_M and drop > SEARCH_DROP_M:
                self.flying.remove(i)
                self.low_m[i] = low
                self._search_again(fb, i, f"touched {low * 100:.1f} cm below its stance feet's plane: "
                                          "not loaded, perhaps an edge")
                return
            # After a low touch, ground near the stance plane (a corner of the upper side)
            # or where the low touch was; after no ground, nothing far below the foothold.
            after_low = not math.isnan(self.low_m[i])
            trusted = after_low and (low <= LOW_TOUCH_M or abs(low - self.low_m[i]) <= LOW_AGREE_M)
            # After no ground, only where a search went clearly deeper and found none: one
            # cut short by the leg's reach proves no hole below where it stopped.
            deeper = self.void_m[i] > drop + LOW_AGREE_M
            if self.searches[i] and drop > SEARCH_DROP_M and not trusted and (after_low or deeper):
                # Searching again, and far below the foothold it left: the edge of the hole
                # or its wall, not a foothold to trust.
                self.flying.remove(i)
                self._no_ground(fb, i, f"touched {drop * 100:.1f} cm below the foothold it left, next to "
                                       "no ground or a low touch: an edge, not a foothold")
                return
            self.touchdowns += 1
            self._lean()
            self.contact[i] = True
            od = self.odometry
            at = od.R @ fb.p_body_foot_m[i] + od.t
            expected = self.tactile.expected(at)  # before this touch
            plane = self.tactile.plane_near(od.t[:2], BENIGN_RADIUS_M, BENIGN_SIGMA_M)
            off_plane = None if plane is None else float(at[2] - plane.z_at(at))
            self.calm_legs = self.calm_legs + 1 if off_plane is not None and abs(off_plane) <= SURPRISE_M else 0
            self.edge_legs += 1
            surprise = self._odometry_update(fb, touched=i)  # anchors the new foothold
            self._say_attitude(fb.stamp_ns)
            rise, ratio = self.detectors[i].last
            mapped = {} if expected is None or surprise is None else {
                "expected_z_m": expected.z_m, "expected_sigma_m": expected.sigma_m, "surprise": surprise,
                "map_z_m": float(self.odometry.world_feet[i, 2])}
            if off_plane is not None:
                mapped["off_plane_m"] = off_plane
            self.event(fb.stamp_ns, "touchdown", i, self.detectors[i].reason,
                       z_m=float(fb.p_body_foot_m[i, 2]), residual_rise_ticks=rise,
                       speed_ratio=ratio, femur_load=float(fb.load[i, 1]),
                       depth_m=float(self.p_from[i, 2] - self.goal[i, 2]), **mapped)
            self.flying.remove(i)
            return
        nxt = self.goal[i].copy()
        c = self.cfg
        if nxt[2] > self.slow_from_z[i]:  # fast, to just above the ground expected
            nxt[2] = max(nxt[2] - c.fast_descend_speed_m_s * self.dt_s, self.slow_from_z[i])
            if self._held_up(fb, i):
                # Held up above the goal: ground higher than expected. No further push: on
                # from where the foot is, at touchdown speed.
                nxt[2] = self.slow_from_z[i] = float(fb.p_body_foot_m[i, 2])
                self.calm_legs = 0
            if nxt[2] <= self.slow_from_z[i]:  # from here at touchdown speed, felt for afresh
                self.detectors[i].reset()
                self._femur_read_ns[i] = int(fb.read_ns[i, 1])
                self._after_fast[i] = True
        else:
            nxt[2] -= c.descend_speed_m_s * self.dt_s
        test = self.goal.copy()
        test[i] = nxt
        why = reachability(self.robot, test)[i]
        if nxt[2] < self.floor_z or why is not None:
            self.flying.remove(i)
            self._no_ground(fb, i, why or f"no touchdown down to the search depth z={self.floor_z:.3f} m")
            return
        self.goal[i] = nxt

    def _joint_goal_catching_up(self, i: int) -> bool:
        """Just after leg i's fast descent: its femur's joint goal, held to what the servo
        can follow, still behind the plan, closing at the fast pace. Fed to the detector,
        its slowing down would read as a foot held back (a touchdown 1.4 cm in the air
        under the firmware's servo law). Once caught up, the search is felt for."""
        if not self._after_fast[i]:
            return False
        assert self.goal_q is not None and self.target_q is not None
        if abs(self.target_q[i, 1] - self.goal_q[i, 1]) > ax12a.RAD_PER_TICK:
            return True
        self._after_fast[i] = False
        return False

    def _held_up(self, fb: Feedback, i: int) -> bool:
        """In the fast descent: leg i, up to speed (FAST_SETTLE_SAMPLES fresh readings
        into it), its femur's residual risen by FAST_BLOCKED_TICKS, or its femur turning at under FAST_HELD_RATIO of its goal's speed for FAST_HELD_SAMPLES fresh
        readings in a row: the foot is held up by ground."""
        assert self.goal_q is not None and self.prev_goal_q is not None
        if fb.read_ns[i, 1] <= self._fast_read_ns[i]:
            return False
        self._fast_read_ns[i] = int(fb.read_ns[i, 1])
        self._fast_samples[i] += 1
        err, goal_speed, speed = femur_signals(fb.q_rad, fb.speed_rad_s, i, self.goal_q, self.prev_goal_q, self.dt_s)
        residual = self.detectors[i].residual(err, goal_speed)
        if self._fast_samples[i] == FAST_SETTLE_SAMPLES + 1:
            self._fast_base[i] = residual
        elif self._fast_samples[i] > FAST_SETTLE_SAMPLES + 1 and residual - self._fast_base[i] > FAST_BLOCKED_TICKS:
            return True
        slow = self._fast_samples[i] > FAST_SETTLE_SAMPLES and abs(goal_speed) > 1e-6 and speed / goal_speed < FAST_HELD_RATIO
        self._fast_held[i] = self._fast_held[i] + 1 if slow else 0
        return bool(self._fast_held[i] >= FAST_HELD_SAMPLES)

    def _flight_done(self, t_s: float, fb: Feedback) -> None:
        """Every leg of the step down, or searching again: those go back up together
        (phase lift, to above the foothold they left), else the leveling."""
        if self.again:
            self.flying, self.again = self.again, []
            self._begin("lift", t_s)
            return
        self._start_level(t_s, fb)

    def _weigh(self, fb: Feedback) -> None:
        """One sample of the vertical from the servos (phase swing, the stance legs still):
        the sum of the stance feet's forces (foot_forces_n, the legs' own weight taken out
        about the estimate's vertical) is the robot's weight pushed back up. A sum far from
        that weight (a leg moving, a foot slipping) is no sample. Fresh readings only."""
        if self.cfg.gravity_lean <= 0.0:
            return
        stance = self.contact.copy()
        stance[self.flying] = False
        if stance.sum() < 3 or fb.read_ns[stance].min() <= self._weigh_read_ns:
            return
        self._weigh_read_ns = int(fb.read_ns.max())
        total = foot_forces_n(self.robot, fb, self.odometry.R[2])[stance].sum(axis=0)
        n = float(np.linalg.norm(total))
        if abs(n / self.weight_n - 1.0) <= WEIGH_TOLERANCE:
            self._weighed.append(total / n)

    def _lean(self) -> None:
        """At a touchdown: the mean vertical the last swing weighed turns the attitude
        estimate a gravity_lean part of the way to it (LegOdometry.lean)."""
        got, self._weighed = self._weighed, []
        if self.cfg.gravity_lean <= 0.0 or len(got) < WEIGH_MIN_SAMPLES:
            return
        ups = np.array(got)
        mean = ups.mean(axis=0)
        spread = float(np.sqrt(np.mean(np.sum((ups - mean) ** 2, axis=1)) / len(ups)))
        before = self.odometry.R
        self.odometry.lean(mean, self.cfg.gravity_lean, math.hypot(spread, math.radians(WEIGH_BIAS_DEG)))
        self.tactile.turn(self.odometry.R @ before.T, self.odometry.t)  # the map turns with its frame

    def _felt_ground(self, fb: Feedback, i: int) -> bool:
        """Feed leg i's femur reading to its detector; True on a touchdown. A reading no
        newer than the last one fed (its status packet lost on the bus) is not a sample:
        against a goal that moved on it would look like a lag, and two in a row like a
        touchdown. The foot goes on down; the next fresh reading is checked."""
        assert self.goal_q is not None and self.prev_goal_q is not None
        if fb.read_ns[i, 1] <= self._femur_read_ns[i]:
            self.stale_samples += 1
            return False
        self._femur_read_ns[i] = int(fb.read_ns[i, 1])
        d = self.detectors[i]
        load = stance = None
        if self.cfg.touchdown_load:
            loads = foot_load_n(self.robot, fb)
            if fb.read_ns[i].min() > self._load_read_ns[i] and extension(self.robot, fb.q_rad)[i] < LOAD_TOUCH_MAX_EXTENSION:
                self._load_read_ns[i] = int(fb.read_ns[i].min())
                load = float(loads[i])
            # The weight on the feet that stand: only with this leg alone in the air (another's
            # touchdown would move weight too), each of their joints read since the last sample.
            on = self.contact.copy()
            on[i] = False
            if self.flying == [i] and on.sum() >= 3 and fb.read_ns[on].min() > self._stance_read_ns[i]:
                self._stance_read_ns[i] = int(fb.read_ns[on].min())
                stance = float(loads[on].sum())
        landed = d.update(*femur_signals(fb.q_rad, fb.speed_rad_s, i, self.goal_q, self.prev_goal_q, self.dt_s),
                          load_n=load, stance_n=stance)
        self._touchdown = TouchdownSignals(
            robot=self.robot.name, stamp_ns=fb.stamp_ns, leg=self.robot.legs[i].name,
            residual_rise_ticks=d.last[0], speed_ratio=d.last[1],
            rise_threshold_ticks=d.cfg.error_rise_ticks, speed_ratio_threshold=d.cfg.speed_ratio,
            baseline=d.base is None, load_rise_n=d.last_load,
            load_threshold_n=None if d.last_load is None else d.cfg.load_rise_n, weight_drop_n=d.last_drop,
            weight_threshold_n=None if d.last_drop is None else d.cfg.stance_drop_n)
        return landed

    def _odometry_update(self, fb: Feedback, touched: int | None = None) -> float | None:
        """The pose from the stance feet (LegOdometry.update), and what they tell the map:
        the foot that just `touched` down found ground, every other foot down is where the
        odometry now puts it. Returns that touch's surprise (TactileMap.touched)."""
        od = self.odometry
        od.update(fb.p_body_foot_m, self.contact)
        self.tactile.moved(od.R, od.t)
        surprise = self.tactile.touched(od.world_feet[touched]) if touched is not None else None
        for j in np.flatnonzero(od.anchored):
            if j != touched:
                self.tactile.tracked(od.R @ fb.p_body_foot_m[j] + od.t)
        return surprise

    def terrain_map(self, stamp_ns: int) -> TerrainMap | None:
        """The tactile map, when it changed since it was last said."""
        return self.tactile.message(self.robot.name, stamp_ns) if self.tactile.changed else None

    def _no_ground(self, fb: Feedback, i: int, found: str) -> None:
        """No touchdown within reach for leg i: search again nearer the foothold (once the
        step's other legs are down), or leave it out. The map marks the cell the foot came
        down in as no ground down to where it reached."""
        od = self.odometry
        self.tactile.probed(od.R @ fb.p_body_foot_m[i] + od.t)
        self.void_m[i] = max(self.void_m[i], float(self.foothold[i, 2] - fb.p_body_foot_m[i, 2]))
        if self._search_again(fb, i, found):
            return
        self.calm_legs = 0
        self.event(fb.stamp_ns, "no_ground", i, f"{found}; left out of the plane fit", z_m=float(self.goal[i, 2]))
        self._no_way = (i, f"{self.robot.legs[i].name} found no ground ahead, nor under the foothold it left")

    def _search_again(self, fb: Feedback, i: int, found: str) -> bool:
        """Leg i up again, to search nearer the foothold it left (SEARCH_AGAIN_FRACTIONS)
        once the step's other legs are down; False when every search is spent. Back at its
        own foothold, the gait will refuse to go on (_no_way)."""
        self.step_plane = None  # not benign after all: no fast swing or descent this step
        if self.searches[i] >= len(SEARCH_AGAIN_FRACTIONS):
            return False
        self.searches[i] += 1
        frac = SEARCH_AGAIN_FRACTIONS[self.searches[i] - 1]
        self.calm_legs = self.edge_legs = 0
        if frac == 0.0 and self._no_way is None:  # back to its own foothold: nothing ahead
            tried = (1.0, *SEARCH_AGAIN_FRACTIONS[:-1])
            where = "after it slid off an edge, behind it" if i in self.resettling else "ahead within its step"
            self._no_way = (i, f"{self.robot.legs[i].name} found no ground {where} "
                               f"(searched {', '.join(f'{f:.0%}' for f in tried)} of the way); "
                               f"back on the foothold it left")
        self.event(fb.stamp_ns, "search_again", i,
                   f"{found}; searching again {frac:.0%} of the way from the foothold it left",
                   z_m=float(self.goal[i, 2]), fraction=frac)
        # Straight up out of the hole to the lift height, then the swing back.
        self.p_from[i] = self.goal[i].copy()
        self.p_to[i] = np.array([*self.goal[i, :2], self._lift_target(i, self.foothold[i])[2]])
        self.again.append(i)
        return True

    def below_stance_m(self, p_body_feet: np.ndarray, i: int) -> float:
        """How far foot i is below the plane of the other feet down (body frame, their
        least-squares plane; below their mean height where they make none)."""
        down = self.contact.copy()
        down[i] = False
        feet = p_body_feet[down]
        if not len(feet):
            return 0.0
        try:
            a, b, c = fit_plane(feet)
        except ValueError:  # fewer than three, or in a line
            return float(feet[:, 2].mean() - p_body_feet[i, 2])
        return float(a * p_body_feet[i, 0] + b * p_body_feet[i, 1] + c - p_body_feet[i, 2])

    def _level(self, t_s: float, u_t: float, fb: Feedback) -> None:
        if self._awaiting is not None:
            if self._reply is None:
                return  # every foot holds until the answer is in
            self._take_leveling(t_s, fb.stamp_ns)
            u_t = 0.0
            self._level_read_ns = np.asarray(fb.read_ns, dtype=np.int64).copy()
            self._level_guarded = False
        if self._guard_level(t_s, fb):
            return
        if self._body_moved(u_t, fb):
            self._say_attitude(fb.stamp_ns)
            if self.resettling:  # its own step: the group's is still to come
                self.slid[self.resettling] = False
                self.resettling = []
                self.leg = self.group[0]
                if self._no_way is None and self._resettle_next(t_s, fb):
                    return
                if self._lift_t_s is not None:  # the group's step time leaves the steps again out
                    self._lift_t_s += t_s - self._resettle_t_s
            else:
                self.leg_steps += len(self.group)
                self._next_group(fb)
            if self._no_way is not None:
                (leg, why), self._no_way = self._no_way, None
                self.refuse(t_s, fb.stamp_ns, leg, why, support_legs=float(self.contact.sum()),
                            margin_m=max(self.own_margin_m(fb.p_body_foot_m, self.contact), -1.0))
                return
            self.step_done(t_s, fb)

    def _next_group(self, fb: Feedback) -> None:
        """The next step's legs: the next group of the cycle; at a cycle's end, the next
        cycle's legs in flight (legs_per_step_now)."""
        groups = GROUPS[self.legs_per_step]
        self.group_index += 1
        self._resettled.clear()
        # A surprise (auto): one at a time from the next step, not the cycle's end, on in
        # the paper's order from the first leg of the group that would have stepped next
        # (those down longest), so that no leg waits a cycle more.
        rough = self.cfg.legs_in_flight == "auto" and self.legs_per_step > 1 and self.calm_legs == 0
        if rough or self.group_index >= len(groups):
            upcoming = groups[self.group_index % len(groups)]
            n = self.legs_per_step_now(fb)
            self.group_index = min(upcoming) if rough and n == 1 else 0
            if n != self.legs_per_step:
                self.event(fb.stamp_ns, "mode", None, f"{n} leg{'s' if n > 1 else ''} in flight at once "
                           f"({self.mode_reason})", legs_in_flight=n)
                self.legs_per_step = n
            if self.group_index >= len(GROUPS[n]):
                self.group_index = 0
        self.group = GROUPS[self.legs_per_step][self.group_index]
        self.leg = self.group[0]

    def legs_per_step_now(self, fb: Feedback) -> int:
        """How many legs the next cycle moves at once: legs_in_flight's, or (auto) three
        where the ground is benign (benign()), else one; fewer while the feet left on the
        ground by any of the cycle's steps would leave the gait's own margin under
        MARGIN_FLOOR_M. Sets mode_reason."""
        want = self.cfg.legs_in_flight
        if want == "auto":
            calm = self.benign()
            if calm is not None:
                n, self.mode_reason = 1, calm
            elif self.tilt_deg() >= TRIPOD_TILT_DEG:
                n, self.mode_reason = 2, f"benign ground, tilted {self.tilt_deg():.0f} deg"
            else:
                n, self.mode_reason = 3, "benign ground"
        else:
            n, self.mode_reason = int(want), f"--legs-in-flight {want}"
        while n > 1:
            low = min(self.own_margin_m(fb.p_body_foot_m, self.contact & ~np.isin(np.arange(6), g))
                      for g in GROUPS[n])
            if low >= MARGIN_FLOOR_M:
                break
            n -= 1
            self.mode_reason = f"a stance margin of {low * 100:.1f} cm with more in the air"
        return n

    def benign(self) -> str | None:
        """None where the ground is benign for several legs in flight, else why not: the
        last BENIGN_CALM_LEGS touchdowns none a surprise (SURPRISE_M off the plane the map
        has of the ground about the body), no search for ground nor press since, the map's
        ground within BENIGN_RADIUS_M planar within BENIGN_RMS_M with no cell of no
        ground, and the body's tilt below the steep band."""
        return self._ground_plane()[1]

    def _ground_plane(self) -> tuple[Plane | None, str | None]:
        """(the map's plane about the body, None) where the ground is benign (benign()),
        else (None, why not)."""
        if self.calm_legs < BENIGN_CALM_LEGS:
            return None, "rough ground: a surprise, a search or a press in the last cycle"
        if self.tilt_deg() >= self.cfg.steep_from_deg:
            return None, f"the steep band: tilted {self.tilt_deg():.0f} deg"
        od = self.odometry
        plane = self.tactile.plane_near(od.t[:2], BENIGN_RADIUS_M, BENIGN_SIGMA_M)
        if plane is None:
            return None, "too little ground felt"
        if plane.no_ground:
            return None, "no ground near"
        if plane.rms_m > BENIGN_RMS_M:
            return None, f"the ground off a plane by {plane.rms_m * 1000:.0f} mm"
        return plane, None

    def _read_since_motion(self, fb: Feedback) -> bool:
        """Every joint of the feet down read since the body's motion reached its goal: the
        odometry, the map and the press judge the step from them. Behind a plain adapter a
        state holds some readings a few cycles old, taken while the body still moved (a
        foot read then as carrying no weight was pressed). Where every servo is read every
        cycle, at once."""
        if self._motion_done_ns is None:
            self._motion_done_ns = fb.stamp_ns
        if not (fb.read_ns[self.contact] >= self._motion_done_ns).all():
            return False
        self._motion_done_ns = None
        return True

    def _caught_up(self) -> bool:
        """The goals sent have reached the joint targets the plan asked, to a tick
        (GaitBase.tick holds each goal to what its servo can follow: a body motion is done
        when the servos were sent it)."""
        if self.goal_q is None or self.target_q is None:
            return True
        return bool(np.max(np.abs(self.target_q - self.goal_q)) <= ax12a.RAD_PER_TICK)

    def guard_tries(self) -> int:
        """How many lifts of a leg step the lift guard may stop: one, then the lift is tried
        unguarded; with sway, one leg at a time, LIFT_GUARD_TRIES (each retry swayed further
        onto the others)."""
        return LIFT_GUARD_TRIES if self.cfg.sway != "off" and self._one_at_a_time() else 1

    def _one_at_a_time(self) -> bool:
        """The sway and the level guard are the one-leg-at-a-time gait's: with several legs
        in flight (benign ground) the feet that stay down are a tripod or two pairs around the
        body already, and a guard's press there would end the benign cycle it walks on."""
        return self.legs_per_step == 1

    def _wants_sway(self, tipped: bool) -> bool:
        """Off; after a tip; on; rough: off benign ground, but not for the steep band alone,
        where the body offset already moves the centre of gravity uphill (a sway there cost
        9 % on slope:20 and changed no walk: docs/tuning.md, "Sway"), nor within
        SWAY_EDGE_LEGS touchdowns of an edge. Whatever the mode, after a lift the guard
        stopped with every foot down loaded (margin_abort): a press has nothing to lower
        there. None with several legs in flight."""
        mode = self.cfg.sway
        if not self._one_at_a_time():
            return False
        if tipped and self.margin_abort:  # nothing to press: only moving the body changes the retry
            return True
        if mode == "off":
            return False
        if mode == "on" or tipped:
            return True
        return mode == "rough" and self.tilt_deg() < self.cfg.steep_from_deg and self._ground_plane()[0] is None \
            and self.edge_legs >= SWAY_EDGE_LEGS

    def sway_for(self, feet: np.ndarray, lifting: list[int] | tuple[int, ...], up: np.ndarray,
                 tipped: bool = False) -> np.ndarray:
        """Where a lift of `lifting` wants the body (x, y, z, body frame, from where the
        `feet` (6, 3) put it): toward the centroid of the other feet believed down, across
        the vertical `up` (the body keeps its height), SWAY_FRACTION of the way (the whole
        way when the lift guard has `tipped` a lift of this step), at most SWAY_MAX_M; none
        where the gait does not sway or fewer than three feet stay down."""
        stay = self.contact.copy()
        stay[list(lifting)] = False
        if not self._wants_sway(tipped) or stay.sum() < 3:
            return np.zeros(3)
        centre = feet[stay].mean(axis=0)
        want = (centre - float(centre @ up) * up) * (1.0 if tipped else SWAY_FRACTION)
        norm = float(np.linalg.norm(want))
        return want * (SWAY_MAX_M / norm) if norm > SWAY_MAX_M else want

    def _before_lift(self, t_s: float, fb: Feedback, legs: list[int] | None = None) -> None:
        """The lift, after a sway where the body is not yet where the lift wants it
        (sway_for: the leveling before it moved it most of the way): every foot moves by
        the same amount, as far as every leg reaches; the next leveling centres the body
        again, and the swing's target follows it (_swing_target)."""
        self.sway_legs = legs
        want = self.sway_for(self.goal + self.sway_xyz, self.group if legs is None else legs, self.odometry.R[2],
                             tipped=self._guard_aborts > 0)
        d = want - self.sway_xyz  # what is still to go
        k = self._largest_reachable(lambda k: self.goal - d * k)
        if float(np.linalg.norm(d * k)) < SWAY_MIN_M:
            self._start_lift(t_s, fb, legs)
            return
        self.sway_xyz = self.sway_xyz + d * k
        self.feet_from = self.goal.copy()
        self.feet_to = self.goal - d * k
        self.level_time_s = self.level_time(float(np.linalg.norm(d * k)))
        self._begin("sway", t_s)

    def _sway(self, t_s: float, u_t: float, fb: Feedback) -> None:
        """The sway's motion (as a leveling's, no plane asked), then the lift."""
        if self._body_moved(u_t, fb):
            self._start_lift(t_s, fb, self.sway_legs)

    def _body_moved(self, u_t: float, fb: Feedback) -> bool:
        """One tick of a body motion (level, sway): every foot u_t into level_time_s of the
        way from feet_from to feet_to, eased; True once it is done, sent and read back, the
        odometry updated with the motion as carried out."""
        u = u_t / self.level_time_s
        self.goal = lerp(self.feet_from, self.feet_to, ease(u))
        if not (u >= 1.0 and self._caught_up() and self._read_since_motion(fb)):
            return False
        self.goal = self.feet_to.copy()
        self._odometry_update(fb)
        return True

    def _start_lift(self, t_s: float, fb: Feedback, legs: list[int] | None = None) -> None:
        """The step's legs lift: the group's, or `legs` stepping again (_resettle_next)."""
        if not self._guard_aborts and legs is None:  # one step, lift to lift; a lift tried again after the guard is none
            if self._lift_t_s is not None and self.phase in ("level", "press"):
                self.leg_step_s += LEG_STEP_SMOOTHING * (t_s - self._lift_t_s - self.leg_step_s)
            self._lift_t_s = t_s
        self._lift_read_ns = np.asarray(fb.read_ns, dtype=np.int64).copy()
        self.flying, self.again = list(self.group if legs is None else legs), []
        self.step_plane = self._ground_plane()[0]
        for i in self.flying:
            self._lift_grounded[i] = bool(self.contact[i])
            self.contact[i] = False
            self.odometry.release(i)
            self.searches[i] = 0
            self.low_m[i] = math.nan
            self.void_m[i] = 0.0
            self.foothold[i] = self.goal[i].copy()
            self.p_from[i] = self.goal[i].copy()
            self.p_to[i] = self._lift_target(i, self.p_from[i])
        self._begin("lift", t_s)

    def _body_z(self, p_body: np.ndarray, z_map_m: float) -> float:
        """The body-frame height of the point above p_body's place whose map-frame height
        is z_map_m (down the body's z axis: the tilt moves it across by well under a cell)."""
        r, t = self.odometry.R, self.odometry.t
        return float((z_map_m - t[2] - r[2, 0] * p_body[0] - r[2, 1] * p_body[1]) / r[2, 2])

    def expected_ground(self, p_body: np.ndarray) -> Expected | None:
        """The ground the map expects under p_body (body frame), as a body-frame height and
        its sigma: the cells a foot there may land on, all known ground (TactileMap.expected),
        else the map's plane where the ground is benign; None where it knows nothing."""
        od = self.odometry
        w = od.R @ p_body + od.t
        e = self.tactile.expected(w)
        if e is None and self.step_plane is not None and not self.tactile.no_ground_near(w):
            e = Expected(self.step_plane.z_at(w), PLANE_SIGMA_M)
        if e is None:
            return None
        return Expected(self._body_z(p_body, e.z_m), e.sigma_m)

    def body_offset(self, rotation: np.ndarray, moved: np.ndarray, support: np.ndarray) -> np.ndarray:
        """The body's offset (x, y, body frame, metres) after a leveling that rotates the
        body by `rotation` and leaves the feet at `moved` (6, 3): off 0, manual along the
        walking direction, auto uphill from the attitude estimate composed with that
        rotation, far enough to put the centre of gravity over the `support` feet."""
        c = self.cfg
        if c.body_offset_mode == "off":
            return np.zeros(2)
        if c.body_offset_mode == "manual":
            return self.heading[:2] * c.body_offset_m
        weight = self.planar_weight()
        if weight == 0.0:
            return np.zeros(2)
        up_after = self.odometry.R[2] @ rotation  # the vertical in the body frame after the move
        return uphill_offset_m(self.robot, moved, support, up_after, c.body_offset_max_m) * weight

    def planar_weight(self) -> float:
        """1 while the feet of the last cycle were on one plane, fading to 0 off it (PLANAR_RMS_M)."""
        worst = max(self.plane_rms_m, default=0.0)
        lo, hi = PLANAR_RMS_M
        return float(np.clip((hi - worst) / (hi - lo), 0.0, 1.0))

    def _say_attitude(self, stamp_ns: int) -> None:
        att = self.odometry.attitude()
        self._attitude = AttitudeEstimate(robot=self.robot.name, stamp_ns=stamp_ns,
                                          roll_deg=att.roll_deg, pitch_deg=att.pitch_deg,
                                          sigma_deg=min(att.sigma_deg, 1e3), feet_used=self.odometry.feet_used,
                                          offset_body_m=self.offset_xy.tolist())

    @property
    def awaiting(self) -> LevelingRequest | None:
        return self._awaiting

    def leveled(self, request_id: int, reply: object) -> None:
        """The answer to leveling request `request_id`: a Leveling, or the ValueError or
        TimeoutError that stands for none. Taken on the next tick. An answer to a request
        no longer awaited (late, after a timeout) is ignored; anything else is refused."""
        if not isinstance(reply, (Leveling, ValueError, TimeoutError)):
            raise TypeError(f"a leveling reply is a Leveling, ValueError or TimeoutError, not {type(reply).__name__}")
        if self._awaiting is None or request_id != self._awaiting.request_id or self._reply is not None:
            return
        self._reply = reply

    def _start_level(self, t_s: float, fb: Feedback) -> None:
        """Ask for the plane of the feet on the ground as measured now; hold until answered."""
        self.feet_from = self.goal.copy()
        self.feet_to = self.goal.copy()
        self.request_id += 1
        self._awaiting = self._asked = LevelingRequest(
            robot=self.robot.name, stamp_ns=fb.stamp_ns, request_id=self.request_id,
            p_body_foot_m=fb.p_body_foot_m.tolist(), height_m=self.cfg.body_height_m,
            support=self.contact.tolist())
        self._reply = None
        self._begin("level", t_s)

    def _take_leveling(self, t_s: float, stamp_ns: int) -> None:
        """Apply the answer: the level phase's motion starts now."""
        req, lev = self._awaiting, self._reply
        assert req is not None and lev is not None
        self._awaiting = self._reply = None
        if not isinstance(lev, Leveling):
            # Safe fallback: keep every foot where it is; the next step tries again.
            self.event(stamp_ns, "leveling_failed", self.leg, str(lev))
            self.feet_to = self.goal.copy()
        else:
            # Apply the rigid body motion to the goals (eq. 2): goals keep each servo's
            # compliance offset, the measured feet defined the motion. The offset moves the
            # body within the new plane (the feet the other way): orientation and height
            # stay eq. 7's. Shrunk while it would leave a foot out of reach.
            support = np.array(req.support, dtype=bool)
            moved = self.goal @ lev.rotation - lev.translation
            self.plane_rms_m.append(plane_rms_m(np.array(req.p_body_foot_m), lev.plane, support))
            want = self.body_offset(lev.rotation, moved, support)
            k = self._largest_reachable(lambda k: moved - np.array([want[0] * k, want[1] * k, 0.0]))
            d = want * k
            self.offset_xy = d
            shifted = moved - np.array([d[0], d[1], 0.0])
            # The turn: the body yaws by a leg step's worth about its own (new) z axis, so
            # the feet turn the other way; less while that would leave a foot out of reach.
            psi = 0.0 if self.resettling else self.stride()[1] / self.steps_per_cycle
            k = self._largest_reachable(lambda k: turned(shifted, -psi * k))
            self.feet_to = turned(shifted, -psi * k)
            # The plane's pose centres the body on the feet again: the sway it leaves is the next
            # lift's, on the way (_before_lift moves the rest, if any).
            up_after = self.odometry.R[2] @ lev.rotation
            want = self.sway_for(self.feet_to, self.next_lifting(), up_after)
            k = self._largest_reachable(lambda k: self.feet_to - want * k)
            self.sway_xyz = want * k
            self.feet_to = self.feet_to - self.sway_xyz
            a, b, _ = lev.plane
            self.event(stamp_ns, "leveled", self.leg, "",
                       pitch_deg=float(np.degrees(np.arctan(a))),
                       roll_deg=float(np.degrees(np.arctan(b))),
                       shift_x_m=float(lev.translation[0]), shift_z_m=float(lev.translation[2]),
                       offset_x_m=float(d[0]), offset_y_m=float(d[1]),
                       support_legs=float(support.sum()),
                       answer_s=(stamp_ns - req.stamp_ns) * 1e-9)  # asked to answered, robot clock
        self.level_time_s = self._level_motion_time()
        self._begin("level", t_s)

    def next_lifting(self) -> tuple[int, ...] | list[int]:
        """The legs that lift after this leveling, as far as it knows: the group's own after
        a step again, else the cycle's next group (a change of legs in flight or a step
        again in between leaves _before_lift the sway to correct)."""
        if self.resettling:
            return self.group
        groups = GROUPS[self.legs_per_step]
        return groups[(self.group_index + 1) % len(groups)]

    def _largest_reachable(self, feet_at: Callable[[float], np.ndarray]) -> float:
        """The largest fraction k in [0, 1] of a motion, to OFFSET_SHRINK_STEPS halvings,
        for which every foot of feet_at(k) is in reach (0: none of it, where the feet are)."""
        def fits(k: float) -> bool:
            return all(r is None for r in reachability(self.robot, feet_at(k)))
        if fits(1.0):
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(OFFSET_SHRINK_STEPS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fits(mid) else (lo, mid)
        return lo

    def _level_motion_time(self) -> float:
        """level_time for the leveling's motion from feet_from to feet_to."""
        return self.level_time(float(np.max(np.linalg.norm(self.feet_to - self.feet_from, axis=1))))

    def level_time(self, move_m: float) -> float:
        """How long the leveling motion takes for a largest foot displacement of move_m: at
        least level_min_time, at level_speed on average, and on a tilt (the attitude
        estimate's) at a peak acceleration of at most level_accel (smoothstep: 6 d / T^2),
        falling to steep_level_accel on steep ground (steep_weight)."""
        c = self.cfg
        t = max(c.level_min_time_s, move_m / c.level_speed_m_s)
        if self.tilt_deg() >= c.level_accel_tilt_deg:
            accel = c.level_accel_m_s2 + (c.steep_level_accel_m_s2 - c.level_accel_m_s2) * self.steep_weight()
            t = max(t, math.sqrt(6.0 * move_m / accel))
        return t

    def tilt_deg(self) -> float:
        """The body's tilt from the vertical, the attitude estimate's, degrees."""
        return tilt_pitch_roll_deg(self.odometry.R)[0]

    def steep_weight(self) -> float:
        """0 below a tilt of steep_from_deg (the attitude estimate's), rising linearly to 1
        at steep_full_deg: how much of the steep-ground stance applies (GaitConfig)."""
        c = self.cfg
        return float(np.clip((self.tilt_deg() - c.steep_from_deg) / (c.steep_full_deg - c.steep_from_deg), 0.0, 1.0))

    def commanded_feet(self) -> np.ndarray:
        """The goal, with each foot believed down drawn toward the body's centre on steep
        ground (stance_squeeze_m times steep_weight, along its leg's stance direction): a
        foot that carries weight stays where it stands and its leg pulls inward on it
        (docs/tuning.md, "The steep-ground stance"); one in the air moves in. Not the leg that
        moves on its own (lift, swing, depress, replant), not a foot being pressed (not
        believed down), and not while the robot stands up or sits. It steps on and off
        with the foot's contact (2 mm at once). The plan (goal, FootState) stays as it is;
        a squeezed foot out of reach goes where the plan says (GaitBase.tick)."""
        squeeze = self.cfg.stance_squeeze_m * self.steep_weight()
        if squeeze == 0.0 or self.phase in ("stand", "sit"):
            return self.goal
        on = self.contact.copy()
        if self.phase in MOVING_PHASES or self.phase == "replant":
            on[self.flying] = False
        feet = self.goal.copy()
        feet[on, :2] -= squeeze * self._outward[on]
        return feet


def foot_forces_n(robot: Robot, fb: Feedback, up_body: np.ndarray | None = None,
                  accel_rad_s2: np.ndarray | float = 0.0) -> np.ndarray:
    """(6, 3) the force the ground puts on each foot (body frame, N), from the servos'
    Present Load, Present Speed and Present Voltage as torques (robot.ax12a.shaft_torque_nm) through the
    legs' Jacobians (robot.kinematics.foot_forces); given the vertical, the legs' own
    weight is taken out; given the joints' accelerations (6, 3), what speeding up their
    rotors takes."""
    torque = ax12a.shaft_torque_nm(fb.load, fb.speed_rad_s, fb.voltage_v, accel_rad_s2)
    return foot_forces(robot, fb.q_rad, torque, up_body)


def foot_load_n(robot: Robot, fb: Feedback, accel_rad_s2: np.ndarray | float = 0.0) -> np.ndarray:
    """(6,) how hard the ground pushes each foot up (body z, N), from the servos' Present
    Load and Present Speed, as torques (robot.ax12a.shaft_torque_nm: Present Load is the
    duty, and what moving at Present Speed takes of it is no force), through the leg's
    Jacobian (robot.kinematics.foot_forces). The legs' own weight is left out: a foot in
    the air reads about -1 N. While the joints speed up or slow down (a body motion), pass
    their accelerations: the rotors' share of Present Load is no force either."""
    return foot_forces_n(robot, fb, accel_rad_s2=accel_rad_s2)[:, 2]


def plane_rms_m(feet: np.ndarray, plane: np.ndarray, support: np.ndarray) -> float:
    """RMS vertical distance of the supporting feet (body frame) from z = a x + b y + c."""
    f = np.asarray(feet, dtype=float)[np.asarray(support, dtype=bool)]
    a, b, c = plane
    return float(np.sqrt(np.mean((f[:, 2] - (a * f[:, 0] + b * f[:, 1] + c)) ** 2))) if len(f) else 0.0
