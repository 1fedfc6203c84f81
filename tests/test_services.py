"""Each service in isolation, as a real process over real zenoh on loopback: the test
feeds scripted messages and asserts what the service publishes or answers; bad input on
every subscribed key is rejected, counted and logged, and the service keeps running."""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest

from robot import ax12a, load_robot
from robot.kinematics import ik
from schemas import LevelingRequest, LevelingResult, ServoCommand, ServoState, decode, encode
from schemas.topics import (GAIT_EVENTS, GAIT_STATUS, LEVELING, SERVO_COMMAND, SERVO_STATE, SIM_TRUTH)
from services.leveling import level
from services_helpers import running, stop

ROBOT = load_robot()
STANCE_Q = ik(ROBOT, ROBOT.stance_feet()).reshape(-1)
STANCE_TICKS = ax12a.angle_to_ticks(STANCE_Q, ROBOT.directions, ROBOT.zero_offsets_rad)


def state_msg(stamp_ns: int, ticks=STANCE_TICKS, robot="phantomx") -> ServoState:
    return ServoState(robot=robot, stamp_ns=stamp_ns, ids=ROBOT.servo_ids.tolist(),
                      position_ticks=[int(t) for t in ticks], speed_raw=[0] * 18, load_raw=[0] * 18,
                      voltage_dv=[111] * 18, temperature_c=[38] * 18, read_ns=[stamp_ns] * 18)


def command_msg(stamp_ns: int, seq: int, ticks=STANCE_TICKS, robot="phantomx") -> ServoCommand:
    return ServoCommand(robot=robot, stamp_ns=stamp_ns, seq=seq, ids=ROBOT.servo_ids.tolist(),
                        goal_ticks=[int(t) for t in ticks], moving_speed=[0] * 18)


def put_raw(t, topic, payload: bytes) -> None:
    t.session.put(topic.key("phantomx"), payload)


# ---------------------------------------------------------------- leveling
@pytest.fixture
def leveling():
    with running("leveling", alive="leveling") as (proc, client):
        yield proc, client


def feet_request(feet, rid=1, robot="phantomx") -> LevelingRequest:
    return LevelingRequest(robot=robot, stamp_ns=5, request_id=rid, p_body_foot_m=np.asarray(feet).tolist())


@pytest.mark.slow
def test_leveling_answers_with_the_solver(leveling):
    _, client = leveling
    feet = ROBOT.stance_feet()
    feet[0, 2] += 0.03
    res = client.query(LEVELING, feet_request(feet, 7), LevelingResult, 2.0)
    ref = level(feet)
    assert res.request_id == 7 and res.stamp_ns == 5
    assert np.allclose(res.rotation, ref.rotation.reshape(-1)) and np.allclose(res.p_body_foot_m, ref.feet)


