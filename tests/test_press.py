"""The adaptive gait's press phase: before a leg lifts, a stance foot the ground does not
push up (from its servos' Present Load) is lowered until it does, or left out of the
support. Pure: scripted Feedback, no simulator."""

from dataclasses import replace

import numpy as np
import pytest

from robot import ax12a, load_robot
from robot.kinematics import ik, jacobian
from services.gait import AdaptiveGait, GaitConfig
from services.gait.adaptive import LIFT_GUARD_MARGIN_M, PLANAR_RMS_M, PRESS_MARGIN_M, PRESS_PROBE_M, PRESS_SETTLE_S
from services.gait.servo_io import Feedback
from services.leveling.plane import level

ROBOT = load_robot()
LOADED, UNLOADED = 2.2, -0.7  # N up on a foot: the medians the simulated robot reads
# Legs: 0 left front (lifts next), 1 right rear, 2 left middle, 3 right front, 4 left rear,
# 5 right middle. With the right front and middle feet carrying nothing, the feet that do
# (left middle, left rear, right rear) leave the body's centre outside their triangle.
RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR = [LOADED, LOADED, LOADED, UNLOADED, LOADED, UNLOADED]


class Script:
    """A gait standing on all six feet, leg 0 next to lift; the ground pushing each foot up
    as given (N; the servos' Present Load is what that takes at the present pose), each
    tick's readings fresh unless told otherwise."""

    def __init__(self, loads: list[float], cfg: GaitConfig | None = None) -> None:
        cfg = cfg or GaitConfig()
        self.g = g = AdaptiveGait(ROBOT, cfg)
        self.feet = ROBOT.stance_feet()
        g.goal = self.feet.copy()
        g.contact[:] = True
        g.leg = 0
        g.dt_s = cfg.control_period_s
        g.odometry.start(self.feet)
        self.t_ns = 0
        self.read_ns = np.zeros((6, 3), dtype=np.int64)
        self.loads = np.array(loads, dtype=float)

    def fb(self, fresh: bool = True) -> Feedback:
        """The next control period's state; fresh=False: every status packet lost (the
        values and their read times stay as they were)."""
        self.t_ns += 10_000_000
        if fresh:
            self.read_ns[:] = self.t_ns
        q = ik(ROBOT, self.g.goal)
        force = np.zeros((6, 3))
        force[:, 2] = self.loads
        load = -np.einsum("lij,li->lj", jacobian(ROBOT, q), force) / ax12a.STALL_TORQUE_NM  # torque + J^T F = 0
        return Feedback(stamp_ns=self.t_ns, q_rad=q, speed_rad_s=np.zeros((6, 3)), load=load,
                        p_body_foot_m=self.g.goal.copy(), read_ns=self.read_ns.copy())

    def begin(self) -> None:
        self.g.step_begins(0.0, self.fb())

    def tick(self, fresh: bool = True) -> None:
        self.g.plan(self.t_ns * 1e-9, self.fb(fresh))

    def events(self) -> list:
        ev, self.g._events = self.g._events, []
        return [e for e in ev if e.kind == "pressed"]


def test_every_foot_loaded_lifts_at_once():
    s = Script([UNLOADED] + [LOADED] * 5)  # the leg about to lift may read anything
    s.begin()
    assert s.g.phase == "lift" and s.events() == []


def test_a_foot_the_others_do_without_is_not_pressed():
    """Only the right rear foot carries nothing: the other four loaded feet still hold the
    body's centre well inside their polygon, so the leg lifts at once."""
    s = Script([LOADED, UNLOADED] + [LOADED] * 4)
    assert s.g.own_margin_m(s.feet, np.array([False, False, True, True, True, True])) > 0.05
    s.begin()
    assert s.g.phase == "lift" and s.g.contact[1:].all()


