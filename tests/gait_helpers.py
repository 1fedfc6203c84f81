"""A gait set up standing, for tests of its pieces without a walk."""

from robot import load_robot
from services.gait import AdaptiveGait, GaitConfig

ROBOT = load_robot("phantomx")


def standing_gait(cfg: GaitConfig) -> AdaptiveGait:
    """An adaptive gait standing on the robot's stance feet, all six believed down, its
    attitude estimate started there (level)."""
    g = AdaptiveGait(ROBOT, cfg)
    feet = ROBOT.stance_feet()
    g.goal = feet.copy()
    g.contact[:] = True
    g.dt_s = cfg.control_period_s
    g.odometry.start(feet)
    return g
