"""Pace from the tactile map, piece by piece: legs in flight, expected ground, the fast
swing, and the fast descent that stops when the ground holds it."""

import math
from dataclasses import replace

import numpy as np
import pytest
from gait_helpers import standing_gait

from robot import load_robot
from services.gait import AdaptiveGait, GaitConfig
from services.gait.adaptive import (BENIGN_CALM_LEGS, FAST_HELD_SAMPLES, FAST_SETTLE_SAMPLES, GROUPS, MARGIN_FLOOR_M,
                                    MIN_SWING_TIME_S, swing_target_fraction)
from services.gait.servo_io import Feedback
from services.gait.tactile_map import TOUCH_SIGMA_M

ROBOT = load_robot("phantomx")
# Every pace mechanism on (each is off by default).
PACE = replace(GaitConfig(), legs_in_flight="auto", map_descent=True, fast_swing=True)


def standing(cfg: GaitConfig = PACE, calm: bool = True) -> AdaptiveGait:
    """A gait standing level on its six feet, the map holding them; calm: a cycle of
    touchdowns with no surprise behind it."""
    g = standing_gait(cfg)
    for p in g.goal:
        g.tactile.touched(p)
    g.calm_legs = BENIGN_CALM_LEGS if calm else 0
    return g


def feedback(g: AdaptiveGait, t_ns: int = 10_000_000, speed: np.ndarray | None = None) -> Feedback:
    return Feedback(stamp_ns=t_ns, q_rad=np.zeros((6, 3)), speed_rad_s=np.zeros((6, 3)) if speed is None else speed,
                    load=np.zeros((6, 3)), p_body_foot_m=g.goal.copy(), read_ns=np.full((6, 3), t_ns))


def test_the_groups_move_every_leg_once_a_cycle():
    for n, groups in GROUPS.items():
        legs = [leg for g in groups for leg in g]
        assert sorted(legs) == list(range(6)) and all(len(g) == n for g in groups)
    assert swing_target_fraction(6) == pytest.approx(7 / 12) and swing_target_fraction(2) == pytest.approx(3 / 4)


def test_benign_ground_takes_tripods_and_a_slope_two_legs():
    assert standing(GaitConfig()).legs_per_step_now(feedback(standing())) == 1  # the default: the paper's
    assert standing(replace(PACE, legs_in_flight="2")).legs_per_step_now(feedback(standing())) == 2
    g = standing()
    fb = feedback(g)
    assert g.benign() is None and g.legs_per_step_now(fb) == 3
    g.odometry.R = np.array([[math.cos(0.14), 0.0, -math.sin(0.14)], [0.0, 1.0, 0.0],
                             [math.sin(0.14), 0.0, math.cos(0.14)]])  # 8 deg nose up
    assert g.legs_per_step_now(fb) == 2 and "tilted 8 deg" in g.mode_reason
    g.odometry.R = np.array([[math.cos(0.33), 0.0, -math.sin(0.33)], [0.0, 1.0, 0.0],
                             [math.sin(0.33), 0.0, math.cos(0.33)]])  # 19 deg: the steep band
    assert g.legs_per_step_now(fb) == 1 and "steep band" in g.mode_reason


@pytest.mark.parametrize("why, spoil", [
    ("rough ground", lambda g: setattr(g, "calm_legs", 0)),
    ("no ground near", lambda g: g.tactile.probed(np.array([0.1, 0.0, -0.16]))),
    ("off a plane", lambda g: g.tactile.touched(np.array([0.12, 0.1, -0.07]))),
], ids=["a-surprise", "a-hole", "a-block"])
def test_rough_ground_goes_one_leg_at_a_time(why, spoil):
    g = standing()
    spoil(g)
    assert g.legs_per_step_now(feedback(g)) == 1 and why in g.mode_reason


def test_the_margin_floor_holds_more_legs_down():
    """A tripod's feet that would leave the others' margin under the floor: fewer in the air."""
    g = standing()
    g.contact[5] = False  # right middle not believed down: a tripod lift leaves two feet on one side
    fb = feedback(g)
    n = g.legs_per_step_now(fb)
    assert n < 3 and "stance margin" in g.mode_reason
    others = g.contact & ~np.isin(np.arange(6), GROUPS[n][0])
    assert n == 1 or g.own_margin_m(fb.p_body_foot_m, others) >= MARGIN_FLOOR_M


def test_expected_ground_from_felt_cells_and_from_the_plane_of_benign_ground():
    g = standing()
    ahead = ROBOT.stance_feet()[0] + [0.05, 0.0, 0.05]  # a swing's end, lifted, over ground not felt
    assert g.expected_ground(ahead) is None  # nothing known there, no plane in use
    for k in g.tactile.cells_near(ahead[:2], 0.02):
        g.tactile.touched(np.array([*g.tactile.centre(k), -0.09]))
    e = g.expected_ground(ahead)
    assert e is not None and e.z_m == pytest.approx(-0.09) and e.sigma_m == pytest.approx(TOUCH_SIGMA_M)
    g2 = standing()
    g2.step_plane = g2._ground_plane()[0]
    e = g2.expected_ground(ahead)
    assert e is not None and e.z_m == pytest.approx(-0.1, abs=1e-6)


