"""The real dynamixel-sdk over a pseudo-terminal, against the project's AX-12A bus
emulator: scan, read and write by name, set-id, the SYNC_WRITE packet byte for byte,
REG_WRITE/ACTION, RESET, status return level, and injected faults."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from itertools import pairwise

import numpy as np
import pytest

from robot import load_robot
from robot.kinematics import ik
from schemas import ServoCommand, ServoState
from schemas.topics import SERVO_COMMAND, SERVO_STATE
from services.sim.ax12_emulator import Ax12Bus, checksum
from services.servo_bridge.dynamixel_port import Bus
from services_helpers import free_endpoint, peer, start, wait_for

IDS = list(range(1, 19))


@pytest.fixture
def emu():
    bus = Ax12Bus(IDS)
    yield bus
    bus.close()


@pytest.fixture
def bus(emu):
    b = Bus(emu.path)
    yield b
    b.close()


def dxl(*args):
    return subprocess.run([sys.executable, "-m", "blindhex.cli", "dxl", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.slow
def test_scan_json_finds_every_servo(emu):
    r = dxl("scan", "--port", emu.path, "--baud", "1000000", "--json", "--last", "25", "--latency-ms", "4")
    assert r.returncode == 0, r.stderr
    servos = json.loads(r.stdout.strip().splitlines()[-1])["servos"]
    assert [s["id"] for s in servos] == IDS and {s["model"] for s in servos} == {12}


@pytest.mark.slow
def test_scan_skips_a_silent_servo_and_reading_it_names_it(emu):
    emu.silent.add(7)
    r = dxl("scan", "--port", emu.path, "--json", "--last", "20", "--latency-ms", "4")
    assert 7 not in [s["id"] for s in json.loads(r.stdout.strip().splitlines()[-1])["servos"]]
    t0 = time.monotonic()
    r = dxl("read", "--port", emu.path, "7", "Present_Position")
    assert r.returncode == 1 and "read Present_Position from id 7" in r.stderr and "no status packet" in r.stderr
    assert time.monotonic() - t0 < 10  # no hang: the SDK's packet timeout applies


def test_read_and_write_by_register_name(bus, emu):
    assert bus.read(3, "Present_Position") == 512 and bus.read(3, "Model_Number") == 12
    bus.write(3, "Torque_Enable", 1)
    bus.write(3, "Goal_Position", 600)
    assert bus.read(3, "Goal_Position") == 600
    time.sleep(0.2)  # the emulated servo moves at 59 rpm
    assert bus.read(3, "Present_Position") == 600


@pytest.mark.slow
@pytest.mark.parametrize("args, code, message", [
    (("write", "3", "Goal_Position", "70000"), 2, "Goal_Position takes 2 byte"),
    (("write", "3", "Goal_Position", "2000"), 1, "error bits 0x08 (range)"),
    (("write", "3", "Goal_Position", "1023"), 0, "Goal_Position = 1023"),
    (("write", "3", "Torque_Enable", "3"), 1, "error bits 0x08 (range)"),
    (("read", "3", "Present_Pos"), 2, "did you mean Present_Position"),
], ids=["too-big", "out-of-range", "max", "range-bit", "unknown-register"])
def test_cli_read_write_errors(emu, args, code, message):
    r = dxl(args[0], "--port", emu.path, *args[1:])
    assert r.returncode == code, r.stdout + r.stderr
    assert message in r.stdout + r.stderr and "Traceback" not in r.stderr


def test_goal_outside_the_angle_limits_sets_the_angle_bit(bus):
    bus.write(4, "CCW_Angle_Limit", 800)
    with pytest.raises(RuntimeError, match=r"write Goal_Position=900 to id 4: .*angle limit"):
        bus.write(4, "Goal_Position", 900)


@pytest.mark.slow
def test_set_id(emu):
    r = dxl("set-id", "--port", emu.path, "3", "30")
    assert r.returncode == 0 and "id 3 -> 30" in r.stdout, r.stderr
    assert emu.servos[3].table[3] == 30
    r = dxl("set-id", "--port", emu.path, "30", "4")
    assert r.returncode == 2 and "id 4 is already taken" in r.stderr


def test_sync_write_packet_is_protocol_1(bus, emu):
    bus.sync_write("Goal_Position", {1: 512, 2: 600, 18: 1023})
    time.sleep(0.05)
    # FF FF FE LEN 83 addr len (id lo hi)... checksum  (e-Manual, SYNC WRITE)
    params = bytes([0x1E, 0x02, 1, 0x00, 0x02, 2, 0x58, 0x02, 18, 0xFF, 0x03])
    body = bytes([0xFE, len(params) + 2, 0x83]) + params
    assert emu.packets[-1] == b"\xff\xff" + body + bytes([checksum(body)])
    assert [emu.servos[i].word(30) for i in (1, 2, 18)] == [512, 600, 1023]


def test_reg_write_action_and_reset(bus, emu):
    import dynamixel_sdk as dx
    r, e = bus.packets.regWriteTxRx(bus.port, 5, 30, 2, [0x20, 0x03])
    assert (r, e) == (dx.COMM_SUCCESS, 0) and emu.servos[5].word(30) == 512 and bus.read(5, "Registered") == 1
    bus.packets.action(bus.port, dx.BROADCAST_ID)
    time.sleep(0.05)
    assert bus.read(5, "Goal_Position") == 800 and bus.read(5, "Registered") == 0
    bus.write(5, "Return_Delay_Time", 0)
    bus.packets.factoryReset(bus.port, 5)
    time.sleep(0.05)
    assert bus.read(5, "Return_Delay_Time") == 250 and bus.read(5, "Goal_Position") == 512
    assert bus.read(5, "ID") == 5


def test_status_return_level_one_answers_reads_only(bus):
    bus.write(6, "Status_Return_Level", 1)  # answered under the level it arrived at
    assert bus.read(6, "Present_Voltage") == 120
    with pytest.raises(ConnectionError, match="write Goal_Position=700 to id 6"):
        bus.write(6, "Goal_Position", 700)  # applied, but no status packet comes back
    assert bus.read(6, "Goal_Position") == 700


@pytest.mark.parametrize("fault, error, message", [
    (lambda e: e.corrupt.add(9), ConnectionError, "read Present_Position from id 9: .*(corrupt|Incorrect)"),
    (lambda e: e.set_overload(9), RuntimeError, r"id 9: servo reports error bits 0x20 \(overload\)"),
    (lambda e: e.set_voltage(9, 5.5), RuntimeError, r"id 9: .*input voltage"),
], ids=["checksum", "overload", "low-voltage"])
def test_injected_faults_give_clear_errors(bus, emu, fault, error, message):
    fault(emu)
    with pytest.raises(error, match=message):
        bus.read(9, "Present_Position")
    assert bus.read(10, "Present_Position") == 512  # the rest of the bus is fine


def test_overload_drops_torque_limit(bus, emu):
    emu.set_overload(11)
    emu.servos[11].overload = False  # alarm cleared, the torque limit stays at 0 (e-Manual)
    assert bus.read(11, "Torque_Limit") == 0


def test_read_schedule_watched_first_the_rest_in_turn():
    from services.servo_bridge.dynamixel_backend import read_schedule
    seen, cursor = [], 0
    for _ in range(4):
        picks, cursor = read_schedule(18, 6, [4, 5], cursor)
        assert picks[:2] == [4, 5] and len(picks) == 6 and len(set(picks)) == 6
        seen += picks[2:]
    assert sorted(seen) == [k for k in range(18) if k not in (4, 5)]  # each other servo once in 4 cycles
    assert read_schedule(18, 1, [4, 5], 0)[0] == [4, 5, 0]  # the watched ones even beyond the budget,
    # and one of the others: every servo is read within a few cycles whatever legs fly
    tripod = [1, 2, 10, 11, 16, 17]
    seen, cursor = set(), 0
    for _ in range(12):
        picks, cursor = read_schedule(18, 6, tripod, cursor)
        assert picks[:6] == tripod and len(picks) == 7
        seen.update(picks)
    assert seen == set(range(18))
    assert read_schedule(3, 1, [0, 1, 2], 0)[0] == [0, 1, 2]  # all watched: nothing more to read
    assert read_schedule(3, 18, [], 2) == ([2, 0, 1], 2)   # never more than every servo once


def test_bus_cycle_sync_writes_speed_only_when_it_changes_and_reads_the_watched_leg(emu):
    """Through the real SDK: the first command writes 30..33, an equal-speed one 30..31
    alone; the READs after a command watching ids 5 and 6 start with 5 and 6."""
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=4)
    try:
        hw.start()
        hw.bus.ping(1)  # answered once start-up's last SYNC_WRITEs are in
        goal = [emu.servos[int(i)].word(36) for i in ROBOT.servo_ids]
        cmd = dict(robot="phantomx", stamp_ns=1, seq=1, ids=ROBOT.servo_ids.tolist(), goal_ticks=goal,
                   moving_speed=[0] * 18)
        for watch in ([], [5, 6]):
            n0 = len(emu.packets)
            hw.write(ServoCommand(**cmd, watch_ids=watch))
            hw.read()
            sync, reads = emu.packets[n0], emu.packets[n0 + 1:]
            assert sync[4] == 0x83 and sync[5] == 30 and sync[6] == (4 if not watch else 2)
            assert len(reads) == 6 and all(p[4] == 0x02 for p in reads)
            blocks = sorted(bytes(p[5:7]) for p in reads)  # 36..43, and one health READ of 24..43
            assert blocks == [bytes([24, 20])] + [bytes([36, 8])] * 5
        assert [p[2] for p in reads[:2]] == [5, 6]
    finally:
        hw.close()


def test_a_lost_status_packet_keeps_the_last_reading_and_a_servo_gone_quiet_stops(emu):
    """A status packet lost on the wire is counted, and the servo keeps its last reading
    (its read time unchanged, so the gait sees the age); MAX_MISSED_READS in a row of one
    servo stop with its id."""
    from services.servo_bridge.dynamixel_backend import MAX_MISSED_READS, DynamixelServoBus
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    k = ROBOT.servo_ids.tolist().index(9)
    try:
        hw.start()
        before = hw.read().read_ns[k]
        emu.lose_status(9, MAX_MISSED_READS - 1)
        for _ in range(MAX_MISSED_READS - 1):
            s = hw.read()
            assert s.read_ns[k] == before and s.read_ns[k - 1] > before  # 9 kept; the others fresh
        assert hw.missed_reads == MAX_MISSED_READS - 1
        assert hw.read().read_ns[k] > before  # answering again: fresh, and the run of misses ends
        emu.lose_status(9, MAX_MISSED_READS - 1)
        for _ in range(MAX_MISSED_READS):
            hw.read()  # one short of the limit again, then answered: no stop
        emu.silent.add(9)
        for _ in range(MAX_MISSED_READS - 1):
            hw.read()
        with pytest.raises(ConnectionError, match=f"id 9 \\(.*\\) did not answer {MAX_MISSED_READS} READs in a row"):
            hw.read()
    finally:
        emu.silent.discard(9)
        hw.close()
    from services_helpers import wait_for
    wait_for(lambda: all(emu.servos[i].table[24] == 0 for i in IDS), 5, "torque off after the stop")


def test_a_lost_health_read_is_done_again_next_cycle(emu):
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    first = int(ROBOT.servo_ids[0])  # all equally unchecked: the first in the schedule gets it
    try:
        hw.start()
        emu.lose_status(first, 1)
        hw.read()  # its health READ (24..43) lost
        n0 = len(emu.packets)
        hw.read()
        health = [p[2] for p in emu.packets[n0:] if p[4] == 0x02 and p[5] == 24]
        assert health == [first]  # checked again, not counted as done
    finally:
        hw.close()


def test_return_delay_is_honoured_with_wire_timing():
    """At the factory Return Delay Time (250: 500 us) 20 READs of Present_Position take at
    least 20 x (500 us + 16 bytes x 10 us); at 0, the delay is gone."""
    emu = Ax12Bus([1], wire_timing=True)
    b = Bus(emu.path, latency_ms=4)

    def twenty_reads() -> float:
        t0 = time.monotonic()
        for _ in range(20):
            b.read(1, "Present_Position")
        return time.monotonic() - t0
    try:
        slow = twenty_reads()
        assert slow >= 20 * (250 * 2e-6 + 16 * 10e-6)
        b.write(1, "Return_Delay_Time", 0)
        assert twenty_reads() < slow - 20 * 250 * 2e-6 * 0.5  # at least half the delay saved
    finally:
        b.close()
        emu.close()


def test_wire_timing_never_answers_before_the_bytes_could_arrive():
    """The emulator's wire timeline: 50 READs of 8 bytes take at least 50 x 22 bytes x
    10 us, and the emulator counts every byte on the wire."""
    emu = Ax12Bus(IDS, wire_timing=True)
    b = Bus(emu.path, latency_ms=4)
    try:
        for i in IDS:
            b.write(i, "Return_Delay_Time", 0)
        w0 = emu.wire_bytes
        t0 = time.monotonic()
        for k in range(50):
            b.read_block(IDS[k % 18], 36, 8)
        assert time.monotonic() - t0 >= 50 * 22 * 10e-6
        assert emu.wire_bytes - w0 == 50 * 22
    finally:
        b.close()
        emu.close()


@pytest.mark.slow
def test_emulate_command_serves_a_bus_until_sigterm(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "dxl", "emulate", "--ids", "1-3,7",
                             "--wire-timing", "--port-file", str(tmp_path / "port")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().removeprefix("port: ").strip()
        assert (tmp_path / "port").read_text().strip() == path
        r = dxl("scan", "--port", path, "--json", "--last", "10", "--latency-ms", "4")
        assert [s["id"] for s in json.loads(r.stdout.strip().splitlines()[-1])["servos"]] == [1, 2, 3, 7]
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "instructions" in err and "bytes on the wire" in err


@pytest.mark.slow
def test_emulate_rejects_bad_ids():
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "dxl", "emulate", "--ids", "1-x"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "'1-x' is not an id" in r.stderr


def test_a_vanished_port_is_a_clear_connection_error():
    emu = Ax12Bus([1])
    b = Bus(emu.path, latency_ms=4)
    try:
        assert b.read(1, "ID") == 1
        emu.close()  # the adapter unplugged: the pty's other side is gone
        with pytest.raises(ConnectionError, match="read .*id 1|disconnected|Input/output"):
            b.read(1, "ID")
        with pytest.raises(ConnectionError) as again:  # e.g. the sit-down after it: the cause, again
            b.read(1, "ID")
        assert "in use" not in str(again.value), again.value
    finally:
        b.close()


# ---------------------------------------------------------------- the servo bridge on a real bus

ROBOT = load_robot()


def bridge(emu, *extra):
    ep = free_endpoint()
    return start("servo-bridge", "--backend", "dynamixel", "--port", emu.path, "--rate-hz", "20", *extra,
                 endpoint=ep), ep


@contextmanager
def bridge_states(emu):
    """The bridge on emu's pty and a peer collecting its servo states; the peer closed and
    a bridge still running killed, however the test ends."""
    proc, ep = bridge(emu)
    t = peer(ep)
    states: list[ServoState] = []
    t.subscribe(SERVO_STATE, states.append)
    try:
        yield proc, t, states
    finally:
        t.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_bridge_drives_a_real_bus_and_shuts_down_safely(emu):
    with bridge_states(emu) as (proc, t, states):
        wait_for(lambda: len(states) >= 3, 20, "servo states from the bus")
        s = states[-1]
        assert sorted(s.ids) == IDS and set(s.voltage_dv) == {120} and len(set(s.read_ns)) > 1
        assert all(emu.servos[i].table[24] == 1 for i in IDS)  # torque on after start-up
        assert all(emu.servos[i].table[5] == 0 for i in IDS)   # return delay 0
        q = ik(ROBOT, ROBOT.stance_feet()).reshape(-1)
        from robot import ax12a
        goal = ax12a.angle_to_ticks(q, ROBOT.directions, ROBOT.zero_offsets_rad).tolist()
        t.publish(SERVO_COMMAND, ServoCommand(robot="phantomx", stamp_ns=1, seq=1, ids=ROBOT.servo_ids.tolist(),
                                              goal_ticks=goal, moving_speed=[0] * 18))
        wait_for(lambda: [emu.servos[int(i)].word(30) for i in ROBOT.servo_ids] == goal, 10, "goals on the bus")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(15)
    err = proc.stderr.read()
    assert code == 0, err
    assert all(emu.servos[i].table[24] == 0 for i in IDS)  # torque off
    assert "normal scheduling (SCHED_FIFO not asked for)" in err  # the AX-12A default (--sched)
    assert "0 status packets lost" in err


@pytest.mark.slow
def test_bridge_start_up_names_a_missing_servo(emu):
    emu.silent.add(13)
    proc, _ = bridge(emu)
    assert proc.wait(30) == 1
    err = proc.stderr.read()
    assert "no answer from servo ids [13]" in err and "Traceback" not in err


def test_start_up_checks_every_servo_before_any_torque_and_sets_the_status_level(emu):
    """A servo left at status return level 1 (WRITEs unanswered) is set back to 2; a low
    voltage on any servo stops start-up before torque goes on anywhere."""
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    emu.servos[6].table[16] = 1
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=4)
    try:
        hw.start()
        assert all(emu.servos[i].table[16] == 2 for i in IDS)
    finally:
        hw.close()
    emu.set_voltage(5, 9.5)
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=4)
    hw.bus.ping(1)  # answered once every earlier packet (the SYNC_WRITEs of the sit-down) is in
    n0 = len(emu.packets)
    try:
        with pytest.raises(RuntimeError, match="low voltage: id 5 reads 9.5 V"):
            hw.start()
    finally:
        hw.close()
    assert not any(p[4] == 0x83 and p[5] == 24 for p in emu.packets[n0:])  # torque never written
    assert all(emu.servos[i].table[24] == 0 for i in IDS)


def test_health_reads_reach_every_servo():
    """One health READ a cycle, of the servo checked longest ago: every servo within a
    few rotations, whatever the schedule's step."""
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    emu = Ax12Bus(IDS)
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=4)
    try:
        hw.start()
        n0 = len(emu.packets)
        for _ in range(30):
            hw.read()
        health = {p[2] for p in emu.packets[n0:] if p[4] == 0x02 and p[5] == 24}
        assert health == set(IDS)
        assert sum(1 for p in emu.packets[n0:] if p[4] == 0x02 and p[5] == 24) == 30  # one a cycle
    finally:
        hw.close()
        emu.close()


