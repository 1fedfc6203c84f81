"""A randomized robot (`--randomize SEED`): what is drawn, and that the simulated servos,
links, feet and bus then have it, in-process and behind the emulated bus alike."""

import argparse
import time
import typing
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot import ax12a, load_robot
from schemas import ServoCommand
from schemas.messages import Phase
from services.servo_bridge.sim_backend import SimServoBus
from services.sim import variation as V
from services.sim.ax12a_model import GearPlay, ReadoutNoise, read_registers
from services.sim.terrain import parse_terrain
from services.sim.world import SimWorld

ROBOT = load_robot("phantomx")
QUIET = ReadoutNoise(0, 0, 0)


def world(v: V.RobotVariation | None = None, z: float = 0.4, law: str = "native") -> SimWorld:
    return SimWorld(ROBOT, parse_terrain("flat"), fixed_base_z_m=z, noise=QUIET, variation=v, law=law)


@given(st.integers(1, 10**9))
def test_a_drawn_robot_is_within_its_ranges_and_the_same_for_its_seed(seed):
    v = V.for_robot(ROBOT, seed)
    again = V.for_robot(ROBOT, seed)
    for name in ("slope_scale", "punch_scale", "backlash_rad", "calibration_rad", "load_scale", "mass_scale",
                 "foot_friction"):
        assert np.array_equal(getattr(v, name), getattr(again, name)), name
    assert V.SLOPE_SCALE[0] <= v.slope_scale.min() and v.slope_scale.max() <= V.SLOPE_SCALE[1]
    assert np.degrees(v.backlash_rad.max()) <= 1.5 * V.BACKLASH_DEG[1] + 1e-9
    assert np.abs(np.degrees(v.calibration_rad)).max() <= V.CALIBRATION_CLIP_DEG + 1e-9
    assert V.FOOT_FRICTION[0] <= v.foot_friction.min() and v.foot_friction.max() <= V.FOOT_FRICTION[1]
    assert V.MASS_SCALE[0] <= v.mass_scale.min() and v.mass_scale.max() <= V.MASS_SCALE[1]
    assert V.VOLTAGE_V[0] <= v.voltage_v <= V.VOLTAGE_V[1]
    assert V.LOST_ONE_IN[0] <= v.lost_one_in <= V.LOST_ONE_IN[1]
    assert len(v.mass_scale) == len(v.links) == 19 and v.needs_firmware_law and not v.nominal


def test_seed_zero_is_the_nominal_robot_and_a_negative_seed_is_refused():
    v = V.for_robot(ROBOT, 0)
    assert v.nominal and not v.needs_firmware_law and v.voltage_v is None and v.lost_one_in is None
    assert V.for_robot(ROBOT, 1).summary() != V.for_robot(ROBOT, 2).summary()
    with pytest.raises(ValueError, match="whole number >= 0"):
        V.for_robot(ROBOT, -1)
    with pytest.raises(argparse.ArgumentTypeError, match="got '-3'"):
        V.seed_arg("-3")


def test_the_nominal_world_reads_as_before():
    """variation=None and seed 0: the same servo readings, bit for bit (the nominal path
    is untouched by the randomization)."""
    a, b = world(), world(V.for_robot(ROBOT, 0))
    for w in (a, b):
        g = w.goal_rad.copy()
        g[1::3] += 0.2
        w.goal_rad = g
        w.advance(0.2)
    assert a.read_state() == b.read_state()


def test_a_calibration_error_puts_the_joint_off_where_the_servo_reads_it():
    """The servo reports the goal ticks it was sent; the joint stands off by the drawn
    error (what the gait cannot see but the robot's shape shows)."""
    v = replace(V.for_robot(ROBOT, 0), seed=7, calibration_rad=np.radians(np.linspace(-2.0, 2.0, 18)))
    w = world(v)
    ticks = ax12a.angle_to_ticks(w.goal_rad, ROBOT.directions, ROBOT.zero_offsets_rad)
    w.set_goals(ticks, np.zeros(18))
    w.advance(0.5)
    nominal_q = ax12a.ticks_to_angle(ticks, ROBOT.directions, ROBOT.zero_offsets_rad)
    off = w.joint_positions() - nominal_q
    assert np.abs(off - v.calibration_rad).max() < np.radians(1.0)  # within the compliance's sag
    read = np.array(w.read_state().position_ticks)
    assert np.abs(read - ticks).max() <= 3


