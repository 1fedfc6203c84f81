"""The servo-bus seam: no malformed command reaches a servo; the sim backend's contract."""

import numpy as np
import pytest

from robot import ax12a
from robot.kinematics import ik
from schemas import ServoCommand
from services.servo_bridge import checked_command, tick_limits
from services.servo_bridge.sim_backend import SimServoBus
from services.sim.terrain import parse_terrain
from services.sim.world import SimWorld


def stance_command(robot, **over):
    q = ik(robot, robot.stance_feet()).reshape(-1)
    fields = dict(robot=over.pop("robot_name", "phantomx"), stamp_ns=0, seq=0, ids=robot.servo_ids.tolist(),
                  goal_ticks=ax12a.angle_to_ticks(q, robot.directions, robot.zero_offsets_rad).tolist(),
                  moving_speed=[0] * 18)
    fields.update(over)
    return ServoCommand(**fields)


def test_good_command_in_any_id_order(robot):
    cmd = stance_command(robot)
    order = np.argsort(cmd.ids)[::-1]
    shuffled = ServoCommand(robot="phantomx", stamp_ns=0, seq=0, ids=[cmd.ids[i] for i in order],
                            goal_ticks=[cmd.goal_ticks[i] for i in order], moving_speed=[0] * 18)
    g1, _ = checked_command(robot, cmd)
    g2, _ = checked_command(robot, shuffled)
    assert np.array_equal(g1, g2)


@pytest.mark.parametrize("over, message", [
    ({"robot_name": "other"}, "robot 'other'"),
    ({"ids": list(range(2, 20))}, r"missing \[1\], unknown \[19\]"),
    ({"ids": [1] * 18}, "repeated"),
], ids=["robot", "ids", "repeated"])
def test_bad_command_rejected(robot, over, message):
    with pytest.raises(ValueError, match=message):
        checked_command(robot, stance_command(robot, **over))


def test_goal_beyond_joint_limit_rejected(robot):
    cmd = stance_command(robot)
    lim = tick_limits(robot)
    goals = list(cmd.goal_ticks)
    goals[1] = int(lim[1, 1]) + 1  # left_front_femur one tick past its limit
    with pytest.raises(ValueError, match=r"servo 3 \(left_front_femur\) is outside its joint limits"):
        checked_command(robot, stance_command(robot, goal_ticks=goals))


def test_sim_bus_rejects_before_the_servo_moves(robot):
    world = SimWorld(robot, parse_terrain("flat"))
    bus = SimServoBus(world)
    before = world.goal_rad.copy()
    with pytest.raises(ValueError):
        bus.write(stance_command(robot, ids=list(range(2, 20))))
    assert np.array_equal(world.goal_rad, before)


def test_sim_bus_contract(robot):
    world = SimWorld(robot, parse_terrain("flat"))
    bus = SimServoBus(world)
    bus.write(stance_command(robot))
    world.advance(0.05)
    s = bus.read()
    assert sorted(s.ids) == list(range(1, 19))
    assert s.stamp_ns == 50_000_000 and all(t <= s.stamp_ns for t in s.read_ns)
    assert all(0 <= p <= 1023 for p in s.position_ticks) and all(v == 111 for v in s.voltage_dv)
    bus.close()


@pytest.mark.slow
@pytest.mark.parametrize("fifo", [True, False])
def test_paced_loop_scheduling_is_asked_for_only_when_wanted(fifo):
    """realtime_process: automatic GC off either way; SCHED_FIFO only when asked (the
    AX-12A backends' default is not to), and a refusal is said, not raised."""
    import subprocess
    import sys
    code = ("import gc, logging, os, sys\n"
            "logging.basicConfig(stream=sys.stdout, level=logging.INFO, format='%(message)s')\n"
            "from services.runloop import realtime_process\n"
            f"realtime_process(logging.getLogger('t'), fifo={fifo})\n"
            "print(os.sched_getscheduler(0) == os.SCHED_FIFO, gc.isenabled())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1].endswith(" False")  # automatic GC off either way
    if fifo:
        assert out.splitlines()[-1] == "True False" or "no SCHED_FIFO" in out
    else:
        assert out.splitlines() == ["normal scheduling (SCHED_FIFO not asked for)", "False False"]


@pytest.fixture(params=["sim", "dynamixel", "emulated"])
def backend(request, robot):
    """Each servo backend as the bridge gets it, with a way to let time pass: MuJoCo's
    bus; the dynamixel backend through the real SDK on the emulated AX-12A bus (static
    servos); and the emulated backend, the same with the MuJoCo robot behind the bus."""
    import time

    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    from services.sim.ax12_emulator import Ax12Bus
    ids = [int(i) for i in robot.servo_ids]
    if request.param == "sim":
        world = SimWorld(robot, parse_terrain("flat"))
        yield SimServoBus(world), lambda: world.advance(0.05)
        return
    world = SimWorld(robot, parse_terrain("flat")) if request.param == "emulated" else None
    emu = Ax12Bus(ids, world=world)
    bus = DynamixelServoBus(robot, emu.path, latency_ms=1.0, reads_per_cycle=18)
    try:
        bus.start()
        yield bus, lambda: time.sleep(0.05)
    finally:
        bus.close()
        emu.close()


def test_every_backend_keeps_the_same_contract(robot, backend):
    """One contract for sim, dynamixel (on the emulator) and emulated: the robot's ids,
    register values in the AX-12A's ranges, read times no later than the state's stamp and
    never going back, and a malformed command refused before it reaches a servo."""
    bus, let_time_pass = backend
    bus.write(stance_command(robot))
    states = []
    for _ in range(3):
        let_time_pass()
        states.append(bus.read())
    for s in states:
        assert sorted(s.ids) == sorted(int(i) for i in robot.servo_ids)
        assert all(0 <= p <= 1023 for p in s.position_ticks)
        assert all(0 <= v <= 2047 for v in s.speed_raw) and all(0 <= v <= 2047 for v in s.load_raw)
        assert all(50 <= v <= 250 for v in s.voltage_dv) and all(0 <= c <= 100 for c in s.temperature_c)
        assert all(0 <= t <= s.stamp_ns for t in s.read_ns)
    for a, b in zip(states, states[1:], strict=False):
        assert b.stamp_ns > a.stamp_ns and all(tb >= ta for ta, tb in zip(a.read_ns, b.read_ns, strict=True))
    for _ in range(10):  # 0.5 s: the servos reach the stance goals
        let_time_pass()
    before = bus.read().position_ticks
    with pytest.raises(ValueError, match=r"missing \[1\], unknown \[19\]"):
        bus.write(stance_command(robot, ids=list(range(2, 20))))
    goals = list(stance_command(robot).goal_ticks)
    goals[1] = 0  # far outside the femur's limits
    with pytest.raises(ValueError, match="outside its joint limits"):
        bus.write(stance_command(robot, goal_ticks=goals))
    for _ in range(4):  # 0.2 s: a servo sent to 0 would have turned 200+ ticks by now
        let_time_pass()
    after = bus.read().position_ticks
    assert max(abs(x - y) for x, y in zip(before, after, strict=True)) <= 10  # held: no refused goal moved a servo
