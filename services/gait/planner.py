"""Shared gait machinery: stance, leg order, output messages. No clock, no bus, no sim:
time comes in with each servo state, commands go out as return values."""

from __future__ import annotations

import math

from dataclasses import dataclass, field

import numpy as np

from robot import Robot, ax12a
from schemas import (AttitudeEstimate, FootState, GaitEvent, GaitStatus, LevelingRequest, ServoCommand, ServoState,
                     TerrainMap, TouchdownSignals)
from schemas.messages import MAX_TURN_DEG_S, MAX_WALK_SPEED_M_S, EventKind, GaitName, Phase
from services.gait.config import GaitConfig
from services.gait.motion import STILL_M_S, Motion, configured
from services.gait.servo_io import Feedback, ServoMap
from services.gait.trajectory import ease, lerp

# The phases in which one leg moves on its own and touchdown is detected from it: the bus
# is asked to read its femur and tibia every cycle (ServoCommand.watch_ids). Not replant,
# which goes back to a foothold known, and watches the stance legs' loads instead.
MOVING_PHASES: tuple[Phase, ...] = ("lift", "swing", "depress")
# Sitting down (SIT_SPREAD_M, SIT_CLEARANCE_M): at the stance's reach the femur folds to its
# limit before the foot comes above -2 cm; 2 cm further out it reaches the belly's height.
SIT_SPREAD_M = 0.02
SIT_CLEARANCE_M = 0.005
# No joint's goal moves faster than its servo can follow under the load it reports:
# against its output torque, the torque-speed line at its Present Voltage; with it (the
# load unloading, or pulling that way), the no-load speed; RATE_MARGIN of that, but never
# slower than RATE_FLOOR_RAD_S (a servo pressing into the ground, near stall, needs its
# goal to move on to press harder). docs/tuning.md, "Nothing the servos cannot do".
RATE_MARGIN = 0.9
RATE_FLOOR_RAD_S = 1.0


def servo_rate_limit_rad_s(fb: Feedback, toward: np.ndarray) -> np.ndarray:
    """(6, 3) the fastest each joint's goal may move now toward `toward` (6, 3), rad/s."""
    torque = ax12a.shaft_torque_nm(fb.load, fb.speed_rad_s, fb.voltage_v)
    working = np.sign(toward) * np.sign(torque) > 0  # driving against the load
    top = np.where(working, ax12a.max_speed_rad_s(torque, fb.voltage_v), ax12a.no_load_speed_rad_s(fb.voltage_v))
    return np.maximum(RATE_MARGIN * top, RATE_FLOOR_RAD_S)


@dataclass
class GaitOutput:
    command: ServoCommand
    status: GaitStatus
    feet: FootState
    events: list[GaitEvent] = field(default_factory=list)
    attitude: AttitudeEstimate | None = None  # when the gait's estimate changed this tick
    touchdown: TouchdownSignals | None = None  # the detector's signals, when it took a sample
    terrain_map: TerrainMap | None = None  # the gait's tactile map, when it changed this tick
    # A leveling the gait asks for (adaptive): whoever runs the gait sends it and hands the
    # answer back with gait.leveled(); the gait holds its feet until then, never waits.
    leveling: LevelingRequest | None = None


# A walk this close to square with a refused heading is sideways (its cosine is rounding).
SIDEWAYS_COS = 1e-6


