"""The scorer's static stability margin and foot slip (ground truth, never the gait)."""

import numpy as np
import pytest

from blindhex.stability import SlipMeter, convex_hull, stability_margin_m

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize("cog, want", [
    ((0.5, 0.5), 0.5), ((0.2, 0.5), 0.2), ((0.5, 0.9), 0.1),   # inside: to the nearest edge
    ((1.0, 0.5), 0.0),                                         # on an edge
    ((1.3, 0.5), -0.3), ((1.3, 1.4), -0.5),                    # outside: minus the distance
], ids=["centre", "near-left", "near-top", "edge", "right-of", "corner"])
def test_margin_of_a_square(cog, want):
    assert stability_margin_m(np.array(cog), SQUARE) == pytest.approx(want)


def test_margin_ignores_inner_feet_and_order():
    feet = np.vstack([SQUARE, [[0.5, 0.5], [0.4, 0.6]]])[[3, 5, 0, 4, 2, 1]]
    assert len(convex_hull(feet)) == 4
    assert stability_margin_m(np.array([0.5, 0.5]), feet) == pytest.approx(0.5)


def test_fewer_than_three_feet_have_no_polygon():
    two = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert stability_margin_m(np.array([0.5, 0.0]), two) == 0.0
    assert stability_margin_m(np.array([0.5, 0.2]), two) == pytest.approx(-0.2)
    assert stability_margin_m(np.array([0.0, 0.3]), two[:1]) == pytest.approx(-0.3)
    assert stability_margin_m(np.array([0.0, 0.0]), np.zeros((0, 2))) == -np.inf
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])  # collinear: a segment
    assert stability_margin_m(np.array([1.0, 0.1]), line) == pytest.approx(-0.1)


def test_slip_is_motion_while_in_contact_only():
    m = SlipMeter(2)
    m.observe(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), np.array([True, False]))
    m.observe(np.array([[0.003, 0.004, 0.0], [9.0, 0.0, 0.0]]), np.array([True, False]))  # foot 1 swings
    assert m.max_m == pytest.approx(0.005)
    m.observe(np.array([[1.0, 0.0, 0.0], [9.0, 0.0, 0.0]]), np.array([False, True]))  # foot 0 lifted and moved
    m.observe(np.array([[1.0, 0.0, 0.0], [9.001, 0.0, 0.0]]), np.array([True, True]))  # both down again
    assert m.max_m == pytest.approx(0.005)