def test_present_load_carries_the_drawn_bias_and_scale():
    q = np.zeros(3)
    duty = np.array([0.5, -0.25, 0.0])
    dirs = np.array([1, -1, 1])
    rng = np.random.default_rng(0)
    plain = ax12a.decode_load(read_registers(q, q, duty, dirs, q, QUIET, rng)[2])
    off = ax12a.decode_load(read_registers(q, q, duty, dirs, q, QUIET, rng, np.array([1.2, 0.8, 1.0]),
                                           np.array([0.0, 0.0, 0.02]))[2])
    assert plain == pytest.approx(duty * dirs, abs=1e-3)
    assert off == pytest.approx([0.6, 0.2, 0.02], abs=1e-3)


def test_masses_and_each_feet_friction_are_the_drawn_ones():
    v = V.for_robot(ROBOT, 3)
    nominal, drawn = world(), world(v)
    for name, k in zip(v.links, v.mass_scale, strict=True):
        b = nominal.model.body(name).id
        assert drawn.model.body_mass[b] == pytest.approx(nominal.model.body_mass[b] * k)
    feet = [drawn.model.geom(f"{leg.name}_foot").id for leg in ROBOT.legs]
    assert drawn.model.geom_friction[feet, 0] == pytest.approx(v.foot_friction)
    assert (drawn.model.geom_priority[feet] > 0).all()  # the foot's own, not the larger of the pair
    assert drawn.voltage_v == pytest.approx(v.voltage_v) and drawn.read_state().voltage_dv[0] == round(v.voltage_v * 10)
    assert not drawn._native  # punch and gear play: the firmware law in Python


def test_gear_play_passes_no_drive_until_the_motor_has_crossed_it():
    """A drive reversing on a servo with 1 degree of play: nothing reaches the joint for
    play / (duty x no-load speed), then all of it; with no play, all of it at once."""
    play = np.radians(1.0)
    g = GearPlay(np.array([play, 0.0]), 12.0)
    h = 0.002
    zero = np.zeros(2)
    for _ in range(100):  # engaged pushing one way
        g.transmit(np.array([-0.5, -0.5]), zero, h)
    passed = []
    for _ in range(100):
        passed.append(g.transmit(np.array([0.5, 0.5]), zero, h).copy())
    passed = np.array(passed)
    assert (passed[:, 1] == 0.5).all()
    first = int(np.argmax(passed[:, 0] > 0))
    expected = play / (0.5 * ax12a.NO_LOAD_SPEED_RAD_S) / h
    assert abs(first - expected) <= 1.5 and (passed[first:, 0] == 0.5).all()


def test_the_sim_bus_loses_status_packets_keeping_the_last_reading():
    v = replace(V.for_robot(ROBOT, 5), lost_one_in=4.0)
    w = world(v)
    bus = SimServoBus(w, V.BusFaults(v))
    first = bus.read()
    kept = 0
    for _ in range(40):
        w.advance(0.01)
        prev, s = first, bus.read()
        old = np.array(s.read_ns) < s.stamp_ns
        kept += int(old.sum())
        for k in np.flatnonzero(old):  # a lost one: its last reading, its time with it
            assert s.read_ns[k] <= prev.stamp_ns or s.read_ns[k] < s.stamp_ns
        first = s
    assert 0.15 < kept / (40 * 18) < 0.35 and bus.faults.lost == kept


def test_a_command_lands_up_to_the_jitter_into_the_period():
    """A goal sent with a delay moves nothing until then; one sent with none, at once."""
    v = replace(V.for_robot(ROBOT, 0), seed=9)
    late, now = world(v, law="python"), world(v, law="python")
    ticks = ax12a.angle_to_ticks(now.goal_rad, ROBOT.directions, ROBOT.zero_offsets_rad) + 40
    late.set_goals(ticks, np.zeros(18), delay_s=0.006)
    now.set_goals(ticks, np.zeros(18))
    q0 = late.joint_positions()
    late.advance(0.004)  # the delay is not over: the goal has not landed
    assert np.abs(late.joint_positions() - q0).max() < np.radians(0.05)
    late.advance(0.006)
    now.advance(0.01)
    assert np.abs(now.joint_positions() - q0).max() > np.abs(late.joint_positions() - q0).max() > np.radians(0.05)


