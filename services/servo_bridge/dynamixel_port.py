"""The AX-12A bus through dynamixel-sdk, Protocol 1.0: the only module that imports it.

Register access by control-table name; errors say what was being done ("read
Present_Position from id 7: no status packet") as ConnectionError (the wire) or
RuntimeError (the device's error bits).

The adapter (`adapter`): `plain` (a U2D2 or USB2Dynamixel, a native UART) passes bytes
through. A USB2AX (id 0xFD) and an ArbotiX-M with arbotix_ros's firmware (SYNC_READ on
0xFE) answer SYNC_READ (0x84) themselves: `sync_read`. Through an ArbotiX, a PING does not
reach the servos, so `ping` reads the Model Number instead.
"""

from __future__ import annotations

import os
import select
import termios
import time

import dynamixel_sdk as dxl

from robot import ax12a
from robot.ax12a import (ADAPTER_ID, ADAPTER_READ_TIMEOUT_S, ADAPTERS, ARBOTIX_HOST_BAUD, SYNC_READ, SYNC_READ_ID,
                         SYNC_READ_MAX)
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


def default_baud(adapter: str) -> int:
    """The host link's baud rate: the servos' 1 Mbps through a USB adapter; an ArbotiX's
    ROS firmware talks to the host at 115200."""
    return ARBOTIX_HOST_BAUD if adapter == "arbotix" else 1_000_000


