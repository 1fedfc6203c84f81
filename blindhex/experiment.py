"""One walk, in-process and lockstep: the servo bridge, gait and leveling services on an
in-memory bus, scored by ground truth from the bridge's truth messages.

Deterministic for a seed (readout noise and block fields are seeded; MuJoCo is
deterministic on one machine). Ground truth is read here, for scoring, never by the gait.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from blindhex.stability import SlipMeter, stability_margin_m
from robot import load_robot
from robot.kinematics import quat_to_matrix, tilt_pitch_roll_deg
from robot.pace_limit import pace_limit
from schemas import AttitudeEstimate, GaitEvent, GaitStatus, SimTruth
from schemas.topics import GAIT_ATTITUDE, GAIT_EVENTS, GAIT_STATUS, SIM_TRUTH
from services.gait import GaitConfig, make_gait
from services.gait.adaptive import GROUPS
from services.gait.attitude import up_from_pitch_roll
from services.gait.config import body_offset_label, default_config
from services.gait.service import GaitService
from services.leveling.service import LevelingService
from services.messaging import InMemoryTransport
from services.servo_bridge.service import ServoBridgeService
from services.servo_bridge.sim_backend import SimServoBus
from services.sim.terrain import FRICTION, SUPPLY_VOLTAGE_V, parse_terrain
from services.sim.variation import BusFaults, for_robot
from services.sim.world import SimWorld

# Time budget: the adaptive gait needs ~110 s of sim time per metre on flat ground; we
# allow 2.5 times that (slopes shorten the forward part of each step, stairs cost steps).
BUDGET_S_PER_M = 270.0
BUDGET_EXTRA_S = 10.0
# Stuck: less than this progress over the window ends the walk early (not a success).
STUCK_WINDOW_S = 60.0
STUCK_PROGRESS_M = 0.02
FALL_TILT_DEG = 60.0  # the body tipped past this from upright: fallen or flipped
# A gait that refused to go on (no_way_forward) is scored this long after, standing.
REFUSED_SETTLE_S = 2.0
TRACE_PERIOD_S = 0.1
LOW_MARGIN_M = 0.01  # the fraction of time with the stability margin below this is reported
# A foot that touched the ground within this time still counts in the support polygon: a
# loaded foot on a compliant leg bounces off for a physics step or two at times, which
# would otherwise read as a polygon of one or two feet for that instant.
SUPPORT_HOLD_S = 0.05
# The verdict depends on that hold, a value of ours: each walk's min margin is also kept at
# these holds (Result.min_margin_by_hold_m), for the curve the randomized table gives.
SUPPORT_HOLDS_S = (0.0, 0.02, 0.05, 0.1, 0.2)
# Slid, not walked: more than this fraction of the distance came from the feet sliding
# on the ground (each tick, the median forward motion of the feet in contact then and
# before; a gait's own stepping moves no foot in contact). Down a steep slope on low
# friction the robot can toboggan to the finish: that is no success. Any gait, any pace.
SLID_FRACTION = 0.25


@dataclass
class Trace:
    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    height_m: list[float] = field(default_factory=list)  # body above the terrain under it
    pitch_deg: list[float] = field(default_factory=list)
    roll_deg: list[float] = field(default_factory=list)
    support: list[int] = field(default_factory=list)
    margin_m: list[float] = field(default_factory=list)  # static stability margin (nan: not given)
    est_pitch_deg: list[float] = field(default_factory=list)  # the gait's own estimate (nan: none yet)


# Why a walk ended short of success: the gait refused to go on (it found no way on it could
# take without falling), the scorer saw it get there by sliding, tip over, or make no
# progress, or its sim time ran out.
STOP_REASONS = ("no_way_forward", "slid", "fell", "stuck", "out_of_time")


def stop_reason_of(success: bool, slid: bool, fell: bool, stuck: bool, no_way_forward: bool = False) -> str | None:
    """The stop reason of a walk's verdict flags: None for a success."""
    if success:
        return None
    if no_way_forward:
        return "no_way_forward"
    return "slid" if slid else "fell" if fell else "stuck" if stuck else "out_of_time"


