"""Gait planner: adaptive (tactile + leveling) and regular ripple gaits. Sees servo
feedback only: no simulator, no ground truth (tests/test_gait_blind.py keeps it so)."""

from robot import Robot
from schemas import ServoState
from schemas.messages import GAIT_NAMES  # one definition: the wire's
from services.gait.adaptive import AdaptiveGait, LevelingReply
from services.gait.config import GaitConfig, TouchdownConfig
from services.gait.planner import GaitBase, GaitOutput
from services.gait.regular import RegularGait, TripodGait
from services.gait.touchdown import TouchdownDetector
from services.leveling import level


def make_gait(name: str, robot: Robot, cfg: GaitConfig) -> GaitBase:
    """The gait by name."""
    if name == "adaptive":
        return AdaptiveGait(robot, cfg=cfg)
    if name == "regular":
        return RegularGait(robot, cfg)
    if name == "tripod":
        return TripodGait(robot, cfg)
    raise ValueError(f"unknown gait {name!r} (known: {', '.join(GAIT_NAMES)})")


def tick_inline(gait: GaitBase, state: ServoState) -> GaitOutput:
    """One tick with its leveling request, if any, solved in this process at once: the
    answer is there for the next tick, as the leveling service's is over the in-memory
    transport. For tests and benches that run a gait without services."""
    out = gait.tick(state)
    if out.leveling is not None:
        req = out.leveling
        reply: LevelingReply
        try:
            reply = level(req.p_body_foot_m, req.height_m, req.support)
        except ValueError as e:
            reply = e
        gait.leveled(req.request_id, reply)
    return out


__all__ = ["GAIT_NAMES", "make_gait", "tick_inline", "AdaptiveGait", "GaitBase", "GaitConfig", "GaitOutput",
           "LevelingReply", "RegularGait", "TouchdownConfig", "TripodGait", "TouchdownDetector"]