def test_two_servos_on_one_id_collide():
    emu = Ax12Bus([1, 2])
    b = Bus(emu.path, latency_ms=4)
    try:
        emu.servos[2].position = 300.0
        emu.factory_reset(2)  # now two servos answer at id 1
        assert b.ping(2) is None
        with pytest.raises(ConnectionError, match="read 8 bytes at 36 from id 1: .*(Incorrect|corrupt)"):
            b.read_block(1, 36, 8)
    finally:
        b.close()
        emu.close()


@pytest.mark.slow
def test_bridge_start_up_recognises_a_servo_reset_to_id_1(emu):
    emu.servos[7].position = 300.0
    emu.factory_reset(7)
    proc, _ = bridge(emu)
    assert proc.wait(30) == 1
    err = proc.stderr.read()
    assert "no answer from servo ids [7]" in err and "two servos answer at id 1" in err
    assert "blindhex dxl set-id 1 7" in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize("fault, message", [
    (lambda e: e.set_voltage(5, 9.5), "low voltage: id 5 reads 9.5 V"),
    (lambda e: e.set_overload(7), r"id 7: servo reports error bits 0x20 (overload)"),
    (lambda e: e.brown_out(11), "brown-out: id 11"),
    (lambda e: e.silent.add(9), "id 9 (left_rear_femur) did not answer 3 READs in a row"),
], ids=["low-voltage", "overload", "brown-out", "gone-quiet"])
def test_bridge_stops_safely_on_a_fault(emu, fault, message):
    with bridge_states(emu) as (proc, _, states):
        wait_for(lambda: len(states) >= 2, 20, "running")
        fault(emu)
        code = proc.wait(15)
    err = proc.stderr.read()
    assert code == 1 and message in err, err
    assert sum(emu.servos[i].table[24] for i in IDS) <= 1  # torque off (an overloaded one may refuse)


