"""Edges a blind foot meets: a touchdown far below the stance feet is chosen again, not
loaded; a trench ahead ends the walk on proven ground, in front of the edge."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from blindhex.experiment import InProcessWalk
from schemas.topics import GAIT_EVENTS, SIM_TRUTH
from services.gait import GaitConfig
from robot.kinematics import ik
from services.gait.adaptive import LOW_AGREE_M, LOW_TOUCH_M, SEARCH_DROP_M, SLID_BACK_STEPS
from services.gait.servo_io import Feedback
from services.sim.terrain import RUNUP_M
from tests.gait_helpers import standing_gait


@given(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-0.12, -0.05), st.floats(-0.1, 0.1),
       st.integers(0, 5))
def test_below_stance_is_the_height_under_the_other_feet_plane(a, b, c, below, leg):
    """Feet on any plane z = a x + b y + c, one of them `below` under it: below_stance_m is
    that, whatever the plane's tilt."""
    g = standing_gait(GaitConfig())
    feet = g.goal.copy()
    feet[:, 2] = a * feet[:, 0] + b * feet[:, 1] + c
    feet[leg, 2] -= below
    assert abs(g.below_stance_m(feet, leg) - below) < 1e-9


def test_below_stance_with_two_feet_down_is_below_their_mean():
    g = standing_gait(GaitConfig())
    feet = g.goal.copy()
    g.contact[:] = False
    g.contact[[1, 2]] = True
    feet[1, 2], feet[2, 2], feet[0, 2] = -0.10, -0.08, -0.14
    assert abs(g.below_stance_m(feet, 0) - 0.05) < 1e-12


def search_again_onto(ground_drop_m: float, void_m: float, low_m: float = float("nan")):
    """Leg 0 searching again (its first try found no ground down to `void_m` below its
    foothold, or touched low by `low_m`), coming down on ground `ground_drop_m` below the
    foothold (the detector's verdict given where the foot meets it). The gait and what
    became of the touch: its events."""
    g = standing_gait(GaitConfig())
    events = []
    g.event = lambda stamp_ns, kind, leg, detail, **values: events.append((kind, detail))
    foothold = g.goal[0].copy()
    ground_z = foothold[2] - ground_drop_m
    g._felt_ground = lambda fb, i: fb.p_body_foot_m[i, 2] <= ground_z
    g.leg, g.flying, g.group = 0, [0], [0]
    g.contact[0] = False
    g.odometry.release(0)
    g.foothold[0] = foothold
    g.searches[0], g.void_m[0], g.low_m[0] = 1, void_m, low_m
    g.goal[0] = foothold + [0.015, 0.0, 0.005]
    g._begin("depress", 0.0)
    for k in range(1, 200):
        t = k * 10_000_000
        p = g.goal.copy()
        g.plan(t * 1e-9, Feedback(stamp_ns=t, q_rad=ik(g.robot, p), speed_rad_s=np.zeros((6, 3)),
                                  load=np.zeros((6, 3)), p_body_foot_m=p, read_ns=np.full((6, 3), t)))
        if 0 not in g.flying:
            return g, events
    raise AssertionError("the foot never came down")


def test_ground_below_where_a_search_cut_short_gave_up_is_a_foothold():
    """A first try the leg's reach stopped 1 cm below its foothold proves no hole below
    that: a search again that meets ground 3 cm down (a lower block) loads it. One that went
    1.5 LOW_AGREE_M deeper than that touch and found nothing makes it the hole's edge, and
    so does a first touch low by another depth than this one."""
    drop = SEARCH_DROP_M + 0.01
    g, events = search_again_onto(drop, void_m=0.01)
    assert g.contact[0] and [k for k, _ in events] == ["touchdown"], events
    g, events = search_again_onto(drop, void_m=drop + 1.5 * LOW_AGREE_M)
    assert not g.contact[0] and events[0][0] == "search_again" and "an edge" in events[0][1], events
    g, events = search_again_onto(drop, void_m=0.0, low_m=drop + 2 * LOW_AGREE_M)
    assert not g.contact[0] and "an edge" in events[0][1], events


