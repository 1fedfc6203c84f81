"""The robot at boot: it stays where it lies, every servo's torque off, until an operator
stands it. The safety gate's limp state (pure), the servo bridge limp on the real
dynamixel-sdk over the AX-12A emulator, the gait waiting for it, `up --backend dynamixel
--boot` as a person runs it, and the systemd unit that runs that at boot."""

from __future__ import annotations

import configparser
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from robot import ax12a, load_robot
from schemas import BridgeSafety, EStop, GaitStatus, ServoCommand, ServoState, WalkCommand
from schemas.topics import BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, GAIT_STATUS, SERVO_COMMAND, SERVO_STATE, WALK_COMMAND
from services.gait import make_gait
from services.gait.config import GaitConfig
from services.gait.service import GaitService
from services.messaging import InMemoryTransport
from services.servo_bridge.dynamixel_backend import DynamixelServoBus
from services.servo_bridge.safety import SafetyGate
from services.servo_bridge.service import SAFETY_REPEAT_S, ServoBridgeService
from services.sim.ax12_emulator import Ax12Bus
from services_helpers import free_endpoint, peer, wait_for

ROOT = Path(__file__).resolve().parents[1]
ROBOT = load_robot()
IDS = [int(i) for i in ROBOT.servo_ids]
TORQUE_ENABLE, GOAL = ax12a.CONTROL_TABLE["Torque_Enable"][0], ax12a.CONTROL_TABLE["Goal_Position"][0]
POSITION = ax12a.CONTROL_TABLE["Present_Position"][0]


def walk(mode: str, seq: int = 1) -> WalkCommand:
    return WalkCommand(robot="phantomx", stamp_ns=seq, seq=seq, mode=mode, sender="operator@laptop")  # type: ignore[arg-type]


# ---- the gate, pure ----

def test_limp_is_left_only_on_a_stand_or_walk_command():
    g = SafetyGate(0.3, limp=True)
    assert g.state == "limp" and not g.may_apply()
    g.command(0.0)
    assert not g.may_apply() and g.check(5.0) is None  # no deadman while limp
    assert g.walk("stop", "op") is None and g.walk("sit", "op") is None and g.state == "limp"
    ch = g.walk("stand", "op")
    assert ch is not None and ch.state == "ok" and "op" in ch.detail and "torque on" in ch.detail
    assert not g.may_apply()  # torque not on yet, and that command came before the stand
    g.torque_is_on()
    g.command(10.0)
    assert g.may_apply()
    assert g.check(10.2) is None  # the deadman armed by the first command after the stand, not the one before
    assert g.walk("stand", "op") is None  # left once


def test_an_estop_while_limp_is_released_back_to_limp():
    g = SafetyGate(0.3, limp=True)
    assert g.estop(True, "viewer").state == "estop"
    assert g.walk("walk", "op") is None and g.state == "estop"  # a latched e-stop is not stood past
    ch = g.estop(False, "op")
    assert ch is not None and ch.state == "limp"
    assert g.walk("walk", "op").state == "ok"  # type: ignore[union-attr]
    g.torque_is_on()
    g.estop(True, "viewer")
    assert g.estop(False, "op").state == "ok"  # type: ignore[union-attr]


# ---- the bridge limp on a real bus ----

def test_the_bridge_keeps_torque_off_until_an_operator_stands_the_robot():
    """On the dynamixel-sdk over the emulator: torque stays off and commands are not
    applied, through a stop; a stand turns torque on holding the positions the servos
    are at then (a leg moved by hand meanwhile included), and commands apply after it.
    Stopping, it sits down and turns torque off."""
    emu = Ax12Bus(IDS)
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1)
    bus = InMemoryTransport("phantomx")
    stop = threading.Event()
    runner = None
    try:
        hw.start(torque=False)
        bridge = ServoBridgeService(bus, ROBOT, hw, 0.02, fifo=False, limp=True)
        runner = threading.Thread(target=bridge.run_hardware, args=(stop,), daemon=True)
        runner.start()
        wait_for(lambda: len(bus.published.get(SERVO_STATE.suffix, [])) >= 3, 10, "servo states")
        assert bus.published[BRIDGE_SAFETY.suffix][0].state == "limp"

        def command(offset: int) -> list[int]:
            st = bus.published[SERVO_STATE.suffix][-1]
            goal = [int(np.clip(t + offset, 300, 700)) for t in st.position_ticks]
            bus.publish(SERVO_COMMAND, ServoCommand(robot="phantomx", stamp_ns=st.stamp_ns, seq=st.stamp_ns, ids=st.ids,
                                                    goal_ticks=goal, moving_speed=[0] * 18))
            return goal

        command(30)
        bus.publish(WALK_COMMAND, walk("stop"))
        time.sleep(0.3)
        assert all(emu.servos[i].table[TORQUE_ENABLE] == 0 for i in IDS) and bridge.applied == 0
        emu.servos[3].position = 600.0  # the left front femur, moved by hand while limp
        emu.servos[3].set_word(POSITION, 600)
        bus.publish(WALK_COMMAND, walk("stand", 2))
        wait_for(lambda: all(emu.servos[i].table[TORQUE_ENABLE] == 1 for i in IDS), 5, "torque on")
        assert emu.servos[3].word(GOAL) == 600  # held where it was moved to: no jump
        assert bridge.applied == 0  # the command from before the stand never reaches the bus
        goal = command(-20)
        wait_for(lambda: [emu.servos[i].word(GOAL) for i in IDS] == goal, 5, "a command applied after the stand")
        states = [s.state for s in bus.published[BRIDGE_SAFETY.suffix]]
        assert states[0] == "limp" and states[-1] == "ok"
    finally:
        stop.set()
        if runner is not None:
            runner.join(3)
        hw.close()
        try:  # the SYNC_WRITE of torque off has no reply: it is in once the emulator has read it
            wait_for(lambda: all(emu.servos[i].table[TORQUE_ENABLE] == 0 for i in IDS), 5, "torque off")
        finally:
            emu.close()