@pytest.mark.slow
@pytest.mark.parametrize("adapter", ["plain", "usb2ax"])
def test_a_short_walk_through_the_emulated_bus(adapter):
    """`up --backend emulated`: the MuJoCo robot behind the emulated AX-12A bus in its own
    process (`dxl emulate --sim`, which also publishes the ground truth), driven by a
    servo bridge through the real dynamixel-sdk at 100 Hz as it would drive hardware. The
    gait gets register-level state like the MuJoCo backend's (all 18 servos, ticks, load,
    voltage, each value's read time) and walks: touchdowns are felt and the body moves
    forward. The bridge sits the robot down through the emulator before it stops. Behind
    a USB2AX, every servo is read in every cycle."""
    from schemas import GaitEvent, SimTruth
    from schemas.topics import GAIT_EVENTS, SIM_TRUTH
    ep = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "up", "--backend", "emulated", "--terrain", "flat",
                             "--zenoh-listen", ep, "--no-scouting", "--distance", "0.04", "--duration", "60",
                             "--adapter", adapter],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    t = peer(ep)
    states: list[ServoState] = []
    events: list[GaitEvent] = []
    truth: list[SimTruth] = []
    t.subscribe(SERVO_STATE, states.append)
    t.subscribe(GAIT_EVENTS, events.append)
    t.subscribe(SIM_TRUTH, truth.append)
    try:
        code = proc.wait(90)
    finally:
        if proc.poll() is None:
            proc.kill()
        t.close()
    err = proc.stderr.read()
    assert code == 0, err
    assert "walked 0.04 m" in err and "servo_bridge (emulated, flat, real time)" in err
    assert "servo_bridge 0, emulator 0)" in err  # the bridge stopped cleanly, then the emulator
    hz = (len(states) - 1) / ((states[-1].stamp_ns - states[0].stamp_ns) * 1e-9)
    assert hz > 80, f"{hz:.0f} Hz"  # 100 Hz asked for
    s = states[-1]
    assert sorted(s.ids) == IDS and all(0 <= p <= 1023 for p in s.position_ticks)
    assert set(s.voltage_dv) == {111} and any(ld > 0 for ld in s.load_raw) and max(s.read_ns) <= s.stamp_ns  # the supply
    fresh = [all(y > x for x, y in zip(a.read_ns, b.read_ns, strict=True)) for a, b in pairwise(states)]
    # behind a USB2AX every servo in every state (a reply late under load is a lost one)
    assert (sum(fresh) >= 0.95 * len(fresh)) if adapter == "usb2ax" else not any(fresh)
    # The subscriber joins after up has started: it sees part of the walk, and `up` itself
    # reported the 4 cm from ground truth above.
    assert sum(1 for e in events if e.kind == "touchdown") >= 2
    assert truth[-1].p_world_body_m[0] > truth[0].p_world_body_m[0]


