"""Gait planner: adaptive (tactile + leveling) and regular ripple gaits. Sees servo
feedback only: no simulator, no ground truth (tests/test_gait_blind.py keeps it so)."""

from services.gait.adaptive import AdaptiveGait, Leveler
from services.gait.config import GaitConfig, TouchdownConfig
from services.gait.planner import GaitBase, GaitOutput
from services.gait.regular import RegularGait
from services.gait.touchdown import TouchdownDetector

__all__ = ["AdaptiveGait", "GaitBase", "GaitConfig", "GaitOutput", "Leveler", "RegularGait",
           "TouchdownConfig", "TouchdownDetector"]