def test_an_unloaded_foot_is_lowered_until_it_carries_weight():
    """In turns: a probe of PRESS_PROBE_M at descend_speed, a settle of PRESS_SETTLE_S, a
    look at the load. The right front foot meets the ground 4 mm down (two turns), the right
    middle one 2 mm down (one)."""
    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR)
    assert s.g.own_margin_m(s.feet, np.array([False, True, True, False, True, False])) < 0
    s.begin()
    g = s.g
    assert g.phase == "press" and g.pressing.tolist() == [False, False, False, True, False, True]
    assert not g.contact[3] and not g.odometry.anchored[3]  # out of the fit while it moves
    z0 = g.goal[3, 2]
    depths = []
    while g.phase == "press":
        s.tick()
        depths.append(round((z0 - g.goal[3, 2]) * 1000, 6))
        if depths[-1] >= 2.0:
            s.loads[5] = LOADED  # on the ground now
        if depths[-1] >= 4.0:
            s.loads[3] = LOADED
        assert len(depths) < 50
    settle = round(PRESS_SETTLE_S / g.dt_s)
    # 1 mm a tick (0.1 m/s), held while it settles, then the next probe.
    assert depths == [1.0, 2.0] + [2.0] * settle + [3.0, 4.0] + [4.0] * settle
    assert g.phase == "lift" and g.contact[1:].all() and g.odometry.anchored[3] and g.odometry.anchored[5]
    assert np.array_equal(g.goal[:3], s.feet[:3]) and np.array_equal(g.goal[4], s.feet[4])  # the others held
    assert s.feet[5, 2] - g.goal[5, 2] == pytest.approx(0.002)
    middle, front = s.events()
    assert middle.leg == ROBOT.legs[5].name and "lowered 2 mm" in middle.detail
    assert front.leg == ROBOT.legs[3].name and "lowered 4 mm" in front.detail
    assert front.values["depth_m"] == pytest.approx(0.004)


def test_a_stale_reading_does_not_end_the_press():
    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR)
    s.begin()
    s.loads[[3, 5]] = LOADED  # but no status packet gets through to say so
    while s.g.phase == "press" and s.g.goal[3, 2] > s.feet[3, 2] - 0.004 + 1e-9:
        s.tick(fresh=False)
    assert s.g.phase == "press" and s.g.pressing[3]  # the first look found nothing newer
    while s.g.phase == "press":
        s.tick()
    assert s.g.contact[3] and s.feet[3, 2] - s.g.goal[3, 2] == pytest.approx(0.004)


def test_a_foot_over_nothing_goes_back_at_the_press_depth():
    """No weight down to press_depth: the foot goes back where it was, believed down as
    before (left out, the next leveling would centre the body on the others)."""
    cfg = GaitConfig()
    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR, cfg)
    s.begin()
    z0 = s.g.goal[:, 2].copy()
    n, deepest = 0, 0.0
    while s.g.phase == "press":
        s.tick()
        n += 1
        deepest = max(deepest, float(np.max(z0 - s.g.goal[:, 2])))
        assert n < 200
    g = s.g
    assert g.phase == "lift" and g.contact[1:].all()
    assert deepest == pytest.approx(cfg.press_depth_m)
    assert np.array_equal(g.goal, s.feet)  # every foot back where it stood
    turns = round(cfg.press_depth_m / PRESS_PROBE_M)
    ticks_per_turn = round(PRESS_PROBE_M / (cfg.descend_speed_m_s * cfg.control_period_s)) \
        + round(PRESS_SETTLE_S / cfg.control_period_s)
    assert n == turns * ticks_per_turn
    ev = s.events()
    assert [e.leg for e in ev] == [ROBOT.legs[3].name, ROBOT.legs[5].name]
    assert all(f"down to {cfg.press_depth_m * 1000:.0f} mm; put back where it was" in e.detail for e in ev)


# The robot tips off its feet as the left front leg lifts: the right rear and right front
# feet carry it all (a foot slid off an edge), the others lost their load.
TIPPED_ONTO_TWO = [UNLOADED, 10.0, UNLOADED, 10.0, UNLOADED, UNLOADED]


def lifting(loads: list[float], cfg: GaitConfig | None = None) -> Script:
    """A Script on six loaded feet, its leg 0 two ticks into the lift, then loaded as given."""
    s = Script([LOADED] * 6, cfg)
    s.begin()
    s.tick()
    s.tick()
    assert s.g.phase == "lift" and s.g.goal[0, 2] > s.feet[0, 2]
    s.loads = np.array(loads, dtype=float)
    return s


def aborts(s: Script) -> list:
    return [e for e in s.g._events if e.kind == "lift_aborted"]


