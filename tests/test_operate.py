"""Operating the robot from a laptop: `blindhex drive` and `blindhex estop`
against `blindhex up` over real zenoh, the bridge's safety gate (e-stop, deadman) as a
pure state machine and in the bridge itself, on the in-memory bus."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from typing import Iterator

import numpy as np
import pytest

from robot import load_robot
from robot.kinematics import quat_to_matrix
from schemas import BridgeSafety, EStop, GaitEvent, ServoCommand, SimTruth
from schemas.topics import BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, GAIT_EVENTS, SERVO_COMMAND, SERVO_STATE, SIM_TRUTH
from services.messaging import InMemoryTransport
from services.servo_bridge.safety import FRESH_COMMANDS, SafetyGate
from services.servo_bridge.service import ServoBridgeService
from services.servo_bridge.sim_backend import SimServoBus
from services.sim.terrain import parse_terrain
from services.sim.world import SimWorld
from services.transport import Transport
from services_helpers import accepts, free_endpoint, peer, start, wait_for

ROBOT = load_robot()


# ---- the gate, pure ----

def test_estop_latches_until_released_and_then_wants_a_new_command():
    g = SafetyGate(0.3)
    g.command(0.0)
    assert g.may_apply()
    assert g.estop(True, "viewer").state == "estop" and not g.may_apply()
    assert g.estop(True, "again") is None  # latched: no second change
    g.command(0.1)  # commands keep coming: held
    assert not g.may_apply() and g.check(10.0) is None  # no deadman over an e-stop
    ch = g.estop(False, "operator")
    assert ch is not None and ch.state == "ok" and "operator" in ch.detail
    assert not g.may_apply()  # the command queued before the release is not applied
    g.command(0.2)
    assert g.may_apply()


def test_the_deadman_holds_on_silence_and_wants_a_fresh_stream():
    g = SafetyGate(0.3)
    assert g.check(5.0) is None  # not armed before the first command
    g.command(0.0)
    assert g.check(0.29) is None
    ch = g.check(0.31)
    assert ch is not None and ch.state == "deadman" and "no valid command for 310 ms" in ch.detail
    assert not g.may_apply()
    g.command(1.0)                     # one stray command
    g.command(2.0)                     # too late after it: the streak starts again
    assert g.state == "deadman"
    for k in range(FRESH_COMMANDS - 1):
        g.command(2.01 + 0.01 * k)
    assert g.state == "ok" and g.may_apply()


def test_no_deadman_without_a_timeout():
    g = SafetyGate(None)
    g.command(0.0)
    assert g.check(100.0) is None and g.may_apply()


# ---- the gate in the bridge ----

def lockstep_bridge():
    bus = InMemoryTransport("phantomx")
    world = SimWorld(ROBOT, parse_terrain("flat"))
    bridge = ServoBridgeService(bus, ROBOT, SimServoBus(world), 0.01, world=world)
    return bus, world, bridge


def answer(bus, bridge, goal_offset_ticks=0) -> ServoCommand:
    """The command answering the bridge's last state: its goals, shifted."""
    st = bus.published[SERVO_STATE.suffix][-1]
    cmd = ServoCommand(robot="phantomx", stamp_ns=st.stamp_ns, seq=len(bus.published.get(SERVO_COMMAND.suffix, [])),
                       ids=st.ids, goal_ticks=[int(np.clip(t + goal_offset_ticks, 200, 800)) for t in st.position_ticks],
                       moving_speed=[0] * 18)
    bus.publish(SERVO_COMMAND, cmd)
    return cmd


