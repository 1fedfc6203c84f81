"""The AX-12A actuator model: pure law, and the servo as MuJoCo runs it (quantized readout,
torque saturating at stall, speed limits, load sign)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot import ax12a
from services.sim.ax12a_model import (ReadoutNoise, ServoLaw, ServoSettings, advance_setpoint, drive_duty,
                                      motor_torque_nm, speed_limit_rad_s)
from services.sim.terrain import parse_terrain
from services.sim.world import SUPPLY_VOLTAGE_V, SimWorld

T = ax12a.RAD_PER_TICK


@pytest.mark.parametrize("err_ticks, duty", [
    (0.0, 0.0), (1.0, 0.0),           # within the 1-tick margin: no drive
    (1.5, 32 / 1023),                  # just out: punch
    (17.0, 16 / 32), (33.0, 1.0), (200.0, 1.0), (-33.0, -1.0),  # ramp over the slope, saturated
], ids=["zero", "margin", "punch", "half-ramp", "full", "saturated", "negative"])
def test_saturated_p_law(err_ticks, duty):
    s = ServoSettings.defaults(1)
    got = drive_duty(np.array([err_ticks * T]), np.zeros(1), s)[0]
    assert got == pytest.approx(duty, abs=1e-9)


def test_torque_limit_scales_the_drive():
    s = ServoSettings.defaults(1)
    s.torque_limit[:] = 512
    assert drive_duty(np.array([1.0]), np.zeros(1), s)[0] == pytest.approx(512 / 1023)
    assert motor_torque_nm(np.array([1.0]))[0] == pytest.approx(1.5)


def test_moving_speed_limits_the_setpoint():
    assert speed_limit_rad_s(np.array([0]))[0] == pytest.approx(59 * 2 * np.pi / 60)
    assert speed_limit_rad_s(np.array([100]))[0] == pytest.approx(100 * 0.111 * 2 * np.pi / 60)
    sp = advance_setpoint(np.zeros(1), np.ones(1), np.array([100]), 0.1)
    assert sp[0] == pytest.approx(0.1 * 100 * 0.111 * 2 * np.pi / 60)


def stand(robot, z, voltage_v=SUPPLY_VOLTAGE_V):
    return SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=z, noise=ReadoutNoise(0, 0, 0), voltage_v=voltage_v)


def test_readout_is_quantized_ticks(robot):
    w = SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=0.4)
    w.advance(0.05)
    s = w.read_state()
    q = w.joint_positions()
    ticks = ax12a.angle_to_ticks(q, robot.directions, robot.zero_offsets_rad)
    assert all(isinstance(t, int) for t in s.position_ticks)
    assert np.abs(np.array(s.position_ticks) - ticks).max() <= 2  # 0.5-tick sigma noise


VOLTAGES = pytest.mark.parametrize("volts", [SUPPLY_VOLTAGE_V, 12.6, 10.0], ids=["3S-nominal", "3S-full", "3S-low"])


@VOLTAGES
@pytest.mark.parametrize("law", ["native", "python"])
def test_torque_saturates_at_stall_at_the_supply_voltage(robot, volts, law):
    """A femur driven far below its goal against the floor: the drive saturates and the
    actuator never exceeds the stall torque at the supply voltage (1.5 N m at 12 V, in
    proportion), which Present Voltage reports."""
    w = SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=0.09, noise=ReadoutNoise(0, 0, 0), voltage_v=volts,
                 law=law)  # body low: feet already on the floor
    g = w.goal_rad.copy()
    femurs = np.arange(1, 18, 3)
    g[femurs] -= 1.0  # push every foot 1 rad further down into the floor
    w.goal_rad = g
    peak = 0.0
    for _ in range(50):
        w.advance(0.01)
        peak = max(peak, float(np.abs(w.data.actuator_force).max()))
    assert np.abs(w.duty[femurs]).min() == pytest.approx(1.0)
    assert peak == pytest.approx(1.5 * volts / 12.0, rel=1e-6)
    assert w.read_state().voltage_dv == [round(volts * 10)] * 18


@VOLTAGES
@pytest.mark.parametrize("moving_speed", [0, 150], ids=["no-limit", "moving-speed-150"])
def test_speed_limit(robot, moving_speed, volts):
    """No Moving Speed: the coxa swings in the air at up to its no-load speed at the
    supply voltage (59 rpm at 12 V, in proportion); with one, at most that."""
    limit = min(150 * ax12a.SPEED_UNIT_RAD_S, 59 * 2 * np.pi / 60 * volts / 12) if moving_speed \
        else 59 * 2 * np.pi / 60 * volts / 12
    w = stand(robot, 0.4, volts)  # legs in the air
    coxa = 0
    g = w.goal_rad.copy()
    g[coxa] = 0.9
    w.goal_rad = g
    w.settings.moving_speed[:] = moving_speed
    peak = 0.0
    for _ in range(60):
        w.advance(0.005)
        peak = max(peak, abs(float(w.data.qvel[w._dadr[coxa]])))
    assert peak <= limit * 1.05
    assert peak >= limit * 0.75  # the servo does get up to speed


def test_a_supply_voltage_the_servos_cannot_run_at_is_refused(robot):
    with pytest.raises(ValueError, match="supply voltage must be within 7..14 V, got 3"):
        SimWorld(robot, parse_terrain("flat"), voltage_v=3)


@given(st.floats(0.0, 1.0), st.floats(-6.5, 6.5), st.floats(9.0, 12.6))
def test_the_torque_speed_line(duty, speed, volts):
    """shaft_torque_nm and max_speed_rad_s are one line: full drive at the speed it
    allows delivers exactly the torque asked; stall(V) at rest, 0 at no-load speed(V)."""
    tau = float(ax12a.shaft_torque_nm(duty, speed, volts))
    assert tau == pytest.approx(float(ax12a.stall_torque_nm(volts)) * duty - 1.5 * speed / ax12a.NO_LOAD_SPEED_RAD_S)
    load = float(ax12a.stall_torque_nm(volts)) * duty
    w = float(ax12a.max_speed_rad_s(load, volts))
    assert float(ax12a.shaft_torque_nm(1.0, w, volts)) == pytest.approx(load, abs=1e-9)
    assert float(ax12a.max_speed_rad_s(0.0, volts)) == pytest.approx(float(ax12a.no_load_speed_rad_s(volts)))
    assert float(ax12a.max_speed_rad_s(ax12a.stall_torque_nm(volts) * 1.01, volts)) == 0.0


def test_load_sign_follows_the_direction_bit(robot):
    """Legs hanging in the air: gravity pulls each foot down, so every femur drives up
    (+ in the joint convention). Right legs are mounted mirrored (direction -1), so their
    raw Present Load carries the opposite direction bit."""
    w = stand(robot, 0.4)
    w.advance(0.5)
    s = w.read_state()
    raw = np.array(s.load_raw).reshape(6, 3)[:, 1]
    dirs = robot.directions.reshape(6, 3)[:, 1]
    joint_load = ax12a.decode_load(raw) * dirs
    assert np.all(joint_load > 0.01)
    cw = (raw & ax12a.LOAD_DIRECTION_BIT) > 0
    assert np.array_equal(cw, dirs < 0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(-10, 10)),
                min_size=18, max_size=18),
       st.sampled_from([0.0, 100.0]), st.sampled_from([0.002, 0.001]))
def test_the_in_place_step_is_the_law(rows, moving_speed, dt):
    """ServoLaw.step (what the physics loop runs) gives the set-point and duty that
    advance_setpoint and duty give, to the bit, with and without the speed governor."""
    sp, goal, q, qdot = (np.array(c) for c in zip(*rows, strict=True))
    s = ServoSettings.defaults(18)
    s.moving_speed = np.full(18, moving_speed)
    law = ServoLaw(s)
    want_sp = law.advance_setpoint(sp, goal, dt)
    want_duty = law.duty(want_sp, q, qdot)
    got_sp, got_duty = sp.copy(), np.full(18, np.nan)
    for _ in range(2):  # the second call reuses its work arrays
        got_sp, got_duty = sp.copy(), np.full(18, np.nan)
        law.step(got_sp, goal, q, qdot, dt, got_duty)
    assert np.array_equal(got_sp, want_sp) and np.array_equal(got_duty, want_duty)


def test_the_native_law_follows_the_python_law(robot):
    """The robot standing on flat ground for 1.5 s, then bolted in the air through a goal
    step: MuJoCo's position actuator (native) and the firmware law in Python agree within
    2 ticks (the margin and punch the native law leaves out) and 0.02 of full drive in
    load, the femurs carrying the body with the same sign, the body within 1 mm."""
    got = {}
    for law in ("native", "python"):
        w = SimWorld(robot, parse_terrain("flat"), law=law)
        for _ in range(150):
            w.advance(0.01)
        st = w.read_state()
        idx = robot.joint_order(st.ids)
        standing = (np.asarray(st.position_ticks)[idx], ax12a.decode_load(np.asarray(st.load_raw)[idx]),
                    float(w.body_pose()[0][2]))
        w = SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=0.4, law=law)
        w.set_goals(np.asarray(standing[0]) + np.tile([0, 40, -30], 6), np.zeros(18))  # femurs up, tibias in
        for _ in range(100):
            w.advance(0.01)
        st = w.read_state()
        got[law] = (*standing, np.asarray(st.position_ticks)[robot.joint_order(st.ids)])
    (qn, ln, zn, sn), (qp, lp, zp, sp) = got["native"], got["python"]
    assert np.abs(qn - qp).max() <= 2 and np.abs(sn - sp).max() <= 2
    assert np.abs(ln - lp).max() < 0.02 and abs(zn - zp) < 0.001
    carrying = np.abs(lp) > 0.03
    assert carrying.sum() >= 6 and np.all(np.sign(ln[carrying]) == np.sign(lp[carrying]))


def test_a_moving_speed_or_a_compliance_write_reconfigures_the_native_law(robot):
    w = SimWorld(robot, parse_terrain("flat"))
    kp = w.model.actuator_gainprm[w._act, 0].copy()
    assert w._native and kp[0] == pytest.approx(ax12a.stall_torque_nm(SUPPLY_VOLTAGE_V) / (32 * ax12a.RAD_PER_TICK))
    w.settings.slope_ticks = np.full(18, 64.0)  # what a register write does
    w.advance(0.01)
    assert w.model.actuator_gainprm[w._act, 0] == pytest.approx(kp / 2)
    ticks = np.asarray(w.read_state().position_ticks)[robot.joint_order(w.read_state().ids)]
    w.set_goals(ticks, np.full(18, 100))  # a Moving Speed: its governor is the Python law's
    w.advance(0.01)
    assert not w._native and w.model.actuator_gainprm[w._act, 0][0] == 1.0
    w.set_goals(ticks, np.zeros(18))
    w.advance(0.01)
    assert w._native


@pytest.mark.parametrize("noise", [ReadoutNoise(), ReadoutNoise(0.0, 4.0, 3.0), ReadoutNoise(0.5, 0.0, 3.0),
                                   ReadoutNoise(2.0, 4.0, 0.0), ReadoutNoise(0.0, 0.0, 0.0)],
                         ids=["default", "no-position", "no-load", "no-speed", "none"])
def test_readout_noise_is_one_normal_draw_per_reading_in_order(noise):
    """read_registers draws its noise at once; the numbers are what rng.normal(0, sigma, 18)
    gives for position, speed and load in turn (those with sigma > 0), so a seed's walk
    reads what it always read."""
    from services.sim.ax12a_model import read_registers
    rng, mine = np.random.default_rng(9), np.random.default_rng(9)
    dirs = np.resize([1, -1, 1], 18)
    offs = np.linspace(-0.1, 0.1, 18)
    for _ in range(50):
        q, qdot, duty = rng.uniform(-2, 2, 18), rng.normal(0, 3, 18), rng.uniform(-1, 1, 18)
        ref = np.random.default_rng()
        ref.bit_generator.state = mine.bit_generator.state  # the same stream from here
        pos = ax12a.angle_to_ticks(q, dirs, offs).astype(float)
        w, d = qdot * dirs, duty * dirs
        if noise.position_ticks_sigma > 0:
            pos = pos + np.rint(ref.normal(0.0, noise.position_ticks_sigma, 18))
        if noise.speed_sigma > 0:
            w = w + ref.normal(0.0, noise.speed_sigma * ax12a.SPEED_UNIT_RAD_S, 18)
        if noise.load_sigma > 0:
            d = d + ref.normal(0.0, noise.load_sigma / 1023.0, 18)
        got_pos, got_spd, got_load = read_registers(q, qdot, duty, dirs, offs, noise, mine)
        assert np.array_equal(got_pos, np.clip(pos, 0, 1023).astype(np.int64))
        spd = np.minimum(np.rint(np.abs(w) / ax12a.SPEED_UNIT_RAD_S), 1023).astype(np.int64)
        assert np.array_equal(got_spd, np.where(w < 0, spd | ax12a.LOAD_DIRECTION_BIT, spd))
        assert np.array_equal(got_load, ax12a.encode_load(d))
        assert mine.bit_generator.state == ref.bit_generator.state  # as many numbers drawn