def test_a_lift_the_robot_tips_from_goes_back_down_and_presses_the_feet_that_lost_load():
    s = lifting(TIPPED_ONTO_TWO)
    g = s.g
    s.tick()
    assert g.phase == "replant"
    (ev,) = aborts(s)
    assert ev.leg == ROBOT.legs[0].name and ev.values["loaded_feet"] == 2.0 and ev.values["height_m"] > 0
    assert all(ROBOT.legs[j].name in ev.detail for j in (2, 4, 5))
    assert g.tipped.tolist() == [False, False, True, False, True, True]
    while g.phase == "replant":
        s.tick()
        assert s.g.goal[0, 2] >= s.feet[0, 2] - 1e-12
    # Back on its foothold, believed down and anchored again; the three feet pressed.
    assert np.array_equal(g.goal[0], s.feet[0]) and g.contact[0] and g.odometry.anchored[0]
    assert g.phase == "press" and g.pressing.tolist() == [False, False, True, False, True, True]
    s.loads[:] = LOADED
    while g.phase == "press":
        s.tick()
    assert g.phase == "lift" and not g.contact[0]
    s.loads = np.array(TIPPED_ONTO_TWO)  # tried once more, unguarded: the lift goes on
    while g.phase == "lift":
        s.tick()
    assert g.phase == "swing" and len(aborts(s)) == 1


def test_the_feet_that_tipped_stay_out_of_the_odometry_until_felt_again():
    """The feet the robot tipped off read where they are now, a few millimetres off where
    they stood: the replant's fit rests on the feet that kept their load, and the tipped
    ones count again only once the press has felt them."""
    s = lifting(TIPPED_ONTO_TWO)
    g = s.g
    s.tick()
    assert g.phase == "replant"
    plain = s.fb

    def tipped_off(fresh: bool = True) -> Feedback:  # the body rolled off them: 8 mm higher, 5 mm out
        f = plain(fresh)
        p = f.p_body_foot_m.copy()
        p[[2, 4, 5]] += [0.0, 0.005, 0.008]
        return replace(f, p_body_foot_m=p)
    s.fb = tipped_off  # type: ignore[method-assign]
    while g.phase == "replant":
        s.tick()
    assert g.phase == "press" and not g.odometry.anchored[[2, 4, 5]].any()
    assert np.allclose(g.odometry.R, np.eye(3), atol=1e-9) and np.allclose(g.odometry.t, 0.0, atol=1e-9)


def test_a_lift_on_four_loaded_feet_goes_on():
    """The right rear foot carries nothing as the left front lifts: four loaded feet still
    hold the body's centre inside them."""
    s = lifting([UNLOADED, UNLOADED, LOADED, LOADED, LOADED, LOADED])
    while s.g.phase == "lift":
        s.tick()
    assert s.g.phase == "swing" and aborts(s) == []


def test_three_loaded_feet_around_the_centre_are_enough_but_a_line_is_not():
    """Three feet loaded: the right front, left middle and right rear hold the body's centre
    inside their triangle; the left front's lift over the left middle and right middle
    alone (a line across the body) does not."""
    s = lifting([UNLOADED, LOADED, LOADED, LOADED, UNLOADED, UNLOADED])
    assert s.g.own_margin_m(s.feet, np.array([False, True, True, True, False, False])) > LIFT_GUARD_MARGIN_M
    while s.g.phase == "lift":
        s.tick()
    assert aborts(s) == []
    s = lifting([UNLOADED, UNLOADED, LOADED, UNLOADED, UNLOADED, LOADED])
    s.tick()
    assert s.g.phase == "replant"


def test_the_guard_waits_for_readings_newer_than_the_lift():
    s = Script([LOADED] * 6)
    s.begin()
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick(fresh=False)  # what the servos said before the lift began
    assert s.g.phase == "lift" and aborts(s) == []
    s.tick()
    assert s.g.phase == "replant"


def test_three_loaded_feet_on_one_side_are_not_enough():
    """The right rear, front and middle feet carry the robot as the left front lifts: three
    feet, but the body's centre is far outside their triangle (the margin's test, not the
    count's)."""
    s = lifting([UNLOADED, LOADED, UNLOADED, LOADED, UNLOADED, LOADED])
    assert s.g.own_margin_m(s.feet, np.array([False, True, False, True, False, True])) < LIFT_GUARD_MARGIN_M
    s.tick()
    assert s.g.phase == "replant" and aborts(s)[0].values["loaded_feet"] == 3.0