@dataclass
class Result:
    terrain: str
    gait: str
    seed: int
    friction: float
    success: bool
    distance_m: float
    sim_time_s: float
    wall_time_s: float
    max_tilt_deg: float
    min_support_legs: int
    touchdowns: int
    fell: bool
    stuck: bool
    slid: bool                       # got there by sliding, not stepping (SLID_FRACTION): no success
    leg_steps: int
    no_ground: int
    budget_s: float
    speed_m_s: float
    real_time_factor: float
    step_height_m: float
    body_offset: str                 # off | auto | metres (the regular gait: off, it never levels)
    min_stability_margin_m: float | None  # after the stand; None when the truth had no COG
    low_margin_fraction: float | None     # of the time after the stand, margin below LOW_MARGIN_M
    max_foot_slip_m: float
    attitude_error_deg: float | None      # the estimate against the truth at the end; None: no estimate
    # The adaptive gait's press of feet that carry no weight, and with it the lift guard
    # (0: neither; the regular gait's).
    press_depth_m: float = GaitConfig.press_depth_m
    gravity_lean: float = GaitConfig.gravity_lean  # the attitude estimate's lean to the weighed vertical
    slide_m: float = 0.0  # of distance_m, what the feet in contact carried the body by sliding (truth)
    # Each servo's drive after the stand, time-averaged, as a fraction of its stall torque at
    # the supply (truth; the robot file's joint order): the heat a servo takes. None: not given.
    servo_load_mean: list[float] | None = None
    # The physical limit (robot.pace_limit) for the legs per step the walk took, weighted by
    # the time it took each after the stand, and the walk's speed as a fraction of it.
    pace_limit_m_s: float | None = None
    pace_fraction: float | None = None
    # The adaptive gait's pace modes (GaitConfig's; the other gaits: their fixed stepping).
    legs_in_flight: str = GaitConfig.legs_in_flight
    map_descent: bool = GaitConfig.map_descent
    fast_swing: bool = GaitConfig.fast_swing
    sway: str = GaitConfig.sway  # the adaptive gait's sway before a lift (the other gaits: off)
    level_guard: bool = GaitConfig.level_guard  # the adaptive gait's level guard (the other gaits: off)
    touchdown_load: bool = GaitConfig.touchdown_load  # the adaptive gait's touchdown by load (the others: off)
    # Why the walk ended short of success (STOP_REASONS), None on success; results from
    # before it carry none here: stop_reason_of() says it from the flags.
    stop_reason: str | None = None
    randomize: int = 0  # the randomized robot's seed (services.sim.variation); 0: the nominal robot
    # min_stability_margin_m at each of SUPPORT_HOLDS_S, keyed by the hold in ms ("0", "20", ...);
    # None: not given (results from before it).
    min_margin_by_hold_m: dict[str, float] | None = None
    # The moment of min_stability_margin_m (ground truth, the verdict's hold; Scorer.worst):
    # t_s and x_m, the gait's phase and the legs it moved (those in flight, or the step's),
    # the feet in the support polygon, the legs resting on the ground with another part
    # (shins_down: a shin on an edge; not in the polygon), and how long the margin stayed
    # below 0 around it (below_zero_for_s, 0 if it did not go below). None: not given
    # (results from before it).
    worst_margin: dict[str, float | int | str] | None = None
    below_zero_s: float | None = None  # all the time after the stand with the margin below 0
    # The margin over every ground contact of the legs at the verdict's hold: the feet, and a
    # shin or knee resting on the ground, which carries weight as a foot does (physics'
    # support; the verdict is the feet's). None: not given.
    min_margin_legs_m: float | None = None

    @property
    def dip(self) -> dict[str, float | int | str] | None:
        """worst_margin where the margin reached 0 or went below it (not walked safely), else None."""
        m = self.min_stability_margin_m
        return self.worst_margin if self.worst_margin and m is not None and m <= 0 else None

    def to_json(self) -> dict:
        return asdict(self)