@pytest.mark.slow
@pytest.mark.parametrize("payload, message", [
    (b"{nope", "malformed JSON"),
    (b'{"robot":"phantomx","stamp_ns":1,"request_id":1,"p_body_foot_m":[[0,0,0]]}', "p_body_foot_m"),
    (json.dumps({"robot": "phantomx", "stamp_ns": 1, "request_id": 1,
                 "p_body_foot_m": [[0.1 * i, 0.0, -0.1] for i in range(6)]}).encode(), "collinear"),
    (json.dumps({"robot": "phantomx", "stamp_ns": 1, "request_id": 1,
                 "p_body_foot_m": [[0.0, 0.0, 1e999]] * 6}).encode(), "malformed JSON"),  # Infinity
    (json.dumps({"robot": "phantomx", "stamp_ns": 1, "request_id": 1,
                 "p_body_foot_m": [[0.0, 0.0, 1e300]] * 6}).encode(), "p_body_foot_m"),
    (encode(LevelingRequest(robot="otherbot", stamp_ns=1, request_id=1,
                            p_body_foot_m=ROBOT.stance_feet().tolist())), "robot 'otherbot'"),
], ids=["malformed", "wrong-length", "collinear", "inf", "huge", "wrong-robot"])
def test_leveling_bad_requests_get_an_error_and_it_keeps_serving(leveling, payload, message):
    proc, client = leveling
    replies = list(client.session.get(LEVELING.key("phantomx"), payload=payload, timeout=2.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert message in replies[0].err.payload.to_bytes().decode()
    good = client.query(LEVELING, feet_request(ROBOT.stance_feet(), 2), LevelingResult, 2.0)
    assert good.request_id == 2 and proc.poll() is None
    code, took, err = stop(proc, signal.SIGINT)
    assert code == 0 and took < 2.0
    assert "rejected" in err and message in err


# ---------------------------------------------------------------- gait
class Recorder:
    def __init__(self, t, *topics):
        self.msgs = {tp.suffix: [] for tp in topics}
        self.cv = threading.Condition()
        for tp in topics:
            t.subscribe(tp, lambda m, s=tp.suffix: self._add(s, m))

    def _add(self, suffix, m):
        with self.cv:
            self.msgs[suffix].append(m)
            self.cv.notify_all()

    def wait(self, suffix, pred, timeout_s=10.0):
        with self.cv:
            ok = self.cv.wait_for(lambda: any(pred(m) for m in self.msgs[suffix]), timeout_s)
            assert ok, f"no matching {suffix} message; got {len(self.msgs[suffix])}"
            return next(m for m in self.msgs[suffix] if pred(m))


@pytest.fixture
def gait():
    with running("gait", "--leveling-timeout", "0.2", alive="gait") as (proc, t):
        yield proc, t, Recorder(t, SERVO_COMMAND, GAIT_STATUS, GAIT_EVENTS)


@pytest.fixture
def lockstep_gait():
    with running("gait", "--leveling-timeout", "0.2", "--lockstep", alive="gait") as (proc, t):
        yield proc, t, Recorder(t, SERVO_COMMAND, GAIT_STATUS, GAIT_EVENTS)


@pytest.mark.slow
def test_gait_answers_each_state_with_a_command_of_the_same_stamp(gait):
    proc, t, rec = gait
    for k in range(5):
        t.publish(SERVO_STATE, state_msg(k * 10_000_000))
        cmd = rec.wait("servo/command", lambda m, k=k: m.stamp_ns == k * 10_000_000)
        assert sorted(cmd.ids) == list(range(1, 19))
    st = rec.wait("gait/status", lambda m: m.stamp_ns == 40_000_000)
    assert st.phase == "stand" and st.gait == "adaptive"


@pytest.mark.slow
@pytest.mark.parametrize("payload, message", [
    (b"not json", "malformed JSON"),
    (json.dumps({**json.loads(encode(state_msg(1))), "position_ticks": [512] * 17}).encode(), "lengths differ"),
    (json.dumps({**json.loads(encode(state_msg(1))), "position_ticks": [5000] * 18}).encode(), "position_ticks"),
    (json.dumps({**json.loads(encode(state_msg(1))), "load_raw": ["x"] * 18}).encode(), "load_raw"),
    (encode(state_msg(1, robot="otherbot")), "robot 'otherbot'"),
], ids=["malformed", "lengths", "ticks-range", "types", "wrong-robot"])
def test_gait_rejects_bad_servo_state(gait, payload, message):
    proc, t, rec = gait
    put_raw(t, SERVO_STATE, payload)
    t.publish(SERVO_STATE, state_msg(20_000_000))  # a good one after the bad
    rec.wait("servo/command", lambda m: m.stamp_ns == 20_000_000)
    assert all(m.stamp_ns == 20_000_000 for m in rec.msgs["servo/command"])  # nothing from the bad one
    code, took, err = stop(proc)
    assert code == 0 and took < 2.0 and "rejected" in err and message in err


@pytest.mark.slow
def test_gait_leveling_timeout_is_safe_and_logged(gait):
    """No leveling service: the gait reaches its first level phase (the scripted servo
    reports zero speed, so the descending foot reads as held: a touchdown), waits 0.2 s,
    reports leveling_failed, keeps every foot where it is and goes on with the next leg.
    (Its Present Load reads 0 too: before the first lift the stance feet are pressed and,
    finding no weight, put back, each a `pressed` event; the lift guard, finding no foot
    loaded, sends the lifting leg back down once, a `lift_aborted` event, and they are
    pressed again.)"""
    proc, t, rec = gait
    ticks, stamp = drive_to_first_level(t, rec, STANCE_TICKS.copy())
    pressed = [e for e in rec.msgs["gait/events"] if e.kind == "pressed"]
    assert pressed and all("put back where it was" in e.detail for e in pressed)
    kinds = [e.kind for e in rec.msgs["gait/events"] if e.kind != "pressed"]
    assert kinds[0] == "lift_aborted" and kinds.count("lift_aborted") == 1
    assert kinds.index("leveling_failed") > 1 and kinds[1] in ("touchdown", "no_ground")
    failed = next(e for e in rec.msgs["gait/events"] if e.kind == "leveling_failed")
    assert "no service answers" in failed.detail
    held = ticks.copy()
    for k in range(1, 40):  # the level phase holds every foot, then the next leg lifts
        s = stamp + k * 10_000_000
        t.publish(SERVO_STATE, state_msg(s, ticks))
        cmd = rec.wait("servo/command", lambda m, s=s: m.stamp_ns == s)
        ticks = np.array([cmd.goal_ticks[cmd.ids.index(int(i))] for i in ROBOT.servo_ids])
        st = rec.wait("gait/status", lambda m, s=s: m.stamp_ns == s)
        if st.phase == "level":
            assert np.array_equal(ticks, held)  # no foot moves
        else:
            break
    # On to the next leg: first the press of the stance feet, which all read no weight.
    assert st.leg == "right_rear" and st.phase == "press"
    code, _, err = stop(proc)
    assert code == 0 and "failed" in err and "feet stay where they are" in err


def drive_to_first_level(t, rec, ticks, n=1000):
    """Play a perfect servo to the gait until its first leveling attempt has ended."""
    for k in range(n):
        stamp = k * 10_000_000
        t.publish(SERVO_STATE, state_msg(stamp, ticks))
        cmd = rec.wait("servo/command", lambda m, s=stamp: m.stamp_ns == s)
        ticks = np.array([cmd.goal_ticks[cmd.ids.index(int(i))] for i in ROBOT.servo_ids])
        if any(e.kind in ("leveled", "leveling_failed") for e in rec.msgs["gait/events"]):
            return ticks, stamp
    raise AssertionError("no leveling attempt")


@pytest.mark.slow
def test_gait_slow_leveling_service_times_out(lockstep_gait):
    """A leveling service that answers after the gait's 0.2 s timeout: in lockstep the
    tick after the question waits for the answer, and gets the timeout, not a hang."""
    proc, t, rec = lockstep_gait
    import time as _t

    def slow(q):
        _t.sleep(0.6)
        q.reply(q.key_expr, b"{}")
    t._keep.append(t.session.declare_queryable(LEVELING.key("phantomx"), slow))
    drive_to_first_level(t, rec, STANCE_TICKS.copy())
    failed = next(e for e in rec.msgs["gait/events"] if e.kind == "leveling_failed")
    assert "no reply within 0.2 s" in failed.detail
    code, _, err = stop(proc)
    assert code == 0 and "no reply within" in err


@pytest.mark.slow
def test_gait_ticks_on_while_the_leveling_service_thinks():
    """A real-time gait never waits on the leveling query: a service that takes 0.4 s
    to answer sees the gait answer every 100 Hz servo state meanwhile with every foot
    held, then take the answer (a leveled event) and move on."""
    from services.leveling.service import solve
    with running("gait", "--leveling-timeout", "2.0", alive="gait") as (proc, t):
        rec = Recorder(t, SERVO_COMMAND, GAIT_STATUS, GAIT_EVENTS)
        asked = []

        def slow(q):
            asked.append(time.monotonic())
            req = decode(LevelingRequest, q.payload.to_bytes())
            time.sleep(0.4)
            q.reply(q.key_expr, encode(solve(req)))
        t._keep.append(t.session.declare_queryable(LEVELING.key("phantomx"), slow))
        ticks, stamp = STANCE_TICKS.copy(), 0
        for k in range(1000):  # to the question
            stamp = k * 10_000_000
            t.publish(SERVO_STATE, state_msg(stamp, ticks))
            cmd = rec.wait("servo/command", lambda m, s=stamp: m.stamp_ns == s)
            ticks = np.array([cmd.goal_ticks[cmd.ids.index(int(i))] for i in ROBOT.servo_ids])
            if asked:
                break
        assert asked, "no leveling question"
        held, waits = ticks.copy(), []
        while not any(e.kind == "leveled" for e in rec.msgs["gait/events"]):
            stamp += 10_000_000
            sent = time.monotonic()
            t.publish(SERVO_STATE, state_msg(stamp, ticks))
            cmd = rec.wait("servo/command", lambda m, s=stamp: m.stamp_ns == s)
            waits.append(time.monotonic() - sent)
            ticks = np.array([cmd.goal_ticks[cmd.ids.index(int(i))] for i in ROBOT.servo_ids])
            if not any(e.kind == "leveled" for e in rec.msgs["gait/events"]):
                assert np.array_equal(ticks, held)  # every foot holds while the answer is out
            time.sleep(max(0.0, 0.01 - (time.monotonic() - sent)))  # 100 Hz, as a paced bridge
        assert time.monotonic() - asked[0] >= 0.4 and len(waits) >= 20
        assert max(waits) < 0.2  # no state waited for the answer
        code, _, _ = stop(proc)
    assert code == 0


@pytest.mark.slow
def test_gait_rejects_a_state_naming_the_wrong_servos(gait):
    proc, t, rec = gait
    bad = ServoState(robot="phantomx", stamp_ns=0, ids=list(range(2, 20)), position_ticks=[512] * 18,
                     speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18, temperature_c=[38] * 18,
                     read_ns=[0] * 18)
    t.publish(SERVO_STATE, bad)
    t.publish(SERVO_STATE, state_msg(10_000_000))
    rec.wait("servo/command", lambda m: m.stamp_ns == 10_000_000)
    assert proc.poll() is None
    code, _, err = stop(proc)
    assert code == 0 and "missing [1], unknown [19]" in err


@pytest.mark.slow
def test_gait_ignores_a_stale_state_but_stops_when_time_runs_backwards(gait):
    """One state older than the last is a stray (rejected, the gait goes on); fewer than
    fifty in a row still are; a restarted bridge's stream of them stops the gait, saying
    so. (The gait's inbox keeps the latest two states: a gait that falls behind counts
    fewer, never more, so the stream goes on until the gait stops, as a bridge's would.)"""
    from services.gait.service import STALE_RESTART_STATES
    proc, t, rec = gait
    t.publish(SERVO_STATE, state_msg(50_000_000))
    rec.wait("servo/command", lambda m: m.stamp_ns == 50_000_000)
    t.publish(SERVO_STATE, state_msg(0))
    t.publish(SERVO_STATE, state_msg(60_000_000))
    rec.wait("servo/command", lambda m: m.stamp_ns == 60_000_000)
    assert proc.poll() is None
    for k in range(STALE_RESTART_STATES - 1):
        t.publish(SERVO_STATE, state_msg(k * 1_000))
        time.sleep(0.002)
    time.sleep(0.2)
    assert proc.poll() is None
    deadline, k = time.monotonic() + 5.0, STALE_RESTART_STATES
    while proc.poll() is None and time.monotonic() < deadline:
        t.publish(SERVO_STATE, state_msg(k * 1_000))
        k += 1
        time.sleep(0.005)
    assert proc.wait(1) == 1
    err = proc.stderr.read()
    assert "stale, ignored" in err and "went backwards" in err and f"{STALE_RESTART_STATES} states in a row" in err


# ---------------------------------------------------------------- servo bridge
@pytest.fixture
def bridge():
    with running("servo-bridge", "--backend", "sim", "--terrain", "flat", alive="servo_bridge") as (proc, t):
        yield proc, t, Recorder(t, SERVO_STATE, SIM_TRUTH)


@pytest.mark.slow
def test_bridge_lockstep_advances_one_period_per_command(bridge):
    proc, t, rec = bridge
    first = rec.wait("servo/state", lambda m: True)  # repeated until answered
    assert first.stamp_ns == 0
    for k in range(3):
        t.publish(SERVO_COMMAND, command_msg(k * 10_000_000, k))
        rec.wait("servo/state", lambda m, k=k: m.stamp_ns == (k + 1) * 10_000_000)
    truth = rec.wait("sim/truth", lambda m: m.stamp_ns == 30_000_000)
    assert abs(truth.p_world_body_m[2] - 0.11) < 0.01 and all(truth.foot_contact)
    # Without a command for 0.4 s, time does not move.
    import time
    time.sleep(0.4)
    assert max(m.stamp_ns for m in rec.msgs["servo/state"]) == 30_000_000


@pytest.mark.slow
@pytest.mark.parametrize("bad, message", [
    (lambda c: c.replace(b'"robot":"phantomx"', b'"robot":"otherbot"'), "robot 'otherbot'"),
    (lambda c: c.replace(b'"ids":[1,', b'"ids":[99,'), "ids must name each"),
    (lambda c: c.replace(b'"goal_ticks":[', b'"goal_ticks":[1023,', 1), "lengths differ"),
    (lambda c: b"{]", "malformed JSON"),
    (lambda c: c.replace(b'"seq":0', b'"seq":NaN'), "malformed JSON"),
], ids=["wrong-robot", "unknown-id", "length", "malformed", "nan"])
def test_bridge_rejects_bad_commands(bridge, bad, message):
    proc, t, rec = bridge
    rec.wait("servo/state", lambda m: True)
    put_raw(t, SERVO_COMMAND, bad(encode(command_msg(0, 0))))
    import time
    time.sleep(0.3)
    assert max(m.stamp_ns for m in rec.msgs["servo/state"]) == 0  # never applied
    t.publish(SERVO_COMMAND, command_msg(0, 0))  # a good one goes through
    rec.wait("servo/state", lambda m: m.stamp_ns == 10_000_000)
    code, took, err = stop(proc)
    assert code == 0 and took < 2.0 and "rejected" in err and message in err


@pytest.mark.slow
def test_bridge_rejects_goals_beyond_joint_limits(bridge):
    proc, t, rec = bridge
    rec.wait("servo/state", lambda m: True)
    ticks = STANCE_TICKS.copy()
    ticks[1] = 1023  # left_front_femur far past +1.6 rad
    t.publish(SERVO_COMMAND, command_msg(0, 0, ticks))
    import time
    time.sleep(0.3)
    assert max(m.stamp_ns for m in rec.msgs["servo/state"]) == 0
    code, _, err = stop(proc)
    assert code == 0 and "left_front_femur" in err and "outside its joint limits" in err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("service", ["servo-bridge", "gait", "leveling"])
def test_every_service_stops_cleanly_within_2s(service, sig):
    with running(service, alive=service.replace("-", "_")) as (proc, _):
        code, took, err = stop(proc, sig)
    assert code == 0, err
    assert took < 2.0


def test_closing_an_inbox_wakes_it_alone():
    """Closing an inbox wakes its own recv() with a session-local sample on its key. The
    session's other subscribers of that key (a callback, a second inbox, a raw inbox)
    skip it: nothing is rejected as malformed, nothing empty is recorded, and the second
    inbox still gets the next real message (`make demo` printed `rejected: malformed JSON`
    at every shutdown before)."""
    from schemas import GaitEvent
    from services.transport import Closed, Transport, ZenohOptions
    from blindhex.launch import free_endpoint

    t = Transport(ZenohOptions(mode="peer", listen=(free_endpoint(),), scouting=False), "phantomx")
    try:
        seen: list[object] = []
        t.subscribe(GAIT_EVENTS, seen.append)
        first, second = t.inbox(GAIT_EVENTS), t.inbox(GAIT_EVENTS)
        raw = t.raw_inbox(GAIT_EVENTS.key("phantomx"))
        woke: list[str] = []

        def wait_first() -> None:
            try:
                first.recv()
            except Closed:
                woke.append("closed")
        th = threading.Thread(target=wait_first)
        th.start()
        first.close()
        th.join(5)
        assert woke == ["closed"]
        event = GaitEvent(robot="phantomx", stamp_ns=7, kind="touchdown")
        t.publish(GAIT_EVENTS, event)
        assert second.recv() == event
        batch = raw.recv_batch()
        assert [p for _, p, _ in batch] == [encode(event)]
        t_end = time.monotonic() + 5
        while not seen and time.monotonic() < t_end:  # the callback runs on zenoh's thread
            time.sleep(0.01)
        assert seen == [event]
        assert t.rejected[GAIT_EVENTS.suffix].count == 0
    finally:
        t.close()


class ScriptedBus:
    """A ServoBus that hands out scripted states and keeps what was written to it."""

    def __init__(self) -> None:
        self.stamp = 0
        self.written: list[ServoCommand] = []

    def read(self) -> ServoState:
        self.stamp += 10_000_000
        return state_msg(self.stamp)

    def write(self, cmd: ServoCommand) -> None:
        self.written.append(cmd)

    def close(self) -> None:
        pass


class ScriptedWorld:
    """The simulated-world seam: a clock the bridge advances, and a truth it publishes."""

    def __init__(self) -> None:
        self.advanced: list[float] = []

    def advance(self, dt_s: float) -> None:
        self.advanced.append(dt_s)

    def truth(self):
        from schemas import SimTruth
        feet = [[0.1, 0.1, 0.0]] * 6
        return SimTruth(robot="phantomx", stamp_ns=1, p_world_body_m=[0.0, 0.0, 0.1], q_world_body=[1.0, 0.0, 0.0, 0.0],
                        p_world_foot_m=feet, foot_contact=[True] * 6, terrain_height_m=0.0)


def test_the_bridge_in_lockstep_over_a_scripted_bus_and_world():
    """The servo bridge against the narrowest seams, in this process: a scripted bus (the
    ServoBus Protocol) and a scripted world (its clock and truth). A command for the state
    it answers is written and the world advanced one period; a command out of the joint
    limits never reaches the bus."""
    from blindhex.launch import free_endpoint
    from services.servo_bridge.service import ServoBridgeService
    from services.transport import Transport, ZenohOptions

    t = Transport(ZenohOptions(mode="peer", listen=(free_endpoint(),), scouting=False), "phantomx")
    bus, world = ScriptedBus(), ScriptedWorld()
    bridge = ServoBridgeService(t, ROBOT, bus, 0.01, world=world)
    states = t.inbox(SERVO_STATE, capacity=16)
    halt = threading.Event()
    th = threading.Thread(target=bridge.run_lockstep, args=(halt,))
    th.start()
    try:
        first = states.recv()
        bad = np.array(STANCE_TICKS)
        bad[1] = 0  # far outside the femur's limits
        t.publish(SERVO_COMMAND, command_msg(first.stamp_ns, 1, ticks=bad))
        good = command_msg(first.stamp_ns, 2)
        t.publish(SERVO_COMMAND, good)
        second = states.recv()
        assert second.stamp_ns > first.stamp_ns
        assert bus.written == [good] and world.advanced == [0.01]
        assert t.rejected[SERVO_COMMAND.suffix].count == 1
    finally:
        halt.set()
        th.join(5)
        t.close()


def test_lockstep_without_a_world_is_a_clear_error():
    from services.servo_bridge.service import ServoBridgeService
    from services.transport import Transport, ZenohOptions
    from blindhex.launch import free_endpoint

    t = Transport(ZenohOptions(mode="peer", listen=(free_endpoint(),), scouting=False), "phantomx")
    try:
        with pytest.raises(ValueError, match="need the simulated world"):
            ServoBridgeService(t, ROBOT, ScriptedBus(), 0.01).run_lockstep(threading.Event())
    finally:
        t.close()


@pytest.mark.slow
def test_a_service_stuck_after_a_stop_signal_ends_after_its_grace():
    """The stop watchdog: a process that does not finish within its grace after SIGTERM
    (here: asleep; in life, a zenoh close stuck in a futex) dumps its threads and exits 1,
    with no Python thread needed to do it."""
    import subprocess
    import sys
    code = ("import os, signal, time\n"
            "from services.runloop import stop_on_signals\n"
            "stop_on_signals(0.5)\n"
            "os.kill(os.getpid(), signal.SIGTERM)\n"
            "time.sleep(30)\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=20)
    assert r.returncode == 1 and time.monotonic() - t0 < 5.0
    assert "Timeout (0:00:00.500000)!" in r.stderr and "File" in r.stderr  # the stacks, where it was stuck
