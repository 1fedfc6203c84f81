"""Fuzzing every key a service subscribes to, with property-based generation
(hypothesis): malformed JSON, wrong types, wrong lengths, NaN and inf, out-of-limit goals,
other robots' names, huge payloads, valid-but-stale stamps, and valid messages among
them. The services are the real ones on the in-memory bus (the same codec and checks as
over zenoh); the servo bus is a recorder. Each input is judged by an oracle (the schema's
own decode and the bridge's command check), and the service must take exactly the inputs
the oracle accepts, write nothing else to the bus, and stay up. Counts per key are
printed and written to out/fuzz-counts.json (docs/reliability.md quotes them)."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot import ax12a, load_robot
from robot.kinematics import ik
from schemas import (BridgeSafety, DecodeError, EStop, LevelingRequest, LevelingResult, ServoCommand, ServoState,
                     SimTruth, WalkCommand, decode, encode)
from schemas.topics import (BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, LEVELING, SERVO_COMMAND, SERVO_STATE, WALK_COMMAND,
                            Topic)
from services.gait import make_gait
from services.gait.config import default_config
from services.gait.service import GaitService
from services.leveling.service import LevelingService
from services.messaging import InMemoryTransport
from services.servo_bridge.bus import checked_command
from services.servo_bridge.service import ServoBridgeService

ROBOT = load_robot()
TICKS = [int(t) for t in ax12a.angle_to_ticks(ik(ROBOT, ROBOT.stance_feet()).reshape(-1), ROBOT.directions,
                                              ROBOT.zero_offsets_rad)]
IDS = ROBOT.servo_ids.tolist()
# Per test: 6 tests over 7 keys (e-stop and release share one), 12,000 inputs in all; a
# fifth of that under make check's hypothesis profile (tests/conftest.py).
EXAMPLES = 20 * settings.default.max_examples
TRIED: Counter[str] = Counter()
ACCEPTED: Counter[str] = Counter()
COUNTS_FILE = Path(__file__).resolve().parent.parent / "out" / "fuzz-counts.json"


class RecordingBus:
    """The servo bus as a recorder: what reached it."""

    def __init__(self) -> None:
        self.writes: list[ServoCommand] = []
        self.t_ns = 10_000_000

    def write(self, cmd: ServoCommand) -> None:
        self.writes.append(cmd)

    def read(self) -> ServoState:
        return ServoState(robot="phantomx", stamp_ns=self.t_ns, ids=IDS, position_ticks=TICKS, speed_raw=[0] * 18,
                          load_raw=[0] * 18, voltage_dv=[111] * 18, temperature_c=[38] * 18, read_ns=[self.t_ns] * 18)

    def close(self) -> None:
        pass


class World:
    """A clock for the bridge's lockstep (no physics: the bus is a recorder)."""

    def __init__(self, bus: RecordingBus) -> None:
        self.bus = bus

    def advance(self, dt_s: float) -> None:
        self.bus.t_ns += int(round(dt_s * 1e9))

    def truth(self) -> SimTruth:
        feet = ROBOT.stance_feet().tolist()
        return SimTruth(robot="phantomx", stamp_ns=self.bus.t_ns, p_world_body_m=[0.0, 0.0, 0.1],
                        q_world_body=[1.0, 0.0, 0.0, 0.0], p_world_foot_m=feet, foot_contact=[True] * 6,
                        terrain_height_m=0.0)


SAMPLES: dict[str, msgspec.Struct] = {
    SERVO_COMMAND.suffix: ServoCommand(robot="phantomx", stamp_ns=10_000_000, seq=1, ids=IDS, goal_ticks=TICKS,
                                       moving_speed=[0] * 18),
    ESTOP.suffix: EStop(robot="phantomx", stamp_ns=5, engage=True, sender="fuzz"),
    ESTOP_RELEASE.suffix: EStop(robot="phantomx", stamp_ns=6, engage=False, sender="fuzz"),
    SERVO_STATE.suffix: ServoState(robot="phantomx", stamp_ns=20_000_000, ids=IDS, position_ticks=TICKS,
                                   speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18,
                                   temperature_c=[38] * 18, read_ns=[20_000_000] * 18),
    WALK_COMMAND.suffix: WalkCommand(robot="phantomx", stamp_ns=5, seq=1, mode="walk", forward_m_s=0.01),
    BRIDGE_SAFETY.suffix: BridgeSafety(robot="phantomx", stamp_ns=5, state="ok"),
    LEVELING.suffix: LevelingRequest(robot="phantomx", stamp_ns=5, request_id=1,
                                     p_body_foot_m=ROBOT.stance_feet().tolist()),
}

