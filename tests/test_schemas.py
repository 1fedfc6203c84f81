"""Messages: round trip through the wire codec, validated decode naming the field, JSON Schema."""

import json

import msgspec
import pytest

from schemas import (MESSAGE_TYPES, BridgeSafety, EStop, WalkCommand, AttitudeEstimate, DecodeError, FootState, GaitEvent, GaitStatus, LevelingRequest,
                     LevelingResult, ServoCommand, ServoState, SimTruth, TerrainMap, decode, encode, json_schema,
                     schema_name, type_by_name, TouchdownSignals)

FEET = [[0.2, 0.15, -0.1]] * 6
SAMPLES = {
    "ServoState": ServoState(robot="phantomx", stamp_ns=10, ids=[1, 2], position_ticks=[512, 0],
                             speed_raw=[0, 1030], load_raw=[5, 2047], voltage_dv=[111, 111],
                             temperature_c=[38, 40], read_ns=[10, 11]),
    "ServoCommand": ServoCommand(robot="phantomx", stamp_ns=10, seq=3, ids=[1, 2],
                                 goal_ticks=[512, 1023], moving_speed=[0, 100], watch_ids=[2]),
    "FootState": FootState(robot="phantomx", stamp_ns=1, p_body_foot_m=FEET, goal_body_foot_m=FEET,
                           contact=[True] * 5 + [False]),
    "LevelingRequest": LevelingRequest(robot="phantomx", stamp_ns=1, request_id=4, p_body_foot_m=FEET),
    "LevelingResult": LevelingResult(robot="phantomx", stamp_ns=1, request_id=4, plane=[0.1, 0.0, -0.1],
                                     rotation=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], translation_m=[0.01, 0.0, 0.1],
                                     p_body_foot_m=FEET),
    "GaitStatus": GaitStatus(robot="phantomx", stamp_ns=1, gait="adaptive", leg="left_front",
                             phase="depress", leg_steps=3, touchdowns=2, support_legs=5),
    "GaitEvent": GaitEvent(robot="phantomx", stamp_ns=1, kind="touchdown", leg="right_rear",
                           values={"z_m": -0.1}),
    "SimTruth": SimTruth(robot="phantomx", stamp_ns=1, p_world_body_m=[0.0, 0.0, 0.11],
                         q_world_body=[1.0, 0.0, 0.0, 0.0], p_world_foot_m=FEET, foot_contact=[True] * 6,
                         terrain_height_m=0.0, p_world_cog_m=[0.001, 0.0, 0.1],
                         servo_load=[0.1] * 18, p_world_shin_m=[None, [0.2, -0.1, 0.04], None, None, None, None]),
    "AttitudeEstimate": AttitudeEstimate(robot="phantomx", stamp_ns=1, roll_deg=-0.5, pitch_deg=19.8,
                                         sigma_deg=0.7, feet_used=5, offset_body_m=[0.036, 0.0]),
    "TouchdownSignals": TouchdownSignals(robot="phantomx", stamp_ns=1, leg="left_front", residual_rise_ticks=3.2,
                                         speed_ratio=0.55, rise_threshold_ticks=4.0, speed_ratio_threshold=0.6,
                                         load_rise_n=3.4, load_threshold_n=3.0, weight_drop_n=1.2,
                                         weight_threshold_n=4.0),
    "TerrainMap": TerrainMap(robot="phantomx", stamp_ns=9, cell_m=0.02, walked_m=0.31, p_body_m=[0.3, 0.0, 0.01],
                             q_body=[1.0, 0.0, 0.0, 0.0], ix=[14, 15], iy=[8, -8], z_m=[-0.1, -0.16],
                             sigma_m=[0.004, 0.006], ground=[True, False], felt_walked_m=[0.3, 0.25]),
    "WalkCommand": WalkCommand(robot="phantomx", stamp_ns=5, seq=2, mode="walk", forward_m_s=0.01, turn_deg_s=-2.0,
                               sender="laptop"),
    "EStop": EStop(robot="phantomx", stamp_ns=5, engage=True, sender="laptop"),
    "BridgeSafety": BridgeSafety(robot="phantomx", stamp_ns=7, state="estop", detail="laptop", changes=1),
}


def test_every_type_has_a_sample():
    assert set(SAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_round_trip_is_exact_and_compact(name):
    msg = SAMPLES[name]
    data = encode(msg)
    assert b" " not in data.replace(b'": "', b"")  # compact: no padding
    assert decode(type(msg), data) == msg
    assert encode(decode(type(msg), data)) == data


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
def test_json_schema_names_every_field(name):
    kind = MESSAGE_TYPES[name]
    s = json_schema(kind)
    assert s["title"] == schema_name(kind) == f"blindhex.{name}"
    props = s["$defs"][name]["properties"]
    assert set(props) == set(kind.__struct_fields__)
    json.dumps(s)  # serializable
    assert type_by_name(schema_name(kind)) is kind


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.update(goal_ticks=[512, 2000]), r"\$\.goal_ticks\[1\]"),
    (lambda d: d.update(goal_ticks=[512, "x"]), r"\$\.goal_ticks\[1\]"),
    (lambda d: d.update(moving_speed=[0]), "lengths differ"),
    (lambda d: d.update(robot="Bad Name"), r"\$\.robot"),
    (lambda d: d.pop("seq"), "seq"),
    (lambda d: d.update(extra=1), "extra"),
    (lambda d: d.update(stamp_ns=-5), r"\$\.stamp_ns"),
    (lambda d: d.update(watch_ids=[7]), r"watch_ids \[7\] must be distinct ids of this command"),
    (lambda d: d.update(watch_ids=[1, 1]), r"watch_ids \[1, 1\] must be distinct"),
], ids=["tick-range", "tick-type", "length", "robot-name", "missing", "unknown-field", "negative-stamp",
        "watch-unknown", "watch-twice"])