def test_the_guard_watches_every_leg_step_once():
    """Once a leg step: the retried lift goes on; the next step's lift is guarded again."""
    s = lifting(TIPPED_ONTO_TWO)
    g = s.g
    s.tick()
    while g.phase == "replant":
        s.tick()
    s.loads[:] = LOADED
    while g.phase == "press":
        s.tick()
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick()
    s.tick()
    assert g.phase == "lift" and len(aborts(s)) == 1
    g.goal[0] = s.feet[0]  # as if that step were done and the same leg lifted next
    g.contact[0] = True
    s.loads[:] = LOADED
    g.step_begins(s.t_ns * 1e-9, s.fb())
    s.loads = np.array(TIPPED_ONTO_TWO)
    s.tick()
    assert g.phase == "replant" and len(aborts(s)) == 2


def test_a_leg_that_stood_on_nothing_lifts_unguarded():
    """A leg left out after finding no ground hands no load on as it lifts: no guard."""
    s = Script([LOADED] * 6)
    s.g.contact[0] = False
    s.begin()
    s.loads = np.array(TIPPED_ONTO_TWO)
    while s.g.phase == "lift":
        s.tick()
    assert s.g.phase == "swing" and aborts(s) == []


def test_a_foot_the_leg_cannot_lower_further_goes_back():
    """The right front leg reaches no more than 2.5 mm below its foothold: its press ends
    there, put back, instead of probing for ever."""
    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR)
    reach = s.g._reachable
    s.g._reachable = lambda leg, p: reach(leg, p) and not (leg == 3 and p[2] < s.feet[3, 2] - 0.0025)
    s.begin()
    n = 0
    while s.g.phase == "press" and s.g.pressing[3]:
        s.tick()
        n += 1
        assert n < 100
    (front,) = [e for e in s.events() if e.leg == ROBOT.legs[3].name]
    assert "down to 2 mm (as far as the leg reaches); put back where it was" in front.detail
    assert front.values["depth_m"] == pytest.approx(0.002) and s.g.goal[3, 2] == s.feet[3, 2]


def test_off_a_plane_the_press_keeps_a_margin():
    """The feet a little forward of the body: the right rear, left middle and right middle
    feet, loaded, hold the body's centre 1.5 cm inside their triangle. On a plane that is
    enough to lift; off one (the last cycle's feet far from their fitted plane) the press
    asks PRESS_MARGIN_M and lowers the unloaded right front and left rear feet."""
    loads = [LOADED, LOADED, LOADED, UNLOADED, UNLOADED, LOADED]
    for rms, phase in ((0.0, "lift"), (PLANAR_RMS_M[1] + 0.001, "press")):
        s = Script(loads)
        s.feet = s.feet + np.array([0.015, 0.0, 0.0])
        s.g.goal = s.feet.copy()
        s.g.odometry.start(s.feet)
        s.g.plane_rms_m.extend([rms] * 6)
        margin = s.g.own_margin_m(s.feet, np.array([False, True, True, False, False, True]))
        assert 0.0 < margin < PRESS_MARGIN_M
        s.begin()
        assert s.g.phase == phase
    assert s.g.pressing.tolist() == [False, False, False, True, True, False]


def test_press_depth_zero_is_the_papers_gait():
    s = Script(RIGHT_FRONT_AND_MIDDLE_IN_THE_AIR, replace(GaitConfig(), press_depth_m=0.0))
    s.begin()
    assert s.g.phase == "lift" and s.g.contact[1:].all()
    s = lifting(TIPPED_ONTO_TWO, replace(GaitConfig(), press_depth_m=0.0))  # nor a lift guard
    while s.g.phase == "lift":
        s.tick()
    assert s.g.phase == "swing" and aborts(s) == []


@pytest.mark.parametrize("kw, message", [
    ({"press_depth_m": -0.01}, "press_depth_m"),
    ({"press_depth_m": 0.07}, "press_depth_m"),
    ({"press_loaded_n": 0.2}, "press_unloaded_n < press_loaded_n"),
    ({"press_unloaded_n": -6.0}, "press_unloaded_n < press_loaded_n"),
])
def test_config_refuses(kw, message):
    with pytest.raises(ValueError, match=message):
        GaitConfig(**kw)


