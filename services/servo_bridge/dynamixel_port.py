"""The AX-12A bus through dynamixel-sdk, Protocol 1.0: the only module that imports it.

Register access by control-table name; errors say what was being done ("read
Present_Position from id 7: no status packet") as ConnectionError (the wire) or
RuntimeError (the device's error bits).
"""

from __future__ import annotations

import os
import select
import termios
import time

import dynamixel_sdk as dxl

from robot import ax12a
from services.errors import Unreachable

PROTOCOL = 1.0
WRITE_TIMEOUT_S = 0.1  # an instruction packet is 100 bytes at most: 1 ms at 1 Mbps


class LostStatus(ConnectionError):
    """An instruction went out and no valid status packet came back within the timeout
    (nothing, or a corrupt one: `corrupt`): a packet lost on the wire, or a servo that is
    gone. The port itself is fine (a vanished port is a plain ConnectionError)."""

    def __init__(self, text: str, corrupt: bool) -> None:
        super().__init__(text)
        self.corrupt = corrupt


class Port(dxl.PortHandler):
    """A PortHandler whose packet timeout follows the adapter's real latency timer (the
    SDK assumes 16 ms: 34 ms per missing servo; an FTDI set to 1 ms needs far less).

    `spin_us`: after an instruction, poll without sleeping for up to this long while its
    status packet is due, then wait in select(). 0 (the default) suits USB adapters,
    whose latency timer (1-16 ms) dwarfs a scheduler wake-up; a low-latency link (a
    native UART behind a tri-state buffer, the emulator) answers within ~300 us at 1 Mbps,
    and spinning that long saves a wake-up per READ at the cost of that CPU."""

    def __init__(self, port: str, latency_ms: float = 16.0, spin_us: float = 0.0) -> None:
        super().__init__(port)
        self.latency_ms = latency_ms
        self.spin_s = spin_us * 1e-6
        self._spin_until = 0.0

    def readPort(self, length):  # noqa: N802 (the SDK's name)
        """The SDK polls this in a tight loop while it waits for a status packet (a core at
        100 %). Contained: with nothing pending, wait in select() for at most 1 ms (after
        the spin_us window, if any); a byte that arrives ends the wait at once, so latency
        does not grow. One os.read on the port's non-blocking descriptor, not pyserial's
        read (a select and a timeout object per call): the SDK calls this twice or more
        per status packet."""
        fd = self.ser.fd
        try:
            data = os.read(fd, length)  # the SDK's termios (VMIN 0): b"" when nothing is pending
            while not data and time.monotonic() < self._spin_until:
                data = os.read(fd, length)
            if data:
                return data
            ready, _, _ = select.select([fd], [], [], 0.001)
            if not ready:
                return b""
            data = os.read(fd, length)
        except OSError as e:  # the adapter unplugged, the pty closed
            self.is_using = False  # the SDK's own flag: else every later call says "Port is in use"
            raise ConnectionError(f"read {self.port_name}: {e.strerror or e}") from None
        if not data:  # readable, yet nothing: what a vanished device looks like
            self.is_using = False
            raise ConnectionError(f"read {self.port_name}: the device reports data but returns none "
                                  "(disconnected?)")
        return data

    def clearPort(self):  # noqa: N802 (the SDK's name)
        """Drop stale input before an instruction (the SDK's), as a ConnectionError when the
        port is gone (termios.error otherwise escapes the SDK)."""
        try:
            self.ser.reset_input_buffer()
        except (termios.error, OSError) as e:
            self.is_using = False
            raise ConnectionError(f"clear {self.port_name}: {e.args[-1] if e.args else e} (disconnected?)") from None

    def writePort(self, packet):  # noqa: N802 (the SDK's name)
        """The whole packet with os.write (retrying a partial write); the count written,
        short if the port stays unwritable for WRITE_TIMEOUT_S (the SDK reports TX_FAIL)."""
        data = bytes(packet)
        fd, done = self.ser.fd, 0
        deadline = time.monotonic() + WRITE_TIMEOUT_S
        while done < len(data):
            try:
                done += os.write(fd, data[done:])
            except BlockingIOError:
                if time.monotonic() > deadline:
                    break
                select.select([], [fd], [], 0.01)
            except OSError as e:
                self.is_using = False
                raise ConnectionError(f"write {self.port_name}: {e.strerror or e}") from None
        return done

    def setPacketTimeout(self, packet_length):  # noqa: N802 (the SDK's name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (self.tx_time_per_byte * packet_length) + (self.latency_ms * 2.0) + 2.0
        if self.spin_s:  # the SDK calls this right after writing an instruction
            self._spin_until = time.monotonic() + self.spin_s