ODD = st.one_of(st.none(), st.booleans(), st.text(max_size=6), st.integers(-2 ** 70, 2 ** 70),
                st.floats(allow_nan=True, allow_infinity=True), st.lists(st.integers(-5000, 5000), max_size=40),
                st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=20),
                st.dictionaries(st.text(max_size=3), st.integers(), max_size=3))


def payloads(sample: msgspec.Struct) -> st.SearchStrategy[bytes]:
    """Inputs around one valid message: most of them broken one way or another."""
    base = msgspec.to_builtins(sample)
    good = encode(sample)
    fields = st.sampled_from(sorted(base))

    def dumps(d: object) -> bytes:
        return json.dumps(d, allow_nan=True).encode()  # NaN and Infinity as Python writes them

    def in_list(f: str, i: int, v: object) -> bytes:
        d = dict(base)
        if isinstance(d[f], list) and d[f]:
            lst = list(d[f])
            lst[i % len(lst)] = v
            d[f] = lst
        else:
            d[f] = v
        return dumps(d)

    return st.one_of(
        st.builds(lambda f, v: dumps({**base, f: v}), fields, ODD),                    # a field of the wrong kind
        st.builds(in_list, fields, st.integers(0, 17), ODD),                          # one element wrong
        st.builds(in_list, fields, st.integers(0, 17), st.integers(-3000, 3000)),     # out of range (or not)
        fields.map(lambda f: dumps({k: v for k, v in base.items() if k != f})),        # a field missing
        fields.flatmap(lambda f: st.integers(0, 40).map(                               # wrong lengths
            lambda n: dumps({**base, f: (base[f] * 3)[:n] if isinstance(base[f], list) else base[f]}))),
        st.text(min_size=1, max_size=8).map(lambda k: dumps({**base, "x_" + k: 1})),  # an unknown field
        st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True).map(lambda r: dumps({**base, "robot": r})),
        st.integers(0, len(good) - 1).map(lambda n: good[:n]),                        # cut short
        st.binary(max_size=300),                                                       # garbage
        st.integers(20_000, 400_000).map(lambda n: dumps({**base, "ids": list(range(n))})),  # huge
        st.integers(0, 2 ** 62).map(lambda s: dumps({**base, "stamp_ns": s})),       # valid, any (stale) stamp
        st.just(good),
    )


def oracle(topic: Topic, payload: bytes) -> bool:
    """Would the key's own contract take this input?"""
    try:
        msg = decode(topic.kind, payload)
    except DecodeError:
        return False
    if getattr(msg, "robot", "phantomx") != "phantomx":
        return False
    if topic is SERVO_COMMAND:
        try:
            checked_command(ROBOT, msg)
        except ValueError:
            return False
    if topic is ESTOP and not msg.engage or topic is ESTOP_RELEASE and msg.engage:
        return False  # each key carries one of the two
    if topic is SERVO_STATE:
        try:
            ROBOT.joint_order(msg.ids)
        except ValueError:
            return False
    return True


def bridge_rig():
    bus = InMemoryTransport("phantomx", keep=False)
    servo = RecordingBus()
    bridge = ServoBridgeService(bus, ROBOT, servo, 0.01, world=World(servo))
    bridge.lockstep_begin()
    return bus, servo, bridge


def gait_rig():
    bus = InMemoryTransport("phantomx", keep=False)
    gait = GaitService(bus, make_gait("adaptive", ROBOT, default_config("adaptive")))
    LevelingService(bus)
    return bus, gait


FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example])


@FUZZ
@given(payloads(SAMPLES[SERVO_COMMAND.suffix]))
def test_fuzz_servo_command(payload):
    """Nothing but a valid command answering the state reaches the bus."""
    bus, servo, bridge = RIG_BRIDGE
    TRIED[SERVO_COMMAND.suffix] += 1
    before = len(servo.writes)
    bus.put_raw(SERVO_COMMAND, payload)
    bridge.lockstep_step()
    ok = oracle(SERVO_COMMAND, payload)
    ACCEPTED[SERVO_COMMAND.suffix] += ok
    for cmd in servo.writes[before:]:
        checked_command(ROBOT, cmd)  # every write passes the bridge's validation
        assert ok and cmd.stamp_ns == decode(ServoCommand, payload).stamp_ns


