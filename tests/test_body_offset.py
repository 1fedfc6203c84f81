"""The body offset of the adaptive gait's leveling (paper section 4): geometry, and what the
gait hands the leveler. Pure: a scripted Feedback, no simulator."""

import math
from dataclasses import replace

import numpy as np
import pytest

from robot import load_robot
from services.gait import AdaptiveGait, GaitConfig
from services.gait.config import parse_body_offset
from services.gait.servo_io import Feedback
from services.leveling import fit_plane, level

ROBOT = load_robot()


def leveled_gait(mode: str, metres: float = 0.0, slope_deg: float = 0.0):
    """A gait at the moment of leveling, its feet on a plane tilted slope_deg nose-up in the
    body frame, its attitude estimate already that tilted (as after walking onto a slope)."""
    cfg = replace(GaitConfig(), body_offset_mode=mode, body_offset_m=metres)
    calls = []

    def leveler(feet, h, support):
        calls.append(np.asarray(support).copy())
        return level(feet, h, support)

    g = AdaptiveGait(ROBOT, leveler, cfg)
    feet = ROBOT.stance_feet()
    feet[:, 2] += feet[:, 0] * math.tan(math.radians(slope_deg))  # the plane in the body frame
    g.goal = feet.copy()
    g.odometry.start(feet)
    fb = Feedback(stamp_ns=1, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)), load=np.zeros((6, 3)),
                  p_body_foot_m=feet, read_ns=np.zeros((6, 3), dtype=int))
    g._start_level(0.0, fb)
    return g, feet, calls


def test_offset_off_is_eq7_exactly():
    g, feet, _ = leveled_gait("off", slope_deg=12.0)
    lev = level(feet, 0.1)
    assert np.array_equal(g.feet_to, feet @ lev.rotation - lev.translation)
    assert np.array_equal(g.offset_xy, np.zeros(2))


@pytest.mark.parametrize("mode, metres", [("manual", 0.02), ("manual", -0.015), ("auto", 0.0)])
def test_offset_keeps_the_planes_orientation_and_height(mode, metres):
    g, feet, _ = leveled_gait(mode, metres, slope_deg=12.0)
    a, b, c = fit_plane(g.feet_to)
    assert abs(a) < 1e-9 and abs(b) < 1e-9          # still parallel to the plane
    assert c == pytest.approx(-0.1, abs=1e-9)         # still h above it
    d = g.offset_xy
    assert np.allclose(g.feet_to[:, :2].mean(axis=0), -d, atol=1e-12)  # the body d ahead of the feet's centre
    if mode == "manual":
        assert d == pytest.approx([metres, 0.0])


def test_auto_offset_is_uphill_by_h_tan_tilt():
    """On level ground the estimate is level, so after leveling onto a 12 deg plane the body
    is pitched 12 deg: the offset is 0.1 m * tan(12 deg) forward (uphill)."""
    g, _, _ = leveled_gait("auto", slope_deg=12.0)
    assert g.offset_xy[0] == pytest.approx(0.1 * math.tan(math.radians(12.0)), rel=1e-6)
    assert abs(g.offset_xy[1]) < 1e-9
    g, _, _ = leveled_gait("auto", slope_deg=-12.0)
    assert g.offset_xy[0] == pytest.approx(-0.1 * math.tan(math.radians(12.0)), rel=1e-6)
    g, _, _ = leveled_gait("auto", slope_deg=35.0)  # clamped
    assert g.offset_xy[0] == pytest.approx(GaitConfig().body_offset_max_m)


def test_the_leveler_gets_the_feet_on_the_ground():
    g, feet, calls = leveled_gait("off")
    assert calls[-1].tolist() == [True] * 6
    g.contact[2] = False  # a foot that found no ground
    g._start_level(0.0, Feedback(stamp_ns=2, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)),
                                 load=np.zeros((6, 3)), p_body_foot_m=feet, read_ns=np.zeros((6, 3), dtype=int)))
    assert calls[-1].tolist() == [True, True, False, True, True, True]


@pytest.mark.parametrize("text, want", [("off", ("off", 0.0)), ("auto", ("auto", 0.0)), ("0.02", ("manual", 0.02)),
                                        (" AUTO ", ("auto", 0.0)), ("-0.01", ("manual", -0.01))])
def test_body_offset_flag(text, want):
    assert parse_body_offset(text) == want


@pytest.mark.parametrize("text, message", [("forward", "must be off, auto or metres"), ("0.2", "within -0.05..0.05"),
                                           ("nan", "within -0.05..0.05")])
def test_body_offset_flag_refuses(text, message):
    with pytest.raises(ValueError, match=message):
        parse_body_offset(text)