def test_an_estop_holds_within_the_control_period_it_arrives_in():
    """In lockstep: the e-stop arrives between two cycles; the very next cycle applies
    nothing (0 periods of latency), time goes on, the release lets the next one through."""
    bus, world, bridge = lockstep_bridge()
    bridge.lockstep_begin()
    for _ in range(5):
        answer(bus, bridge)
        assert bridge.lockstep_step()
    applied = bridge.applied
    bus.publish(ESTOP, EStop(robot="phantomx", stamp_ns=1, engage=True, sender="test"))
    for _ in range(5):
        answer(bus, bridge, goal_offset_ticks=40)
        assert bridge.lockstep_step()
    assert bridge.applied == applied and bridge.held == 5 and world.time_s == pytest.approx(0.10)
    safety = bus.published[BRIDGE_SAFETY.suffix]
    assert [s.state for s in safety if s.changes] == ["estop"] and "test" in safety[-1].detail  # said once
    bus.publish(ESTOP, EStop(robot="phantomx", stamp_ns=2, engage=False, sender="op"))  # not on this key
    assert bridge.safety.state == "estop" and bus.rejected[ESTOP.suffix].count == 1
    bus.publish(ESTOP_RELEASE, EStop(robot="phantomx", stamp_ns=2, engage=False, sender="op"))
    answer(bus, bridge)
    assert bridge.lockstep_step() and bridge.applied == applied + 1


def test_the_deadman_in_a_paced_bridge():
    """Real time: commands for 0.3 s, then none: within the timeout plus a period the
    bridge holds and says so; commands again: it applies them after a fresh stream."""
    bus, world, bridge = InMemoryTransport("phantomx"), SimWorld(ROBOT, parse_terrain("flat")), None
    bridge = ServoBridgeService(bus, ROBOT, SimServoBus(world), 0.01, world=world, fifo=False,
                                command_timeout_s=0.1)
    stop = threading.Event()
    runner = threading.Thread(target=bridge.run_realtime, args=(stop,), daemon=True)
    runner.start()
    try:
        def stream(seconds: float) -> None:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                answer(bus, bridge)
                time.sleep(0.01)
        wait_for(lambda: bus.published.get(SERVO_STATE.suffix), 5, "a state")
        stream(0.3)
        silent_from = time.monotonic()
        wait_for(lambda: bridge.safety.state == "deadman", 2, "the deadman")
        assert time.monotonic() - silent_from < 0.1 + 0.05
        applied = bridge.applied
        stream(0.3)
        assert bridge.safety.state == "ok" and bridge.applied > applied
    finally:
        stop.set()
        runner.join(2)
    changes = {s.changes: s.state for s in bus.published[BRIDGE_SAFETY.suffix]}
    states = [changes[k] for k in sorted(changes)]
    assert "deadman" in states and states[-1] == "ok"


# ---- against `up`, as a person runs them ----

def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "blindhex.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


class Truths:
    def __init__(self, t) -> None:
        self.rows: list[tuple[float, float, float, float]] = []
        t.subscribe(SIM_TRUTH, self.on)

    def on(self, tr: SimTruth) -> None:
        r = quat_to_matrix(tr.q_world_body)
        self.rows.append((tr.stamp_ns * 1e-9, math.degrees(math.atan2(r[1, 0], r[0, 0])), *tr.p_world_body_m[:2]))

    def yaw_rate(self, t0: float, t1: float) -> float:
        a = np.array(self.rows)
        yaw = np.degrees(np.unwrap(np.radians(a[:, 1])))
        i, j = np.searchsorted(a[:, 0], t0), np.searchsorted(a[:, 0], t1) - 1
        return float((yaw[j] - yaw[i]) / (a[j, 0] - a[i, 0]))


@contextmanager
def up_running(gait: str, clock: str) -> Iterator[tuple[str, Transport]]:
    """`blindhex up` on flat ground on a fresh endpoint, and a peer connected to it once
    its services are alive; both stopped however the test ends."""
    ep = free_endpoint()
    proc = start("up", "--terrain", "flat", "--gait", gait, clock, endpoint=ep)
    t = peer(ep)
    try:
        wait_for(lambda: {"servo_bridge", "gait", "leveling"} <= set(t.alive(0.3)), 30, "the services")
        yield ep, t
    finally:
        t.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)


