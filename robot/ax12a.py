"""Dynamixel AX-12A facts and unit conversions (ROBOTIS AX-12A e-Manual, Protocol 1.0)."""

from __future__ import annotations

import math

import numpy as np

# Control table, Protocol 1.0: name -> (address, size in bytes). AX-12A e-Manual §2.
CONTROL_TABLE: dict[str, tuple[int, int]] = {
    "Model_Number": (0, 2),
    "Firmware_Version": (2, 1),
    "ID": (3, 1),
    "Baud_Rate": (4, 1),
    "Return_Delay_Time": (5, 1),
    "CW_Angle_Limit": (6, 2),
    "CCW_Angle_Limit": (8, 2),
    "Temperature_Limit": (11, 1),
    "Min_Voltage_Limit": (12, 1),
    "Max_Voltage_Limit": (13, 1),
    "Max_Torque": (14, 2),
    "Status_Return_Level": (16, 1),
    "Alarm_LED": (17, 1),
    "Shutdown": (18, 1),
    "Torque_Enable": (24, 1),
    "LED": (25, 1),
    "CW_Compliance_Margin": (26, 1),
    "CCW_Compliance_Margin": (27, 1),
    "CW_Compliance_Slope": (28, 1),
    "CCW_Compliance_Slope": (29, 1),
    "Goal_Position": (30, 2),
    "Moving_Speed": (32, 2),
    "Torque_Limit": (34, 2),
    "Present_Position": (36, 2),
    "Present_Speed": (38, 2),
    "Present_Load": (40, 2),
    "Present_Voltage": (42, 1),
    "Present_Temperature": (43, 1),
    "Registered": (44, 1),
    "Moving": (46, 1),
    "Lock": (47, 1),
    "Punch": (48, 2),
}
MODEL_NUMBER = 12

# Status packet error bits (e-Manual "Status Packet").
ERROR_BITS: dict[int, str] = {
    0: "input voltage",
    1: "angle limit",
    2: "overheating",
    3: "range",
    4: "checksum",
    5: "overload",
    6: "instruction",
}

STALL_TORQUE_NM = 1.5  # at 12 V
NO_LOAD_SPEED_RAD_S = 59.0 * 2.0 * math.pi / 60.0  # 59 rpm at 12 V
GEAR_RATIO = 254.0
TICKS = 1024  # 0..1023 over 300 degrees
RANGE_RAD = math.radians(300.0)
RAD_PER_TICK = RANGE_RAD / TICKS  # 0.293 deg
CENTER_TICK = 512
SPEED_UNIT_RAD_S = 0.111 * 2.0 * math.pi / 60.0  # Moving Speed unit: 0.111 rpm
LOAD_DIRECTION_BIT = 1 << 10  # Present Load bit 10: set = CW load
LOAD_MAGNITUDE_MASK = 0x3FF  # bits 0..9: ~0.1 % of max torque each

# Factory defaults (e-Manual control table).
DEFAULT_COMPLIANCE_MARGIN_TICKS = 1
DEFAULT_COMPLIANCE_SLOPE_TICKS = 32
DEFAULT_TORQUE_LIMIT = 1023
DEFAULT_PUNCH = 32

# Bus timing at 1 Mbps: 10 us per byte (8N1). DESIGN.md §3.
BYTE_TIME_S = 10e-6


def angle_to_ticks(angle_rad: np.ndarray | float, direction: np.ndarray | int = 1,
                   zero_offset_rad: np.ndarray | float = 0.0) -> np.ndarray:
    """Joint angle -> AX-12A position ticks (rounded, not clipped)."""
    a = (np.asarray(angle_rad, dtype=float) - zero_offset_rad) * direction
    return np.rint(CENTER_TICK + a / RAD_PER_TICK).astype(np.int64)


def ticks_to_angle(ticks: np.ndarray | int, direction: np.ndarray | int = 1,
                   zero_offset_rad: np.ndarray | float = 0.0) -> np.ndarray:
    """AX-12A position ticks -> joint angle; exact inverse of angle_to_ticks on ticks."""
    t = np.asarray(ticks, dtype=float)
    return (t - CENTER_TICK) * RAD_PER_TICK * direction + zero_offset_rad


def encode_load(duty: np.ndarray | float) -> np.ndarray:
    """Motor duty in [-1, 1] (+ = CCW output) -> Present Load register value.

    The AX-12A infers load from its motor drive, not from a torque sensor: bits 0..9 are
    the magnitude (1023 = full drive) and bit 10 is set when the drive is clockwise.
    """
    d = np.clip(np.asarray(duty, dtype=float), -1.0, 1.0)
    mag = np.minimum(np.rint(np.abs(d) * LOAD_MAGNITUDE_MASK), LOAD_MAGNITUDE_MASK).astype(np.int64)
    return np.where(d < 0, mag | LOAD_DIRECTION_BIT, mag)


def decode_load(raw: np.ndarray | int) -> np.ndarray:
    """Present Load register -> signed fraction of full drive in [-1, 1] (+ = CCW)."""
    r = np.asarray(raw, dtype=np.int64)
    mag = (r & LOAD_MAGNITUDE_MASK) / LOAD_MAGNITUDE_MASK
    return np.where(r & LOAD_DIRECTION_BIT, -mag, mag)


def decode_speed(raw: np.ndarray | int) -> np.ndarray:
    """Present Speed register -> signed rad/s (+ = CCW): bits 0..9 x 0.111 rpm, bit 10 = CW."""
    r = np.asarray(raw, dtype=np.int64)
    mag = (r & LOAD_MAGNITUDE_MASK) * SPEED_UNIT_RAD_S
    return np.where(r & LOAD_DIRECTION_BIT, -mag, mag)