def test_the_foot_load_is_the_force_the_scripted_servos_hold():
    from services.gait.adaptive import foot_load_n
    s = Script([2.0, 0.0, -1.0, 5.0, 0.5, 3.0])
    assert foot_load_n(ROBOT, s.fb()) == pytest.approx([2.0, 0.0, -1.0, 5.0, 0.5, 3.0], abs=1e-9)


def test_the_drive_that_moves_a_leg_is_not_weight():
    """Present Load is the duty; moving at Present Speed takes speed / no-load speed of it."""
    from services.gait.adaptive import foot_load_n
    s = Script([LOADED] * 6)
    fb = s.fb()
    fb.speed_rad_s[:] = -1.0
    fb.load[:] += -1.0 / ax12a.NO_LOAD_SPEED_RAD_S
    assert foot_load_n(ROBOT, fb) == pytest.approx([LOADED] * 6, abs=1e-9)
    s.g.step_begins(0.0, fb)  # every leg read moving at 1 rad/s a joint: still loaded
    assert s.g.phase == "lift"


def test_in_free_air_every_press_finds_nothing_and_puts_the_foot_back():
    """The real simulated servos, the body held 0.4 m up: every stance foot reads no weight,
    each is pressed to the press depth and put back; the drive that moves a leg down and
    stops it never reads as weight after the settle. The lift then finds no foot loaded:
    the guard sends it back down once, the five are pressed again, and the leg swings."""
    from services.gait import make_gait, tick_inline
    from services.servo_bridge.sim_backend import SimServoBus
    from services.sim.terrain import parse_terrain
    from services.sim.world import SimWorld
    cfg = GaitConfig()
    bus = SimServoBus(SimWorld(ROBOT, parse_terrain("flat"), seed=3, fixed_base_z_m=0.4))
    gait = make_gait("adaptive", ROBOT, cfg)
    pressed, aborted, phases = [], [], []
    for _ in range(int(6.0 / cfg.control_period_s)):
        out = tick_inline(gait, bus.read())
        pressed += [(len(phases), e) for e in out.events if e.kind == "pressed"]
        aborted += [(len(phases), e) for e in out.events if e.kind == "lift_aborted"]
        phases.append(out.status.phase)
        bus.write(out.command)
        bus.world.advance(cfg.control_period_s)
        if phases[-1] == "swing":
            break
    assert phases[-1] == "swing"
    first_lift = phases.index("lift")
    before = [e for k, e in pressed if k <= first_lift]  # the tick that ends the press lifts
    assert len(before) == 5 and len(pressed) == 10  # every stance foot but the first to lift's, twice
    assert all("put back where it was" in e.detail and e.values["force_n"] < cfg.press_unloaded_n for _, e in pressed)
    ((k, ev),) = aborted
    assert k > first_lift and ev.values["loaded_feet"] == 0.0 and ev.leg == ROBOT.legs[0].name
    assert "replant" in phases


def leveling(loads: list[float], cfg: GaitConfig | None = None) -> Script:
    """A Script on six feet believed down, its leveling answered (the feet's own plane, so
    the body keeps its pose: the motion is the leveling's least time), then loaded as given."""
    s = Script([LOADED] * 6, cfg or GaitConfig(level_guard=True))
    g = s.g
    g._start_level(0.0, s.fb())
    req = g.awaiting
    assert req is not None
    g.leveled(req.request_id, level(np.array(req.p_body_foot_m), req.height_m, np.array(req.support)))
    s.loads = np.array(loads, dtype=float)
    return s


def held(s: Script) -> list:
    return [e for e in s.g._events if e.kind == "level_held"]


