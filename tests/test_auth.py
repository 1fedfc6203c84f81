"""Only authorised peers in command: `blindhex auth init` writes a PKI and a
zenoh config per role; a servo bridge (lockstep: it advances only when a command is
applied) routes with the robot's config. Real zenoh sessions over mutual TLS on loopback."""

from __future__ import annotations

import stat
import subprocess
import sys
import time

import pytest

from schemas import BridgeSafety, EStop, GaitEvent, GaitStatus, ServoCommand, ServoState
from schemas.topics import BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, GAIT_EVENTS, GAIT_STATUS, SERVO_COMMAND, SERVO_STATE
from services.errors import Unreachable
from services.transport import Transport, ZenohOptions
from services_helpers import accepts, free_endpoint, wait_for

pytestmark = pytest.mark.slow  # every test here starts processes


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "blindhex.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("auth")
    r = cli("auth", "init", str(d))
    assert r.returncode == 0, r.stderr
    return d


def tls_port() -> str:
    return free_endpoint().replace("tcp/", "tls/")


def session(pki, role: str, ep: str) -> Transport:
    return Transport(ZenohOptions(config_file=str(pki / f"{role}.json5"), connect=(ep,)), "phantomx")


def test_auth_init_writes_a_pki_and_a_config_per_role(pki):
    for name in ("router.json5", "robot.json5", "operator.json5", "viewer.json5"):
        ZenohOptions(config_file=str(pki / name)).config()  # each loads as a zenoh config
    for key in ("ca", "robot", "operator", "viewer"):
        assert stat.S_IMODE((pki / "pki" / f"{key}.key").stat().st_mode) == 0o600
        assert (pki / "pki" / f"{key}.pem").read_text().startswith("-----BEGIN CERTIFICATE-----")
    r = cli("auth", "init", str(pki))
    assert r.returncode == 2 and "not overwritten without --force" in r.stderr


@pytest.fixture
def bridge(pki):
    ep = tls_port()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "servo-bridge", "--backend", "sim", "--terrain",
                             "flat", "--lockstep", "--zenoh-config", str(pki / "router.json5"), "--zenoh-listen", ep],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: proc.poll() is not None or accepts(ep.replace("tls/", "tcp/")), 30, "the bridge listening")
    yield proc, ep
    proc.terminate()
    proc.wait(10)


def answer_of(state: ServoState, seq: int) -> ServoCommand:
    return ServoCommand(robot="phantomx", stamp_ns=state.stamp_ns, seq=seq, ids=state.ids,
                        goal_ticks=state.position_ticks, moving_speed=[0] * len(state.ids))


def test_a_viewer_sees_but_does_not_command_an_operator_does(pki, bridge):
    """The lockstep bridge answers a command by advancing: the viewer's answer to its state
    is dropped by the router's ACL (the state stays the same); the operator's identical
    command is applied (the next state comes)."""
    _, ep = bridge
    viewer, operator = session(pki, "viewer", ep), session(pki, "operator", ep)
    try:
        seen: dict[str, list[ServoState]] = {"viewer": [], "operator": []}
        viewer.subscribe(SERVO_STATE, seen["viewer"].append)
        operator.subscribe(SERVO_STATE, seen["operator"].append)
        wait_for(lambda: seen["viewer"] and seen["operator"], 20, "servo states at both")
        first = seen["viewer"][-1]
        for k in range(5):
            viewer.publish(SERVO_COMMAND, answer_of(first, k))
            time.sleep(0.1)
        time.sleep(0.5)  # the bridge repeats an unanswered state every 0.25 s
        assert {s.stamp_ns for s in seen["viewer"]} == {first.stamp_ns}  # never applied
        operator.publish(SERVO_COMMAND, answer_of(first, 10))
        wait_for(lambda: seen["viewer"][-1].stamp_ns > first.stamp_ns, 5, "the next state")
        # A gait on the operator's laptop: its status reaches the others, and it is seen alive;
        # the viewer's own are not passed on.
        got: dict[str, set[int]] = {"viewer": set(), "operator": set()}
        viewer.subscribe(GAIT_STATUS, lambda m: got["viewer"].add(m.stamp_ns))
        operator.subscribe(GAIT_STATUS, lambda m: got["operator"].add(m.stamp_ns))
        for stamp, t in ((1, viewer), (2, operator)):  # (a session sees its own puts: the ACL is between)
            t.publish(GAIT_STATUS, GaitStatus(robot="phantomx", stamp_ns=stamp, gait="adaptive", leg="left_front",
                                              phase="hold", leg_steps=0, touchdowns=0, support_legs=6))
        wait_for(lambda: 2 in got["viewer"], 5, "the operator's gait status at the viewer")
        time.sleep(0.5)
        assert 1 not in got["operator"]  # the viewer's was not passed on
        operator.announce("gait")
        wait_for(lambda: "gait" in viewer.alive(0.3), 5, "the operator's gait alive")
    finally:
        viewer.close()
        operator.close()