def test_a_command_through_the_faulty_bus_lands_within_its_period():
    """Every command written through the drawn robot's bus reaches the servos' goals by the
    end of the period it was written in, however late the jitter puts it."""
    v = replace(V.for_robot(ROBOT, 4), usb_jitter_s=0.009)
    w = world(v)
    bus = SimServoBus(w, V.BusFaults(v))
    for k in range(20):
        s = bus.read()
        goal = [t + (10 if k % 2 else -10) for t in s.position_ticks]
        bus.write(ServoCommand(robot=ROBOT.name, stamp_ns=s.stamp_ns, seq=k + 1, ids=s.ids,
                               goal_ticks=goal, moving_speed=[0] * 18))
        w.advance(0.01)
        want = ax12a.ticks_to_angle(np.array(goal), ROBOT.directions, ROBOT.zero_offsets_rad + v.calibration_rad)
        assert np.allclose(w.goal_rad, want) and w._pending is None


def test_the_emulated_bus_of_a_randomized_robot_loses_packets_the_bridge_survives():
    """Behind the emulated bus, the drawn robot's losses reach the AX-12A backend as lost
    status packets, each servo keeping its last reading (a reply the jitter made later
    than the bridge waits counts as lost too)."""
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    from services.sim.ax12_emulator import Ax12Bus
    v = replace(V.for_robot(ROBOT, 6), lost_one_in=30.0)
    emu = Ax12Bus([int(i) for i in ROBOT.servo_ids], faults=V.BusFaults(v, armed=False))
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    try:
        assert not emu.faults.armed
        hw.start()  # its checks, which tolerate no loss, on a clean bus; it ends on the first goals
        # A SYNC_WRITE has no reply: the emulator takes it after its bytes' wire time.
        deadline = time.monotonic() + 2.0
        while not emu.faults.armed and time.monotonic() < deadline:
            time.sleep(0.001)
        assert emu.faults.armed
        s = hw.read()
        hw.write(ServoCommand(robot=ROBOT.name, stamp_ns=s.stamp_ns, seq=1, ids=s.ids,
                              goal_ticks=s.position_ticks, moving_speed=[0] * 18))
        for _ in range(30):
            hw.read()
        assert hw.missed_reads >= emu.faults.lost > 0
    finally:
        hw.close()
        emu.close()


def test_a_randomized_robot_walks_in_process_and_says_which_it_was():
    from blindhex.experiment import run_walk
    nominal, _ = run_walk("flat", "adaptive", 0.03)
    drawn, _ = run_walk("flat", "adaptive", 0.03, randomize=3)
    assert nominal.randomize == 0 and drawn.randomize == 3 and drawn.success
    assert drawn.to_json()["randomize"] == 3
    assert (drawn.sim_time_s, drawn.touchdowns) != (nominal.sim_time_s, nominal.touchdowns)
    # The worst moment names what the gait was doing then, from its own status.
    assert drawn.worst_margin is not None and drawn.worst_margin["phase"] in typing.get_args(Phase)
    assert drawn.worst_margin["t_s"] <= drawn.sim_time_s and drawn.below_zero_s is not None


@pytest.mark.slow
@pytest.mark.parametrize("randomize", [1, 2])
def test_a_randomized_robots_touchdowns_on_flat_ground_are_on_the_floor(randomize):
    """Robots whose femurs are slow to get up to speed: every touchdown the gait reports
    on flat ground has the foot on the floor (ground truth), none in the air."""
    from blindhex.experiment import InProcessWalk
    from schemas.topics import GAIT_EVENTS
    w = InProcessWalk("flat", "adaptive", 0.15, randomize=randomize)
    heights = []
    w.bus.subscribe(GAIT_EVENTS, lambda e: heights.append(
        float(w.world.feet_world()[[leg.name for leg in ROBOT.legs].index(e.leg), 2]))
        if e.kind == "touchdown" else None)
    r, _ = w.run()
    assert r.success and len(heights) >= 12
    assert max(heights) < ROBOT.foot_radius_m + 0.005, heights