@pytest.mark.slow
def test_monitor_table(emu):
    emu.silent.add(12)
    emu.set_voltage(2, 10.4)
    r = dxl("monitor", "--port", emu.path, "--count", "1")
    assert r.returncode == 0, r.stderr
    rows = {int(line.split()[0]): line for line in r.stdout.splitlines()[1:]}
    assert set(rows) == set(IDS)
    assert "left_front_coxa" in rows[1] and " 512 " in rows[1] and "12.0" in rows[1] and "35C" in rows[1]
    assert "10.4" in rows[2]
    assert "no status packet" in rows[12]  # right_rear_tibia, silent: said in its row


@pytest.mark.slow
def test_calibrate_writes_the_measured_offsets(emu, tmp_path):
    from robot import ax12a, load_robot
    robot = load_robot()
    rng = np.random.default_rng(3)
    true_off = rng.uniform(-0.1, 0.1, 18)
    for k, sid in enumerate(robot.servo_ids):  # the robot in its joint-zero pose, servos a bit off
        t = int(ax12a.angle_to_ticks(0.0, int(robot.directions[k]), float(true_off[k])))
        set_ticks(emu, sid, t)
    out = tmp_path / "calibrated.toml"
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "calibrate", "--port", emu.path, "--yes",
                        "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    cal = load_robot(str(out))
    assert np.abs(cal.zero_offsets_rad - true_off).max() <= ax12a.RAD_PER_TICK / 2 + 1e-9
    assert "# PhantomX Hexapod Mark II" in out.read_text()  # comments kept
    torque_off = [p for p in emu.packets if p[4] == 0x83 and p[5] == 24]  # SYNC_WRITE of Torque_Enable
    assert torque_off and all(p[8:-1:2] == b"\x00" * 18 for p in torque_off)  # off, to pose the legs