@pytest.mark.slow
def test_a_trench_ahead_ends_the_walk_in_front_of_its_edge():
    """A 10 cm trench, 10 cm deep: the front foot's first try comes down with its tibia on
    the edge, 4-6 cm below its stance feet, and is chosen again half a step back instead of
    loaded; the walk ends refused with every foot on the near side, down, and the centre of
    gravity inside the feet throughout."""
    events, last = [], {}
    walk = InProcessWalk("gap:10", "adaptive", 1.0, 0, budget_s=60.0)
    walk.bus.subscribe(GAIT_EVENTS, events.append)
    walk.bus.subscribe(SIM_TRUTH, lambda t: last.__setitem__("truth", t))
    res, _ = walk.run()
    assert res.stop_reason == "no_way_forward"
    assert res.min_stability_margin_m > 0 and res.min_support_legs >= 3
    low = [e for e in events if e.kind == "search_again" and "below its stance feet's plane" in e.detail]
    assert low, [e.detail for e in events if e.kind == "search_again"]
    assert all(e.values["z_m"] < -GaitConfig().body_height_m - LOW_TOUCH_M for e in low)  # the tibia on the edge
    assert not any(e.kind == "touchdown" and e.values["z_m"] < -GaitConfig().body_height_m - LOW_TOUCH_M
                   for e in events)  # no touch that low was loaded
    truth = last["truth"]
    feet = np.array(truth.p_world_foot_m)
    assert all(truth.foot_contact), truth.foot_contact
    assert (feet[:, 0] < RUNUP_M).all(), feet[:, 0]  # none over the trench
    assert (np.abs(feet[:, 2] - 0.01) < 0.005).all(), feet[:, 2]  # each on the run-up's top (foot radius 1 cm)


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["stairs:-4", "gap:4"])
def test_a_foot_that_slid_off_an_edge_steps_again_and_the_walk_crosses(terrain):
    """A foot that the press had to lower further than a low touch to load (or found nothing
    under) slid off an edge: it steps again, before the next leg lifts, and the walk
    crosses a 4 cm step down and a 4 cm trench with the centre of gravity inside three feet
    or more throughout."""
    events = []
    walk = InProcessWalk(terrain, "adaptive", 1.0, 0)
    walk.bus.subscribe(GAIT_EVENTS, events.append)
    res, _ = walk.run()
    assert res.success and res.min_stability_margin_m > 0 and res.min_support_legs >= 3, res
    slid = [k for k, e in enumerate(events) if e.kind == "slid_off"]
    assert slid
    for k in slid:
        assert events[k].values["depth_m"] > LOW_TOUCH_M or "carried no weight" in events[k].detail
        nxt = next(e for e in events[k:] if e.kind == "touchdown")
        assert nxt.leg == events[k].leg  # its own step came first


def test_feet_with_nothing_under_them_step_again_one_at_a_time_before_the_next_lift():
    """Pure (tests/test_press.py's scripted loads): the left middle and right front feet read
    no weight down to the press depth; put back, they slid off an edge. The feet that held
    keep the margin, so the first of them steps again on its own before left front (next
    in the ripple) lifts, aimed half a step back; the other waits for its own turn."""
    from tests.test_press import LOADED, ROBOT, UNLOADED, Script

    cfg = GaitConfig()
    s = Script([LOADED, LOADED, UNLOADED, UNLOADED, LOADED, LOADED], cfg)
    s.begin()
    assert s.g.phase == "press"
    while s.g.phase == "press":
        s.tick()
    g = s.g
    assert g.phase == "lift" and g.flying == [2] and g.resettling == [2] and g.contact[[0, 1, 3, 4, 5]].all()
    (ev,) = [e for e in g._events if e.kind == "slid_off"]
    assert ev.leg == "left_middle" and ev.values["depth_m"] > LOW_TOUCH_M
    assert ROBOT.legs[g.leg].name == "left_middle"  # GaitStatus.leg: the leg in the air, not the ripple's next
    while g.phase == "lift":
        s.tick()
    back = g.foothold[2] - g.p_to[2]
    assert back[:2] == pytest.approx(g.heading[:2] * cfg.step_length_m * SLID_BACK_STEPS)
    assert g._to_resettle == [3]  # the right front's turn comes after the left middle's step


def test_no_foot_steps_again_when_the_feet_that_held_would_not_keep_the_body():
    """The right front and middle feet slid: the others alone leave the centre outside
    them, so neither steps again; the ripple's next leg lifts, as before."""
    from tests.test_press import RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR, Script

    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR)
    s.begin()
    while s.g.phase == "press":
        s.tick()
    assert s.g.phase == "lift" and s.g.flying == [0] and not s.g.resettling
    assert not [e for e in s.g._events if e.kind == "slid_off"]
