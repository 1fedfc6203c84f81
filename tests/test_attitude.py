"""The legs' own attitude estimate (no IMU) and the body offset set from it, on scripted feet."""

import math

import numpy as np
import pytest

from robot import load_robot
from robot.kinematics import cog_body, ik
from services.gait.attitude import LegOdometry, pitch_roll_deg, rigid_fit, up_from_pitch_roll, uphill_offset_m

ROBOT = load_robot()


def rot_y(pitch_rad: float) -> np.ndarray:
    """Nose up by pitch_rad (x toward +z): the convention of pitch_roll_deg."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rot_x(roll_rad: float) -> np.ndarray:
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_pitch_roll_conventions_round_trip():
    for p, r in [(20.0, 0.0), (-15.0, 5.0), (3.0, -30.0)]:
        R = rot_y(math.radians(p)) @ rot_x(math.radians(r))
        assert pitch_roll_deg(R) == pytest.approx((p, r), abs=1e-9)
        assert np.allclose(up_from_pitch_roll(p, r), R[2], atol=1e-12)


def test_rigid_fit_recovers_a_motion_and_refuses_a_line():
    rng = np.random.default_rng(0)
    p = rng.normal(0, 0.1, (5, 3))
    R = rot_x(0.3) @ rot_y(-0.2)
    t = np.array([0.1, -0.2, 0.05])
    r, tt, rms = rigid_fit(p, p @ R.T + t)
    assert np.allclose(r, R) and np.allclose(tt, t) and rms < 1e-12
    with pytest.raises(ValueError, match="one line"):
        line = np.outer(np.arange(4.0), [1.0, 0.5, 0.0])
        rigid_fit(line, line)


def climb(slope_deg: float, steps: int, noise_m: float, seed: int = 0) -> LegOdometry:
    """A body walking up a plane of slope_deg, one foot at a time, its pitch turning from 0
    to the slope over the first steps, as the gait's leveling does; feet measured in the
    body frame with noise_m of readout noise. The odometry sees only those measurements."""
    rng = np.random.default_rng(seed)
    th = math.radians(slope_deg)
    n_slope = np.array([-math.sin(th), 0.0, math.cos(th)])
    stance = load_robot().stance_feet()

    def on_plane(xy: np.ndarray) -> np.ndarray:
        return np.column_stack([xy, xy[:, 0] * math.tan(th)])

    body_x = 0.0
    feet_w = on_plane(stance[:, :2])
    odo = LegOdometry()

    def measure(R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return (feet_w - p) @ R + rng.normal(0, noise_m, (6, 3))

    pose = (np.eye(3), np.array([0.0, 0.0, 0.1]))
    feet_w = stance + pose[1]
    feet_w[:, 2] = 0.0
    odo.start(measure(*pose))
    down = np.ones(6, dtype=bool)
    for k in range(steps):
        leg = k % 6
        odo.release(leg)
        down[leg] = False
        body_x += 0.01
        pitch = th * min(1.0, (k + 1) / 24)
        R = rot_y(pitch)
        p = np.array([body_x, 0.0, body_x * math.tan(th)]) + 0.1 * n_slope
        new = on_plane((stance[leg, :2] + [body_x + 0.03, 0.0])[None])[0]
        feet_w[leg] = new
        down[leg] = True
        odo.update(measure(R, p), down)  # touchdown
        odo.update(measure(R, p), down)  # after the leveling
        pose = (R, p)
    return odo


@pytest.mark.parametrize("slope_deg", [0.0, 10.0, 20.0, -20.0])
def test_odometry_finds_the_slope_from_the_feet(slope_deg):
    odo = climb(slope_deg, 60, noise_m=0.0)
    att = odo.attitude()
    assert att.pitch_deg == pytest.approx(slope_deg, abs=1e-6)
    assert att.roll_deg == pytest.approx(0.0, abs=1e-6)


def test_odometry_with_readout_noise_stays_near_and_says_how_near():
    """0.5 mm of noise on every measured foot (the readout's half-tick sigma at a 0.1-0.2 m
    lever): within 3 deg after 100 leg steps (about 1 m), and within 3 of its own sigma."""
    errs = []
    for seed in range(5):
        att = climb(20.0, 100, noise_m=0.0005, seed=seed).attitude()
        errs.append(att.pitch_deg - 20.0)
        assert abs(att.pitch_deg - 20.0) < 3.0
        assert abs(att.pitch_deg - 20.0) < 3 * att.sigma_deg + 0.2
        assert att.sigma_deg > 0
    assert np.std(errs) > 0  # the noise reached the estimate (the test can fail)


def test_fewer_than_three_anchored_feet_keep_the_pose():
    odo = LegOdometry()
    feet = load_robot().stance_feet()
    odo.start(feet)
    for leg in range(4):
        odo.release(leg)
    before = odo.attitude()
    moved = feet @ rot_y(0.3).T
    after = odo.update(moved, np.array([False] * 4 + [True] * 2))
    assert after.pitch_deg == before.pitch_deg and odo.feet_used == 2


@pytest.mark.parametrize("gain", [1.0, 0.25])
def test_lean_turns_the_estimate_toward_a_measured_vertical_and_it_stays(gain):
    """The odometry believes the body level; the servos weigh a vertical 6 deg nose-up and
    2 deg left-up. Leaning turns the estimate that part of the way (gain 1: all of it),
    yaw untouched; the anchored feet turn with it, so the next fit of the same feet keeps
    the correction instead of undoing it."""
    feet = ROBOT.stance_feet()
    odo = LegOdometry()
    odo.start(feet)
    measured = up_from_pitch_roll(6.0, 2.0)
    angle = odo.lean(measured, gain, math.radians(1.5))
    assert math.degrees(angle) == pytest.approx(math.hypot(6.0, 2.0), abs=0.02)
    v = odo.R @ measured                         # the measured vertical, in the estimate's world
    left = math.degrees(math.acos(min(1.0, v[2])))
    assert left == pytest.approx((1.0 - gain) * math.degrees(angle), abs=1e-6)
    if gain == 1.0:
        assert odo.attitude().pitch_deg == pytest.approx(6.0, abs=1e-6)
        assert odo.attitude().roll_deg == pytest.approx(2.0, abs=1e-6)
    assert odo.R[1, 0] == pytest.approx(odo.R[0, 1], abs=1e-12)   # about a level axis: no yaw
    before = odo.attitude()
    after = odo.update(feet, np.ones(6, dtype=bool))
    assert after.pitch_deg == pytest.approx(before.pitch_deg, abs=1e-9)
    assert after.roll_deg == pytest.approx(before.roll_deg, abs=1e-9)


@pytest.mark.parametrize("slope_deg, roll_deg", [(20.0, 0.0), (-10.0, 0.0), (0.0, 15.0), (10.0, -10.0), (30.0, 0.0)])
def test_uphill_offset_puts_the_centre_of_gravity_over_the_feet(slope_deg, roll_deg):
    """Body parallel to the feet's plane, h above it: with the body shifted by the offset
    (the feet by minus it), the robot's centre of gravity, legs and all, lies on the
    vertical through the feet's centre. The legs stay with the feet, so the body goes
    further than h*tan(tilt), the shift that would do for a body carrying all the mass."""
    up = up_from_pitch_roll(slope_deg, roll_deg)
    feet = ROBOT.stance_feet()
    d = uphill_offset_m(ROBOT, feet, np.ones(6, dtype=bool), up, 1.0)
    shifted = feet - np.array([d[0], d[1], 0.0])
    assert_cog_over(shifted, np.ones(6, dtype=bool), up)
    h_tan = 0.1 * math.tan(math.radians(math.degrees(math.acos(up[2]))))
    assert np.hypot(*d) > 1.2 * h_tan
    if slope_deg > 0:
        assert d[0] > 0  # uphill is forward when the nose is up
    if roll_deg > 0:
        assert d[1] > 0  # and left when the left side is up


def cog_miss(feet: np.ndarray, on: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Where the vertical `up` through the robot's centre of gravity (legs reaching `feet`)
    meets the height of the centre of the feet `on`, less that centre (x, y), worked out
    here on its own."""
    cog = cog_body(ROBOT, ik(ROBOT, feet))
    centre = feet[on].mean(axis=0)
    hit = cog - up * (cog[2] - centre[2]) / up[2]
    return hit[:2] - centre[:2]


