"""The robot description shared by every service: geometry, servo map, limits, kinematics."""

from robot.description import JOINTS, Leg, Robot, load_robot

__all__ = ["JOINTS", "Leg", "Robot", "load_robot"]
