"""The adaptive gait on steep ground (GaitConfig's steep_* and stance_squeeze_m): from the
legs' own tilt estimate, the stance feet are drawn in and the leveling is gentler; and the
climb of slope:24 at friction 0.5 that this makes. Pure gait tests with a scripted estimate,
then the simulated walks."""

import math
from dataclasses import replace

import numpy as np
import pytest

from robot import ax12a, load_robot
from robot.kinematics import ik
from schemas import ServoState
from services.gait import AdaptiveGait, GaitConfig

ROBOT = load_robot()
SQUEEZE_M = GaitConfig().stance_squeeze_m


def tilted_gait(tilt_deg: float, cfg: GaitConfig | None = None, roll: bool = False) -> AdaptiveGait:
    """A gait walking (phase swing of leg 2), its attitude estimate pitched (or rolled)
    tilt_deg."""
    g = AdaptiveGait(ROBOT, cfg or GaitConfig())
    c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    g.odometry.R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) if roll else \
        np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    g.goal = ROBOT.stance_feet()
    g.phase, g.leg, g.flying = "swing", 2, [2]
    g.contact[:] = True
    g.contact[2] = False
    return g


@pytest.mark.parametrize("tilt_deg, weight", [(0.0, 0.0), (10.0, 0.0), (17.0, 0.0), (19.5, 0.5), (22.0, 1.0),
                                              (30.0, 1.0)])
def test_steep_ground_fades_in_from_17_to_22_degrees_of_estimated_tilt(tilt_deg, weight):
    for t in (tilt_deg, -tilt_deg):  # nose up or down, and the same as a roll either way
        assert tilted_gait(t).steep_weight() == pytest.approx(weight)
        assert tilted_gait(t, roll=True).steep_weight() == pytest.approx(weight)


@pytest.mark.parametrize("tilt_deg, part", [(24.0, 1.0), (19.5, 0.5)])
def test_stance_feet_are_drawn_toward_the_body_on_steep_ground(tilt_deg, part):
    g = tilted_gait(tilt_deg)
    feet = g.commanded_feet()
    moved = g.goal - feet
    assert np.array_equal(g.goal, ROBOT.stance_feet())  # the plan itself is untouched
    for i in range(6):
        if i == 2:  # the swinging leg goes where it is sent
            assert np.array_equal(feet[i], g.goal[i])
            continue
        outward = g.goal[i, :2] / np.linalg.norm(g.goal[i, :2])
        assert moved[i, 2] == 0.0
        assert np.linalg.norm(moved[i, :2]) == pytest.approx(part * SQUEEZE_M)
        assert moved[i, :2] @ outward == pytest.approx(part * SQUEEZE_M)  # straight in, not sideways


def test_nothing_is_squeezed_below_the_steep_tilt_standing_up_sitting_or_switched_off():
    g = tilted_gait(15.0)
    assert g.commanded_feet() is g.goal
    for phase in ("stand", "sit"):
        g = tilted_gait(24.0)
        g.phase = phase
        assert g.commanded_feet() is g.goal
    g = tilted_gait(24.0, replace(GaitConfig(), stance_squeeze_m=0.0))
    assert g.commanded_feet() is g.goal


@pytest.mark.parametrize("phase", ["lift", "swing", "depress", "replant"])
def test_the_leg_that_moves_on_its_own_is_never_squeezed_even_if_believed_down(phase):
    """The gait clears the moving leg's contact as it lifts; this holds without that."""
    g = tilted_gait(24.0)
    g.phase, g.leg, g.flying = phase, 3, [3]
    g.contact[:] = True
    feet = g.commanded_feet()
    assert np.array_equal(feet[3], g.goal[3])
    assert all(not np.array_equal(feet[i], g.goal[i]) for i in (0, 1, 2, 4, 5))


def test_a_foot_believed_in_the_air_or_being_pressed_is_not_squeezed():
    g = tilted_gait(24.0)
    g.phase = "press"
    g.contact[4] = False  # pressed feet are not believed down until their load reads
    feet = g.commanded_feet()
    assert np.array_equal(feet[4], g.goal[4]) and not np.array_equal(feet[0], g.goal[0])


class _FarSqueeze(AdaptiveGait):
    """A gait whose additions put leg 0 out of reach (the seam GaitBase.tick guards)."""

    def commanded_feet(self) -> np.ndarray:
        feet = self.goal.copy()
        feet[0, :2] *= 3.0
        feet[1, :2] -= 0.001 * feet[1, :2] / np.linalg.norm(feet[1, :2])
        return feet