def test_bad_command_names_the_field(mutate, field):
    d = msgspec.to_builtins(SAMPLES["ServoCommand"])
    mutate(d)
    with pytest.raises(DecodeError, match=field):
        decode(ServoCommand, json.dumps(d).encode())


@pytest.mark.parametrize("payload, match", [
    (b"{not json", "malformed JSON"),
    (b"", "malformed JSON"),
    (b'{"robot":"phantomx","stamp_ns":1,"request_id":1,"p_body_foot_m":[[1,2,1e400]]}', r"p_body_foot_m"),
    (b'{"robot":"phantomx","stamp_ns":1,"request_id":1,"p_body_foot_m":[[0,0,0]]}', r"p_body_foot_m"),
    (b'{"robot":"phantomx","stamp_ns":1,"request_id":1,"p_body_foot_m":[[0,0,NaN]]}', "malformed JSON"),
], ids=["garbage", "empty", "inf", "wrong-length", "nan"])
def test_bad_leveling_request(payload, match):
    with pytest.raises(DecodeError, match=match):
        decode(LevelingRequest, payload)


def test_encode_refuses_nan():
    bad = LevelingRequest(robot="phantomx", stamp_ns=1, request_id=1,
                          p_body_foot_m=[[0.0, 0.0, float("nan")]] * 6)
    with pytest.raises(ValueError, match="p_body_foot_m"):
        encode(bad)


def test_a_command_without_watch_ids_still_decodes():
    """Recordings from before the field existed: it defaults to none."""
    d = msgspec.to_builtins(SAMPLES["ServoCommand"])
    d.pop("watch_ids")
    assert decode(ServoCommand, json.dumps(d).encode()).watch_ids == []


def test_touchdown_signals_recorded_before_touchdown_by_load_decode():
    """Recordings from before the foot load was in the detector's signals: none."""
    d = msgspec.to_builtins(SAMPLES["TouchdownSignals"])
    for k in ("load_rise_n", "load_threshold_n", "weight_drop_n", "weight_threshold_n"):
        d.pop(k)
    m = decode(TouchdownSignals, json.dumps(d).encode())
    assert m.load_rise_n is None and m.load_threshold_n is None and m.weight_drop_n is None
    assert m.residual_rise_ticks == 3.2


def test_each_vocabulary_is_defined_once_and_every_value_is_produced():
    """Gait names, phases and event kinds live in schemas.messages alone; the gaits take
    them from there (mypy checks each use against the Literal), and each value is one the
    gaits produce somewhere, so the wire carries no value nothing sends."""
    import re
    from pathlib import Path

    from schemas.messages import EVENT_KINDS, GAIT_NAMES, PHASES
    from services import gait

    assert gait.GAIT_NAMES is GAIT_NAMES
    code = "\n".join(p.read_text() for p in sorted(Path(gait.__file__).parent.glob("*.py")))
    for kind in EVENT_KINDS:
        assert re.search(rf"event\([^)]*\"{kind}\"", code), f"event kind {kind!r} is produced by no gait"
    for phase in PHASES:
        assert f'"{phase}"' in code, f"phase {phase!r} is produced by no gait"
    for name in GAIT_NAMES:
        assert re.search(rf'name(: GaitName)? = "{name}"', code), f"gait {name!r} is no gait's name"


def test_a_leveling_result_carries_no_error():
    """Errors are error replies: the legacy `error` field of old recordings decodes when
    empty, and a result that says it failed is refused."""
    d = msgspec.to_builtins(SAMPLES["LevelingResult"])
    assert decode(LevelingResult, json.dumps({**d, "error": ""}).encode()) == SAMPLES["LevelingResult"]
    with pytest.raises(DecodeError, match="error"):
        decode(LevelingResult, json.dumps({**d, "error": "no plane"}).encode())


def test_a_gait_status_recorded_before_legs_in_flight_decodes():
    """A status from before several legs could be in the air has no `in_flight`: it decodes,
    with none named (its `leg` and `phase` say which leg moved), and encodes back the same
    but for the new field; one naming seven legs is refused."""
    new_fields = ("in_flight", "legs_per_step", "top_speed_m_s", "top_turn_deg_s", "refused")
    old = {k: v for k, v in msgspec.to_builtins(SAMPLES["GaitStatus"]).items() if k not in new_fields}
    st = decode(GaitStatus, json.dumps(old).encode())
    assert st.in_flight == [] and st.leg == "left_front" and st.phase == "depress"
    assert st.legs_per_step == 1 and st.top_speed_m_s is None and st.top_turn_deg_s is None and st.refused is None
    now = msgspec.structs.replace(st, in_flight=["left_front", "left_rear", "right_middle"])
    assert decode(GaitStatus, encode(now)) == now
    with pytest.raises(DecodeError, match="in_flight"):
        decode(GaitStatus, json.dumps({**old, "in_flight": ["left_front"] * 7}).encode())
    with pytest.raises(DecodeError, match="top_speed_m_s"):
        decode(GaitStatus, json.dumps({**old, "top_speed_m_s": -0.1}).encode())