@pytest.mark.slow
def test_calibrate_refuses_a_leg_out_of_pose(emu, tmp_path):
    set_ticks(emu, 9, 768)  # 75 deg off
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "calibrate", "--port", emu.path, "--yes",
                        "--out", str(tmp_path / "x.toml")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "left_rear_femur reads 768 ticks" in r.stderr
    assert not (tmp_path / "x.toml").exists()


def set_ticks(emu, sid, t):
    emu.servos[int(sid)].set_word(36, int(t))


def test_calibrate_measures_directions_from_a_second_pose(emu, tmp_path, monkeypatch):
    """A robot built with some servos the other way round: the zero pose, then every joint
    turned the positive way by 30 deg (as prompted); directions and offsets both come out."""
    from blindhex import calibrate
    from robot import ax12a, load_robot
    robot = load_robot()
    rng = np.random.default_rng(5)
    true_dir = np.where(rng.random(18) < 0.3, -robot.directions, robot.directions).astype(int)
    true_off = rng.uniform(-0.1, 0.1, 18)

    def pose(q):
        for k, sid in enumerate(robot.servo_ids):
            set_ticks(emu, sid, ax12a.angle_to_ticks(q, int(true_dir[k]), float(true_off[k])))
    pose(0.0)  # held in the zero pose for the first measurement
    prompts = []

    def answer(prompt=""):
        prompts.append(prompt)
        if len(prompts) == 2:  # the second prompt: every joint turned the positive way
            pose(np.radians(30))
        return ""
    monkeypatch.setattr("builtins.input", answer)
    out = tmp_path / "cal.toml"
    assert calibrate.main(["--port", emu.path, "--directions", "--out", str(out), "--latency-ms", "4"]) == 0
    cal = load_robot(str(out))
    assert (cal.directions == true_dir).all()
    assert np.abs(cal.zero_offsets_rad - true_off).max() <= ax12a.RAD_PER_TICK / 2 + 1e-9
    assert len(prompts) == 2 and "positive way" in prompts[1]