def test_a_swing_on_benign_ground_takes_what_the_servos_need():
    g = standing()
    g.flying = [0]
    g.p_from[0] = g.goal[0] + [0.0, 0.0, 0.03]
    g.p_to[0] = g.goal[0] + [0.06, 0.0, 0.03]
    fb = feedback(g)
    assert g._swing_time(fb) == g.cfg.swing_time_s  # rough ground (no plane): the full time
    g.step_plane = g._ground_plane()[0]
    fast = g._swing_time(fb)
    assert MIN_SWING_TIME_S <= fast < g.cfg.swing_time_s
    low = Feedback(**{**fb.__dict__, "voltage_v": np.full((6, 3), 9.0)})
    assert g._swing_time(low) > fast  # a low battery: slower servos, a slower swing
    g.cfg = replace(g.cfg, fast_swing=False)
    assert g._swing_time(fb) == g.cfg.swing_time_s


def test_a_fast_descent_held_up_by_the_ground_stops_pushing():
    g = standing()
    i = 0
    g.goal_q = np.zeros((6, 3))
    g.prev_goal_q = np.zeros((6, 3))
    g.prev_goal_q[i, 1] = 0.02  # the femur's goal turning down at 2 rad/s
    g._fast_read_ns[i], g._fast_samples[i], g._fast_held[i] = 0, 0, 0
    moving = np.zeros((6, 3))
    moving[i, 1] = -2.0
    for k in range(1, FAST_SETTLE_SAMPLES + 4):
        assert not g._held_up(feedback(g, k * 10_000_000, moving), i)  # free air: turning with its goal
    held = [g._held_up(feedback(g, (10 + k) * 10_000_000), i) for k in range(FAST_HELD_SAMPLES)]
    assert held == [False] * (FAST_HELD_SAMPLES - 1) + [True]
    g._fast_samples[i] = 0
    assert not g._held_up(feedback(g, 99 * 10_000_000), i)  # getting up to speed: not yet judged


def test_a_fast_descent_held_up_while_its_femur_still_reads_speed():
    """The foot stopped by ground and the femur's Present Speed still reading the descent:
    its lag-compensated error, risen FAST_BLOCKED_TICKS over its value once up to speed,
    says the ground held it, whatever lag the servo law keeps in free air."""
    g = standing()
    i = 0
    g.goal_q = np.zeros((6, 3))
    g.prev_goal_q = np.zeros((6, 3))
    g.prev_goal_q[i, 1] = 0.02
    g._fast_read_ns[i], g._fast_samples[i], g._fast_held[i] = 0, 0, 0
    moving = np.zeros((6, 3))
    moving[i, 1] = -2.0

    def fb(k: int, above_goal_rad: float) -> Feedback:
        q = np.zeros((6, 3))
        q[i, 1] = 0.05 + above_goal_rad  # a free-air lag of 10 ticks, and what the ground adds
        f = feedback(g, k * 10_000_000, moving)
        return Feedback(**{**f.__dict__, "q_rad": q})
    for k in range(1, FAST_SETTLE_SAMPLES + 4):
        assert not g._held_up(fb(k, 0.0), i)  # a steady lag: free air
    rises = [g._held_up(fb(10 + k, 0.02 * k), i) for k in range(1, 4)]  # 3.9 ticks more a reading
    assert rises == [False, False, True]


@pytest.mark.parametrize("changes", [{"legs_in_flight": "auto"}, {"legs_in_flight": "2", "map_descent": True},
                                     {"fast_swing": True, "legs_in_flight": "3"}, {}])
def test_the_pace_flags_round_trip_through_a_launcher(changes):
    """What up and a distributed walk pass the gait service on (step_argv) sets it again."""
    import argparse

    from services.gait.config import add_step_args, step_argv, step_config
    p = argparse.ArgumentParser()
    add_step_args(p)
    cfg = replace(GaitConfig(), **changes)
    assert step_config(p.parse_args(step_argv(cfg))) == cfg
    with pytest.raises(SystemExit):
        p.parse_args(["--legs-in-flight", "4"])


def test_a_fixed_number_of_legs_keeps_its_cycle_and_auto_drops_to_one_at_once():
    """--legs-in-flight 3 walks both tripods in turn whatever the ground; auto, surprised
    after the first tripod, goes one at a time from the next step, starting with the
    other tripod's first leg in the paper's order (right rear: down longest)."""
    fb = feedback(standing())
    fixed = standing(replace(PACE, legs_in_flight="3"), calm=False)
    fixed.legs_per_step, fixed.group_index, fixed.group = 3, 0, GROUPS[3][0]
    seen = []
    for _ in range(4):
        fixed._next_group(fb)
        seen.append(fixed.group)
    assert seen == [GROUPS[3][1], GROUPS[3][0], GROUPS[3][1], GROUPS[3][0]]
    auto = standing()
    auto.legs_per_step, auto.group_index, auto.group = 3, 0, GROUPS[3][0]
    auto.calm_legs = 0  # a surprise in that step
    auto._next_group(fb)
    assert auto.legs_per_step == 1 and auto.group == (1,)
    auto._next_group(fb)
    assert auto.group == (2,)