def test_a_leveling_the_robot_tips_in_holds_while_the_feet_that_carry_nothing_are_pressed():
    """Two feet carry the robot as the body moves: the leveling holds where it is, the four
    others are pressed until they carry, and the leveling then goes on with them as low as
    the press put them."""
    s = leveling(TIPPED_ONTO_TWO)
    g = s.g
    s.tick()  # the answer taken: the motion begins
    assert g.phase == "level"
    s.tick()  # every joint read since
    assert g.phase == "press" and g.pressing.tolist() == [True, False, True, False, True, True]
    (ev,) = held(s)
    assert ev.values["loaded_feet"] == 2.0 and all(ROBOT.legs[j].name in ev.detail for j in (0, 2, 4, 5))
    target = g.feet_to.copy()
    while g.phase == "press" and g.press_lowered < PRESS_PROBE_M - 1e-12:
        s.tick()
    s.loads[:] = LOADED  # lowered one probe: they carry
    while g.phase == "press":
        s.tick()
    assert g.phase == "level" and g.contact.all()
    lowered = target[:, 2] - g.feet_to[:, 2]
    assert np.allclose(lowered[[0, 2, 4, 5]], PRESS_PROBE_M) and np.allclose(lowered[[1, 3]], 0.0)
    while g.phase == "level":
        s.tick()
    assert np.allclose(g.goal[[0, 2, 4, 5], 2], target[[0, 2, 4, 5], 2] - PRESS_PROBE_M)
    assert len(held(s)) == 1


def test_without_the_level_guard_the_leveling_goes_on_on_two_feet():
    s = leveling(TIPPED_ONTO_TWO, GaitConfig())
    while s.g.phase == "level":
        s.tick()
    assert held(s) == [] and s.events() == []


def test_the_level_guard_holds_once_a_leveling_and_waits_for_fresh_readings():
    s = leveling(TIPPED_ONTO_TWO)
    s.tick()  # the answer taken: the motion begins
    s.tick(fresh=False)  # what the servos said before it began
    assert s.g.phase == "level" and held(s) == []
    s.tick()
    assert s.g.phase == "press"
    while s.g.phase == "press":  # nothing found within the press depth: put back, as before
        s.tick()
    while s.g.phase == "level":  # still on two feet: the guard had its one go
        s.tick()
    assert len(held(s)) == 1


def speeding_up(s: Script, accel_rad_s2: np.ndarray) -> Feedback:
    """The next reading of Script s with every joint turning at accel_rad_s2 (6, 3) times
    the period and speeding up at that: Present Load as the real servo's, the duty that
    carries the loads, turns the motor at that speed and speeds its rotor up."""
    fb = s.fb()
    fb.speed_rad_s[:] = accel_rad_s2 * s.g.dt_s
    fb.load[:] += (fb.speed_rad_s / ax12a.NO_LOAD_SPEED_RAD_S
                   + ax12a.REFLECTED_INERTIA_KG_M2 * accel_rad_s2 / ax12a.STALL_TORQUE_NM)
    return fb


def test_the_drive_that_speeds_a_rotor_up_is_not_weight(monkeypatch):
    """As a leveling's motion speeds the joints up, part of Present Load speeds up their
    rotors (robot.ax12a.REFLECTED_INERTIA_KG_M2). The gait takes each joint's acceleration
    from its fresh Present Speed readings and leaves that part out: the feet read what
    they carry and the level guard does not hold. Left in, four feet read light."""
    from services.gait.adaptive import foot_load_n

    def guarded(rotor_out: bool) -> list:
        s = leveling([LOADED] * 6)
        g = s.g
        # Each joint sped up in the sense that lightens its foot: its rotor's share a foot's 2.2 N.
        light = -np.einsum("lij,li->lj", jacobian(ROBOT, ik(ROBOT, g.goal)), np.tile([0.0, 0.0, -LOADED], (6, 1)))
        accel = np.where(np.arange(6)[:, None] < 4, light / ax12a.REFLECTED_INERTIA_KG_M2, 0.0)
        g.plan(0.0, s.fb())  # at rest: the answer taken, the motion begins
        fb = speeding_up(s, accel)
        if not rotor_out:
            monkeypatch.setattr(ax12a, "REFLECTED_INERTIA_KG_M2", 0.0)  # the gait's, not the script's
        g.plan(0.01, fb)
        monkeypatch.undo()
        assert g.accel_rad_s2 == pytest.approx(accel)
        if rotor_out:
            assert foot_load_n(ROBOT, fb, g.accel_rad_s2) == pytest.approx([LOADED] * 6, abs=1e-6)
        return held(s)
    assert guarded(rotor_out=True) == []
    (ev,) = guarded(rotor_out=False)
    assert ev.values["loaded_feet"] == 2.0


