"""robot.crossing: the widest trench the legs and statics allow, and the deepest step down,
each checked against the reach and the support polygon on its own terms."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from robot.crossing import LOAD_FRACTION, cross_trench, deepest_step_down_m, holds, reach_heights_m, stance_strokes
from robot.kinematics import cog_body, ik
from robot.support import stability_margin_m


@pytest.fixture(scope="module")
def strokes(robot):
    return stance_strokes(robot)


def _check_plan(robot, strokes, c, floor_m=0.0):
    """Every state of the plan after a leg step: each foot outside the trench by a foot
    radius, holding where it stands, the centre of gravity inside the six feet."""
    r, h = robot.foot_radius_m, robot.stance_height_m
    home = robot.stance_feet()
    home[:, 1] = strokes.y_m
    cog = cog_body(robot, ik(robot, home))[:2]
    for body_x, feet in c.plan:
        x = np.asarray(feet)
        assert np.all((x <= -r + 1e-9) | (x >= c.width_m + r - 1e-9)), (body_x, feet)
        rel = np.c_[x - body_x, strokes.y_m, np.full(6, -h)]
        assert holds(robot, rel).all(), (body_x, feet)
        assert stability_margin_m(cog, rel[:, :2]) >= floor_m
    assert min(c.plan[-1][1]) >= c.width_m + r - 1e-9  # every foot beyond it at the end


@given(width=st.floats(0.005, 0.165))
def test_a_trench_within_the_strokes_is_crossed_with_every_foot_outside_it(robot, strokes, width):
    c = cross_trench(robot, width, strokes=strokes)
    assert c.crossed, c.where
    assert c.min_margin_m > 0 and c.leg_steps >= 6
    _check_plan(robot, strokes, c)


def test_the_widest_trench_is_the_shortest_stroke_less_a_foot_at_each_edge(robot, strokes):
    """On the gait's foot lines at its 10 cm body height, at half of stall: at least 10 cm
    (crossable), and nothing past the bound from reach."""
    bound = float(strokes.span_m.min() - 2 * robot.foot_radius_m)
    assert 0.10 <= bound <= 0.25
    assert cross_trench(robot, bound - 0.002, strokes=strokes).crossed
    beyond = cross_trench(robot, bound + 0.005, strokes=strokes)
    assert not beyond.crossed and "trench's near edge" in beyond.where


def test_a_margin_floor_the_plan_cannot_keep_stops_it(robot, strokes):
    c = cross_trench(robot, 0.10, floor_m=0.10, strokes=strokes)
    assert not c.crossed


def test_weaker_servos_shorten_the_strokes(robot):
    strong, weak = stance_strokes(robot, load_fraction=LOAD_FRACTION), stance_strokes(robot, load_fraction=0.3)
    assert np.all(weak.span_m <= strong.span_m + 1e-9) and np.any(weak.span_m < strong.span_m)
    with pytest.raises(ValueError, match="holds nowhere"):
        stance_strokes(robot, load_fraction=0.05)


def test_the_deepest_step_down_holds_at_its_ends_and_not_past_them(robot):
    lows, highs = reach_heights_m(robot)
    feet = robot.stance_feet()
    for z, expect in ((-highs.min(), True), (-highs.min() - 0.002, False)):
        feet[:, 2] = z
        assert holds(robot, feet).all() == expect
    depth, body_h = deepest_step_down_m(robot, belly_clearance_m=0.02)
    assert body_h == pytest.approx(max(lows.max(), robot.body_size_m[2] / 2 + 0.02))
    assert depth == pytest.approx(highs.min() - body_h)
    # at the gait's own body height, without lowering the body
    assert 0.05 < highs.min() - robot.stance_height_m < depth
