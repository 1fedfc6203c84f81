"""The physical pace limit (robot.pace_limit): the fastest statically stable flat-ground
walk the legs' reach and the AX-12A's torque-speed line allow, per number of legs in flight."""

import pytest

from robot.pace_limit import PaceLimit, pace_limit
from services.gait.adaptive import GROUPS


@pytest.fixture(scope="module")
def limits(robot) -> dict[int, PaceLimit]:
    return {k: pace_limit(robot, g, 11.1) for k, g in GROUPS.items()}


def test_fewer_feet_down_walk_faster(limits):
    """A smaller duty factor moves the body more per swing: the limit rises from one leg
    in flight to two to three, each duty factor the groups' own."""
    assert [limits[k].duty_factor for k in (1, 2, 3)] == pytest.approx([5 / 6, 2 / 3, 1 / 2])
    assert limits[1].speed_m_s < limits[2].speed_m_s < limits[3].speed_m_s
    # far above what the gaits walk: the tripod reference at its 8.9 cm/s, the ripple at ~1-2
    assert limits[3].speed_m_s > 0.089 and limits[1].speed_m_s > 0.02


def test_the_limit_is_the_wave_gait_law_at_its_binding_constraint(limits):
    for lim in limits.values():
        by_swing = lim.stride_m * (1 - lim.duty_factor) / (lim.duty_factor * lim.swing_time_s)
        assert lim.speed_m_s <= by_swing * (1 + 1e-9)
        if lim.bound == "swing":
            assert lim.speed_m_s == pytest.approx(by_swing)
        assert 0 < lim.stride_m <= lim.max_stride_m


def test_a_weaker_supply_lowers_the_limit(robot, limits):
    """No-load speed and stall torque follow the supply voltage: so does the limit."""
    low = pace_limit(robot, GROUPS[3], 9.0)
    assert low.speed_m_s < limits[3].speed_m_s and low.swing_time_s > limits[3].swing_time_s


def test_groups_must_partition_the_legs(robot):
    with pytest.raises(ValueError, match="every leg once"):
        pace_limit(robot, ((0, 1), (2, 3)), 11.1)
    with pytest.raises(ValueError, match="as many legs"):
        pace_limit(robot, ((0, 1, 2, 3), (4, 5)), 11.1)
