"""The tactile terrain map: touches, probes and tracks in, cells with an uncertainty out."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot.kinematics import matrix_to_quat, quat_to_matrix
from schemas import TerrainMap, decode, encode
from services.gait.tactile_map import CELL_M, FOOT_REACH_M, SURPRISE_SIGMAS, TOUCH_SIGMA_M, TactileMap

I3 = np.eye(3)
coord = st.floats(-0.5, 0.5, allow_nan=False)
height = st.floats(-0.2, 0.1, allow_nan=False)
point = st.tuples(coord, coord, height).map(np.array)
# What the gait may do to the map between two looks: walk on, touch, track, probe.
op = st.one_of(st.tuples(st.just("move"), st.floats(0.0, 0.3)),
               st.tuples(st.just("touch"), point), st.tuples(st.just("track"), point),
               st.tuples(st.just("probe"), point))


def apply(m: TactileMap, ops) -> None:
    for kind, arg in ops:
        if kind == "move":
            m.moved(I3, m.body_m + np.array([arg, 0.0, 0.0]))
        elif kind == "touch":
            m.touched(arg)
        elif kind == "track":
            m.tracked(arg)
        else:
            m.probed(arg)


@given(st.lists(op, max_size=30), point, st.lists(op.filter(lambda o: o[0] == "move"), max_size=5))
def test_a_foot_that_touched_at_z_is_in_the_map_at_z_within_its_uncertainty(before, p, after):
    m = TactileMap()
    apply(m, before)
    m.touched(p)
    apply(m, after)  # walking on only widens the uncertainty
    key = m.cell_of(p)
    if key not in m.cells:  # forgotten: walked far enough for its sigma to pass the limit
        assert m.drift_m_per_m * m.walked_m > m.forget_sigma_m - TOUCH_SIGMA_M
        return
    c = m.cells[key]
    assert c.ground
    assert abs(c.z_m - p[2]) <= SURPRISE_SIGMAS * math.hypot(m.sigma_m(key), TOUCH_SIGMA_M) + 1e-12


@given(st.lists(op, max_size=30), point)
def test_a_probe_that_found_nothing_marks_its_cell(before, p):
    m = TactileMap()
    apply(m, before)
    had = m.cells.get(m.cell_of(p))
    m.probed(p)
    c = m.cells[m.cell_of(p)]
    if had is not None and had.ground and had.z_m < p[2]:
        assert c.ground and c.z_m == had.z_m  # ground below the probe's depth: consistent, kept
    else:
        assert not c.ground and c.z_m == p[2]
    e = m.expected(p[:2])
    assert e is None or e.z_m < p[2]  # nothing the map expects stands above where the search reached


@given(st.lists(op, max_size=30), st.floats(0.0, 5.0))
def test_uncertainty_grows_with_the_distance_walked_and_old_cells_are_forgotten(before, far):
    m = TactileMap()
    apply(m, before)
    sig = {k: m.sigma_m(k) for k in m.cells}
    m.moved(I3, m.body_m + np.array([0.0, far, 0.0]))
    for k in m.cells:
        assert m.sigma_m(k) >= sig[k] - 1e-15
        assert m.sigma_m(k) <= m.forget_sigma_m
    assert set(m.cells) <= set(sig)


def test_the_uncertainty_is_the_touch_and_the_drift_since():
    m = TactileMap(touch_sigma_m=0.003, drift_m_per_m=0.04)
    m.touched(np.array([0.1, 0.0, -0.1]))
    m.moved(I3, np.array([0.5, 0.0, 0.0]))
    assert m.sigma_m(m.cell_of([0.1, 0.0])) == pytest.approx(math.hypot(0.003, 0.04 * 0.5))
    m.tracked(np.array([0.1, 0.0, -0.098]))  # a stance foot there now: felt afresh
    assert m.sigma_m(m.cell_of([0.1, 0.0])) == pytest.approx(0.003)
    assert m.cells[m.cell_of([0.1, 0.0])].z_m == -0.098


def test_touches_of_the_same_ground_fuse_and_a_surprise_replaces():
    m = TactileMap()
    p = np.array([0.0, 0.0, -0.1])
    assert m.touched(p) is None  # nothing expected there yet
    s = m.touched(p + [0.0, 0.0, 0.002])
    assert s == pytest.approx(0.002 / math.sqrt(2 * TOUCH_SIGMA_M ** 2))
    c = m.cells[m.cell_of(p)]
    assert c.z_m == pytest.approx(-0.099) and math.sqrt(c.var_m2) == pytest.approx(TOUCH_SIGMA_M / math.sqrt(2))
    s = m.touched(p + [0.0, 0.0, 0.03])  # a block that was not there
    assert s > SURPRISE_SIGMAS
    assert m.cells[m.cell_of(p)].z_m == pytest.approx(-0.07) and m.sigma_m(m.cell_of(p)) == TOUCH_SIGMA_M


def test_expected_ground_needs_every_cell_a_foot_may_land_on():
    m = TactileMap()
    at = np.array([0.10, 0.04])
    near = m.cells_near(at, FOOT_REACH_M)
    assert len(near) >= 2  # a foot's reach spans more than the cell of its point
    for k in near[:-1]:
        m.touched(np.array([*m.centre(k), -0.1]))
    assert m.expected(at) is None  # one cell unknown: the foot might meet anything there
    m.touched(np.array([*m.centre(near[-1]), -0.08]))
    e = m.expected(at)
    assert e is not None and e.z_m == pytest.approx(-0.08)  # the highest of them
    m.probed(np.array([*m.centre(near[0]), -0.15]))
    assert m.expected(at) is None  # no ground in one of them


def test_highest_along_a_swing_path():
    m = TactileMap()
    for x in np.arange(-CELL_M, 0.121, CELL_M):  # the path's cells, and those a foot reaches past its ends
        for y in (-CELL_M, 0.0, CELL_M):
            m.touched(np.array([x, y, -0.1]))
    m.touched(np.array([0.06, 0.0, -0.07]))  # a step on the way
    e = m.highest_along(np.array([0.0, 0.0]), np.array([0.1, 0.0]))
    assert e is not None and e.z_m == pytest.approx(-0.07)
    assert m.highest_along(np.array([0.0, 0.0]), np.array([0.2, 0.0])) is None  # beyond what was felt
    for y in (-CELL_M, 0.0, CELL_M):
        m.probed(np.array([0.14, y, -0.2]))
    e = m.highest_along(np.array([0.0, 0.0]), np.array([0.12, 0.0]))
    assert e is not None and e.z_m == pytest.approx(-0.07)  # a hole has nothing to clear


def test_a_turn_of_the_odometry_frame_turns_the_heights():
    m = TactileMap()
    m.touched(np.array([0.2, 0.0, -0.1]))
    a = math.radians(1.0)
    pitch = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    m.turn(pitch, np.zeros(3))
    assert m.cells[m.cell_of([0.2, 0.0])].z_m == pytest.approx(-0.2 * math.sin(a) - 0.1 * math.cos(a))


@given(st.lists(op, max_size=40))
def test_the_message_round_trips_and_says_each_cell(ops):
    m = TactileMap()
    apply(m, ops)
    msg = m.message("phantomx", 5)
    assert not m.changed
    back = decode(TerrainMap, encode(msg))
    assert back == msg and back.frame == "odometry" and len(back.ix) == len(m)
    for i, j, z, s, g in zip(back.ix, back.iy, back.z_m, back.sigma_m, back.ground, strict=True):
        c = m.cells[(i, j)]
        assert (c.z_m, c.ground) == (z, g) and s == pytest.approx(m.sigma_m((i, j)))
    assert back.walked_m == pytest.approx(m.walked_m)


def test_a_bad_map_message_names_what_is_wrong():
    msg = TactileMap().message("phantomx", 1)
    d = {**__import__("msgspec").to_builtins(msg), "ix": [0], "iy": [0, 1]}
    with pytest.raises(ValueError, match="array lengths differ"):
        decode(TerrainMap, __import__("json").dumps(d).encode())
    with pytest.raises(ValueError, match=r"cell_m"):
        decode(TerrainMap, __import__("json").dumps({**d, "iy": [0], "cell_m": 0}).encode())


@pytest.mark.parametrize("bad", [{"cell_m": 0.0}, {"touch_sigma_m": -1.0}, {"drift_m_per_m": math.nan},
                                 {"forget_sigma_m": math.inf}])
def test_a_map_with_a_bad_setting_says_which(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TactileMap(**bad)


@given(st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3))
def test_matrix_to_quat_inverts_quat_to_matrix(angles):
    a, b, c = angles
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rx = np.array([[1, 0, 0], [0, math.cos(c), -math.sin(c)], [0, math.sin(c), math.cos(c)]])
    r = rz @ ry @ rx
    q = matrix_to_quat(r)
    assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    assert np.allclose(quat_to_matrix(q), r, atol=1e-9)