@pytest.mark.slow
@pytest.mark.parametrize("gait, turn, seconds", [("regular", 3.0, 6.0), ("adaptive", 1.5, 12.0)])
@pytest.mark.parametrize("clock", ["--lockstep", "--realtime"])
def test_drive_turns_the_robot_then_stops_it(clock, gait, turn, seconds):
    """`drive --turn-deg-s W --for S` against `up`: the robot turns at W deg/s of its own
    clock, within 30 % (W within what each gait's legs reach), then stops."""
    with up_running(gait, clock) as (ep, t):
        truths = Truths(t)
        wait_for(lambda: truths.rows and truths.rows[-1][0] > 1.5, 30, "standing")
        start_s = truths.rows[-1][0]
        r = run_cli("drive", "--turn-deg-s", str(turn), "--for", str(seconds), "--zenoh-connect", ep, "--no-scouting")
        assert r.returncode == 0, r.stderr
        end_s = truths.rows[-1][0]
        rate = truths.yaw_rate(start_s + 2.0, end_s)
        assert rate == pytest.approx(turn, rel=0.3)
        wait_for(lambda: truths.rows[-1][0] > end_s + 3.0, 30, "the step under way finished")  # sim time
        settled = truths.rows[-1][0]
        assert abs(truths.yaw_rate(settled - 1.0, settled)) < 0.1 * turn  # stopped


@pytest.mark.slow
def test_estop_and_release_from_the_command_line():
    with up_running("adaptive", "--realtime") as (ep, t):
        safety: list[BridgeSafety] = []
        t.subscribe(BRIDGE_SAFETY, safety.append)
        truths = Truths(t)
        wait_for(lambda: truths.rows and truths.rows[-1][0] > 3.0, 30, "walking")
        r = run_cli("estop", "--zenoh-connect", ep, "--no-scouting")
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("bridge: estop: e-stop from estop@")
        time.sleep(0.3)  # the last step under way settles
        held_from = len(truths.rows)
        time.sleep(1.5)
        xy = np.array([row[2:] for row in truths.rows[held_from:]])
        assert np.ptp(xy, axis=0).max() < 0.002  # held: the body does not move
        r = run_cli("estop", "--release", "--zenoh-connect", ep, "--no-scouting")
        assert r.returncode == 0 and "released" in r.stdout, r.stderr
        x_released = truths.rows[-1][2]
        wait_for(lambda: truths.rows[-1][2] > x_released + 0.003, 20, "walking again")
        changes = {s.changes: s.state for s in safety}  # each change once (the state repeats at 1 Hz)
        assert [changes[k] for k in sorted(changes)][-2:] == ["estop", "ok"]


@pytest.mark.slow
def test_drive_refuses_what_it_cannot_do():
    r = run_cli("drive", "--turn-deg-s", "500", "--for", "1")
    assert r.returncode == 2 and "argument --turn-deg-s: must be within -90..90 deg/s, got 500" in r.stderr
    r = run_cli("drive", "--turn-deg-s", "3")
    assert r.returncode == 2 and "give --for S" in r.stderr


@pytest.mark.slow
def test_a_killed_gait_leaves_the_robot_held_by_the_deadman():
    """The gait on a laptop (or its link) gone mid-walk: the real-time bridge holds every
    servo within its command timeout and says so; the body stays where it was."""
    ep = free_endpoint()
    bridge = start("servo-bridge", "--backend", "sim", "--terrain", "flat", "--realtime", "--zenoh-mode", "router",
                   endpoint=ep)
    client = ["--zenoh-mode", "client", "--zenoh-connect", ep, "--no-scouting"]
    wait_for(lambda: bridge.poll() is not None or accepts(ep), what="the bridge listening")
    lev = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "leveling", *client],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    gait = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "gait", *client],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t = peer(ep)
    safety: list[tuple[float, BridgeSafety]] = []
    t.subscribe(BRIDGE_SAFETY, lambda m: safety.append((time.monotonic(), m)))
    try:
        truths = Truths(t)
        wait_for(lambda: truths.rows and truths.rows[-1][0] > 3.0, 30, "walking")
        gait.kill()
        killed = time.monotonic()
        wait_for(lambda: any(m.state == "deadman" for _, m in safety), 3, "the deadman")
        took = next(at for at, m in safety if m.state == "deadman") - killed
        assert took < 0.3 + 0.1  # the 300 ms timeout, a period and delivery
        time.sleep(0.2)
        n = len(truths.rows)
        time.sleep(1.0)
        xy = np.array([row[2:] for row in truths.rows[n:]])
        assert np.ptp(xy, axis=0).max() < 0.002
    finally:
        t.close()
        for p in (gait, lev):
            p.kill()
            p.wait()
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(10)


