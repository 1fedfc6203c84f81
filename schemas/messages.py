"""Every message type of blindhex, defined once. Units are in the field names.

Times are integer nanoseconds of the robot clock (`stamp_ns`): sim time in simulation,
the bridge's monotonic clock on the real robot. Arrays of servos are in the order of
`ids`; arrays of legs are in the gait order LF, RR, LM, RF, LR, RM (robot file order).
"""

from __future__ import annotations

from typing import Annotated, Literal, get_args

import msgspec
from msgspec import Meta

Ticks = Annotated[int, Meta(ge=0, le=1023, description="AX-12A position, 1024 ticks over 300 deg")]
Raw11 = Annotated[int, Meta(ge=0, le=2047, description="AX-12A 10-bit magnitude + bit 10 direction")]
ServoId = Annotated[int, Meta(ge=0, le=253)]
Stamp = Annotated[int, Meta(ge=0, description="robot clock, ns")]
# Bounded floats: the bounds also reject inf (NaN cannot appear in JSON).
Metres = Annotated[float, Meta(ge=-100.0, le=100.0)]
Unit = Annotated[float, Meta(ge=-1e6, le=1e6)]
Vec3 = Annotated[list[Metres], Meta(min_length=3, max_length=3)]
Quat = Annotated[list[Annotated[float, Meta(ge=-1.0, le=1.0)]], Meta(min_length=4, max_length=4)]
Feet = Annotated[list[Vec3], Meta(min_length=6, max_length=6, description="6 legs x (x, y, z) m")]
Six = Annotated[list[bool], Meta(min_length=6, max_length=6)]
RobotName = Annotated[str, Meta(pattern=r"^[a-z][a-z0-9_]{0,31}$")]
# A leg's name is the robot file's (robot/phantomx.toml); the receiving service knows its
# robot's legs. The vocabularies below are defined here once; code takes them from here.
LegName = Annotated[str, Meta(pattern=r"^[a-z][a-z0-9_]{0,31}$")]
GaitName = Literal["adaptive", "regular", "tripod"]
# stand: standing up (or back up from sitting); hold: standing still, no step to take;
# sit: lowering the body to the ground, or sat; press: stance feet found carrying no weight
# lowered until they do, before the next leg lifts (adaptive); replant: a lifting leg sent
# back to its foothold by the lift guard, the robot tipping off its other feet (adaptive);
# sway: the body moving toward the feet that stay down, before a lift (adaptive).
Phase = Literal["stand", "lift", "swing", "depress", "level", "hold", "sit", "press", "replant", "sway"]
EventKind = Literal["touchdown", "no_ground", "search_again", "leveled", "leveling_failed", "unreachable",
                    "mode", "command_timeout", "pressed", "lift_aborted", "no_way_forward", "slid_off",
                    "level_held"]
# What a WalkCommand asks: walk (at its speeds and turn rate), stop (finish the step and
# hold), stand (stop, and stand up if sat), sit (stop, then lower the body to the ground).
WalkMode = Literal["walk", "stop", "stand", "sit"]
# The servo bridge's safety state: ok (applying commands), estop (latched: holding, until
# released), deadman (no valid command stream: holding, until a fresh one), limp (started
# at boot: every servo's torque off, the robot where it lies, until an operator stands it).
SafetyState = Literal["ok", "estop", "deadman", "limp"]
GAIT_NAMES: tuple[GaitName, ...] = get_args(GaitName)
PHASES: tuple[Phase, ...] = get_args(Phase)
EVENT_KINDS: tuple[EventKind, ...] = get_args(EventKind)
WALK_MODES: tuple[WalkMode, ...] = get_args(WalkMode)
SAFETY_STATES: tuple[SafetyState, ...] = get_args(SafetyState)
# A walk command's limits: well past what the PhantomX walks (about 1-2 cm/s adaptive, 3
# cm/s regular, at most its step length per leg cycle), so a clamp is the gait's, not the wire's.
MAX_WALK_SPEED_M_S = 0.5
MAX_TURN_DEG_S = 90.0