def test_a_limp_start_needs_an_ax12a_bus():
    from services.servo_bridge.sim_backend import SimServoBus
    from services.sim.terrain import parse_terrain
    from services.sim.world import SimWorld
    world = SimWorld(ROBOT, parse_terrain("flat"))
    with pytest.raises(ValueError, match="a limp start needs an AX-12A bus"):
        ServoBridgeService(InMemoryTransport("phantomx"), ROBOT, SimServoBus(world), world=world, limp=True)


# ---- the gait waits ----

def lying(stamp_ns: int, femur_lift_rad: float) -> ServoState:
    """A robot lying on its belly, legs splayed; femurs `femur_lift_rad` up."""
    q = np.zeros((6, 3))
    q[:, 1], q[:, 2] = femur_lift_rad, 0.4
    ticks = ax12a.angle_to_ticks(q.reshape(-1), ROBOT.directions, ROBOT.zero_offsets_rad)
    return ServoState(robot="phantomx", stamp_ns=stamp_ns, ids=IDS, position_ticks=[int(t) for t in ticks],
                      speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18, temperature_c=[38] * 18,
                      read_ns=[stamp_ns] * 18)


def test_the_gait_sends_nothing_while_limp_and_stands_up_from_where_the_robot_lies_then():
    bus = InMemoryTransport("phantomx")
    gait = GaitService(bus, make_gait("adaptive", ROBOT, GaitConfig()))
    bus.publish(SERVO_STATE, lying(10_000_000, 0.2))
    gait.step(gait.inbox.recv())  # one tick before the bridge's safety state came
    bus.publish(BRIDGE_SAFETY, BridgeSafety(robot="phantomx", stamp_ns=0, state="limp"))
    n0 = len(bus.published[SERVO_COMMAND.suffix])
    for k in range(2, 100):  # the legs lie elsewhere by the time an operator stands it
        bus.publish(SERVO_STATE, lying(k * 10_000_000, 0.5))
        gait.step(gait.inbox.recv())
    assert len(bus.published[SERVO_COMMAND.suffix]) == n0
    bus.publish(WALK_COMMAND, walk("stand"))
    bus.publish(BRIDGE_SAFETY, BridgeSafety(robot="phantomx", stamp_ns=0, state="ok"))
    for k in range(100, 260):
        bus.publish(SERVO_STATE, lying(k * 10_000_000, 0.5))
        gait.step(gait.inbox.recv())
    first = bus.published[SERVO_COMMAND.suffix][n0]
    lies = lying(0, 0.5).position_ticks
    assert max(abs(g - p) for g, p in zip(first.goal_ticks, lies, strict=True)) <= 2  # from where it lies now
    phases = [s.phase for s in bus.published[GAIT_STATUS.suffix][-160:]]
    assert phases[0] == "stand" and phases[-1] == "hold" and "lift" not in phases


# ---- `up --boot` on the real bus, as a person runs it ----