class Scorer:
    """Scores a walk from ground truth samples: the same rules in-process and distributed.
    Feed it every control period's truth; it keeps one trace sample per TRACE_PERIOD_S and
    says when the walk is over (success, fall, stuck or out of time)."""

    def __init__(self, distance_m: float, stand_time_s: float, budget_s: float | None = None) -> None:
        """budget_s: the sim time allowed (default BUDGET_EXTRA_S + BUDGET_S_PER_M per metre)."""
        if not (distance_m > 0 and math.isfinite(distance_m)):
            raise ValueError(f"distance must be a positive number of metres, got {distance_m!r}")
        self.distance_m = distance_m
        self.stand_time_s = stand_time_s
        self.budget_s = BUDGET_EXTRA_S + BUDGET_S_PER_M * distance_m if budget_s is None else budget_s
        self.trace = Trace()
        self.x0: float | None = None
        self.max_tilt, self.min_support = 0.0, 6
        self.fell = self.stuck = self.success = False
        self.best_x, self.best_t = 0.0, 0.0
        self.next_trace = 0.0
        self.t_s = 0.0
        self.x_m = 0.0
        self.slip = SlipMeter()
        self.slide_m = 0.0
        self.feet_x: list[float] | None = None  # the feet's x and contact of the sample before
        self.feet_on: list[bool] | None = None
        self.load_sum: np.ndarray | None = None  # sum of |drive| over the samples after the stand
        self.load_samples = 0
        self.min_margin = math.inf
        self.min_margin_hold = dict.fromkeys(SUPPORT_HOLDS_S, math.inf)
        self.margin_samples = self.low_margin_samples = 0
        self.margin = math.nan
        self.rot = np.eye(3)
        self.last_contact_s = np.full(6, -math.inf)
        # The legs' other parts on the ground (a shin on an edge): where each touched last, when.
        self.last_shin_s = np.full(6, -math.inf)
        self.shin_xy = np.zeros((6, 2))
        self.min_margin_legs = math.inf  # the margin over every ground contact of the legs
        self.legs_margin_samples = 0
        self.estimate: AttitudeEstimate | None = None  # the gait's last attitude estimate
        self.phase, self.legs = "", ""  # what the gait said it was doing (WalkWatch.on_status)
        self.worst: dict[str, float | int | str] | None = None  # the moment of min_margin
        self.below_zero_s = 0.0
        self._below_from: float | None = None  # since when the margin is below 0
        self._worst_from: float | None = None  # the start of the episode below 0 the worst is in
        self._margin_t: float | None = None    # the sample before's time

    def start(self, x0: float) -> None:
        self.x0 = self.best_x = x0

    def observe(self, t: float, p_body: np.ndarray, rot: np.ndarray, support: int,
                terrain_height: float, cog: np.ndarray | None = None, feet: np.ndarray | None = None,
                contact: np.ndarray | None = None, load: np.ndarray | None = None,
                shins: list[list[float] | None] | None = None) -> bool:
        """One truth sample after a control period; True when the walk is over. cog (3,),
        feet (6, 3) and contact (6,) in the world: for stability margin and foot slip;
        load: each servo's drive as a fraction of stall; shins: per leg, where a part of it
        other than the foot touches the ground (SimTruth.p_world_shin_m), for the margin over
        every contact of the legs (min_margin_legs_m)."""
        assert self.x0 is not None, "start() first"
        self.t_s = t
        if load is not None and t > self.stand_time_s + 0.5:
            a = np.abs(np.asarray(load, dtype=float))
            self.load_sum = a if self.load_sum is None else self.load_sum + a
            self.load_samples += 1
        self.x_m = float(p_body[0]) - self.x0
        self.rot = rot
        if feet is not None and contact is not None:
            on = np.asarray(contact, dtype=bool)
            if t > self.stand_time_s + 0.5:  # standing up moves the feet on the ground on purpose
                self.slip.observe(feet, on)
                self.slide_m += self._slide(np.asarray(feet)[:, 0].tolist(), on.tolist())
            self.last_contact_s[on] = t
            if cog is not None:
                held = self.last_contact_s >= t - SUPPORT_HOLD_S - 1e-9
                self.margin = stability_margin_m(np.asarray(cog)[:2], np.asarray(feet)[held, :2])
                if shins is not None:
                    for j, p in enumerate(shins):
                        if p is not None:
                            self.last_shin_s[j], self.shin_xy[j] = t, p[:2]
                shin_held = self.last_shin_s >= t - SUPPORT_HOLD_S - 1e-9
                if t > self.stand_time_s + 0.5:
                    self._track_worst(t, int(held.sum()), int(shin_held.sum()))
                    if shins is not None:
                        m = self.margin if not shin_held.any() else stability_margin_m(
                            np.asarray(cog)[:2], np.concatenate([np.asarray(feet)[held, :2], self.shin_xy[shin_held]]))
                        self.min_margin_legs = min(self.min_margin_legs, m)
                        self.legs_margin_samples += 1
                    self.min_margin = min(self.min_margin, self.margin)
                    self.margin_samples += 1
                    self.low_margin_samples += self.margin < LOW_MARGIN_M
                    self._margin_at_holds(t, np.asarray(cog)[:2], np.asarray(feet)[:, :2], held)
        if t + 1e-9 >= self.next_trace:
            self.next_trace += TRACE_PERIOD_S
            tilt, pitch, roll = tilt_pitch_roll_deg(rot)
            x = float(p_body[0])
            tr = self.trace
            tr.t_s.append(t)
            tr.x_m.append(x - self.x0)
            tr.height_m.append(float(p_body[2] - terrain_height))
            tr.pitch_deg.append(pitch)
            tr.roll_deg.append(roll)
            tr.support.append(support)
            tr.margin_m.append(self.margin)
            tr.est_pitch_deg.append(self.estimate.pitch_deg if self.estimate is not None else math.nan)
            self.max_tilt = max(self.max_tilt, tilt)
            if t > self.stand_time_s + 0.5:
                self.min_support = min(self.min_support, support)
            if tilt > FALL_TILT_DEG:
                self.fell = True
                return True
            if x - self.x0 >= self.distance_m:
                self.success = True
                return True
            if x > self.best_x + STUCK_PROGRESS_M:
                self.best_x, self.best_t = x, t
            elif t - self.best_t > STUCK_WINDOW_S:
                self.stuck = True
                return True
        return t >= self.budget_s

    def _slide(self, feet_x: list[float], on: list[bool]) -> float:
        """How far the feet in contact, now and the sample before, moved forward: their
        median, so one foot dragged on its way up or down does not count as a slide.
        Plain floats: it runs every control tick."""
        before, was = self.feet_x, self.feet_on
        self.feet_x, self.feet_on = feet_x, on
        if before is None or was is None:
            return 0.0
        moved = sorted(x - b for x, b, now, then in zip(feet_x, before, on, was, strict=True) if now and then)
        n = len(moved)
        if n == 0:
            return 0.0
        return moved[n // 2] if n % 2 else 0.5 * (moved[n // 2 - 1] + moved[n // 2])

    def attitude_error_deg(self) -> float | None:
        """The angle between the estimated and the true vertical, in the body frame, now."""
        if self.estimate is None:
            return None
        est = up_from_pitch_roll(self.estimate.pitch_deg, self.estimate.roll_deg)
        return math.degrees(math.acos(max(-1.0, min(1.0, float(est @ self.rot[2])))))

    def _track_worst(self, t: float, feet_down: int, shins_down: int) -> None:
        """Before min_margin takes this sample's margin: the worst moment so far, the time
        below 0, and the length of the episode below 0 the worst moment is in."""
        below = self.margin < 0
        if below and self._margin_t is not None:
            self.below_zero_s += t - self._margin_t
        self._margin_t = t
        if below and self._below_from is None:
            self._below_from = t
        if self.margin < self.min_margin:
            self.worst = {"t_s": round(t, 3), "x_m": round(self.x_m, 3), "phase": self.phase, "legs": self.legs,
                          "feet_down": feet_down, "shins_down": shins_down, "below_zero_for_s": 0.0}
            self._worst_from = self._below_from if below else None
        if not below and self._below_from is not None:
            self._close_episode(t)

    def _close_episode(self, t: float) -> None:
        if self.worst is not None and self._worst_from is not None and self._worst_from == self._below_from:
            self.worst["below_zero_for_s"] = round(t - self._below_from, 3)
        self._below_from = None

    def _margin_at_holds(self, t: float, cog_xy: np.ndarray, feet_xy: np.ndarray, held: np.ndarray) -> None:
        """The min margin at each of SUPPORT_HOLDS_S (the polygon is worked out again only
        where a hold's feet differ from the verdict's)."""
        for hold, low in self.min_margin_hold.items():
            feet = self.last_contact_s >= t - hold - 1e-9
            m = self.margin if np.array_equal(feet, held) else stability_margin_m(cog_xy, feet_xy[feet])
            if m < low:
                self.min_margin_hold[hold] = m

    def result(self, terrain: str, gait: str, seed: int, friction: float, wall_s: float,
               touchdowns: int, leg_steps: int, no_ground: int, cfg: GaitConfig,
               no_way_forward: bool = False) -> Result:
        """no_way_forward: the gait refused to go on (its walk then ends as that, not stuck)."""
        dist, sim_t = self.x_m, self.t_s
        att = self.attitude_error_deg()
        margin = self.min_margin if self.margin_samples else None
        if self._below_from is not None:  # below 0 when the walk ended
            self._close_episode(sim_t)
        slid = self.success and self.slide_m > SLID_FRACTION * dist
        stuck = self.stuck and not self.success and not no_way_forward
        return Result(terrain=terrain, gait=gait, seed=seed, friction=friction, success=self.success and not slid,
                      distance_m=round(dist, 4), sim_time_s=round(sim_t, 2), wall_time_s=round(wall_s, 2),
                      max_tilt_deg=round(self.max_tilt, 1), min_support_legs=self.min_support,
                      touchdowns=touchdowns, fell=self.fell, stuck=stuck, slid=slid,
                      stop_reason=stop_reason_of(self.success and not slid, slid, self.fell, stuck,
                                                 no_way_forward and not self.success and not self.fell),
                      leg_steps=leg_steps, no_ground=no_ground, budget_s=self.budget_s,
                      speed_m_s=round(dist / max(sim_t - self.stand_time_s, 1e-9), 4),
                      real_time_factor=round(sim_t / max(wall_s, 1e-9), 1),
                      step_height_m=cfg.step_height_m,
                      press_depth_m=cfg.press_depth_m if gait == "adaptive" else 0.0,
                      gravity_lean=cfg.gravity_lean if gait == "adaptive" else 0.0,
                      legs_in_flight=cfg.legs_in_flight if gait == "adaptive" else GaitConfig.legs_in_flight,
                      map_descent=gait == "adaptive" and cfg.map_descent,
                      fast_swing=gait == "adaptive" and cfg.fast_swing,
                      sway=cfg.sway if gait == "adaptive" else GaitConfig.sway,
                      level_guard=gait == "adaptive" and cfg.level_guard,
                      touchdown_load=gait == "adaptive" and cfg.touchdown_load,
                      body_offset=body_offset_label(cfg) if gait == "adaptive" else "off",
                      min_stability_margin_m=None if margin is None else round(max(margin, -1.0), 4),
                      low_margin_fraction=(round(self.low_margin_samples / self.margin_samples, 3)
                                           if self.margin_samples else None),
                      max_foot_slip_m=round(self.slip.max_m, 4),
                      attitude_error_deg=None if att is None else round(att, 2),
                      slide_m=round(self.slide_m, 4),
                      min_margin_by_hold_m=({f"{hold * 1000:g}": round(max(m, -1.0), 4)
                                             for hold, m in self.min_margin_hold.items()}
                                            if self.margin_samples else None),
                      worst_margin=None if self.worst is None else dict(self.worst),
                      below_zero_s=round(self.below_zero_s, 3) if self.margin_samples else None,
                      min_margin_legs_m=round(max(self.min_margin_legs, -1.0), 4) if self.legs_margin_samples else None,
                      servo_load_mean=(None if self.load_sum is None else
                                       [round(float(v), 4) for v in self.load_sum / self.load_samples]))


class WalkWatch:
    """The Scorer fed from a walk's messages: the bridge's ground truth (the first one
    sets the start), the gait's no-ground events and its attitude estimates. The same in
    one process and distributed; the result counts what the gait did up to the last state
    it answered (the one before the final truth)."""

    def __init__(self, scorer: Scorer, progress: Callable[[float, float], None] | None = None,
                 robot_name: str = "phantomx", voltage_v: float = SUPPLY_VOLTAGE_V,
                 end_on_refusal: bool = True) -> None:
        self.scorer = scorer
        self.progress = progress
        self.robot_name, self.voltage_v = robot_name, voltage_v
        self.step_time_s: dict[int, float] = {}  # sim time after the stand with each legs_per_step
        self._status: GaitStatus | None = None
        self.no_ground: list[int] = []             # stamps of no_ground events
        self.attitudes: list[AttitudeEstimate] = []
        self.answered_ns: int | None = None         # the last state the gait answered
        self.refused_ns: int | None = None          # the gait's no_way_forward event
        self.end_on_refusal = end_on_refusal        # False: a driven walk goes on, the operator backs off
        self.done = False

    def on_truth(self, truth: SimTruth) -> None:
        """One truth sample; `done` says when the walk is over."""
        sc = self.scorer
        p = np.array(truth.p_world_body_m)
        if sc.x0 is None:
            sc.start(float(p[0]))
        else:
            n_trace = len(sc.trace.t_s)
            self.done = sc.observe(truth.stamp_ns * 1e-9, p, quat_to_matrix(truth.q_world_body),
                                   int(sum(truth.foot_contact)), truth.terrain_height_m,
                                   cog=None if truth.p_world_cog_m is None else np.array(truth.p_world_cog_m),
                                   feet=np.array(truth.p_world_foot_m), contact=np.array(truth.foot_contact),
                                   load=None if truth.servo_load is None else np.array(truth.servo_load),
                                   shins=truth.p_world_shin_m)
            if self.progress is not None and len(sc.trace.t_s) > n_trace:
                self.progress(sc.t_s, sc.x_m)
        if self.end_on_refusal and self.refused_ns is not None and truth.stamp_ns - self.refused_ns >= REFUSED_SETTLE_S * 1e9:
            self.done = True  # the gait refused to go on: scored standing where it stopped
        if not self.done:
            self.answered_ns = truth.stamp_ns

    def on_event(self, e: GaitEvent) -> None:
        if e.kind == "no_ground":
            self.no_ground.append(e.stamp_ns)
        elif e.kind == "no_way_forward" and self.refused_ns is None:
            self.refused_ns = e.stamp_ns

    def on_status(self, s: GaitStatus) -> None:
        if not self.end_on_refusal and s.refused is None and self.refused_ns is not None and s.stamp_ns > self.refused_ns:
            self.refused_ns = None  # driven on from the refusal: the walk is scored on
        last, self._status = self._status, s
        self.scorer.phase, self.scorer.legs = s.phase, ",".join(s.in_flight) or s.leg
        if last is not None and last.stamp_ns * 1e-9 >= self.scorer.stand_time_s:
            k = last.legs_per_step
            self.step_time_s[k] = self.step_time_s.get(k, 0.0) + (s.stamp_ns - last.stamp_ns) * 1e-9

    def on_attitude(self, a: AttitudeEstimate) -> None:
        self.attitudes.append(a)
        self.scorer.estimate = a  # for the trace; the result takes the one of the last tick

    def result(self, terrain: str, gait: str, seed: int, friction: float, wall_s: float, touchdowns: int,
               leg_steps: int, cfg: GaitConfig) -> Result:
        last = self.answered_ns
        if last is None:
            raise RuntimeError("the walk ended before its first state")
        self.scorer.estimate = next((a for a in reversed(self.attitudes) if a.stamp_ns <= last), None)
        res = self.scorer.result(terrain, gait, seed, friction, wall_s, touchdowns, leg_steps,
                                 sum(1 for s in self.no_ground if s <= last), cfg,
                                 no_way_forward=self.refused_ns is not None and self.refused_ns <= last)
        walked = sum(self.step_time_s.values())
        if walked <= 0:
            return res
        limit = sum(t * pace_limit_m_s(self.robot_name, k, self.voltage_v) for k, t in self.step_time_s.items()) / walked
        return replace(res, pace_limit_m_s=round(limit, 4), pace_fraction=round(res.speed_m_s / limit, 4))


@functools.lru_cache(maxsize=None)
def pace_limit_m_s(robot_name: str, legs_per_step: int, voltage_v: float) -> float:
    """The fastest statically stable flat-ground walk with this many legs in flight at a
    time, in the adaptive gait's groups (the tripod's are its tripods)."""
    return pace_limit(load_robot(robot_name), GROUPS[legs_per_step], voltage_v).speed_m_s


class InProcessWalk:
    """One walk as the real services in one process: servo bridge (MuJoCo backend),
    leveling and gait on one in-memory bus, the bridge in lockstep. The loop is the
    bridge's own lockstep cycle and the gait service's own tick; only the scheduling
    differs from the distributed walk (one thread here, processes over zenoh there).
    Subscribe to `bus` before run() to see the walk's messages."""

    def __init__(self, terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
                 robot_name: str = "phantomx", cfg: GaitConfig | None = None, friction: float = FRICTION,
                 budget_s: float | None = None, servo_law: str = "native",
                 voltage_v: float = SUPPLY_VOLTAGE_V, end_on_refusal: bool = True, randomize: int = 0) -> None:
        """randomize: a randomized robot's seed (services.sim.variation; 0: the nominal
        robot), its supply in place of voltage_v, its bus losing packets and jittering."""
        self.terrain, self.gait_name, self.seed, self.friction = terrain, gait, seed, friction
        self.cfg = cfg = cfg or default_config(gait)
        robot = load_robot(robot_name)
        variation = for_robot(robot, randomize)
        if not variation.nominal and friction != FRICTION:
            raise ValueError("a randomized robot has each foot's friction drawn: the world's friction stays "
                             f"{FRICTION:g}")
        self.randomize = randomize
        voltage_v = variation.voltage_v or voltage_v
        self.world = SimWorld(robot, parse_terrain(terrain), seed=seed, friction=friction, law=servo_law,
                              voltage_v=voltage_v, variation=variation)
        self.bus = InMemoryTransport(robot.name, keep=False)
        self.watch = WalkWatch(Scorer(distance_m, cfg.stand_time_s, budget_s), robot_name=robot_name,
                               voltage_v=voltage_v, end_on_refusal=end_on_refusal)
        self.bus.subscribe(SIM_TRUTH, self.watch.on_truth)
        self.bus.subscribe(GAIT_STATUS, self.watch.on_status)
        self.bus.subscribe(GAIT_EVENTS, self.watch.on_event)
        self.bus.subscribe(GAIT_ATTITUDE, self.watch.on_attitude)
        faults = None if variation.nominal else BusFaults(variation)
        self.bridge = ServoBridgeService(self.bus, robot, SimServoBus(self.world, faults), cfg.control_period_s,
                                         world=self.world)
        if gait == "adaptive":
            LevelingService(self.bus)
        # Walk commands (if any are published on the bus) age on the simulated clock here.
        self.gait = GaitService(self.bus, make_gait(gait, robot, cfg), lockstep=True, clock=lambda: self.world.time_s)

    def run(self, progress: Callable[[float, float], None] | None = None) -> tuple[Result, Trace]:
        self.watch.progress = progress
        wall0 = time.perf_counter()
        self.bridge.lockstep_begin()
        while not self.watch.done:
            self.gait.step(self.gait.inbox.recv())
            if not self.bridge.lockstep_step():
                raise RuntimeError(f"the gait did not answer the servo state of t={self.world.time_s:.2f} s")
        g = self.gait.gait
        res = self.watch.result(self.terrain, self.gait_name, self.seed, self.friction, time.perf_counter() - wall0,
                                g.touchdowns, g.leg_steps, self.cfg)
        return replace(res, randomize=self.randomize), self.watch.scorer.trace


def run_walk(terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
             robot_name: str = "phantomx", cfg: GaitConfig | None = None,
             friction: float = FRICTION,
             progress: Callable[[float, float], None] | None = None,
             budget_s: float | None = None, servo_law: str = "native",
             voltage_v: float = SUPPLY_VOLTAGE_V, randomize: int = 0) -> tuple[Result, Trace]:
    """One walk in one process (InProcessWalk), scored from ground truth. cfg: the gait's
    own defaults (default_config) when not given; budget_s: the sim time allowed;
    servo_law: the AX-12A law natively in MuJoCo, or in Python (SimWorld); voltage_v: the
    servos' supply; randomize: a randomized robot's seed (0: the nominal robot)."""
    return InProcessWalk(terrain, gait, distance_m, seed, robot_name, cfg, friction, budget_s,
                         servo_law, voltage_v, randomize=randomize).run(progress)