def test_anyone_let_in_may_stop_the_robot_only_an_operator_may_release_it(pki, bridge):
    _, ep = bridge
    viewer, operator = session(pki, "viewer", ep), session(pki, "operator", ep)
    try:
        safety: list[BridgeSafety] = []
        viewer.subscribe(BRIDGE_SAFETY, safety.append)
        wait_for(lambda: safety, 20, "the bridge's safety state")
        viewer.publish(ESTOP, EStop(robot="phantomx", stamp_ns=1, engage=True, sender="viewer"))
        wait_for(lambda: safety[-1].state == "estop", 5, "the e-stop")
        viewer.publish(ESTOP_RELEASE, EStop(robot="phantomx", stamp_ns=2, engage=False, sender="viewer"))
        time.sleep(1.5)  # the state repeats once a second: still latched
        assert safety[-1].state == "estop"
        operator.publish(ESTOP_RELEASE, EStop(robot="phantomx", stamp_ns=3, engage=False, sender="operator"))
        wait_for(lambda: safety[-1].state == "ok", 5, "the release")
        assert "operator" in safety[-1].detail
    finally:
        viewer.close()
        operator.close()


def test_no_certificate_no_session(pki, bridge, tmp_path):
    _, ep = bridge
    t0 = time.monotonic()
    with pytest.raises(Unreachable, match="certificate the router refuses"):
        Transport(ZenohOptions(mode="client", connect=(ep,), scouting=False), "phantomx")  # TLS, no client cert
    assert time.monotonic() - t0 < 10
    with pytest.raises(Unreachable):
        Transport(ZenohOptions(mode="client", connect=(ep.replace("tls/", "tcp/"),), scouting=False), "phantomx")
    other = tmp_path / "other"
    assert cli("auth", "init", str(other)).returncode == 0  # a second, unrelated CA
    with pytest.raises(Unreachable):
        session(other, "operator", ep)


def test_up_runs_its_services_as_the_robot_behind_the_acl(pki):
    """up with the router config: its children connect with robot.json5 beside it, and a
    viewer's `status` sees them; through the command line a viewer's e-stop holds the
    robot, its release is dropped by the ACL, an operator's is not."""
    ep = tls_port()
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "up", "--terrain", "flat", "--lockstep",
                             "--zenoh-config", str(pki / "router.json5"), "--zenoh-listen", ep],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: proc.poll() is not None or accepts(ep.replace("tls/", "tcp/")), 30, "up listening")
        viewer = session(pki, "viewer", ep)
        try:
            wait_for(lambda: {"servo_bridge", "gait", "leveling"} <= set(viewer.alive(0.3)), 30, "the services")
        finally:
            viewer.close()
        r = cli("status", "--zenoh-config", str(pki / "viewer.json5"), "--zenoh-connect", ep, "--duration", "1")
        assert r.returncode == 0 and "servo_bridge" in r.stdout and "hexapod/phantomx/servo/state" in r.stdout, r.stderr
        r = cli("estop", "--zenoh-config", str(pki / "viewer.json5"), "--zenoh-connect", ep)
        assert r.returncode == 0 and "estop" in r.stdout, r.stderr
        r = cli("estop", "--release", "--wait", "1.5", "--zenoh-config", str(pki / "viewer.json5"),
                "--zenoh-connect", ep)
        assert r.returncode == 1 and "not confirmed" in r.stderr  # the ACL dropped it
        r = cli("estop", "--release", "--zenoh-config", str(pki / "operator.json5"), "--zenoh-connect", ep)
        assert r.returncode == 0 and "released" in r.stdout, r.stderr
        watcher = session(pki, "viewer", ep)
        try:  # an operator's drive reaches the gait on the robot (a viewer's would not)
            events: list[GaitEvent] = []
            watcher.subscribe(GAIT_EVENTS, events.append)
            r = cli("drive", "--turn-deg-s", "2", "--for", "1.5", "--zenoh-config", str(pki / "operator.json5"),
                    "--zenoh-connect", ep)
            assert r.returncode == 0, r.stderr
            try:
                wait_for(lambda: any(e.kind == "mode" and "turn +2.0" in e.detail for e in events), 10, "the gait driven")
            except AssertionError:
                print("EVENTS", [(e.kind, e.detail) for e in events][-10:], r.stderr)
                raise
        finally:
            watcher.close()
    finally:
        proc.terminate()
        proc.wait(15)
