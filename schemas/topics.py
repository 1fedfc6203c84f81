"""Topics: one zenoh key (under hexapod/<robot>/) bound to one message type, defined once."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

import msgspec

from schemas.messages import (AttitudeEstimate, BridgeSafety, EStop, FootState, GaitEvent, GaitStatus, LevelingRequest,
                              LevelingResult, ServoCommand, ServoState, SimTruth, TerrainMap, TouchdownSignals,
                              WalkCommand)

ROOT = "hexapod"


M = TypeVar("M", bound=msgspec.Struct)


@dataclass(frozen=True)
class Topic(Generic[M]):
    suffix: str
    kind: type[M]
    rate_hz: float  # nominal, at the 100 Hz control rate (0: on event)
    what: str
    control_loop: bool = False  # on the servo state -> command path: latency matters

    def key(self, robot: str) -> str:
        return f"{ROOT}/{robot}/{self.suffix}"


SERVO_STATE = Topic("servo/state", ServoState, 100.0, "registers 36..43 of all 18 servos, from the bridge", True)
SERVO_COMMAND = Topic("servo/command", ServoCommand, 100.0, "goal position and moving speed, from the gait", True)
SIM_TRUTH = Topic("sim/truth", SimTruth, 100.0, "simulator ground truth (sim backend only; never read by the gait)")
GAIT_STATUS = Topic("gait/status", GaitStatus, 100.0, "leg, phase, step and touchdown counts")
GAIT_FEET = Topic("gait/feet", FootState, 100.0, "the gait's feet: measured, goal, contact")
GAIT_EVENTS = Topic("gait/events", GaitEvent, 0.0, "touchdown, no_ground, leveled, leveling_failed, ...")
GAIT_ATTITUDE = Topic("gait/attitude", AttitudeEstimate, 0.0,
                      "the gait's own roll and pitch from its legs, and the body offset set from it")
GAIT_TOUCHDOWN = Topic("gait/touchdown", TouchdownSignals, 100.0,
                       "the touchdown detector's signals and thresholds while a foot descends (one leg's a tick)")
GAIT_MAP = Topic("gait/map", TerrainMap, 0.0,
                 "the tactile terrain map: ground and no-ground cells the feet felt, odometry frame")
LEVELING = Topic("leveling", LevelingRequest, 0.0, "queryable: LevelingRequest -> LevelingResult, once per step")
# Queries are invisible to subscribers: the leveling service publishes a copy of each
# request it answered and of its reply, for the recorder and the viewer.
LEVELING_REQUEST_LOG = Topic("leveling/request", LevelingRequest, 0.0, "copy of each leveling request answered")
LEVELING_RESULT_LOG = Topic("leveling/result", LevelingResult, 0.0, "copy of each leveling reply")

WALK_COMMAND = Topic("cmd/walk", WalkCommand, 10.0,
                     "speeds, turn rate and mode for the gait, from drive (a stand also ends a bridge's limp start)")
ESTOP = Topic("cmd/estop", EStop, 0.0, "engage the servo bridge's e-stop (engage=true), from estop")
# Its own key, so that an ACL can let anyone stop the robot and only an operator release it.
ESTOP_RELEASE = Topic("cmd/release", EStop, 0.0, "release the servo bridge's e-stop (engage=false), from estop --release")
BRIDGE_SAFETY = Topic("bridge/safety", BridgeSafety, 1.0, "the servo bridge's safety state: ok, estop, deadman, limp")

TOPICS = (SERVO_STATE, SERVO_COMMAND, SIM_TRUTH, GAIT_STATUS, GAIT_FEET, GAIT_EVENTS, GAIT_ATTITUDE, GAIT_TOUCHDOWN,
          GAIT_MAP, LEVELING, LEVELING_REQUEST_LOG, LEVELING_RESULT_LOG, WALK_COMMAND, ESTOP, ESTOP_RELEASE, BRIDGE_SAFETY)


def alive_key(robot: str, service: str = "*") -> str:
    """Liveliness token of a service (servo_bridge, gait, leveling, up, ...)."""
    return f"{ROOT}/{robot}/alive/{service}"


def topic_for_key(key: str, robot: str) -> Topic | None:
    for t in TOPICS:
        if t.key(robot) == key:
            return t
    return None
