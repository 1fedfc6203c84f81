"""AX-12A facts and conversions: ticks, load and speed registers."""

import numpy as np
import pytest

from robot import ax12a


def test_ticks_are_0_29_deg_and_centred():
    assert np.degrees(ax12a.RAD_PER_TICK) == pytest.approx(0.293, abs=1e-3)
    assert ax12a.angle_to_ticks(0.0) == 512
    assert ax12a.angle_to_ticks(np.radians(149.7)) == 1023  # the top register value
    assert ax12a.angle_to_ticks(-np.radians(150.0)) == 0


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("offset", [0.0, 0.1])
def test_quantization_round_trip(direction, offset):
    q = np.linspace(-2.5, 2.5, 1001)
    t = ax12a.angle_to_ticks(q, direction, offset)
    assert t.dtype.kind == "i"
    back = ax12a.ticks_to_angle(t, direction, offset)
    assert np.abs(back - q).max() <= ax12a.RAD_PER_TICK / 2 + 1e-12
    assert np.array_equal(ax12a.angle_to_ticks(back, direction, offset), t)


@pytest.mark.parametrize("duty, raw", [(0.0, 0), (1.0, 1023), (0.5, 512), (-1.0, 1023 | 1024),
                                       (-0.25, 256 | 1024), (2.0, 1023)],
                         ids=["zero", "full-ccw", "half-ccw", "full-cw", "quarter-cw", "clipped"])
def test_load_register(duty, raw):
    assert int(ax12a.encode_load(duty)) == raw
    assert float(ax12a.decode_load(raw)) == pytest.approx(np.clip(duty, -1, 1), abs=1 / 1023)


def test_speed_register_sign_and_unit():
    assert float(ax12a.decode_speed(100)) == pytest.approx(100 * 0.111 * 2 * np.pi / 60)
    assert float(ax12a.decode_speed(100 | 1024)) < 0


def test_control_table_addresses_are_the_manuals():
    ct = ax12a.CONTROL_TABLE
    assert ct["Goal_Position"] == (30, 2) and ct["Present_Position"] == (36, 2)
    assert ct["Present_Load"] == (40, 2) and ct["Present_Temperature"] == (43, 1)
    assert ct["Return_Delay_Time"] == (5, 1) and ct["Torque_Limit"] == (34, 2)