def test_calibrate_names_a_joint_not_turned_in_the_second_pose(emu, tmp_path, monkeypatch):
    from blindhex import calibrate
    prompts = []

    def answer(prompt=""):
        prompts.append(prompt)
        if len(prompts) == 2:  # every joint turned, but the right_rear tibia (id 12) forgotten
            for sid in IDS:
                set_ticks(emu, sid, 512 if sid == 12 else 600)
        return ""
    monkeypatch.setattr("builtins.input", answer)
    with pytest.raises(ValueError, match="right_rear_tibia moved \\+0 ticks"):
        calibrate.main(["--port", emu.path, "--directions", "--out", str(tmp_path / "x.toml"), "--latency-ms", "4"])
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.slow
def test_bad_bus_settings_are_named(emu):
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    with pytest.raises(ValueError, match="reads per cycle must be 1..18, got 0"):
        DynamixelServoBus(ROBOT, emu.path, reads_per_cycle=0)
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "servo-bridge", "--backend", "dynamixel", "--port",
                        emu.path, "--spin-us", "-1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "argument --spin-us: must be within 0..5000 us" in r.stderr


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the thread's traceback
def test_an_emulator_whose_bus_thread_fails_says_so():
    """A failure in the emulator's own thread (here its ground-truth hook) is kept in
    `error`, which `dxl emulate` checks: it exits 1 saying why, instead of leaving the
    bridge to report a silent bus as loose cables."""
    from services.sim.terrain import parse_terrain
    from services.sim.world import SimWorld

    def boom() -> None:
        raise RuntimeError("truth publisher gone")
    emu = Ax12Bus(IDS, world=SimWorld(ROBOT, parse_terrain("flat")), on_step=boom)
    try:
        wait_for(lambda: emu.error is not None, 5, "the bus thread's error")
        assert "truth publisher gone" in str(emu.error)
    finally:
        emu.close()