def test_a_squeezed_foot_out_of_reach_goes_where_the_plan_says():
    g = _FarSqueeze(ROBOT)
    g.tick(_state())
    g.phase = "hold"  # holds its goal: the plan does not move this tick
    g.motion = replace(g.motion, mode="stand")
    g.goal[0, 0] += 0.002  # the plan moved leg 0 since the last command (as fast as its servos follow)
    out = g.tick(_state())
    sent = g.commanded_feet()
    sent[0] = g.goal[0]  # leg 0 at the plan's target, the others (leg 1 moved) as added
    assert out.command.goal_ticks == _ticks(ik(ROBOT, sent))
    assert out.command.goal_ticks[3:6] != _ticks(ik(ROBOT, g.goal))[3:6]
    assert not [e for e in out.events if e.kind == "unreachable"]  # the plan asked for nothing out of reach


def _ticks(q: np.ndarray) -> list[int]:
    return np.clip(ax12a.angle_to_ticks(np.asarray(q).reshape(-1), ROBOT.directions, ROBOT.zero_offsets_rad),
                   0, 1023).tolist()


def _state() -> ServoState:
    """The robot standing in its stance, as its servos would report it."""
    ticks = _ticks(ik(ROBOT, ROBOT.stance_feet()))
    return ServoState(robot="phantomx", stamp_ns=0, ids=ROBOT.servo_ids.tolist(), position_ticks=ticks,
                      speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18, temperature_c=[38] * 18,
                      read_ns=[0] * 18)


def test_the_servos_are_sent_the_squeezed_feet():
    """Through tick(): the command's goal ticks are the squeezed feet's, not the plan's."""
    g = tilted_gait(24.0)
    g.phase = "hold"  # holds its goal: the plan does not move this tick
    g.motion = replace(g.motion, mode="stand")
    out = g.tick(_state())
    assert out.command.goal_ticks == _ticks(ik(ROBOT, g.commanded_feet()))
    assert out.command.goal_ticks != _ticks(ik(ROBOT, g.goal))


@pytest.mark.parametrize("tilt_deg, accel", [(12.0, 1.0), (19.5, 0.65), (24.0, 0.3)])
def test_the_leveling_grows_gentler_on_steep_ground(tilt_deg, accel):
    """Peak acceleration (smoothstep: 6 d / T^2) 1 m/s^2 on a tilt, falling to 0.3 m/s^2 from
    17 to 22 degrees."""
    g = tilted_gait(tilt_deg)
    for move_m in (0.01, 0.03):
        assert g.level_time(move_m) == pytest.approx(math.sqrt(6 * move_m / accel))


@pytest.mark.parametrize("changes, message", [
    ({"steep_from_deg": 22.0}, "got 22.0 and 22.0"),
    ({"steep_full_deg": 95.0}, "got 17.0 and 95.0"),
    ({"steep_from_deg": math.nan}, "got nan and 22.0"),
    ({"stance_squeeze_m": 0.02}, "stance_squeeze_m"),
    ({"stance_squeeze_m": -0.001}, "stance_squeeze_m"),
    ({"steep_level_accel_m_s2": 0.0}, "steep_level_accel_m_s2"),
])
def test_steep_settings_refuse_nonsense(changes, message):
    with pytest.raises(ValueError, match=message):
        replace(GaitConfig(), **changes)


@pytest.mark.slow
def test_the_adaptive_gait_climbs_24_degrees_at_friction_half_only_with_the_steep_stance():
    """slope:24 at friction 0.5 needs 89 % of the feet's friction to hold the robot still.
    Measured before: every foot slid down in every phase, and the walk stalled at 0.54 m.
    With the stance drawn in and the leveling gentler it climbs the metre (about 260 s of
    the 280 s budget, on servos at 12 V); without them it does not. At a 3S pack's nominal
    11.1 V the servos are 7.5 % weaker and the metre takes longer than the budget
    (docs/tuning.md, "The steep-ground stance")."""
    from blindhex.experiment import default_config
    from tests.parallel import side_by_side, walk_result
    walk = {"terrain": "slope:24", "gait": "adaptive", "friction": 0.5, "voltage_v": 12.0}
    steep, plain = side_by_side(walk_result, [walk, {**walk, "cfg": replace(
        default_config("adaptive"), stance_squeeze_m=0.0, steep_level_accel_m_s2=1.0)}])
    assert steep.success, steep
    assert steep.min_stability_margin_m > 0.0 and steep.min_support_legs >= 3, steep
    assert not plain.success and plain.distance_m < 0.7, plain
