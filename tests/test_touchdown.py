"""Touchdown detection on scripted lowerings of a real leg in the simulator, read through
the quantized, noisy AX-12A readout; ground truth is used only to score the detector."""

from dataclasses import replace

import msgspec
import numpy as np
import pytest

from robot import ax12a
from services.gait import TouchdownConfig, TouchdownDetector
from services.gait.touchdown import femur_signals
from services.gait.config import GaitConfig
from services.gait.servo_io import ServoMap
from services.sim.terrain import parse_terrain
from services.sim.variation import for_robot
from services.sim.world import SimWorld
from robot.kinematics import ik

DT = 0.01


def descend(w, smap, det, robot, leg, feet, base_z, speed_m_s, steps, lowest_z=-0.16):
    """Lower `leg` from `feet` (its goal now) at speed_m_s while the detector watches, as the
    gait does. Returns (samples to the detection or None, the foot's true height then,
    its true height at first contact or None)."""
    q_goal = ik(robot, feet)
    contact = None
    for n in range(steps):
        feet[leg, 2] -= speed_m_s * DT
        q_new = ik(robot, feet)
        w.set_goals(smap.goal_ticks(q_new), np.zeros(18))
        prev_q, q_goal = q_goal, q_new
        w.advance(DT)
        fb = smap.feedback(w.read_state())
        true_z = float(w.feet_world()[leg, 2] - base_z)
        if contact is None and w.foot_contacts()[leg]:
            contact = true_z
        if det.update(*femur_signals(fb.q_rad, fb.speed_rad_s, leg, q_goal, prev_q, DT)):
            return n, true_z, contact
        if feet[leg, 2] < lowest_z:
            break
    return None, None, contact


def lower_leg(robot, leg, base_z, speed_m_s, seed=0, steps=200, floor="flat"):
    """Hold the body at base_z, lift one foot 5 cm, then lower it at speed_m_s while the
    detector watches. Returns (detection foot z or None, first true contact foot z)."""
    w = SimWorld(robot, parse_terrain(floor), seed=seed, fixed_base_z_m=base_z)
    smap = ServoMap(robot)
    feet = robot.stance_feet()
    feet[leg, 2] += 0.05
    w.set_goals(smap.goal_ticks(ik(robot, feet)), np.zeros(18))
    w.advance(0.5)
    _, detected, contact = descend(w, smap, TouchdownDetector(), robot, leg, feet, base_z, speed_m_s, steps)
    return detected, contact


@pytest.mark.parametrize("leg", range(6))
def test_touchdown_within_a_few_mm_of_contact(robot, leg):
    base_z = robot.stance_height_m + robot.foot_radius_m  # feet just on the floor at stance
    detected, contact = lower_leg(robot, leg, base_z, GaitConfig().descend_speed_m_s, seed=leg)
    assert contact is not None
    assert detected is not None, "no touchdown detected"
    # The foot is held by the floor: its true height at detection is within 3 mm of
    # where it first touched (the detector does not fire early, in the air).
    assert abs(detected - contact) < 0.003


@pytest.mark.parametrize("speed", [0.1, 0.2, 0.3], ids=["descent", "2x", "full-swing"])
@pytest.mark.parametrize("leg", [0, 2, 4])
def test_no_false_touchdown_in_free_air(robot, leg, speed):
    """Body held 0.4 m up: the foot cannot reach the floor. At the descent speed and up
    to the swing's peak foot speed (~0.3 m/s), no touchdown is reported."""
    detected, contact = lower_leg(robot, leg, 0.4, speed, seed=10 + leg)
    assert contact is None
    assert detected is None


def swing_and_lower(robot, leg, randomize, cfg, base_z=0.4, speed=0.1):
    """A randomized robot's leg swings 6 cm forward 5 cm up, then descends at `speed` as
    in a step, the detector watching. Returns (samples to the detection or None, the
    foot's true height then, its true height at first contact or None)."""
    w = SimWorld(robot, parse_terrain("flat"), seed=leg, fixed_base_z_m=base_z, variation=for_robot(robot, randomize))
    smap = ServoMap(robot)
    det = TouchdownDetector(cfg)
    feet = robot.stance_feet()
    feet[leg, 2] += 0.05
    start = feet.copy()
    start[leg, 0] -= 0.06
    w.set_goals(smap.goal_ticks(ik(robot, start)), np.zeros(18))
    w.advance(0.5)
    for k in range(30):
        f = start.copy()
        f[leg, 0] += 0.06 * (k + 1) / 30
        w.set_goals(smap.goal_ticks(ik(robot, f)), np.zeros(18))
        w.advance(DT)
    return descend(w, smap, det, robot, leg, feet, base_z, speed, 100, lowest_z=-1.0)


