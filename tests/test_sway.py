"""The adaptive gait's sway: before a lift the body moves toward the feet that stay down
(GaitConfig.sway). Pure (the scripted states of test_press), and two short walks in one
process on the simulated robot."""

from dataclasses import replace

import numpy as np
import pytest

from blindhex.experiment import InProcessWalk
from robot import load_robot
from services.gait import GaitConfig
from services.gait import adaptive
from services.gait.adaptive import SWAY_EDGE_LEGS, SWAY_FRACTION, SWAY_MAX_M
from services.gait.config import default_config
from tests.test_press import LOADED, TIPPED_ONTO_TWO, Script, aborts

ROBOT = load_robot()
ON = replace(GaitConfig(), sway="on")


def swayed_to_lift(s: Script) -> np.ndarray:
    """Ticks a Script through its sway to the lift; every foot's move over it (6, 3)."""
    before = s.g.goal.copy()
    assert s.g.phase == "sway"
    while s.g.phase == "sway":
        s.tick()
    assert s.g.phase == "lift"
    return s.g.feet_to - before


def test_off_by_default_the_lift_begins_at_once():
    s = Script([LOADED] * 6)
    s.begin()
    assert s.g.phase == "lift" and np.allclose(s.g.sway_xyz, 0.0)


def test_on_the_body_moves_toward_the_feet_that_stay_down_then_the_leg_lifts():
    s = Script([LOADED] * 6, ON)
    feet = s.g.goal.copy()
    s.begin()
    move = swayed_to_lift(s)
    # Every foot the same way, level: the body itself moves, its height kept.
    assert np.allclose(move, move[0]) and abs(move[0, 2]) < 1e-9
    want = SWAY_FRACTION * feet[1:].mean(axis=0)
    want[2] = 0.0
    assert np.allclose(-move[0], want, atol=1e-6) and np.allclose(s.g.sway_xyz, want, atol=1e-6)
    # The left front lifts: the body went back and to the right, away from it.
    assert move[0, 0] > 0 and move[0, 1] > 0
    stay = np.ones(6, dtype=bool)
    stay[0] = False
    assert s.g.own_margin_m(s.g.goal, stay) > s.g.own_margin_m(feet, stay) + 0.5 * np.linalg.norm(want)


def test_the_swing_lands_where_it_would_have_without_the_sway():
    """The swing's target is in the body frame: it moves with the sway, so that the foot
    lands on the same ground once the next leveling has centred the body again."""
    plain, swayed = Script([LOADED] * 6), Script([LOADED] * 6, ON)
    plain.begin()
    swayed.begin()
    swayed_to_lift(swayed)
    for s in (plain, swayed):
        while s.g.phase == "lift":
            s.tick()
        assert s.g.phase == "swing"
    offset = swayed.g.sway_xyz
    assert np.allclose(swayed.g.p_to[0, :2], plain.g.p_to[0, :2] - offset[:2], atol=1e-9)


def test_after_a_tip_the_retry_sways_the_whole_way_and_is_guarded_once_more():
    s = Script([LOADED] * 6, replace(GaitConfig(), sway="tip"))
    s.begin()
    assert s.g.phase == "lift"  # tip: no sway before a first lift
    s.tick()
    s.tick()
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick()
    assert s.g.phase == "replant" and len(aborts(s)) == 1
    while s.g.phase == "replant":
        s.tick()
    s.loads[:] = LOADED
    while s.g.phase == "press":
        s.tick()
    feet = s.g.goal.copy()
    move = swayed_to_lift(s)
    whole = feet[1:].mean(axis=0)
    whole[2] = 0.0
    whole *= min(1.0, SWAY_MAX_M / np.linalg.norm(whole))
    assert np.allclose(-move[0], whole, atol=2e-5)  # the replant's fit tilts the vertical by microradians
    # Tipped again: the guard stops this lift too (LIFT_GUARD_TRIES), then lets one go on.
    s.tick()
    s.tick()
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick()
    assert s.g.phase == "replant" and len(aborts(s)) == 2


def test_a_lift_stopped_for_margin_alone_is_retried_from_a_body_moved_onto_the_feet():
    """The sway off. Three feet down besides the lifting one, each loaded, and the body's
    centre 3 cm outside them: the lift guard stops the lift, and with nothing to press the
    retry first moves the body the whole way toward them (as far as SWAY_MAX_M), so the
    retry lifts with the centre inside. Before, it lifted again from where it stood."""
    s = Script([LOADED] * 6)
    feet = s.feet.copy()
    feet[:, 0] -= 0.03
    s.g.goal = feet.copy()
    s.g.odometry.start(feet)
    s.g.contact[[3, 4]] = False  # right front, left rear: not believed down
    stay = np.array([False, True, True, False, False, True])
    assert s.g.own_margin_m(feet, stay) < adaptive.LIFT_GUARD_MARGIN_M
    s.begin()
    assert s.g.phase == "lift"
    while s.g.phase == "lift":
        s.tick()
    assert s.g.phase == "replant" and s.g.margin_abort
    assert "3.0 cm outside the feet that stay down" in aborts(s)[0].detail
    while s.g.phase == "replant":
        s.tick()
    move = swayed_to_lift(s)
    assert np.linalg.norm(move[0]) > 0.02
    assert s.g.own_margin_m(s.g.goal, stay) > 0.0