def _same_length(msg: object, *names: str) -> None:
    n = len(getattr(msg, names[0]))
    for k in names[1:]:  # on every decode: a plain loop is the cheapest check
        if len(getattr(msg, k)) != n:
            raise ValueError("array lengths differ: " + ", ".join(f"{k}={len(getattr(msg, k))}" for k in names))


class ServoState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """What the servos reported, raw, as read from registers 36..43 of each AX-12A.

    `read_ns[i]` is when servo i's values were read: on a real bus each servo is read in
    turn (no sync read on Protocol 1.0), so values of one message have different ages.
    Conversions: robot/ax12a.py (ticks_to_angle, decode_load).
    """

    robot: RobotName
    stamp_ns: Stamp
    ids: list[ServoId]
    position_ticks: list[Ticks]
    speed_raw: list[Raw11]
    load_raw: list[Raw11]
    voltage_dv: list[Annotated[int, Meta(ge=0, le=255)]]
    temperature_c: list[Annotated[int, Meta(ge=0, le=255)]]
    read_ns: list[Stamp]

    def __post_init__(self) -> None:
        _same_length(self, "ids", "position_ticks", "speed_raw", "load_raw", "voltage_dv",
                      "temperature_c", "read_ns")


class ServoCommand(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Goals for the servos: Goal Position (30) and Moving Speed (32, 0 = no limit).

    `watch_ids`: servos whose state the gait needs fresh every cycle (the moving leg's
    femur and tibia, whose touchdown it is watching). A bus that cannot read every servo
    each cycle (the AX-12A's: one READ per servo) reads these first, the rest in turn.
    """

    robot: RobotName
    stamp_ns: Stamp
    seq: Annotated[int, Meta(ge=0)]
    ids: list[ServoId]
    goal_ticks: list[Ticks]
    moving_speed: list[Annotated[int, Meta(ge=0, le=1023)]]
    watch_ids: list[ServoId] = []

    def __post_init__(self) -> None:
        _same_length(self, "ids", "goal_ticks", "moving_speed")
        if len(set(self.watch_ids)) != len(self.watch_ids) or not set(self.watch_ids) <= set(self.ids):
            raise ValueError(f"watch_ids {self.watch_ids} must be distinct ids of this command")


class FootState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The gait's own estimate of the feet: from servo positions through the kinematics."""

    robot: RobotName
    stamp_ns: Stamp
    p_body_foot_m: Feet
    goal_body_foot_m: Feet
    contact: Six


class LevelingRequest(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    robot: RobotName
    stamp_ns: Stamp
    request_id: Annotated[int, Meta(ge=0)]
    p_body_foot_m: Feet
    height_m: Annotated[float, Meta(gt=0.0, le=1.0)] = 0.1
    # The feet on the ground: a foot that found no ground is left out of the fit.
    support: Six = msgspec.field(default_factory=lambda: [True] * 6)


class LevelingResult(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The paper's solution: plane z = a x + b y + c, R (row-major 3x3), t, new feet."""

    robot: RobotName
    stamp_ns: Stamp
    request_id: Annotated[int, Meta(ge=0)]
    plane: Annotated[list[Unit], Meta(min_length=3, max_length=3)]
    rotation: Annotated[list[Unit], Meta(min_length=9, max_length=9)]
    translation_m: Vec3
    p_body_foot_m: Feet
    # Always empty: a request with no solution gets a zenoh error reply naming why, never a
    # result. Kept (and held empty) only so that recordings made before 2026-12-15, which
    # carry "error": "", still decode with forbid_unknown_fields.
    error: Annotated[str, Meta(max_length=0)] = ""


class GaitStatus(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Where the gait is: the step's `leg` (the first of the legs it moves) and `phase`;
    `in_flight` the legs in the air now (empty for a recording made before it existed:
    then `leg`, while `phase` is lift, swing or depress); `legs_per_step` how many legs
    each step of the present cycle moves (1: the paper's ripple, 3: tripods); the top
    speeds a walk command gets now."""

    robot: RobotName
    stamp_ns: Stamp
    gait: GaitName
    leg: LegName
    phase: Phase
    leg_steps: Annotated[int, Meta(ge=0)]
    touchdowns: Annotated[int, Meta(ge=0)]
    support_legs: Annotated[int, Meta(ge=0, le=6)]
    in_flight: Annotated[list[LegName], Meta(max_length=6)] = []
    legs_per_step: Annotated[int, Meta(ge=1, le=6)] = 1
    # The fastest walk and turn a WalkCommand gets now, by the gait's own step timing (the
    # clamp: the configured step per stance cycle); None in recordings made before them.
    top_speed_m_s: Annotated[float, Meta(ge=0.0, le=MAX_WALK_SPEED_M_S)] | None = None
    top_turn_deg_s: Annotated[float, Meta(ge=0.0, le=MAX_TURN_DEG_S)] | None = None
    # Why the gait refuses to walk on (a no_way_forward event said it): it holds, and takes
    # a walk away from that way or a turn. None: not refusing, or a recording from before.
    refused: Annotated[str, Meta(max_length=300)] | None = None


class GaitEvent(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Something worth a line in a log: touchdown, no_ground, leveled, unreachable, ..."""

    robot: RobotName
    stamp_ns: Stamp
    kind: EventKind
    leg: LegName | None = None
    detail: str = ""
    values: dict[str, float] = {}


class AttitudeEstimate(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The robot's own estimate of its attitude, from its legs (no IMU), and the body offset
    the gait set from it. Published when it changes: after each touchdown and leveling."""

    robot: RobotName
    stamp_ns: Stamp
    roll_deg: Annotated[float, Meta(ge=-180.0, le=180.0)]   # left side up +
    pitch_deg: Annotated[float, Meta(ge=-90.0, le=90.0)]    # nose up +
    sigma_deg: Annotated[float, Meta(ge=0.0, le=1e3)]       # one standard deviation of the tilt
    feet_used: Annotated[int, Meta(ge=0, le=6)]             # stance feet the last update rested on
    offset_body_m: Annotated[list[Metres], Meta(min_length=2, max_length=2)] = msgspec.field(
        default_factory=lambda: [0.0, 0.0])  # x, y


class TouchdownSignals(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """What the touchdown detector computes from the descending leg's femur servo, each
    control period it takes a fresh sample, with the thresholds it compares them against
    (services/gait/touchdown.py): touchdown when either crosses for confirm_samples. With
    touchdown by load, also the leg's foot load over its free-air baseline, and the weight the
    standing feet lost under theirs, each with its threshold (None where that sample had
    nothing to compare, and in recordings from before)."""

    robot: RobotName
    stamp_ns: Stamp
    leg: LegName
    residual_rise_ticks: Unit         # lag-compensated position error, above its free-air baseline
    speed_ratio: Unit                 # Present Speed / the goal's speed (1: free air)
    rise_threshold_ticks: Unit
    speed_ratio_threshold: Unit
    baseline: bool = False            # still taking the free-air baseline: not yet compared
    load_rise_n: Unit | None = None   # the foot load (N up) over its free-air baseline
    load_threshold_n: Unit | None = None
    weight_drop_n: Unit | None = None  # the standing feet's summed load (N) under its baseline
    weight_threshold_n: Unit | None = None


MapFrame = Literal["odometry"]


class TerrainMap(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """What the gait's feet felt of the ground (services/gait/tactile_map.py), in its own
    odometry frame: the body frame at the start pose (x forward, y left, z up), metres.

    One entry per square cell of `cell_m` centred on (ix, iy) * cell_m. A ground cell
    (`ground` true) is ground felt at height `z_m`; a no-ground cell is a search that found
    nothing down to `z_m` (the ground, if any, is lower). Heights are of the foot's centre
    (the kinematics' foot point): the surface is the robot's foot radius below. `sigma_m` is one standard
    deviation of z_m now: the touch's own, grown with the distance walked since it was
    felt (`walked_m` is the body's odometer, `felt_walked_m` each cell's reading then).
    Published when it changes."""

    robot: RobotName
    stamp_ns: Stamp
    cell_m: Annotated[float, Meta(gt=0.0, le=1.0)]
    walked_m: Annotated[float, Meta(ge=0.0, le=1e6)]
    p_body_m: Vec3      # the body's origin in the map frame
    q_body: Quat        # and its orientation there (w, x, y, z): the leg odometry's pose
    ix: list[Annotated[int, Meta(ge=-100_000, le=100_000)]]
    iy: list[Annotated[int, Meta(ge=-100_000, le=100_000)]]
    z_m: list[Metres]
    sigma_m: list[Annotated[float, Meta(ge=0.0, le=100.0)]]
    ground: list[bool]
    felt_walked_m: list[Annotated[float, Meta(ge=0.0, le=1e6)]]
    frame: MapFrame = "odometry"

    def __post_init__(self) -> None:
        _same_length(self, "ix", "iy", "z_m", "sigma_m", "ground", "felt_walked_m")


class SimTruth(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Simulator ground truth. For scoring and the dashboard only: the gait never reads it."""

    robot: RobotName
    stamp_ns: Stamp
    p_world_body_m: Vec3
    q_world_body: Quat  # w, x, y, z
    p_world_foot_m: Feet
    foot_contact: Six
    terrain_height_m: Metres  # terrain under the body centre
    p_world_cog_m: Vec3 | None = None  # the whole robot's centre of gravity
    # Each servo's drive as a fraction of its stall torque at the supply (signed; what
    # Present Load estimates), in the robot file's joint order. None: not given.
    servo_load: list[Annotated[float, Meta(ge=-1.0, le=1.0)]] | None = None
    # Per leg, where a part of it other than its foot (a shin on an edge) touches the ground:
    # the mean of those contacts; None where none does. None as a whole: not given.
    p_world_shin_m: Annotated[list[Vec3 | None], Meta(min_length=6, max_length=6)] | None = None


class WalkCommand(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """What a person (or a script) asks of the gait: speeds in the body frame (x forward,
    y left) and a turn rate (+ = left, counter-clockwise seen from above). The gait follows
    the latest; when none newer has come within `deadline_ms` it stops (finishing the
    step). `stamp_ns` is the sender's clock (not the robot's): for logs only."""

    robot: RobotName
    stamp_ns: Stamp
    seq: Annotated[int, Meta(ge=0)]
    mode: WalkMode
    forward_m_s: Annotated[float, Meta(ge=-MAX_WALK_SPEED_M_S, le=MAX_WALK_SPEED_M_S)] = 0.0
    sideways_m_s: Annotated[float, Meta(ge=-MAX_WALK_SPEED_M_S, le=MAX_WALK_SPEED_M_S)] = 0.0
    turn_deg_s: Annotated[float, Meta(ge=-MAX_TURN_DEG_S, le=MAX_TURN_DEG_S)] = 0.0
    deadline_ms: Annotated[int, Meta(ge=50, le=5000)] = 500
    sender: Annotated[str, Meta(max_length=64)] = ""


class EStop(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Emergency stop for the servo bridge: engage (True) latches it, release (False)
    unlatches it. `sender` names who, for the event log."""

    robot: RobotName
    stamp_ns: Stamp
    engage: bool
    sender: Annotated[str, Meta(max_length=64)] = ""


class BridgeSafety(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The servo bridge's safety state, on each change and once a second: what it does
    with commands now, and why (the e-stop's sender, the deadman's silence)."""

    robot: RobotName
    stamp_ns: Stamp
    state: SafetyState
    detail: str = ""
    changes: Annotated[int, Meta(ge=0)] = 0  # state changes so far


MESSAGE_TYPES: dict[str, type[msgspec.Struct]] = {
    t.__name__: t for t in (ServoState, ServoCommand, FootState, LevelingRequest, LevelingResult, GaitStatus,
                            GaitEvent, AttitudeEstimate, TouchdownSignals, TerrainMap, SimTruth, WalkCommand,
                            EStop, BridgeSafety)
}
