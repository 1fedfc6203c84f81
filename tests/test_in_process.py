"""Services in one process, on the in-memory transport (services.messaging): scripted
messages in, what the service published out. No process is started and nothing sleeps."""

import numpy as np
import pytest

from robot import ax12a, load_robot
from robot.kinematics import ik
from schemas import LevelingRequest, LevelingResult, ServoState
from schemas.topics import (GAIT_EVENTS, GAIT_STATUS, LEVELING, LEVELING_REQUEST_LOG, LEVELING_RESULT_LOG, SERVO_COMMAND,
                            SERVO_STATE)
from services.gait import GaitConfig, make_gait
from services.gait.service import GaitService
from services.leveling.service import LevelingService
from services.messaging import Closed, Empty, InMemoryTransport

ROBOT = load_robot()
STANCE_TICKS = ax12a.angle_to_ticks(ik(ROBOT, ROBOT.stance_feet()).reshape(-1), ROBOT.directions,
                                    ROBOT.zero_offsets_rad)


def state(stamp_ns: int, ids=None) -> ServoState:
    ids = ROBOT.servo_ids.tolist() if ids is None else ids
    return ServoState(robot="phantomx", stamp_ns=stamp_ns, ids=ids, position_ticks=[int(t) for t in STANCE_TICKS],
                      speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18, temperature_c=[38] * 18,
                      read_ns=[stamp_ns] * 18)


def services():
    bus = InMemoryTransport("phantomx")
    leveling = LevelingService(bus)
    gait = GaitService(bus, make_gait("adaptive", ROBOT, GaitConfig()))
    return bus, gait, leveling


def test_gait_and_leveling_services_against_scripted_servo_states():
    """Servo states that never move, as from servos held by the ground: the gait stands,
    lifts a leg, feels the ground where it starts to descend (the femur held off its goal),
    and asks the leveling service, all through the bus; each state is answered by one
    command with its stamp, then status."""
    bus, gait, leveling = services()
    n = 450  # 4.5 s of control at 100 Hz
    for k in range(1, n + 1):
        bus.publish(SERVO_STATE, state(k * 10_000_000))
        gait.step(gait.inbox.recv())
    commands = bus.published[SERVO_COMMAND.suffix]
    assert [c.stamp_ns for c in commands] == [k * 10_000_000 for k in range(1, n + 1)]
    assert len(bus.published[GAIT_STATUS.suffix]) == n
    kinds = [e.kind for e in bus.published[GAIT_EVENTS.suffix]]
    assert "touchdown" in kinds and "leveled" in kinds
    assert leveling.solved >= 1 and len(bus.published[LEVELING_RESULT_LOG.suffix]) == leveling.solved
    assert bus.announced == ["leveling", "gait"]


def test_bad_states_never_reach_the_gait():
    bus, gait, _ = services()
    bus.publish(SERVO_STATE, state(10_000_000, ids=list(range(2, 20))))  # the wrong servos
    bus.put_raw(SERVO_STATE, b'{"robot": "phantomx"')                     # truncated JSON
    with pytest.raises(Empty):
        gait.inbox.recv()
    assert bus.rejected[SERVO_STATE.suffix].count == 2 and gait.ticks == 0
    gait.inbox.close()
    with pytest.raises(Closed):
        gait.inbox.recv()


def test_a_leveling_request_it_cannot_solve_is_an_error_reply():
    bus, _, leveling = services()
    line = np.zeros((6, 3))
    line[:, 0] = np.arange(6) * 0.05  # six feet on one line: no plane
    req = LevelingRequest(robot="phantomx", stamp_ns=1, request_id=1, p_body_foot_m=line.tolist(), height_m=0.1,
                          support=[True] * 6)
    with pytest.raises(ValueError, match="leveling"):
        bus.query(LEVELING, req, LevelingResult, 1.0)
    assert bus.rejected[LEVELING.suffix].count == 1 and leveling.solved == 1


def test_the_gait_takes_each_leveling_answer_one_tick_after_asking():
    """The gait's tick never calls the solver: it asks (a LevelingRequest through the bus)
    and takes the answer on the next tick, the one the leveled event is stamped with."""
    bus, gait, leveling = services()
    for k in range(1, 451):
        bus.publish(SERVO_STATE, state(k * 10_000_000))
        gait.step(gait.inbox.recv())
    asked = bus.published[LEVELING_REQUEST_LOG.suffix]
    leveled = [e for e in bus.published[GAIT_EVENTS.suffix] if e.kind == "leveled"]
    assert asked and len(leveled) == len(asked)
    assert [e.stamp_ns for e in leveled] == [r.stamp_ns + 10_000_000 for r in asked]


def test_the_in_process_walk_is_the_services():
    from blindhex.experiment import InProcessWalk
    walk = InProcessWalk("flat", "adaptive", distance_m=0.01)
    assert walk.bus.announced == ["servo_bridge", "leveling", "gait"]
    res, _ = walk.run()
    assert res.success and walk.bridge.applied == walk.gait.ticks == walk.bridge.cycles
