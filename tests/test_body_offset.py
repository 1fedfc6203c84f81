"""The body offset of the adaptive gait's leveling (paper section 4): geometry, and what the
gait asks the leveling. Pure: a scripted Feedback, no simulator, the solver called here."""

import math
from dataclasses import replace

import numpy as np
import pytest

from robot import load_robot
from robot.kinematics import cog_body, ik
from services.gait import AdaptiveGait, GaitConfig
from services.gait.config import parse_body_offset
from services.gait.servo_io import Feedback
from services.leveling import fit_plane, level

ROBOT = load_robot()


def leveled_gait(mode: str, metres: float = 0.0, slope_deg: float = 0.0, steps_m=None):
    """A gait at the moment of leveling, its feet on a plane tilted slope_deg nose-up in the
    body frame, its attitude estimate already that tilted (as after walking onto a slope).
    steps_m (6,): each foot that much higher besides (stairs, blocks)."""
    cfg = replace(GaitConfig(), body_offset_mode=mode, body_offset_m=metres)
    calls = []
    g = AdaptiveGait(ROBOT, cfg)
    feet = ROBOT.stance_feet()
    feet[:, 2] += feet[:, 0] * math.tan(math.radians(slope_deg))  # the plane in the body frame
    if steps_m is not None:
        feet[:, 2] += steps_m
    g.goal = feet.copy()
    g.odometry.start(feet)
    fb = Feedback(stamp_ns=1, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)), load=np.zeros((6, 3)),
                  p_body_foot_m=feet, read_ns=np.zeros((6, 3), dtype=int))
    level_now(g, fb, calls)
    return g, feet, calls


def level_now(g: AdaptiveGait, fb: Feedback, calls: list | None = None) -> None:
    """The gait asks for a leveling at this feedback; the solver answers at once; the next
    tick (the same feedback) takes the answer."""
    g._start_level(0.0, fb)
    req = g.awaiting
    assert req is not None and req.stamp_ns == fb.stamp_ns
    if calls is not None:
        calls.append(np.array(req.support))
    g.leveled(req.request_id, level(req.p_body_foot_m, req.height_m, req.support))
    g.plan(0.0, fb)
    assert g.awaiting is None and g.phase == "level"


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


def test_auto_offset_puts_the_centre_of_gravity_over_the_feet():
    """On level ground the estimate is level, so after leveling onto a 12 deg plane the body
    is pitched 12 deg: the offset moves it uphill (forward) until the robot's centre of
    gravity, legs and all, is on the vertical through the feet's centre: further than
    0.1 m * tan(12 deg), as the legs stay with the feet. Nose down, backward; on 35 deg,
    clamped."""
    for slope in (12.0, -12.0):
        g, feet, _ = leveled_gait("auto", slope_deg=slope)
        up = g.odometry.R[2] @ level(feet, 0.1).rotation  # the vertical in the body frame after
        cog = cog_body(ROBOT, ik(ROBOT, g.feet_to))
        centre = g.feet_to.mean(axis=0)
        hit = cog - up * (cog[2] - centre[2]) / up[2]
        assert np.allclose(hit[:2], centre[:2], atol=2e-4), (hit, centre)
        assert math.copysign(1.0, g.offset_xy[0]) == math.copysign(1.0, slope)
        assert abs(g.offset_xy[0]) > 1.2 * 0.1 * math.tan(math.radians(12.0))
        assert abs(g.offset_xy[1]) < 1e-9
    g, _, _ = leveled_gait("auto", slope_deg=35.0)  # clamped, or less while a foot is out of reach
    assert 0.0 < g.offset_xy[0] <= GaitConfig().body_offset_max_m + 1e-12


@pytest.mark.parametrize("rms_mm, weight", [(0.0, 1.0), (3.0, 1.0), (5.5, 0.5), (8.0, 0.0), (20.0, 0.0)])
def test_auto_offset_fades_off_a_plane(rms_mm, weight):
    """The feet of the last cycle off one plane (stairs, blocks): the automatic offset fades
    from full at 3 mm RMS to none at 8 mm; a manual offset does not."""
    step = off_plane(rms_mm / 1000)
    g, feet, _ = leveled_gait("auto", slope_deg=12.0, steps_m=step)
    assert g.plane_rms_m[-1] == pytest.approx(rms_mm / 1000, abs=1e-4)
    assert g.planar_weight() == pytest.approx(weight, abs=0.02)
    full, _, _ = leveled_gait("auto", slope_deg=12.0, steps_m=step * 1e-3)  # the same feet, nearly on a plane
    assert g.offset_xy[0] == pytest.approx(weight * full.offset_xy[0], abs=1e-3)
    g, _, _ = leveled_gait("manual", 0.02, slope_deg=12.0, steps_m=step)
    assert g.offset_xy == pytest.approx([0.02, 0.0])


def off_plane(rms_m: float) -> np.ndarray:
    """(6,) heights that put the stance feet rms_m RMS off their best-fit plane."""
    feet = ROBOT.stance_feet()
    a = np.column_stack([feet[:, 0], feet[:, 1], np.ones(6)])
    p = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    p -= a @ np.linalg.lstsq(a, p, rcond=None)[0]
    return p * rms_m / np.sqrt(np.mean(p ** 2))


def test_a_stair_edge_in_the_last_cycle_keeps_the_offset_faded():
    g, _, _ = leveled_gait("auto", slope_deg=12.0, steps_m=off_plane(0.01))
    planar = ROBOT.stance_feet()
    for k in range(6):  # five planar levelings after it: the rough one is still in the cycle
        level_now(g, Feedback(stamp_ns=3 + k, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)),
                              load=np.zeros((6, 3)), p_body_foot_m=planar, read_ns=np.zeros((6, 3), dtype=int)))
        assert (g.planar_weight() == 0.0) == (k < 5)


def test_the_leveling_request_names_the_feet_on_the_ground():
    g, feet, calls = leveled_gait("off")
    assert calls[-1].tolist() == [True] * 6
    g.contact[2] = False  # a foot that found no ground
    level_now(g, Feedback(stamp_ns=2, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)),
                          load=np.zeros((6, 3)), p_body_foot_m=feet, read_ns=np.zeros((6, 3), dtype=int)), calls)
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


@pytest.mark.parametrize("slope_deg, move_m, want_s", [
    (0.0, 0.01, 0.10),                          # level: level_min_time (1 cm at 0.15 m/s is less)
    (0.0, 0.03, 0.20),                          # level: 3 cm at level_speed
    (12.0, 0.01, math.sqrt(6 * 0.01 / 1.0)),    # tilted: peak acceleration 1 m/s^2 (smoothstep: 6 d / T^2)
    (12.0, 0.03, math.sqrt(6 * 0.03 / 1.0)),    # (steeper, less: test_steep)
])
def test_on_a_tilt_the_leveling_is_held_to_a_tenth_of_g(slope_deg, move_m, want_s):
    g, _, _ = leveled_gait("off", slope_deg=slope_deg)
    g.odometry.R = np.array(_tilted(slope_deg))  # the estimate says the body is that tilted
    assert g.level_time(move_m) == pytest.approx(want_s)
    peak = 6 * move_m / g.level_time(move_m) ** 2  # smoothstep's peak acceleration
    assert (peak <= 1.0 + 1e-9) if slope_deg else peak > 1.0


def _tilted(deg: float) -> list[list[float]]:
    """A rotation whose third row (the world's vertical, in the body frame) is tilted deg."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]