@pytest.mark.parametrize("catch_up_steps", [None, 10_000])
def test_an_emulator_starved_of_the_host_answers_at_once_and_its_physics_slips(monkeypatch, catch_up_steps):
    """A host too busy to run the emulated robot's physics in real time (here the bus
    thread is held for 2 s, as a loaded machine's scheduler may hold it): the next READ is
    answered within the SDK's timeout (10 ms at a 4 ms latency timer) and the 2 s are
    counted as slipped, not stepped through before the servos may answer. Catching it all
    up first (the cap lifted) keeps the READ waiting for 200 periods of physics (26 ms on
    the machine of docs/bench.md): no status packet."""
    import services.sim.ax12_emulator as emulator
    from services.servo_bridge.dynamixel_port import LostStatus
    from services.sim.terrain import parse_terrain
    from services.sim.world import SimWorld
    if catch_up_steps is not None:
        monkeypatch.setattr(emulator, "CATCH_UP_STEPS", catch_up_steps)
    emu = Ax12Bus(IDS, world=SimWorld(ROBOT, parse_terrain("flat")))
    b = Bus(emu.path, latency_ms=4.0)
    try:
        b.read(1, "Present_Position")
        with emu._lock:  # the bus thread, starved
            time.sleep(2.0)
        if catch_up_steps is None:
            b.read(1, "Present_Position")
            assert 1.9 < emu.slipped_s < 2.1
        else:
            with pytest.raises(LostStatus):
                b.read(1, "Present_Position")
            assert emu.slipped_s == 0.0
    finally:
        b.close()
        emu.close()


@pytest.mark.slow
def test_ctrl_c_at_the_terminal_sits_the_emulated_robot_down_before_the_emulator_stops():
    """A Ctrl-C at a terminal signals the whole foreground process group. The children are
    in groups of their own, so only `up` gets it and stops them in order: the bridge
    sits down through the emulator, then the emulator stops; everything exits 0."""
    ep = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "up", "--backend", "emulated", "--terrain", "flat",
                             "--zenoh-listen", ep, "--no-scouting", "--duration", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    t = peer(ep)
    states: list[ServoState] = []
    t.subscribe(SERVO_STATE, states.append)
    try:
        wait_for(lambda: len(states) >= 20, 60, "the bridge's states")
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        code = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        t.close()
    err = proc.stderr.read()
    assert code == 0, err
    assert "servo_bridge 0, emulator 0)" in err, err


@pytest.mark.parametrize("latency_ms", [1.0, 4.0])
def test_a_usb_adapters_latency_timer_holds_each_status_packet(latency_ms):
    """The emulated host link as a USB serial adapter: each READ's status packet reaches
    the SDK one latency timer after it left the wire, so 18 READs cost at least 18 timers,
    what no schedule of single READs gets around, and (where a timer is long against the
    host's own turnaround) fewer than 36: one timer a READ, not two."""
    emu = Ax12Bus(list(range(1, 19)), wire_timing=True, usb_latency_s=latency_ms * 1e-3)
    b = Bus(emu.path)
    try:
        b.read(1, "Present_Position")  # the port open and warm
        t0 = time.perf_counter()
        for i in range(1, 19):
            b.read(i, "Present_Position")
        took = time.perf_counter() - t0
    finally:
        b.close()
        emu.close()
    assert took >= 18 * latency_ms * 1e-3
    if latency_ms >= 4.0:
        # Not "18 timers plus 1.5 ms": on the AMD EPYC of docs/bench.md the host's own
        # turnaround (select() waking late) took 18 READs at 4 ms to 101 ms.
        assert took < 18 * 2 * latency_ms * 1e-3


