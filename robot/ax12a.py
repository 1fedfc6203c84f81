"""Dynamixel AX-12A facts and unit conversions (ROBOTIS AX-12A e-Manual, Protocol 1.0)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MODEL_NUMBER = 12
EEPROM_END = 24   # addresses below are EEPROM
TABLE_SIZE = 50   # addresses 0..49


@dataclass(frozen=True)
class Register:
    """One entry of the control table: where it is, its factory default, and the values a
    WRITE may give it (lo, hi); read-only registers have none."""

    name: str
    addr: int
    size: int              # bytes, little-endian
    default: int
    lo: int | None = None  # writable range; None: read-only
    hi: int | None = None

    @property
    def writable(self) -> bool:
        return self.lo is not None

    @property
    def eeprom(self) -> bool:
        return self.addr < EEPROM_END


# The AX-12A control table, Protocol 1.0 (ROBOTIS AX-12A e-Manual, "Control Table"): the
# one place its addresses, sizes, defaults and ranges are written. The dynamixel backend,
# the emulator, `blindhex dxl` and the sim's readout all read it.
REGISTERS: tuple[Register, ...] = (
    Register("Model_Number", 0, 2, MODEL_NUMBER),
    Register("Firmware_Version", 2, 1, 24),
    Register("ID", 3, 1, 1, 0, 253),
    Register("Baud_Rate", 4, 1, 1, 0, 254),
    Register("Return_Delay_Time", 5, 1, 250, 0, 254),
    Register("CW_Angle_Limit", 6, 2, 0, 0, 1023),
    Register("CCW_Angle_Limit", 8, 2, 1023, 0, 1023),
    Register("Temperature_Limit", 11, 1, 70, 0, 150),
    Register("Min_Voltage_Limit", 12, 1, 60, 50, 250),
    Register("Max_Voltage_Limit", 13, 1, 140, 50, 250),
    Register("Max_Torque", 14, 2, 1023, 0, 1023),
    Register("Status_Return_Level", 16, 1, 2, 0, 2),
    Register("Alarm_LED", 17, 1, 36, 0, 127),
    Register("Shutdown", 18, 1, 36, 0, 127),
    Register("Torque_Enable", 24, 1, 0, 0, 1),
    Register("LED", 25, 1, 0, 0, 1),
    Register("CW_Compliance_Margin", 26, 1, 1, 0, 254),
    Register("CCW_Compliance_Margin", 27, 1, 1, 0, 254),
    Register("CW_Compliance_Slope", 28, 1, 32, 1, 254),
    Register("CCW_Compliance_Slope", 29, 1, 32, 1, 254),
    Register("Goal_Position", 30, 2, 512, 0, 1023),
    Register("Moving_Speed", 32, 2, 0, 0, 1023),
    Register("Torque_Limit", 34, 2, 1023, 0, 1023),
    Register("Present_Position", 36, 2, 512),
    Register("Present_Speed", 38, 2, 0),
    Register("Present_Load", 40, 2, 0),
    Register("Present_Voltage", 42, 1, 120),
    Register("Present_Temperature", 43, 1, 35),
    Register("Registered", 44, 1, 0, 0, 1),
    Register("Moving", 46, 1, 0),
    Register("Lock", 47, 1, 0, 0, 1),
    Register("Punch", 48, 2, 32, 0, 1023),
)
REG: dict[str, Register] = {r.name: r for r in REGISTERS}
# name -> (address, size in bytes), for the SDK's read/write by name.
CONTROL_TABLE: dict[str, tuple[int, int]] = {r.name: (r.addr, r.size) for r in REGISTERS}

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

# The datasheet's figures are at 12 V. A DC motor's stall torque and no-load speed are both
# proportional to its supply voltage (stall_torque_nm, no_load_speed_rad_s); their ratio,
# the back-EMF's damping, is not.
RATED_VOLTAGE_V = 12.0
RECOMMENDED_VOLTAGE_V = 11.1  # the e-Manual's recommended supply: a 3S lithium pack
STALL_TORQUE_NM = 1.5  # at 12 V
NO_LOAD_SPEED_RAD_S = 59.0 * 2.0 * math.pi / 60.0  # 59 rpm at 12 V
GEAR_RATIO = 254.0
TICKS = 1024  # 0..1023 over 300 degrees
RANGE_RAD = math.radians(300.0)
RAD_PER_TICK = RANGE_RAD / TICKS  # 0.293 deg
CENTER_TICK = 512
SPEED_UNIT_RAD_S = 0.111 * 2.0 * math.pi / 60.0  # Moving Speed unit: 0.111 rpm
# The rotor's inertia at the output shaft (its own times the gear ratio squared): the drive
# that speeds the rotor up is in Present Load but carries nothing. The coreless-class 12 mm
# motor's rotor is about 4.6e-8 kg m^2 (an estimate for motors of its size; ROBOTIS does
# not publish it): 3.0e-3 kg m^2 at the shaft.
ROTOR_INERTIA_KG_M2 = 4.6e-8
REFLECTED_INERTIA_KG_M2 = ROTOR_INERTIA_KG_M2 * GEAR_RATIO**2


def stall_torque_nm(voltage_v: np.ndarray | float = RATED_VOLTAGE_V) -> np.ndarray:
    """Stall torque at a supply voltage (the datasheet's 1.5 N m at 12 V, in proportion)."""
    return STALL_TORQUE_NM * np.asarray(voltage_v, dtype=float) / RATED_VOLTAGE_V


def no_load_speed_rad_s(voltage_v: np.ndarray | float = RATED_VOLTAGE_V) -> np.ndarray:
    """No-load speed at a supply voltage (the datasheet's 59 rpm at 12 V, in proportion)."""
    return NO_LOAD_SPEED_RAD_S * np.asarray(voltage_v, dtype=float) / RATED_VOLTAGE_V


def shaft_torque_nm(duty: np.ndarray | float, speed_rad_s: np.ndarray | float,
                    voltage_v: np.ndarray | float = RATED_VOLTAGE_V,
                    accel_rad_s2: np.ndarray | float = 0.0) -> np.ndarray:
    """The servo's output torque at a drive duty (what Present Load reads, as a signed
    fraction), a shaft speed and a supply voltage (what Present Voltage reads): stall(V) *
    (duty - speed / no-load speed(V)), the DC motor's law (the simulated servo's:
    services/sim/ax12a_model.py); given the shaft's acceleration, less what speeding the
    rotor up takes of it (REFLECTED_INERTIA_KG_M2)."""
    return (stall_torque_nm(voltage_v) * np.asarray(duty, dtype=float)
            - STALL_TORQUE_NM * np.asarray(speed_rad_s, dtype=float) / NO_LOAD_SPEED_RAD_S
            - REFLECTED_INERTIA_KG_M2 * np.asarray(accel_rad_s2, dtype=float))


def max_speed_rad_s(torque_nm: np.ndarray | float, voltage_v: np.ndarray | float = RATED_VOLTAGE_V,
                    torque_limit: np.ndarray | float = 1.0) -> np.ndarray:
    """The fastest the shaft turns while it delivers torque_nm (the magnitude) at full drive
    within the Torque Limit (a fraction): the torque-speed line, no-load speed at no load
    down to 0 at stall(V) * limit; 0 beyond that."""
    drive = stall_torque_nm(voltage_v) * np.asarray(torque_limit, dtype=float)
    return np.maximum(drive - np.abs(np.asarray(torque_nm, dtype=float)), 0.0) * NO_LOAD_SPEED_RAD_S / STALL_TORQUE_NM
LOAD_DIRECTION_BIT = 1 << 10  # Present Load bit 10: set = CW load
LOAD_MAGNITUDE_MASK = 0x3FF  # bits 0..9: ~0.1 % of max torque each

# Factory defaults the servo model starts from (the table's).
DEFAULT_COMPLIANCE_MARGIN_TICKS = REG["CW_Compliance_Margin"].default
DEFAULT_COMPLIANCE_SLOPE_TICKS = REG["CW_Compliance_Slope"].default
DEFAULT_TORQUE_LIMIT = REG["Torque_Limit"].default
DEFAULT_PUNCH = REG["Punch"].default

# Bus timing at 1 Mbps: 10 us per byte (8N1); docs/design.md, "Bus timing".
BYTE_TIME_S = 10e-6

# The host adapters (dynamixel_port, the emulator). Two of them answer SYNC_READ (0x84, not
# an AX-12A instruction) themselves, by a READ of each servo in turn: Xevel's USB2AX
# (firmware v05, advanced_commands.txt) at its own id 0xFD, and an ArbotiX-M with
# vanadiumlabs/arbotix_ros's firmware on 0xFE. `plain` passes bytes through (a U2D2, a
# USB2Dynamixel, a native UART).
ADAPTERS = ("plain", "usb2ax", "arbotix")
ADAPTER_ID = 0xFD          # both adapters' own id (253): no servo may have it
SYNC_READ = 0x84
SYNC_READ_ID = {"usb2ax": 0xFD, "arbotix": 0xFE}   # where each takes it, and answers from
USB2AX_MODEL, ARBOTIX_MODEL = 0x4201, 300          # their Model Number, read at 0xFD
# How long such an adapter waits for a servo that does not answer: the USB2AX's
# USART_TIMEOUT (50 x 20 us); the ArbotiX counts ~1000 polls of its buffer, about the same.
ADAPTER_READ_TIMEOUT_S = 1e-3
ARBOTIX_HOST_BAUD = 115_200  # the ArbotiX's ROS firmware talks to the host at this (Serial.begin)
# Servos, and bytes a servo, in one SYNC_READ as each firmware takes them: the USB2AX's
# length byte below 35 (N + 4) and at most 6 bytes; the ArbotiX's 32-byte buffer for a
# servo's status packet.
SYNC_READ_MAX = {"usb2ax": (30, 6), "arbotix": (60, 26)}


def checksum(body: bytes) -> int:
    """Protocol 1.0's checksum of a packet's bytes after the 0xFF 0xFF header."""
    return (~sum(body)) & 0xFF


def packet(servo_id: int, first: int, params: bytes = b"") -> bytes:
    """A Protocol 1.0 instruction (first = instruction) or status (first = error) packet."""
    body = bytes([servo_id, len(params) + 2, first]) + params
    return b"\xff\xff" + body + bytes([checksum(body)])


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
    d = np.minimum(np.maximum(np.asarray(duty, dtype=float), -1.0), 1.0)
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