def assert_cog_over(feet: np.ndarray, on: np.ndarray, up: np.ndarray) -> None:
    """The robot's centre of gravity on the vertical through the feet's centre, within 0.1 mm."""
    assert np.allclose(cog_miss(feet, on, up), 0.0, atol=1e-4), cog_miss(feet, on, up)


@pytest.mark.parametrize("slope_deg", [0.0, 15.0, -20.0])
def test_uphill_offset_undoes_the_tilt_alone_whatever_the_feet(slope_deg):
    """Feet off the symmetric stance and one of them left out of the support: the shifted
    centre of gravity misses the centre of the feet in support, along the vertical, by what
    it missed it straight down the body's z axis before the shift (the feet's own asymmetry
    is eq. 7's business); on level ground, then, there is no shift."""
    rng = np.random.default_rng(3)
    feet = ROBOT.stance_feet() + rng.normal(0.0, 0.01, (6, 3)) * [1.0, 1.0, 0.0]
    on = np.array([True, True, False, True, True, True])
    up = up_from_pitch_roll(slope_deg, 5.0)
    d = uphill_offset_m(ROBOT, feet, on, up, 1.0)
    before = cog_body(ROBOT, ik(ROBOT, feet))[:2] - feet[on, :2].mean(axis=0)
    assert np.allclose(cog_miss(feet - np.array([d[0], d[1], 0.0]), on, up), before, atol=1e-4)
    assert np.hypot(*before) > 1e-3  # the feet's asymmetry is there to leave alone
    level = uphill_offset_m(ROBOT, feet, on, np.array([0.0, 0.0, 1.0]), 1.0)
    assert np.allclose(level, 0.0, atol=1e-12)


def test_uphill_offset_is_clamped():
    feet, on = ROBOT.stance_feet(), np.ones(6, dtype=bool)
    d = uphill_offset_m(ROBOT, feet, on, up_from_pitch_roll(30.0, 0.0), 0.04)
    assert np.hypot(*d) == pytest.approx(0.04)
    assert np.allclose(uphill_offset_m(ROBOT, feet, on, up_from_pitch_roll(88.0, 0.0), 0.04), 0.0)