def test_with_the_sway_off_a_tip_is_pressed_not_swayed():
    """A lift stopped because feet lost their load: those feet are pressed, and the retry
    lifts without a sway (the sway off); the body moves only where a press could not help."""
    s = Script([LOADED] * 6)
    s.begin()
    s.tick()
    s.tick()
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick()
    assert s.g.phase == "replant" and not s.g.margin_abort
    while s.g.phase == "replant":
        s.tick()
    assert s.g.phase == "press"
    s.loads[:] = LOADED
    while s.g.phase == "press":
        s.tick()
    assert s.g.phase == "lift" and np.allclose(s.g.sway_xyz, 0.0)


@pytest.mark.parametrize("pitch_deg, sways", [(0.0, True), (20.0, False)])
def test_rough_sways_off_benign_ground_but_not_for_the_steep_band_alone(pitch_deg, sways):
    """A gait that has felt no ground yet knows of none benign: rough sways there, level;
    tilted into the steep band (the attitude estimate's 20 deg) it leaves the centre of
    gravity to the body offset."""
    s = Script([LOADED] * 6, replace(GaitConfig(), sway="rough"))
    a = np.radians(pitch_deg)
    s.g.odometry.R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    s.begin()
    assert (s.g.phase == "sway") is sways


@pytest.mark.parametrize("edge_legs, sways", [(0, False), (SWAY_EDGE_LEGS - 1, False), (SWAY_EDGE_LEGS, True)])
def test_rough_waits_a_cycle_after_an_edge(edge_legs, sways):
    """After a search again or a foot that slid off an edge, rough sways again only
    SWAY_EDGE_LEGS touchdowns later; on does not wait."""
    s = Script([LOADED] * 6, replace(GaitConfig(), sway="rough"))
    s.g.edge_legs = edge_legs
    s.begin()
    assert (s.g.phase == "sway") is sways
    s = Script([LOADED] * 6, ON)
    s.g.edge_legs = edge_legs
    s.begin()
    assert s.g.phase == "sway"


@pytest.mark.parametrize("legs", ["2", "3"])
def test_no_sway_with_several_legs_in_flight(legs):
    """The feet that stay down under a tripod or two pairs are already around the body."""
    s = Script([LOADED] * 6, replace(ON, legs_in_flight=legs))
    assert len(s.g.group) == int(legs)
    s.begin()
    assert s.g.phase == "lift" and np.allclose(s.g.sway_xyz, 0.0)
    assert s.g.guard_tries() == 1


def test_no_sway_with_fewer_than_three_feet_staying_down():
    s = Script([LOADED] * 6, ON)
    s.g.contact[[1, 2, 3]] = False
    s.begin()
    assert s.g.phase == "lift" and np.allclose(s.g.sway_xyz, 0.0)


def test_config_refuses_an_unknown_sway():
    with pytest.raises(ValueError, match="sway must be one of off, tip, rough, on, got 'sideways'"):
        GaitConfig(sway="sideways")


def lift_margins(terrain: str, sway: str, seconds: float) -> tuple[list[float], list[float]]:
    """(the gait's own margin over the feet that stay down, at each lift; the body's sway
    then), walking `terrain` for `seconds` of sim time."""
    walk = InProcessWalk(terrain, "adaptive", budget_s=seconds, cfg=replace(default_config("adaptive"), sway=sway))
    g = walk.gait.gait
    margins, sways = [], []
    start_lift = g._start_lift

    def recording(t_s, fb, legs=None):
        stay = g.contact.copy()
        stay[list(g.group if legs is None else legs)] = False
        margins.append(g.own_margin_m(g.goal, stay))
        sways.append(float(np.linalg.norm(g.sway_xyz)))
        start_lift(t_s, fb, legs)

    g._start_lift = recording
    walk.run()
    return margins, sways


@pytest.mark.slow
def test_walking_the_sway_widens_the_margin_each_lift_leaves():
    """With sway on the body is swayed before every lift, most of it by the leveling before:
    the margin the gait sees over the feet that stay down is wider at each lift than
    without (flat ground, where sway rough would not sway)."""
    off, _ = lift_margins("flat", "off", 10.0)
    on, sways = lift_margins("flat", "on", 10.0)
    assert len(on) >= 6 and len(off) >= 6
    assert np.median(sways[1:]) > 0.5 * SWAY_FRACTION * 0.1  # half the way to feet ~0.1 m off
    assert np.median(on[1:]) > np.median(off[1:]) + 0.005


@pytest.mark.slow
def test_on_flat_ground_sway_rough_does_not_sway():
    """Flat ground is benign: sway rough is the gait without it there."""
    margins, sways = lift_margins("flat", "rough", 10.0)
    assert len(margins) >= 6 and max(sways) == 0.0


@pytest.mark.slow
def test_in_front_of_a_trench_sway_rough_waits_and_the_gait_stops_safely(monkeypatch):
    """gap:10 with --sway rough: after the front feet's searches again the sway waits a
    cycle, and the gait refuses on its feet in front of the trench, as without the sway.
    Swaying at once (SWAY_EDGE_LEGS 0) moves the body toward feet on the edge: a tibia
    comes down on it, taken for ground, and the robot is stuck at the edge with next to no
    margin instead (ground truth)."""
    def walk() -> tuple[str | None, float]:
        cfg = replace(default_config("adaptive"), sway="rough")
        res, _ = InProcessWalk("gap:10", "adaptive", 1.0, 0, cfg=cfg, budget_s=40.0).run()
        assert res.min_stability_margin_m is not None
        return res.stop_reason, res.min_stability_margin_m
    reason, margin = walk()
    assert reason == "no_way_forward" and margin > 0.05
    monkeypatch.setattr(adaptive, "SWAY_EDGE_LEGS", 0)
    reason, margin = walk()
    assert reason != "no_way_forward" and margin < 0.01