def _error_text(err: int) -> str:
    return ", ".join(name for bit, name in ax12a.ERROR_BITS.items() if err & (1 << bit)) or "none"


def port_trouble(port: str, why: str) -> str:
    """What to say about a serial port that would not open: the likely causes, and the
    serial ports that do exist."""
    from serial.tools import list_ports
    ports = sorted(p.device for p in list_ports.comports())
    return (f"serial port {port}: {why}. Is the adapter plugged in (and is this its name)? Is your user in "
            f"the dialout group (sudo usermod -aG dialout $USER, then log in again)? Is another program "
            f"using it? Serial ports here: {', '.join(ports) if ports else 'none'}")


class Bus:
    def __init__(self, port: str, baud: int = 1_000_000, latency_ms: float = 16.0, spin_us: float = 0.0) -> None:
        self.name = port
        self.port = Port(port, latency_ms, spin_us)
        self.packets = dxl.PacketHandler(PROTOCOL)
        try:
            opened = self.port.openPort()
        except OSError as e:  # pyserial's SerialException is one
            raise Unreachable(port_trouble(port, getattr(e, "strerror", None) or str(e))) from None
        if not opened:
            raise Unreachable(port_trouble(port, "cannot open it"))
        if not self.port.setBaudRate(baud):
            self.port.closePort()
            raise ConnectionError(f"open {port}: cannot set {baud} baud")

    def close(self) -> None:
        self.port.closePort()

    def _check(self, what: str, result: int, error: int) -> None:
        if result in (dxl.COMM_RX_TIMEOUT, dxl.COMM_RX_CORRUPT):
            raise LostStatus(f"{what}: {self.packets.getTxRxResult(result)}", corrupt=result == dxl.COMM_RX_CORRUPT)
        if result != dxl.COMM_SUCCESS:
            raise ConnectionError(f"{what}: {self.packets.getTxRxResult(result)}")
        if error:
            raise RuntimeError(f"{what}: servo reports error bits {error:#04x} ({_error_text(error)})")

    def ping(self, servo_id: int) -> int | None:
        """The model number, or None when nothing answers."""
        model, result, error = self.packets.ping(self.port, servo_id)
        if result != dxl.COMM_SUCCESS:
            return None
        return model

    def read(self, servo_id: int, register: str) -> int:
        addr, size = register_of(register)
        fn = {1: self.packets.read1ByteTxRx, 2: self.packets.read2ByteTxRx}[size]
        value, result, error = fn(self.port, servo_id, addr)
        self._check(f"read {register} from id {servo_id}", result, error)
        return value

    def write(self, servo_id: int, register: str, value: int) -> None:
        addr, size = register_of(register)
        if not 0 <= value < (1 << (8 * size)):
            raise ValueError(f"{register} takes {size} byte(s): {value} does not fit")
        fn = {1: self.packets.write1ByteTxRx, 2: self.packets.write2ByteTxRx}[size]
        result, error = fn(self.port, servo_id, addr, value)
        self._check(f"write {register}={value} to id {servo_id}", result, error)

    def read_block(self, servo_id: int, addr: int, length: int) -> bytes:
        """One READ instruction of `length` bytes from `addr` (the AX-12A has no sync read)."""
        data, result, error = self.packets.readTxRx(self.port, servo_id, addr, length)
        self._check(f"read {length} bytes at {addr} from id {servo_id}", result, error)
        return bytes(data)

    def sync_write_block(self, addr: int, length: int, values: dict[int, bytes], what: str = "") -> None:
        """One SYNC_WRITE packet: `length` bytes at `addr` for each servo (no status packets
        come back)."""
        group = dxl.GroupSyncWrite(self.port, self.packets, addr, length)
        for sid, data in values.items():
            group.addParam(sid, list(data))
        result = group.txPacket()
        if result != dxl.COMM_SUCCESS:
            raise ConnectionError(f"sync write {what or f'{length} bytes at {addr}'} to {sorted(values)}: "
                                  f"{self.packets.getTxRxResult(result)}")

    def sync_write(self, register: str, values: dict[int, int]) -> None:
        """One SYNC_WRITE of a register, by name, for many servos."""
        addr, size = register_of(register)
        self.sync_write_block(addr, size, {sid: v.to_bytes(size, "little") for sid, v in values.items()}, register)


def register_of(name: str) -> tuple[int, int]:
    try:
        return ax12a.CONTROL_TABLE[name]
    except KeyError:
        close = [n for n in ax12a.CONTROL_TABLE if name.lower().replace("-", "_") in n.lower()]
        raise ValueError(f"unknown AX-12A register {name!r}"
                         + (f" (did you mean {', '.join(close)}?)" if close else
                            f" (known: {', '.join(ax12a.CONTROL_TABLE)})")) from None