@pytest.mark.slow
def test_up_at_boot_stays_limp_until_drive_stands_it_and_sits_down_on_sigterm(tmp_path):
    """`up --backend dynamixel --boot`, its bus the emulator's pty: every servo's torque
    off, the gait waiting, the status line says so; `drive --mode stand` stands it (torque
    on, the gait stands and holds); SIGTERM sits it down, torque off, exit 0."""
    emu = Ax12Bus(IDS)
    ep = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "up", "--backend", "dynamixel", "--port", emu.path,
                             "--latency-ms", "1", "--boot", "--log-dir", "-", "--zenoh-listen", ep, "--no-scouting"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t = None
    try:
        t = peer(ep)
        status: list[GaitStatus] = []
        t.subscribe(GAIT_STATUS, status.append)
        states: list[ServoState] = []
        t.subscribe(SERVO_STATE, states.append)
        wait_for(lambda: len(states) > 50, 60, "servo states from up's bridge")
        # The bridge says it is limp on each change and once a second: a gait that ticked
        # before it heard that has its commands refused, and then falls silent.
        goals = [emu.servos[i].word(GOAL) for i in IDS]
        time.sleep(SAFETY_REPEAT_S + 0.5)
        heard = len(status)
        time.sleep(0.5)
        assert len(status) == heard  # the gait sends nothing while the bridge is limp
        assert all(emu.servos[i].table[TORQUE_ENABLE] == 0 for i in IDS)
        assert [emu.servos[i].word(GOAL) for i in IDS] == goals  # and no command reached the bus
        drive = subprocess.run([sys.executable, "-m", "blindhex.cli", "drive", "--mode", "stand", "--for", "2",
                                "--zenoh-connect", ep, "--no-scouting"], capture_output=True, text=True, timeout=60)
        assert drive.returncode == 0, drive.stderr
        assert all(emu.servos[i].table[TORQUE_ENABLE] == 1 for i in IDS)
        wait_for(lambda: status and status[-1].phase == "hold", 20, "the gait standing, then holding")
        assert "lift" not in {s.phase for s in status}
    finally:
        if t is not None:
            t.close()
        proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=30)
        finally:
            torque = [emu.servos[i].table[TORQUE_ENABLE] for i in IDS]
            emu.close()
    assert proc.returncode == 0, err
    assert "bridge limp" in out  # the status line, while it waited
    assert "torque off until an operator stands the robot" in err and "stand command from drive@" in err
    assert "sat down, torque off" in err and torque == [0] * 18


# ---- the systemd unit ----

UNIT = ROOT / "config" / "blindhex.service"


def unit() -> configparser.ConfigParser:
    c = configparser.ConfigParser(interpolation=None, strict=False)
    c.optionxform = str  # type: ignore[assignment,method-assign]
    c.read_string(UNIT.read_text().replace("\\\n", " "))
    return c


def test_the_unit_runs_up_at_boot_and_agrees_with_its_no_restart_rule():
    from blindhex.cli import build_parser
    from blindhex.launch import STOP_GRACE_S
    s = unit()["Service"]
    argv = shlex.split(s["ExecStart"])
    assert argv[0].endswith("/bin/blindhex")
    a = build_parser().parse_args(argv[1:])
    assert (a.command, a.backend, a.boot, a.log_dir) == ("up", "dynamixel", True, "-")
    assert a.port.startswith("/dev/serial/by-id/") and a.latency_ms == 1
    assert s["Restart"] == "on-failure" and s["KillSignal"] == "SIGTERM"
    assert float(s["TimeoutStopSec"]) > STOP_GRACE_S  # up's children sit the robot down first
    assert s["StandardOutput"] == s["StandardError"] == "journal" and "dialout" in s["SupplementaryGroups"]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_accepts_the_unit(tmp_path):
    """systemd-analyze verify, ExecStart pointed at this checkout's blindhex: no warning."""
    text = UNIT.read_text()
    here = Path(sys.executable).with_name("blindhex")
    path = tmp_path / "blindhex.service"
    path.write_text(text.replace(shlex.split(unit()["Service"]["ExecStart"])[0], str(here)))
    r = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr


def test_estop_release_while_limp_reports_limp():
    """`estop --release` confirms a release back to limp as it confirms one to ok."""
    bus = InMemoryTransport("phantomx")
    emu = Ax12Bus(IDS)
    hw = DynamixelServoBus(ROBOT, emu.path, latency_ms=1)
    try:
        hw.start(torque=False)
        bridge = ServoBridgeService(bus, ROBOT, hw, 0.02, fifo=False, limp=True)
        bus.publish(ESTOP, EStop(robot="phantomx", stamp_ns=1, engage=True, sender="viewer"))
        bus.publish(ESTOP_RELEASE, EStop(robot="phantomx", stamp_ns=2, engage=False, sender="op"))
        assert [s.state for s in bus.published[BRIDGE_SAFETY.suffix]] == ["estop", "limp"]
        assert bridge.safety.state == "limp"
    finally:
        hw.close()
        emu.close()