@pytest.mark.slow
def test_a_killed_drive_stops_the_walk_at_its_deadline():
    with up_running("regular", "--realtime") as (ep, t):
        events: list[tuple[float, GaitEvent]] = []
        t.subscribe(GAIT_EVENTS, lambda e: events.append((time.monotonic(), e)))
        drive = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "drive", "--speed-m-s", "0.01", "--for", "60",
                                  "--zenoh-connect", ep, "--no-scouting"], stderr=subprocess.DEVNULL)
        wait_for(lambda: any(e.kind == "mode" and e.detail.startswith("walk") for _, e in events), 20, "walking")
        time.sleep(1.0)
        drive.kill()
        killed = time.monotonic()
        drive.wait()
        wait_for(lambda: any(e.kind == "command_timeout" for _, e in events), 3, "the command timeout")
        took = next(at for at, e in events if e.kind == "command_timeout") - killed
        assert 0.35 < took < 0.5 + 0.15  # its 500 ms deadline (less the time since its last send)
        wait_for(lambda: any(e.kind == "mode" and e.detail == "stop" for _, e in events), 3, "the stop")


@pytest.mark.slow
def test_keyboard_teleop_in_a_terminal():
    """drive on a pseudo-terminal, as a person types: each key changes what it sends at
    10 Hz, shown on one line; Esc stops and quits."""
    import os
    import pty

    from schemas import WalkCommand
    from schemas.topics import WALK_COMMAND
    from services.transport import Transport, ZenohOptions
    ep = free_endpoint()
    t = Transport(ZenohOptions(mode="peer", listen=(ep,), scouting=False), "phantomx")
    got: list[WalkCommand] = []
    t.subscribe(WALK_COMMAND, got.append)
    controller, terminal = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "drive", "--zenoh-connect", ep, "--no-scouting"],
                            stdin=terminal, stdout=terminal, stderr=subprocess.PIPE, text=True)
    os.close(terminal)
    try:
        wait_for(lambda: len(got) >= 3, 20, "commands at 10 Hz")
        assert got[-1].mode == "stop"
        for key, want in ((b"w", lambda c: c.mode == "walk" and c.forward_m_s == pytest.approx(0.005)),
                          (b"\x1b[A", lambda c: c.forward_m_s == pytest.approx(0.01)),
                          (b"a", lambda c: c.turn_deg_s == pytest.approx(1.0)),
                          (b"\x1b[C", lambda c: c.turn_deg_s == pytest.approx(0.0)),
                          (b"z", lambda c: c.mode == "sit"), (b" ", lambda c: c.mode == "stop")):
            os.write(controller, key)
            wait_for(lambda want=want: got and want(got[-1]), 5, f"the command after {key!r}")
        os.write(controller, b"\x1b")
        assert proc.wait(10) == 0
        screen = b""
        while True:
            try:
                chunk = os.read(controller, 4096)
            except OSError:
                break
            if not chunk:
                break
            screen += chunk
        assert b"space: stop" in screen and b"forward  +1.0 cm/s" in screen and b"stopped" in screen
        assert got[-1].mode == "stop" and got[-1].sender.startswith("drive@")
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(controller)
        t.close()