class GaitBase:
    name: GaitName  # each gait's own
    feels_touchdown = True  # its flying legs' servos read every cycle (ServoCommand.watch_ids)

    def __init__(self, robot: Robot, cfg: GaitConfig = GaitConfig()) -> None:
        self.robot = robot
        self.cfg = cfg
        self.map = ServoMap(robot)
        self.home = robot.stance_feet(cfg.body_height_m)
        self.motion: Motion = configured(cfg)  # as asked (WalkCommand); configured until then
        self.stance_radius_m = float(np.max(np.hypot(self.home[:, 0], self.home[:, 1])))
        self._motion_said = self.motion
        # Sitting: the feet SIT_SPREAD_M further out than the stance and just above the
        # belly (the body's underside at half its height), so the body rests on the ground
        # with the legs still under torque (the robot file's [sit] pose is the one the
        # AX-12A backends take before torque goes off).
        yaws = robot.mount_yaws_rad
        self.sit_feet = self.home + SIT_SPREAD_M * np.stack([np.cos(yaws), np.sin(yaws), 0 * yaws], 1)
        self.sit_feet[:, 2] = -robot.body_size_m[2] / 2 + SIT_CLEARANCE_M
        self.pose_from = self.home.copy()   # where the running stand or sit began
        self.pose_to = self.home.copy()     # and where it ends
        self.before_sit = self.home.copy()  # the feet the robot stood on before it sat
        self.phase_t0 = 0.0
        self.seq = 0
        self.t0_ns: int | None = None
        self.last_ns = 0
        self.dt_s = cfg.control_period_s
        self.start_feet: np.ndarray | None = None
        self.goal = self.home.copy()
        self.home_start = self.home  # where stand() ends; a gait may stagger it
        self.goal_q: np.ndarray | None = None       # the goal sent last tick
        self.target_q: np.ndarray | None = None     # the joint targets the plan asked for it
        self.prev_goal_q: np.ndarray | None = None  # the one before: their difference is
        # the goal speed the servos were tracking when this state was read
        self.contact = np.ones(6, dtype=bool)
        self.leg = 0
        self.legs_per_step = 1  # the legs a step of the cycle moves at once (its duty factor)
        self.phase: Phase = "stand"
        self.leg_steps = 0
        self.touchdowns = 0
        self._events: list[GaitEvent] = []
        self._attitude: AttitudeEstimate | None = None  # set by a gait that estimates it
        self._touchdown: TouchdownSignals | None = None  # set by a gait that feels for the ground
        self._asked: LevelingRequest | None = None  # set by a gait that levels
        self._unreachable_said: set[int] = set()
        # A way on the gait refused (refuse()): why, and the heading it refused, body frame;
        # the heading the step under way was begun in.
        self.refused: str | None = None
        self._refused_heading: np.ndarray | None = None
        self._step_heading = self.heading.copy()

    # ---- to be provided by a gait ----
    def plan(self, t_s: float, fb: Feedback) -> None:
        raise NotImplementedError

    def step_begins(self, t_s: float, fb: Feedback) -> None:
        """Take the next step: the gait's own (adaptive: lift the next leg; regular: run
        its clock on)."""
        raise NotImplementedError

    def stance_cycle_s(self) -> float:
        """How long a foot carries the body, by the gait's own (measured) step timing: a
        walk command's step and yaw are per this (Motion.stride)."""
        raise NotImplementedError

    def top_speeds(self) -> tuple[float, float]:
        """(m/s, deg/s): the fastest walk and turn a command gets now, each alone: the
        configured step (the foot farthest out, for the turn) over the stance cycle."""
        cycle = self.stance_cycle_s()
        return (min(self.cfg.step_length_m / cycle, MAX_WALK_SPEED_M_S),
                min(math.degrees(self.cfg.step_length_m / self.stance_radius_m / cycle), MAX_TURN_DEG_S))

    def in_flight(self) -> list[int]:
        """The legs in the air now, each on its own (the gait's own: one, in the regular
        ripple's lift, swing and lower)."""
        return [self.leg] if self.phase in MOVING_PHASES else []

    def commanded_feet(self) -> np.ndarray:
        """(6, 3) the feet the servos are sent to this tick: the goal (a gait may add to it
        what is not its plan, such as the adaptive gait's squeeze on steep ground)."""
        return self.goal

    @property
    def heading(self) -> np.ndarray:
        return self.motion.heading

    def follow(self, motion: Motion) -> None:
        """Walk as asked from the next tick: a new speed, direction or turn applies from the
        next step; stop, stand and sit once the step under way is finished."""
        self.motion = motion

    def _begin(self, phase: Phase, t_s: float) -> None:
        self.phase = phase
        self.phase_t0 = t_s

    def step_done(self, t_s: float, fb: Feedback) -> None:
        """A step has ended: take the next, or hold, or sit down, as the motion asks."""
        if self.motion.moving and not self._refuses(fb.stamp_ns):
            self._step_heading = self.heading.copy()  # the way this step goes, whatever is asked meanwhile
            self.step_begins(t_s, fb)
        elif self.motion.mode == "sit":
            self._sit_down(t_s)
        else:
            self._begin("hold", t_s)

    def hold(self, t_s: float, fb: Feedback) -> None:
        """Phase hold: every foot where it is until a step or a sit is asked."""
        if (self.motion.moving and not self._refuses(fb.stamp_ns)) or self.motion.mode == "sit":
            self.step_done(t_s, fb)

    def refuse(self, t_s: float, stamp_ns: int, leg: int | None, reason: str, **values: float) -> None:
        """No way on in the heading of the step that found none: say so (a no_way_forward
        event), and hold. The gait then takes a walk away from that heading or a turn, not
        the way it refused."""
        self.refused = reason[:300]  # GaitStatus.refused's length
        self._refused_heading = self._step_heading.copy()
        self.event(stamp_ns, "no_way_forward", leg, reason, **values)
        self._begin("hold", t_s)

    def _refuses(self, stamp_ns: int) -> bool:
        """The motion asked goes the way refused: any part of it along the refused heading
        (a turn on the spot, sideways or back does not, and ends the refusal)."""
        if self.refused is None or self._refused_heading is None:
            return False
        m = self.motion
        along = m.speed_m_s is None or (m.speed_m_s > STILL_M_S
                                         and float(m.heading @ self._refused_heading) > SIDEWAYS_COS)
        if along:
            return True
        self.event(stamp_ns, "mode", None, f"going on away from where there was no way ({self.refused})")
        self.refused = self._refused_heading = None
        return False

    def _sit_down(self, t_s: float) -> None:
        self.before_sit = self.goal.copy()
        self.pose_from, self.pose_to = self.goal.copy(), self.sit_feet.copy()
        self._begin("sit", t_s)

    def sit(self, t_s: float, fb: Feedback) -> None:
        """Phase sit: lower the body onto its belly over stand_time_s, stay there; asked
        to stand or walk, stand back up onto the feet it sat down from."""
        if self.motion.mode in ("stand", "walk"):
            self.pose_from, self.pose_to = self.goal.copy(), self.before_sit.copy()
            self._begin("stand", t_s)
            return
        u = (t_s - self.phase_t0) / self.cfg.stand_time_s
        self.goal = lerp(self.pose_from, self.pose_to, ease(u))

    def start_over(self) -> None:
        """Forget the start: the servos never followed it (their torque was off), so the
        next tick takes the pose it measures as the start and stands up from there. A
        refusal is forgotten too: the robot may have been carried anywhere meanwhile."""
        self.t0_ns = None
        self.refused = self._refused_heading = None
        self._begin("stand", 0.0)

    def resume(self, stamp_ns: int) -> None:
        """Carry on after a pause (the bridge held the servos: e-stop or deadman) as if no
        time had passed: every phase picks up where it stopped, nothing jumps ahead."""
        if self.t0_ns is None:
            return
        period_ns = int(round(self.cfg.control_period_s * 1e9))
        gap = stamp_ns - self.last_ns - period_ns
        if gap > 0:
            self.t0_ns += gap
            self.last_ns += gap

    def _say_motion(self, stamp_ns: int) -> None:
        """A mode event when what is asked changes (a command repeated changes nothing)."""
        if self.motion != self._motion_said:
            self._motion_said = self.motion
            m = self.motion
            self.event(stamp_ns, "mode", None, m.describe() if m.moving or m.mode != "walk" else "stop",
                       speed_m_s=m.speed_m_s or 0.0, direction_deg=math.degrees(m.direction_rad),
                       turn_deg_s=math.degrees(m.turn_rad_s))

    def terrain_map(self, stamp_ns: int) -> TerrainMap | None:
        """What the gait knows of the ground, when that changed (None: unchanged, or a gait
        that keeps no map)."""
        return None

    @property
    def awaiting(self) -> LevelingRequest | None:
        """The leveling request still unanswered (None: none)."""
        return None

    def leveled(self, request_id: int, reply: object) -> None:
        """The answer to a leveling request; a gait that never asks refuses it."""
        raise ValueError(f"the {self.name} gait asked no leveling (reply to request {request_id})")

    # ---- shared ----
    def event(self, t_ns: int, kind: EventKind, leg: int | None = None, detail: str = "",
              **values: float) -> None:
        self._events.append(GaitEvent(robot=self.robot.name, stamp_ns=t_ns, kind=kind,
                                      leg=self.robot.legs[leg].name if leg is not None else None,
                                      detail=detail, values={k: float(v) for k, v in values.items()}))

    def tick(self, state: ServoState) -> GaitOutput:
        fb = self.map.feedback(state)
        if self.t0_ns is None:
            self.t0_ns = self.last_ns = fb.stamp_ns
            self.start_feet = fb.p_body_foot_m.copy()
            self.goal = self.start_feet.copy()
            self.pose_from, self.pose_to = self.start_feet.copy(), self.home_start.copy()
            # The fallback goal for an unreachable target: the measured pose, within limits
            # (a joint read a tick past its limit must not make every command invalid).
            lim = self.robot.limits_rad
            self.goal_q = np.clip(fb.q_rad, lim[:, 0], lim[:, 1])
            self.prev_goal_q = self.goal_q.copy()
        # Time between states from their stamps (rounded to 0.1 ms), not an assumed rate.
        step_ns = fb.stamp_ns - self.last_ns
        self.dt_s = round(step_ns / 1e5) * 1e-4 if step_ns > 0 else self.cfg.control_period_s
        self.last_ns = fb.stamp_ns
        t_s = (fb.stamp_ns - self.t0_ns) * 1e-9
        self._say_motion(fb.stamp_ns)
        self.plan(t_s, fb)
        assert self.goal_q is not None
        feet = self.commanded_feet()
        q, reasons = self.map.solve(feet, self.goal_q)
        if feet is not self.goal and any(r is not None for r in reasons):
            # What the gait added is not its plan: a leg it puts out of reach goes to its
            # planned foot instead (and an unreachable event names the plan's target).
            q_plan, why_plan = self.map.solve(self.goal, self.goal_q)
            for i, r in enumerate(reasons):
                if r is not None:
                    q[i], reasons[i] = q_plan[i], why_plan[i]
        for i, r in enumerate(reasons):
            if r is not None and i not in self._unreachable_said:
                self._unreachable_said.add(i)  # once per episode: until it is reachable again
                self.event(fb.stamp_ns, "unreachable", i, r)
            elif r is None:
                self._unreachable_said.discard(i)
        self.target_q = q.copy()  # what the plan asked, before the rate limit
        move = q - self.goal_q
        step = servo_rate_limit_rad_s(fb, move) * self.dt_s
        q = self.goal_q + np.clip(move, -step, step)
        self.prev_goal_q, self.goal_q = self.goal_q, q
        flying = self.in_flight()
        top_m_s, top_deg_s = self.top_speeds()
        # The bus reads the servos a gait watches every cycle: the flying legs' of a gait
        # that feels for their touchdown; an open-loop gait leaves them to the rotation.
        watched = flying if self.phase in MOVING_PHASES and self.feels_touchdown else []
        cmd = self.map.command(fb.stamp_ns, self.seq, q, watch_legs=watched)
        self.seq += 1
        events, self._events = self._events, []
        attitude, self._attitude = self._attitude, None
        touchdown, self._touchdown = self._touchdown, None
        asked, self._asked = self._asked, None
        return GaitOutput(
            command=cmd,
            status=GaitStatus(robot=self.robot.name, stamp_ns=fb.stamp_ns, gait=self.name,
                              leg=self.robot.legs[self.leg].name, phase=self.phase,
                              leg_steps=self.leg_steps, touchdowns=self.touchdowns,
                              support_legs=int(self.contact.sum()),
                              in_flight=[self.robot.legs[i].name for i in flying],
                              legs_per_step=self.legs_per_step,
                              top_speed_m_s=round(top_m_s, 5), top_turn_deg_s=round(top_deg_s, 3),
                              refused=self.refused),
            feet=FootState(robot=self.robot.name, stamp_ns=fb.stamp_ns,
                           p_body_foot_m=fb.p_body_foot_m.tolist(),
                           goal_body_foot_m=self.goal.tolist(), contact=self.contact.tolist()),
            events=events, attitude=attitude, touchdown=touchdown, terrain_map=self.terrain_map(fb.stamp_ns),
            leveling=asked)

    def stand(self, t_s: float) -> bool:
        """Phase stand: from the start pose (or the sit) to the stance over stand_time_s;
        True once there."""
        u = (t_s - self.phase_t0) / self.cfg.stand_time_s
        self.goal = lerp(self.pose_from, self.pose_to, ease(u))
        return u >= 1.0
