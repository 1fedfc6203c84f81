"""The attitude estimate leans toward the vertical the servos weigh: while a leg swings,
the stance feet's forces (Present Load through each leg's Jacobian, the legs' own weight
taken out) add up to the robot's weight pushed back up. Pure: scripted Feedback whose
loads are what a known slope asks of the servos; no simulator."""

from dataclasses import replace

import numpy as np
import pytest
from gait_helpers import standing_gait

from robot import ax12a, load_robot
from robot.kinematics import GRAVITY_M_S2, ik, jacobian, leg_gravity_torques, total_mass_kg
from services.gait import AdaptiveGait, GaitConfig
from services.gait.attitude import up_from_pitch_roll
from services.gait.servo_io import Feedback

ROBOT = load_robot()
TRUE_PITCH_DEG = 8.0  # the ground's slope; the estimate starts level (as after a drift)


def standing(cfg: GaitConfig) -> AdaptiveGait:
    """A gait on five feet of a slope it believes level, leg 0 in the air."""
    g = standing_gait(cfg)
    g._felt_ground = lambda fb, i: True  # the detector's verdict (tests/test_touchdown.py tests it)
    return g


def swing_and_land(g: AdaptiveGait, weight_scale: float = 1.0) -> float:
    """Leg 0 swings 3 cm forward 5 cm up over the five feet and touches down (the detector's
    verdict given): each stance foot is pushed up along the true vertical by a fifth of the
    robot's weight (times weight_scale), the servos holding that and their legs' own weight.
    Returns the pitch estimated after the touchdown."""
    feet = ROBOT.stance_feet()
    g.leg, g.flying = 0, [0]
    g.contact[0] = False
    g.odometry.release(0)
    g.p_from[0], g.p_to[0] = feet[0] + [0.0, 0.0, 0.05], feet[0] + [0.03, 0.0, 0.05]
    t0 = g.touchdowns * 1_000_000_000
    g._begin("swing", t0 * 1e-9)
    up = up_from_pitch_roll(TRUE_PITCH_DEG, 0.0)
    for k in range(1, 45):
        p = g.goal.copy()
        q = ik(ROBOT, p)
        force = np.zeros((6, 3))
        force[1:] = up * weight_scale * total_mass_kg(ROBOT) * GRAVITY_M_S2 / 5
        torque = -np.einsum("lij,li->lj", jacobian(ROBOT, q), force) - leg_gravity_torques(ROBOT, q, up)
        t = t0 + k * 10_000_000
        fb = Feedback(stamp_ns=t, q_rad=q, speed_rad_s=np.zeros((6, 3)), load=torque / ax12a.STALL_TORQUE_NM,
                      p_body_foot_m=p, read_ns=np.full((6, 3), t))
        g.plan(t * 1e-9, fb)  # swing, then (past swing_time) depress: the touchdown
        if g.phase == "level":
            break
    assert g.phase == "level"
    return g.odometry.attitude().pitch_deg


@pytest.mark.parametrize("lean", [0.2, 1.0])
def test_swings_weigh_the_slope_and_the_estimate_leans_to_it(lean):
    """One swing turns the estimate about `lean` of the way (a little less: the legs' own
    weight is taken out about the estimate's vertical, still the wrong one); swing by swing
    it goes all the way."""
    g = standing(replace(GaitConfig(), gravity_lean=lean))
    first = swing_and_land(g)
    assert 0.6 * lean * TRUE_PITCH_DEG < first <= lean * TRUE_PITCH_DEG + 1e-9
    for _ in range(40 if lean < 1 else 4):
        pitch = swing_and_land(g)
    assert pitch == pytest.approx(TRUE_PITCH_DEG, abs=0.1)


def test_no_lean_is_leg_odometry_alone():
    g = standing(replace(GaitConfig(), gravity_lean=0.0))
    assert swing_and_land(g) == pytest.approx(0.0, abs=1e-9)


def test_forces_that_do_not_add_up_to_the_robots_weight_are_no_sample():
    """Twice the weight (a leg driving against the ground, a foot slipping): not gravity."""
    g = standing(replace(GaitConfig(), gravity_lean=1.0))
    assert swing_and_land(g, weight_scale=2.0) == pytest.approx(0.0, abs=1e-9)


def test_config_refuses_a_lean_outside_0_to_1():
    with pytest.raises(ValueError, match="gravity_lean"):
        GaitConfig(gravity_lean=1.5)