def test_the_usb_latency_timer_has_the_adapters_range():
    with pytest.raises(ValueError, match="within 0..255 ms"):
        Ax12Bus([1], usb_latency_s=0.3)


@pytest.mark.slow
def test_start_up_pings_a_servo_again_before_it_counts_as_missing(emu, monkeypatch):
    """A status packet lost at start-up (noise on the wire, a busy host) is asked for again,
    START_TRIES in all, for the PINGs and for the READs and WRITEs after them, each try paced
    (START_PAUSE_S) so that a host busy for a few milliseconds does not miss them all; a
    servo lost every time is reported missing by its id, a READ lost every time as lost."""
    import time
    from types import SimpleNamespace

    from services.servo_bridge import dynamixel_backend as backend
    from services.servo_bridge.dynamixel_backend import START_PAUSE_S, START_TRIES, DynamixelServoBus
    from services.servo_bridge.dynamixel_port import LostStatus

    def losing_after(hw, op, n=1):
        """Servo 18's next `n` status packets lost right after its `op` (PING: its READ's;
        READ: its first WRITE's)."""
        inner = getattr(hw.bus, op)

        def wrapped(sid, *args):
            out = inner(sid, *args)
            if sid == 18:
                emu.lose_status(18, n)
                setattr(hw.bus, op, inner)
            return out
        setattr(hw.bus, op, wrapped)

    for case in ("ping", "read_block", None):
        hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
        if case is None:
            emu.lose_status(18, START_TRIES - 1)  # its first PINGs
        else:
            losing_after(hw, case)
        try:
            hw.start()
            assert hw.read().position_ticks and emu.lose.get(18, 0) == 0, case
        finally:
            hw.close()
    emu.lose_status(11, START_TRIES)
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    try:
        t0 = time.monotonic()
        with pytest.raises(ConnectionError, match=r"no answer from servo ids \[11\]"):
            hw.start()
        assert time.monotonic() - t0 >= START_PAUSE_S * sum(range(START_TRIES))
    finally:
        hw.close()
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    losing_after(hw, "ping", n=START_TRIES)  # servo 18 answers its PING, never its READ
    pauses: list[float] = []
    # The backend's own clock only: the emulator's thread keeps the real one.
    clock = SimpleNamespace(monotonic_ns=time.monotonic_ns, sleep=lambda s: (pauses.append(s), time.sleep(s)))
    monkeypatch.setattr(backend, "time", clock)
    try:
        with pytest.raises(LostStatus):
            hw.start()
        assert pauses == [START_PAUSE_S * k for k in range(1, START_TRIES)]
        assert emu.lose.get(18, 0) == 0 and not hw.started  # every loss was a try; torque never came on
    finally:
        hw.close()


def _stray_after_clear(bus, emu, servo_id, on_clear):
    """Servo `servo_id`'s late status packet (no data, as a PING's) arrives right after the
    host clears its input on the `on_clear`-th instruction: what a loaded host meets when it
    gave up on a reply a moment too early."""
    clear, count = bus.port.clearPort, [0]

    def clearing():
        clear()
        count[0] += 1
        if count[0] == on_clear:
            emu.stray_status(servo_id)
            time.sleep(0.005)  # through the pty before the instruction's own answer
    bus.port.clearPort = clearing


def test_a_late_status_packet_is_not_taken_for_the_answer(bus, emu):
    """A status packet of the right id but the wrong length (an earlier instruction's) is no
    answer: a READ reports it lost, a PING counts as unanswered, and the next try works.
    The SDK alone takes it as the answer and indexes data it does not have."""
    from robot.ax12a import MODEL_NUMBER
    from services.servo_bridge.dynamixel_port import LostStatus
    _stray_after_clear(bus, emu, 9, on_clear=2)  # the ping's model READ
    assert bus.ping(9) is None
    assert bus.ping(9) == MODEL_NUMBER
    _stray_after_clear(bus, emu, 9, on_clear=1)
    with pytest.raises(LostStatus, match=r"id 9: a status packet with 0 data bytes, not 2 \(the late answer"):
        bus.read(9, "Present_Position")
    assert bus.read(9, "Present_Position") == 512


def test_start_up_survives_a_late_status_packet(emu):
    """The bridge's start-up pings again after a late packet rather than failing."""
    from services.servo_bridge.dynamixel_backend import DynamixelServoBus
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1, reads_per_cycle=18)
    try:
        _stray_after_clear(hw.bus, emu, 1, on_clear=2)
        hw.start()
        assert len(hw.read().position_ticks) == 18
    finally:
        hw.close()