def test_a_joint_whose_reading_is_stale_keeps_its_last_acceleration():
    s = leveling([LOADED] * 6)
    g = s.g
    accel = np.full((6, 3), 30.0)
    g.plan(0.0, s.fb())
    g.plan(0.01, speeding_up(s, accel))
    fb = s.fb(fresh=False)
    fb.speed_rad_s[:] = 5.0  # values the bus did not deliver afresh
    g.plan(0.02, fb)
    assert g.accel_rad_s2 == pytest.approx(accel)


@pytest.mark.slow
def test_walking_sideways_the_loads_in_a_leveling_are_nearer_the_truth_with_the_rotors_out():
    """The simulated robot walking flat ground to its left (its levelings move the body
    across the legs, the largest joint motions), for 20 s of sim time: at each fresh
    reading in a leveling's motion, each foot believed down, the load the gait reads
    against the normal force its contacts carry (ground truth, less the 1 N of the leg's
    own weight the load leaves out). Leaving the rotors' share out takes the error's RMS
    to under 80 % of the plain reading's."""
    import math

    from blindhex.experiment import InProcessWalk
    from services.gait.adaptive import foot_load_n

    w = InProcessWalk("flat", "adaptive", 1.0, 0, cfg=GaitConfig(direction_rad=math.pi / 2), budget_s=20.0)
    g = w.gait.gait
    level = g._phases["level"]
    err: dict[str, list[np.ndarray]] = {"plain": [], "rotors out": []}
    last_ns = [0]

    def observed(t_s: float, u_t: float, fb: Feedback) -> None:
        level(t_s, u_t, fb)
        if g.phase != "level" or fb.read_ns.min() <= last_ns[0] or np.abs(fb.speed_rad_s).max() < 0.3:
            return
        last_ns[0] = int(fb.read_ns.max())
        truth = w.world.foot_normal_forces_n() - 1.0
        err["plain"].append((foot_load_n(ROBOT, fb) - truth)[g.contact])
        err["rotors out"].append((foot_load_n(ROBOT, fb, g.accel_rad_s2) - truth)[g.contact])
    g._phases["level"] = observed
    w.run()
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in err.items()}
    assert len(err["plain"]) > 100
    assert rms["rotors out"] < 0.8 * rms["plain"], rms


def test_with_several_legs_in_flight_the_level_guard_does_not_hold():
    """Benign ground's tripods: a guard's press there would end the benign cycle they walk on."""
    s = leveling(TIPPED_ONTO_TWO, GaitConfig(level_guard=True, legs_in_flight="3"))
    while s.g.phase == "level":
        s.tick()
    assert held(s) == []


def test_four_loaded_feet_around_the_centre_level_unheld():
    s = leveling([UNLOADED, UNLOADED, LOADED, LOADED, LOADED, LOADED])
    while s.g.phase == "level":
        s.tick()
    assert held(s) == []


@pytest.mark.slow
def test_walking_a_randomized_robot_the_level_guard_keeps_its_margin():
    """Randomized robot 20 over block field 1 with --sway rough, as --suite randomized-guard
    walks it, for 72 s of sim time: without the level guard the robot is rocked onto two feet
    (its margin below 0, ground truth); with it leveling holds, the feet that carry nothing
    are pressed, and the margin stays above 0."""
    from blindhex.experiment import InProcessWalk
    from blindhex.suite import seed_of
    from schemas.topics import GAIT_EVENTS
    from services.gait.config import default_config

    def walk(guard: bool) -> tuple[float, int]:
        cfg = replace(default_config("adaptive"), sway="rough", level_guard=guard)
        w = InProcessWalk("blocks:4:1", "adaptive", 1.0, seed_of("blocks:4:1"), cfg=cfg, randomize=20, budget_s=72.0)
        kinds: list[str] = []
        w.bus.subscribe(GAIT_EVENTS, lambda e: kinds.append(e.kind))
        res, _ = w.run()
        assert res.min_stability_margin_m is not None
        return res.min_stability_margin_m, kinds.count("level_held")
    margin_off, held_off = walk(False)
    margin_on, held_on = walk(True)
    assert margin_off < 0 and held_off == 0
    assert margin_on > 0 and held_on >= 1