# (randomized robot, leg): a femur slow to get up to its goal's speed (a low battery, a soft
# compliance, gear play to cross) whose residual still rises after the first 3 samples.
SLOW_FEMURS = [(1, 4), (2, 1), (2, 4), (3, 1)]


@pytest.mark.parametrize("randomize, leg", SLOW_FEMURS)
def test_a_slow_femur_is_waited_for_before_the_baseline(robot, randomize, leg):
    """In free air no touchdown, with the baseline taken once the femur is up to speed;
    taken after the first 3 samples whatever the speed (baseline_skip_max_samples = 3),
    the detector fires in the air."""
    assert swing_and_lower(robot, leg, randomize, TouchdownConfig())[0] is None
    assert swing_and_lower(robot, leg, randomize, TouchdownConfig(baseline_skip_max_samples=3))[0] is not None


@pytest.mark.parametrize("randomize, leg", SLOW_FEMURS)
def test_a_slow_femur_still_feels_the_ground(robot, randomize, leg):
    base_z = robot.stance_height_m + robot.foot_radius_m  # its foot reaches the floor
    n, detected, contact = swing_and_lower(robot, leg, randomize, TouchdownConfig(), base_z=base_z)
    assert contact is not None and n is not None
    assert abs(detected - contact) < 0.004


@pytest.mark.parametrize("randomize, leg", SLOW_FEMURS)
def test_a_slow_femur_feels_ground_just_below_where_its_descent_began(robot, randomize, leg):
    """The floor 5 mm below the descent's start: the femur is held before it is up to
    speed. Felt within 14 samples (a baseline after 3 samples felt it within 7-10; the
    wait costs up to 7 samples of push, docs/tuning.md); one that had started to move and
    falls back is felt at once."""
    base_z = robot.stance_height_m + robot.foot_radius_m - 0.045
    n, detected, contact = swing_and_lower(robot, leg, randomize, TouchdownConfig(), base_z=base_z)
    assert contact is not None and n is not None and n <= 14


def test_detector_units():
    det = TouchdownDetector(TouchdownConfig(baseline_skip_samples=0, baseline_samples=2, confirm_samples=2))
    w_goal = -1.5
    lag = -TouchdownConfig().slope_ticks * w_goal / ax12a.NO_LOAD_SPEED_RAD_S  # expected free-air lag
    for _ in range(10):  # steady free-air descent: lag as predicted, speed as commanded
        assert not det.update(lag + 1.0, w_goal, w_goal)
    assert not det.update(lag + 6.0, w_goal, w_goal)  # one sample over: not yet
    assert det.update(lag + 7.0, w_goal, w_goal)
    det.reset()
    for _ in range(3):
        det.update(lag, w_goal, w_goal)
    assert not det.update(lag, w_goal, 0.5 * w_goal)
    assert det.update(lag, w_goal, 0.5 * w_goal)  # slowed to half: on the ground
    assert det.reason == "speed"


# A femur descending as in free air (its lag at the goal's speed, at that speed), for the
# signals of the leg's own load and the standing feet's weight alone.
QUICK = TouchdownConfig(baseline_skip_samples=0, baseline_samples=3, confirm_samples=2)
W_GOAL = -1.5
LAG = -QUICK.slope_ticks * W_GOAL / ax12a.NO_LOAD_SPEED_RAD_S


def fed(signal: str, values, cfg: TouchdownConfig = QUICK) -> tuple[int | None, str, list]:
    """One descent fed `values` as `signal` (load_n or stance_n): the sample that ends it
    (None: none), the detector's reason, and what it kept of each sample for the dashboard."""
    det = TouchdownDetector(cfg)
    kept = []
    for k, v in enumerate(values):
        landed = det.update(LAG, W_GOAL, W_GOAL, **{signal: v})
        kept.append(det.last_load if signal == "load_n" else det.last_drop)
        if landed:
            return k, det.reason, kept
    return None, det.reason, kept


