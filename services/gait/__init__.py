"""Gait planner: adaptive (tactile + leveling) and regular ripple gaits. Sees servo
feedback only: no simulator, no ground truth (tests/test_gait_blind.py keeps it so)."""

from schemas.messages import GAIT_NAMES  # one definition: the wire's
from services.gait.adaptive import AdaptiveGait, Leveler
from services.gait.config import GaitConfig, TouchdownConfig
from services.gait.planner import GaitBase, GaitOutput
from services.gait.regular import RegularGait
from services.gait.touchdown import TouchdownDetector


def make_gait(name: str, robot, cfg: GaitConfig, leveler: Leveler | None = None) -> GaitBase:
    """The gait by name; the adaptive one needs its leveler (in-process solver or query)."""
    if name == "adaptive":
        if leveler is None:
            raise ValueError("the adaptive gait needs a leveler")
        return AdaptiveGait(robot, leveler=leveler, cfg=cfg)
    if name == "regular":
        return RegularGait(robot, cfg)
    raise ValueError(f"unknown gait {name!r} (known: {', '.join(GAIT_NAMES)})")


__all__ = ["GAIT_NAMES", "make_gait", "AdaptiveGait", "GaitBase", "GaitConfig", "GaitOutput", "Leveler", "RegularGait",
           "TouchdownConfig", "TouchdownDetector"]