class Bus:
    def __init__(self, port: str, baud: int | None = None, latency_ms: float = 16.0, spin_us: float = 0.0,
                 adapter: str = "plain") -> None:
        if adapter not in ADAPTERS:
            raise ValueError(f"unknown adapter {adapter!r}: one of {', '.join(ADAPTERS)}")
        self.adapter = adapter
        self.baud = baud = default_baud(adapter) if baud is None else baud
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
        """The model number, or None when nothing answers: a PING, then a READ of the Model
        Number (through an ArbotiX, which passes no PING on, the READ alone). Not the SDK's
        ping, which indexes whatever status packet of this id comes back first."""
        if self.adapter != "arbotix" or servo_id == ADAPTER_ID:
            rx, result, _ = self.packets.txRxPacket(self.port, [0xFF, 0xFF, servo_id, 2, dxl.INST_PING, 0])
            if result != dxl.COMM_SUCCESS:
                return None
            if rx[3] != 2:  # a late answer to an earlier instruction
                self._drain()
                return None
        addr, size = register_of("Model_Number")
        try:  # a servo in an error state is there all the same
            return int.from_bytes(self._read(servo_id, addr, size, f"read Model_Number from id {servo_id}",
                                             errors=False), "little")
        except LostStatus:
            return None

    def read(self, servo_id: int, register: str) -> int:
        addr, size = register_of(register)
        return int.from_bytes(self._read(servo_id, addr, size, f"read {register} from id {servo_id}"), "little")

    def write(self, servo_id: int, register: str, value: int) -> None:
        addr, size = register_of(register)
        if not 0 <= value < (1 << (8 * size)):
            raise ValueError(f"{register} takes {size} byte(s): {value} does not fit")
        fn = {1: self.packets.write1ByteTxRx, 2: self.packets.write2ByteTxRx}[size]
        result, error = fn(self.port, servo_id, addr, value)
        self._check(f"write {register}={value} to id {servo_id}", result, error)

    def read_block(self, servo_id: int, addr: int, length: int) -> bytes:
        """One READ instruction of `length` bytes from `addr` (the AX-12A has no sync read)."""
        return self._read(servo_id, addr, length, f"read {length} bytes at {addr} from id {servo_id}")

    def _read(self, servo_id: int, addr: int, length: int, what: str, errors: bool = True) -> bytes:
        rx, result, error = self.packets.txRxPacket(self.port, [0xFF, 0xFF, servo_id, 4, dxl.INST_READ, addr, length, 0])
        return self._data(what, rx, result, error if errors else 0, length)

    def _data(self, what: str, rx: list[int], result: int, error: int, length: int) -> bytes:
        """The data of a READ's status packet. The SDK takes any status packet of the id
        asked as the answer, and its readTxRx slices `length` bytes from wherever it ends:
        a packet whose LENGTH is not the READ's is an earlier instruction's, arrived late."""
        self._check(what, result, error)
        if rx[3] != length + 2:
            self._drain()
            raise LostStatus(f"{what}: a status packet with {rx[3] - 2} data bytes, not {length} (the late "
                             "answer to an earlier instruction)", corrupt=True)
        return bytes(rx[5:5 + length])

    def _drain(self, most_s: float = 0.1) -> None:
        """Input dropped until the line has been quiet for the packet timeout's floor (two
        latency timers): after a late packet, the answer it stood in for is still on its
        way, and would be taken for the next instruction's."""
        quiet_s = (2 * self.port.latency_ms + 2) * 1e-3
        now = time.monotonic()
        quiet_until, give_up = now + quiet_s, now + most_s
        while (now := time.monotonic()) < quiet_until and now < give_up:
            if self.port.readPort(256):
                quiet_until = time.monotonic() + quiet_s
        self.port.is_using = False

    def sync_read(self, addr: int, length: int, ids: list[int],
                  then_read: tuple[int, int, int] | None = None) -> list[bytes | None]:
        """One SYNC_READ (0x84) of `length` bytes at `addr` from each servo, answered by the
        adapter: each servo's bytes, None for a servo the adapter marks as not answering
        (all 0xFF: no register of 36..41 can read so). `then_read` (id, addr, length): a
        READ sent right behind it, before the reply (the adapter takes it once its own
        READs are done: one USB round trip for both); collect its data with `read_reply`.

        The SDK sends the packet (header, checksum); it has no Protocol 1.0 sync read and
        its status parser drops a packet from 0xFE (the ArbotiX's), so the reply is read
        here, through the same port."""
        if self.adapter == "plain":
            raise ValueError("sync read needs an adapter that answers it (--adapter usb2ax or arbotix)")
        most_ids, most_len = SYNC_READ_MAX[self.adapter]
        if not 1 <= len(ids) <= most_ids or not 1 <= length <= most_len:
            raise ValueError(f"a {self.adapter} sync-reads 1..{most_ids} servos of 1..{most_len} bytes each; "
                             f"asked {len(ids)} servos of {length}")
        sid = SYNC_READ_ID[self.adapter]
        tx = [0xFF, 0xFF, sid, len(ids) + 4, SYNC_READ, addr, length, *ids, 0]  # the SDK fills in the checksum
        result = self.packets.txPacket(self.port, tx)
        if result != dxl.COMM_SUCCESS:
            self.port.is_using = False
            raise ConnectionError(f"sync read on {self.name}: {self.packets.getTxRxResult(result)}")
        if then_read is not None:
            self.port.writePort(ax12a.packet(then_read[0], dxl.INST_READ, bytes(then_read[1:])))
        n = 6 + length * len(ids)
        self.port.setPacketTimeout(n)  # the host link, then the adapter's own READs (a missing servo: its timeout)
        self.port.packet_timeout += 1e3 * len(ids) * ((14 + length) * ax12a.BYTE_TIME_S + ADAPTER_READ_TIMEOUT_S)
        what = f"sync read of {length} bytes at {addr} from {len(ids)} servos through the {self.adapter} (id {sid:#04x})"
        try:
            data = self._status(sid, n, what)
        finally:
            self.port.is_using = False
        got: list[bytes | None] = []
        for k in range(len(ids)):
            d = data[5 + k * length:5 + (k + 1) * length]
            got.append(None if d == b"\xff" * length else d)
        return got

    def read_reply(self, servo_id: int, addr: int, length: int) -> bytes:
        """The status packet of a READ sent earlier (`sync_read`'s then_read), as read_block."""
        self.port.setPacketTimeout(length + 6)
        while True:  # the SDK's readRx, which keeps the packet (`_data` checks its length)
            rx, result = self.packets.rxPacket(self.port)
            if result != dxl.COMM_SUCCESS or rx[2] == servo_id:
                break
        error = rx[4] if result == dxl.COMM_SUCCESS else 0
        return self._data(f"read {length} bytes at {addr} from id {servo_id}", rx, result, error, length)

    def _status(self, sid: int, n: int, what: str) -> bytes:
        """The status packet of `n` bytes from `sid`, found in what the port delivers
        before the packet timeout (bytes before its header skipped); its error byte checked."""
        buf = b""
        while True:
            buf += bytes(self.port.readPort(n - len(buf) if len(buf) < n else 1))
            start = buf.find(bytes([0xFF, 0xFF, sid]))
            if start > 0:
                buf = buf[start:]
            elif start < 0:
                buf = buf[-2:]  # a header may begin in the last two bytes
            if start >= 0 and len(buf) >= 4 and buf[3] != n - 4:
                err = buf[4] if len(buf) > 4 else 0
                if buf[3] == 2 and len(buf) >= 6 and err:
                    raise RuntimeError(f"{what}: the adapter reports error bits {err:#04x} ({_error_text(err)})")
                raise ConnectionError(f"{what}: a status packet of {buf[3] + 4} bytes, not {n}: not this adapter's "
                                      "reply (is the adapter right?)")
            if start >= 0 and len(buf) >= n:
                if ax12a.checksum(buf[2:n - 1]) != buf[n - 1]:
                    raise LostStatus(f"{what}: corrupt reply (checksum)", corrupt=True)
                return buf[:n]
            if self.port.isPacketTimeout():
                raise LostStatus(f"{what}: no reply" if not buf else f"{what}: incomplete reply ({len(buf)} of "
                                 f"{n} bytes)", corrupt=bool(buf))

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