def test_a_foot_that_carries_weight_has_touched_down_whatever_its_femur_says():
    """The leg's own foot load, where the gait passes it: a rise of load_rise_n over its
    free-air baseline, confirm_samples in a row, is a touchdown (reason "load") with the
    femur's error and speed as in free air; a single sample over, a rise short of it, or
    no load passed, none. The baseline is the free-air samples' mean, bias and all."""
    def run(loads):
        return fed("load_n", loads)[:2]
    bias = 1.7  # a foot in free air reads this on some robot
    air = [bias - 0.3, bias + 0.4, bias - 0.1] + [bias] * 5
    assert run(air + [bias + 3.2, bias + 4.0]) == (9, "load")
    assert run(air + [bias + 3.2, bias, bias + 3.5, bias]) == (None, "load")  # one at a time: noise
    assert run(air + [bias + 2.5] * 5)[0] is None  # short of load_rise_n
    assert run(air + [None, None, None])[0] is None  # the gait passed none (a leg near straight)
    assert run([None] * 3 + [bias + 5.0] * 5)[0] is None  # and so no baseline either


def test_weight_the_standing_feet_lose_is_a_touchdown_however_straight_the_leg():
    """The feet that stand, together: stance_drop_n under their free-air baseline,
    confirm_samples in a row, is a touchdown (reason "weight") with the femur as in free
    air and no load of the leg's own (a leg near straight, whose load is not passed); one
    sample under, a drop short of it, or none passed, none."""
    def run(stance):
        return fed("stance_n", stance)[:2]
    air = [14.0, 14.9, 13.6] + [14.5, 13.4, 15.0, 14.1]  # the standing feet's spread, about 1 N
    assert run(air + [10.0, 9.7]) == (8, "weight")  # the baseline: 14.17 N
    assert run(air + [9.9, 14.0, 9.9, 14.3]) == (None, "weight")  # one at a time: noise
    assert run(air + [10.6] * 5)[0] is None  # 3.6 N: short of stance_drop_n
    assert run(air + [None] * 5)[0] is None  # not passed (another leg in the air, a stale reading)
    with pytest.raises(ValueError, match="stance_drop_n"):
        TouchdownConfig(stance_drop_n=0.0)


def test_what_the_detector_compared_is_kept_for_the_dashboard():
    """last_load and last_drop: the foot load over its baseline and the standing feet's
    under theirs in the sample just compared, for gait/touchdown; None in the baseline, and
    in a sample that had none."""
    cfg = TouchdownConfig(baseline_skip_samples=0, baseline_samples=2, confirm_samples=2)
    assert fed("load_n", [1.0, 2.0, 2.5, None, 4.75], cfg)[2] == [None, None, 1.0, None, 3.25]
    assert fed("stance_n", [14.0, 15.0, 14.0, None, 13.0], cfg)[2] == [None, None, 0.5, None, 1.5]


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="speed_ratio"):
        TouchdownConfig(speed_ratio=1.5)
    with pytest.raises(ValueError, match="error_rise_ticks"):
        TouchdownConfig(error_rise_ticks=float("nan"))
    with pytest.raises(ValueError, match="slope_ticks"):
        TouchdownConfig(slope_ticks=float("inf"))
    with pytest.raises(ValueError, match="min_goal_speed_rad_s"):
        TouchdownConfig(min_goal_speed_rad_s=-1.0)
    with pytest.raises(ValueError, match="load_rise_n"):
        TouchdownConfig(load_rise_n=0.0)
    with pytest.raises(ValueError, match="descend_speed_m_s"):
        replace(GaitConfig(), descend_speed_m_s=0.0)


def walk_in_free_air(robot, stale_read_time: bool, seconds: float = 4.0) -> tuple[int, int]:
    """The adaptive gait, body held 0.4 m up (no foot can reach the floor), fast descents
    (0.3 m/s), on a bus that loses status packets: every 10 cycles the moving leg's femur
    READ is lost twice in a row, so its values stay as they were. With `stale_read_time`
    its read time stays too, as the AX-12A bridge reports it; without, the loss is hidden.
    Returns (touchdowns, stale samples the gait skipped)."""
    from services.gait import make_gait, tick_inline
    from services.servo_bridge.sim_backend import SimServoBus
    # No press (GaitConfig.press_depth_m): in free air every stance foot reads no weight,
    # and the presses would push the first descent later, out of this window of time.
    cfg = GaitConfig(descend_speed_m_s=0.3, press_depth_m=0.0)
    bus = SimServoBus(SimWorld(robot, parse_terrain("flat"), seed=2, fixed_base_z_m=0.4))
    gait = make_gait("adaptive", robot, cfg)
    ids = robot.servo_ids.tolist()
    prev, watch, touchdowns = None, [], 0
    for k in range(int(seconds / cfg.control_period_s)):
        state = bus.read()
        if prev is not None and watch and k % 10 in (0, 1):
            j = ids.index(watch[0])  # the moving leg's femur: its READ lost
            fields = {f: list(getattr(state, f)) for f in ("position_ticks", "speed_raw", "load_raw", "read_ns")}
            for f in ("position_ticks", "speed_raw", "load_raw") + (("read_ns",) if stale_read_time else ()):
                fields[f][j] = getattr(prev, f)[j]
            state = msgspec.structs.replace(state, **fields)
        out = tick_inline(gait, state)
        touchdowns += sum(1 for e in out.events if e.kind == "touchdown")
        watch = out.command.watch_ids
        bus.write(out.command)
        bus.world.advance(cfg.control_period_s)
        prev = state
    return touchdowns, gait.stale_samples