@FUZZ
@given(st.sampled_from([ESTOP, ESTOP_RELEASE]).flatmap(lambda t: st.tuples(st.just(t), payloads(SAMPLES[t.suffix]))))
def test_fuzz_estop_and_release(case):
    topic, payload = case
    bus, servo, bridge = RIG_BRIDGE
    TRIED[topic.suffix] += 1
    state = bridge.safety.state
    bus.put_raw(topic, payload)
    ok = oracle(topic, payload)
    ACCEPTED[topic.suffix] += ok
    if not ok:
        assert bridge.safety.state == state  # a bad e-stop message changes nothing
    else:
        assert bridge.safety.state == ("estop" if topic is ESTOP else "ok")


@FUZZ
@given(payloads(SAMPLES[SERVO_STATE.suffix]))
def test_fuzz_servo_state(payload):
    """The gait takes only valid states, newer than the last it took, and answers each."""
    bus, gait = RIG_GAIT
    TRIED[SERVO_STATE.suffix] += 1
    bus.put_raw(SERVO_STATE, payload)
    ok = oracle(SERVO_STATE, payload) and decode(ServoState, payload).stamp_ns >= gait.last_stamp
    ACCEPTED[SERVO_STATE.suffix] += ok
    got = list(gait.inbox.queue)
    gait.inbox.queue.clear()
    assert len(got) == int(ok)
    for st_ in got:
        gait.step(st_)
    assert gait.error is None or "went backwards" in str(gait.error)
    gait.error = None
    gait.stale_in_a_row = 0


@FUZZ
@given(payloads(SAMPLES[WALK_COMMAND.suffix]))
def test_fuzz_walk_command(payload):
    bus, gait = RIG_GAIT
    TRIED[WALK_COMMAND.suffix] += 1
    gait._walk = None
    bus.put_raw(WALK_COMMAND, payload)
    ok = oracle(WALK_COMMAND, payload)
    ACCEPTED[WALK_COMMAND.suffix] += ok
    assert (gait._walk is not None) == ok
    if ok:
        cmd = gait._walk[0]
        assert all(math.isfinite(v) for v in (cmd.forward_m_s, cmd.sideways_m_s, cmd.turn_deg_s))


@FUZZ
@given(payloads(SAMPLES[BRIDGE_SAFETY.suffix]))
def test_fuzz_bridge_safety(payload):
    bus, gait = RIG_GAIT
    TRIED[BRIDGE_SAFETY.suffix] += 1
    gait.bridge_state = "ok"
    bus.put_raw(BRIDGE_SAFETY, payload)
    ok = oracle(BRIDGE_SAFETY, payload)
    ACCEPTED[BRIDGE_SAFETY.suffix] += ok
    assert gait.bridge_state == (decode(BridgeSafety, payload).state if ok else "ok")


@FUZZ
@given(payloads(SAMPLES[LEVELING.suffix]))
def test_fuzz_leveling_request(payload):
    """Every request is answered: a result, or an error reply naming what is wrong."""
    bus, _ = RIG_GAIT
    TRIED[LEVELING.suffix] += 1
    server = bus._servers[LEVELING.suffix]
    ok = oracle(LEVELING, payload)
    try:
        reply = decode(LevelingResult, server(payload))
    except ValueError as e:
        assert "leveling" in str(e)
        return
    ACCEPTED[LEVELING.suffix] += 1
    assert ok and reply.request_id == decode(LevelingRequest, payload).request_id


RIG_BRIDGE = bridge_rig()
RIG_GAIT = gait_rig()


@pytest.fixture(scope="module", autouse=True)
def counts():
    yield
    total = sum(TRIED.values())
    report = {"keys": {k: {"tried": TRIED[k], "accepted": ACCEPTED[k]} for k in sorted(TRIED)}, "total": total,
              "bus_writes": len(RIG_BRIDGE[1].writes), "bridge_applied": RIG_BRIDGE[2].applied}
    COUNTS_FILE.parent.mkdir(exist_ok=True)
    COUNTS_FILE.write_text(json.dumps(report, indent=1) + "\n")
    print("\nfuzz inputs per key:", {k: TRIED[k] for k in sorted(TRIED)}, "total", total)
    if len(TRIED) == 7:  # the whole file ran: most of 6 x EXAMPLES drawn inputs
        assert total >= 6 * EXAMPLES * 5 // 6
