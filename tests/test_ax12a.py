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


def test_one_control_table_and_no_bare_register_numbers():
    """robot/ax12a.py's REGISTERS is the only place AX-12A addresses are written: the
    backends, the emulator, `dxl` and the sim read it. A bare address in a register access
    (table[24], word(30), read_block(id, 36, ...), an {(address, size): ...} literal)
    anywhere else fails this."""
    import re
    from pathlib import Path

    from robot import ax12a

    regs = ax12a.REGISTERS
    assert [r.addr for r in regs] == sorted(r.addr for r in regs)
    for a, b in zip(regs, regs[1:], strict=False):
        assert a.addr + a.size <= b.addr, f"{a.name} overlaps {b.name}"
    assert regs[-1].addr + regs[-1].size <= ax12a.TABLE_SIZE
    for r in regs:
        assert (r.lo is None) == (r.hi is None) and 0 <= r.default < 1 << (8 * r.size), r
        if r.writable:
            assert r.lo <= r.default <= r.hi or r.name == "ID", r
    assert ax12a.CONTROL_TABLE["Goal_Position"] == (ax12a.REG["Goal_Position"].addr, 2)

    bare = re.compile(r"table\[\d|word\(\d|read_block\(\s*\w+,\s*\d|sync_write_block\(\s*\d|\(\d+, [12]\): \(")
    root = Path(__file__).resolve().parent.parent
    hits = [f"{p.relative_to(root)}:{n}: {line.strip()}"
            for folder in ("blindhex", "services", "robot", "schemas")
            for p in sorted((root / folder).rglob("*.py")) if p != root / "robot" / "ax12a.py"
            for n, line in enumerate(p.read_text().splitlines(), 1) if bare.search(line.split("#")[0])]
    assert not hits, "bare AX-12A register numbers outside robot/ax12a.py:\n" + "\n".join(hits)