def test_the_gait_skips_femur_readings_a_lost_status_packet_left_stale(robot):
    touchdowns, skipped = walk_in_free_air(robot, stale_read_time=True)
    assert touchdowns == 0 and skipped > 0
    hidden, _ = walk_in_free_air(robot, stale_read_time=False)
    assert hidden > 0  # the same stale values with a fresh read time look like touchdowns


def test_the_gait_publishes_what_its_detector_computes():
    """While a foot descends the adaptive gait hands out the detector's own signals with
    its thresholds (gait/touchdown, drawn by the dashboard); the sample that ends a descent
    has crossed one of them."""
    from blindhex.experiment import InProcessWalk
    from schemas.topics import GAIT_EVENTS, GAIT_TOUCHDOWN

    signals, touchdowns = [], []
    walk = InProcessWalk("flat", "adaptive", distance_m=0.03, seed=0)
    walk.bus.subscribe(GAIT_TOUCHDOWN, signals.append)
    walk.bus.subscribe(GAIT_EVENTS, lambda e: touchdowns.append(e) if e.kind == "touchdown" else None)
    walk.run()
    compared = [s for s in signals if not s.baseline]
    assert touchdowns and compared and len(compared) < len(signals)
    by_stamp = {s.stamp_ns: s for s in signals}
    for e in touchdowns:
        s = by_stamp[e.stamp_ns]  # the sample of the tick that saw the touchdown
        assert s.leg == e.leg
        assert s.residual_rise_ticks >= s.rise_threshold_ticks or s.speed_ratio <= s.speed_ratio_threshold
    assert {s.rise_threshold_ticks for s in signals} == {TouchdownConfig().error_rise_ticks}


@pytest.mark.slow
def test_a_search_that_rocks_the_body_is_felt_by_its_load():
    """Randomized robot 16 on block field 4, as --suite randomized-guard walks it, to 68 s:
    its body on a diagonal pair of feet, the right rear foot comes down on the floor and
    the push rocks the body instead of holding the femur back (its speed ratio stays near 1,
    its residual up 2 ticks). Without the foot's load the search goes on to its depth and
    searches again, the start of a cascade that ended in a refusal on ground it could
    walk; with it the foot is felt as it lands."""
    from blindhex.experiment import InProcessWalk
    from blindhex.suite import VARIANTS, seed_of
    from schemas.topics import GAIT_EVENTS, GAIT_TOUCHDOWN

    def walk(by_load: bool) -> tuple[list[str], list[str]]:
        gait, cfg = VARIANTS["adaptive sway rough level guard"]
        w = InProcessWalk("blocks:4:4", gait, 1.0, seed_of("blocks:4:4"), cfg=replace(cfg, touchdown_load=by_load),
                          randomize=16, budget_s=68.0)
        searched: list[str] = []
        by: list[str] = []
        w.bus.subscribe(GAIT_EVENTS, lambda e: searched.append(e.leg) if e.kind == "search_again" and
                        "search depth" in e.detail else by.append(e.leg) if e.kind == "touchdown" and
                        e.detail == "load" else None)
        w.bus.subscribe(GAIT_TOUCHDOWN, signals.append)
        w.run()
        return searched, by
    signals: list = []
    assert walk(False) == (["right_rear"], [])
    assert all(s.load_rise_n is None for s in signals)
    signals.clear()
    searched, by = walk(True)
    assert searched == [] and "right_rear" in by
    # What the dashboard draws: the load against its threshold, over it where it landed.
    compared = [s for s in signals if s.load_rise_n is not None]
    assert compared and {s.load_threshold_n for s in compared} == {TouchdownConfig().load_rise_n}
    over = [s for s in signals if s.leg == "right_rear" and s.load_rise_n is not None
            and s.load_rise_n >= s.load_threshold_n]
    assert over
