"""An emulated AX-12A bus on a pseudo-terminal: Protocol 1.0 as the ROBOTIS e-Manual
defines it, so the real dynamixel-sdk and serial code can be tested without hardware.

Instructions: PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE; broadcast id 254.
Control table with EEPROM (0..23) and RAM (24..49), range checks and error bits, Status
Return Level, Return Delay Time (when wire timing is on, also 10 us per byte at 1 Mbps).
Servos move toward their goal at the Moving Speed (0: 59 rpm). Fault injection: a silent
servo, lost or corrupted status packets, the overload bit, a voltage drop, a brown-out reset
(RAM back to factory values: torque off), an EEPROM reset to the factory id 1. Two
servos on one id both answer: their status packets collide on the wire (bitwise AND, as
on a line that any driver can pull low), so a READ comes back garbled.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the emulator runs without a world too; sim is imported only with one
    from services.sim.world import SimWorld

import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable

from robot import ax12a

BROADCAST = 254
PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x83
ERR_VOLTAGE, ERR_ANGLE, ERR_OVERHEAT, ERR_RANGE, ERR_CHECKSUM, ERR_OVERLOAD, ERR_INSTRUCTION = (
    1 << b for b in range(7))
EEPROM_END, TABLE_SIZE = ax12a.EEPROM_END, ax12a.TABLE_SIZE
# From the one control table (robot/ax12a.py): factory defaults, address -> value; and
# (address, size) -> (min, max) of what a WRITE may set (read-only addresses are not here).
DEFAULTS = {r.addr: r.default for r in ax12a.REGISTERS}
WRITABLE = {(r.addr, r.size): (r.lo, r.hi) for r in ax12a.REGISTERS if r.lo is not None and r.hi is not None}
# The addresses this emulator acts on, by name.
_A = {r.name: r.addr for r in ax12a.REGISTERS}
ID, RETURN_DELAY, CW_LIMIT, CCW_LIMIT = _A["ID"], _A["Return_Delay_Time"], _A["CW_Angle_Limit"], _A["CCW_Angle_Limit"]
MIN_VOLTAGE, MAX_VOLTAGE, STATUS_LEVEL = _A["Min_Voltage_Limit"], _A["Max_Voltage_Limit"], _A["Status_Return_Level"]
TORQUE_ENABLE, GOAL, SPEED, TORQUE_LIMIT = _A["Torque_Enable"], _A["Goal_Position"], _A["Moving_Speed"], _A["Torque_Limit"]
POSITION, PRESENT_SPEED, LOAD = _A["Present_Position"], _A["Present_Speed"], _A["Present_Load"]
VOLTAGE, REGISTERED, MOVING = _A["Present_Voltage"], _A["Registered"], _A["Moving"]


def checksum(body: bytes) -> int:
    return (~sum(body)) & 0xFF


def packet(servo_id: int, first: int, params: bytes = b"") -> bytes:
    """An instruction (first = instruction) or status (first = error) packet."""
    body = bytes([servo_id, len(params) + 2, first]) + params
    return b"\xff\xff" + body + bytes([checksum(body)])


@dataclass
class EmulatedServo:
    servo_id: int
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    registered: dict[int, bytes] = field(default_factory=dict)  # REG_WRITE, applied by ACTION
    position: float = 512.0
    overload: bool = False  # injected: the overload alarm

    def __post_init__(self) -> None:
        self.reset()
        self.table[ID] = self.servo_id

    def reset(self) -> None:
        keep_id = self.table[ID] or self.servo_id
        self.table[:] = bytes(TABLE_SIZE)
        for addr, v in DEFAULTS.items():
            if v > 0xFF:
                self.set_word(addr, v)
            else:
                self.table[addr] = v
        self.table[ID] = keep_id
        self.position = float(self.word(POSITION))

    def word(self, addr: int) -> int:
        return self.table[addr] | (self.table[addr + 1] << 8)

    def set_word(self, addr: int, v: int) -> None:
        """A two-byte register, little-endian, as the servo itself sets it (no checks)."""
        self.table[addr], self.table[addr + 1] = v & 0xFF, v >> 8

    def write(self, addr: int, data: bytes) -> int:
        """Write data at addr; the error bits of the status packet (0 = fine)."""
        if addr + len(data) > TABLE_SIZE:
            return ERR_RANGE
        i = 0
        while i < len(data):
            a = addr + i
            size = 2 if (a, 2) in WRITABLE and i + 1 < len(data) else 1
            lim = WRITABLE.get((a, size))
            if lim is None:
                i += size  # read-only: ignored, as the servo does
                continue
            v = data[i] | (data[i + 1] << 8 if size == 2 else 0)
            if not lim[0] <= v <= lim[1]:
                return ERR_RANGE
            if a == GOAL and not self.word(CW_LIMIT) <= v <= self.word(CCW_LIMIT):
                return ERR_ANGLE
            self.table[a] = data[i]
            if size == 2:
                self.table[a + 1] = data[i + 1]
            i += size
        return 0

    def step(self, dt_s: float) -> None:
        if not self.table[TORQUE_ENABLE]:  # torque off: the shaft stays where it is
            return
        goal = float(self.word(GOAL))
        speed = self.word(SPEED) & 0x3FF
        # Moving Speed, at most the no-load speed (59 rpm at 12 V; 0 = as fast as it goes).
        rad_s = min(speed * ax12a.SPEED_UNIT_RAD_S, ax12a.NO_LOAD_SPEED_RAD_S) if speed else ax12a.NO_LOAD_SPEED_RAD_S
        step = rad_s * dt_s / ax12a.RAD_PER_TICK
        d = goal - self.position
        self.position += max(-step, min(step, d))
        self.set_word(POSITION, int(round(self.position)))
        self.table[MOVING] = 1 if abs(goal - self.position) > 0.5 else 0


class Ax12Bus:
    """The emulated bus: `path` is the tty to open with dynamixel-sdk (any baud works)."""

    def __init__(self, ids: list[int], wire_timing: bool = False, baud: int = 1_000_000,
                 world: SimWorld | None = None, period_s: float = 0.01, hot_poll_s: float = 0.0,
                 keep_packets: bool = True, on_step: Callable[[], None] | None = None,
                 usb_latency_s: float = 0.0) -> None:
        """`world`: a services.sim.world.SimWorld whose joints are these servos (ids in
        robot order): the emulator then runs its physics in real time, `period_s` a step,
        goal registers in, register readings out (instead of the simple servo model);
        `on_step` is called after each step (with the world consistent: to publish its
        ground truth).
        `keep_packets`: keep every instruction packet in `packets` (for tests; a
        long-running emulator passes False, the list would grow without end).

        Wire timing: the bus is a timeline. An instruction occupies the wire from when it
        is seen (or the wire is free) for 10 bits a byte; the status packet is written to
        the pty when its last byte would have arrived (Return Delay Time, then its own
        bytes), never before; the emulator's own work overlaps the wire time, as a
        servo's does. `hot_poll_s`: for that long after each packet, poll the pty instead
        of sleeping in select(), so the next instruction is seen within microseconds, not
        a scheduler wake-up (a core's worth while the bus is busy: for an emulator in its
        own process, `blindhex dxl emulate`; 0 in-process, where it would starve the SDK).

        The host link: `usb_latency_s` > 0 is a USB serial adapter (an FTDI one, as in the
        U2D2 or USB2Dynamixel) whose latency timer holds a short status packet in the
        adapter until it expires: each status packet reaches the host that long after its
        last byte left the wire, one USB transaction per request. 0: a native UART (or
        this pty as it is, whose own round trip the bus benchmark measures)."""
        if not 0.0 <= usb_latency_s <= 0.255:  # the FTDI latency timer's range, 0..255 ms
            raise ValueError(f"the USB latency timer must be within 0..255 ms, got {usb_latency_s * 1e3:g} ms")
        self.usb_latency_s = usb_latency_s
        self.servos = {i: EmulatedServo(i) for i in ids}
        self.world = world
        self.period_s = period_s
        self.on_step = on_step
        self.wire_timing = wire_timing
        self.byte_s = 10.0 / baud
        self.hot_poll_s = hot_poll_s
        self.wire_bytes = 0                # bytes on the wire, both ways (instructions + status)
        self._bus_free_s = 0.0             # wire timing: when the last byte on the wire ends
        self._seen_s = 0.0                 # when the packet being handled was first seen
        self._collided: list[tuple[bytes, int]] | None = None  # status packets on a shared id
        self.silent: set[int] = set()      # these ids (present ID register) never answer
        self.corrupt: set[int] = set()     # their status packets carry a wrong checksum
        self.lose: dict[int, int] = {}     # id -> how many of its next status packets are lost on the wire
        self.packets: list[bytes] = []     # every instruction packet received, raw (keep_packets)
        self.keep_packets = keep_packets
        self.instructions = 0
        self._master, slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(slave)
        self._slave = slave
        self.path = os.ttyname(slave)
        self._stop = threading.Event()
        self.error: BaseException | None = None  # what ended the bus thread, if anything did
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="ax12-bus", daemon=True)
        self._thread.start()

    # ---- fault injection ----
    def set_overload(self, servo_id: int, on: bool = True) -> None:
        """The overload alarm: the servo sets error bit 5 and, as its Shutdown register
        says, drops Torque Limit to 0."""
        with self._lock:
            s = self.servos[servo_id]
            s.overload = on
            if on:
                s.table[TORQUE_LIMIT] = s.table[TORQUE_LIMIT + 1] = 0

    def brown_out(self, servo_id: int) -> None:
        """A supply dip resets the servo: RAM at factory values (torque off, the leg limp),
        EEPROM kept; the shaft stays where it is."""
        with self._lock:
            s = self.servos[servo_id]
            eeprom = bytes(s.table[:EEPROM_END])
            self._reset_in_place(s)
            s.table[:EEPROM_END] = eeprom
            s.set_word(GOAL, int(round(s.position)))

    def factory_reset(self, servo_id: int) -> None:
        """The EEPROM back to factory values, id 1 included (a brown-out during an EEPROM
        write can do this)."""
        with self._lock:
            s = self.servos[servo_id]
            self._reset_in_place(s)
            s.table[ID] = 1

    @staticmethod
    def _reset_in_place(s: EmulatedServo) -> None:
        """Factory values (its id kept), the shaft where it was: a reset does not move it."""
        pos = s.position
        s.reset()
        s.position = pos
        s.set_word(POSITION, int(round(pos)))

    def lose_status(self, servo_id: int, n: int = 1) -> None:
        """The next n status packets of this id never arrive (noise on the wire, a loose
        connector): the host sees nothing within its timeout."""
        with self._lock:
            self.lose[servo_id] = self.lose.get(servo_id, 0) + n

    def set_voltage(self, servo_id: int, volts: float) -> None:
        with self._lock:
            self.servos[servo_id].table[VOLTAGE] = max(0, min(255, int(round(volts * 10))))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        os.close(self._master)
        os.close(self._slave)

    # ---- the wire ----
    def _physics(self, now: float) -> None:
        """Sim-driven: advance the MuJoCo world to wall-clock time, 10 ms at a time."""
        if now < self._next_step:  # most packets: no step due
            return
        import numpy as np
        w = self.world
        assert w is not None, "stepped only with a world"
        order = list(self.servos.values())
        while now >= self._next_step:
            goal = np.array([s.word(GOAL) for s in order])
            speed = np.array([s.word(SPEED) & 0x3FF for s in order])
            torque = np.array([s.table[TORQUE_ENABLE] for s in order])
            w.set_goals(np.where(torque > 0, goal, [s.word(POSITION) for s in order]), speed)
            w.advance(self.period_s)
            st = w.read_state()
            for s, p, v, ld in zip(order, st.position_ticks, st.speed_raw, st.load_raw, strict=True):
                s.set_word(POSITION, p)
                s.set_word(PRESENT_SPEED, v)
                s.set_word(LOAD, ld)
            self._next_step += self.period_s
            if self.on_step is not None:
                self.on_step()

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as e:  # the thread's traceback is printed; the owner sees `error`
            self.error = e
            raise

    def _serve(self) -> None:
        buf = b""
        last = time.monotonic()
        self._next_step = last
        idle_timeout = 0.002 if self.world is not None else 0.01
        hot_until = 0.0
        while not self._stop.is_set():
            hot = time.monotonic() < hot_until
            r, _, _ = select.select([self._master], [], [], 0.0 if hot else idle_timeout)
            now = time.monotonic()
            if now - last >= 0.001 or r:  # the servos' model: at most every 1 ms, and per packet
                with self._lock:
                    if self.world is not None:
                        self._physics(now)
                    else:
                        for s in self.servos.values():
                            s.step(now - last)
                last = now
            if not r:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            if not buf:
                self._seen_s = now  # the first byte of a packet: it is on the wire from here
            buf = self._parse(buf + data)
            if self.hot_poll_s:
                hot_until = time.monotonic() + self.hot_poll_s

    def _wire(self, n_bytes: int, after_s: float = 0.0) -> float:
        """n_bytes on the wire as soon as it is free (after `after_s` more): when they end."""
        start = max(self._bus_free_s, self._seen_s) + after_s
        self._bus_free_s = start + n_bytes * self.byte_s
        self.wire_bytes += n_bytes
        return self._bus_free_s

    @staticmethod
    def _until(t_s: float) -> None:
        """Wait until monotonic time t_s: sleep most of it, spin the last 0.2 ms (a sleep
        overshoots by 50-100 us, the length of a short status packet)."""
        left = t_s - time.monotonic()
        if left > 3e-4:
            time.sleep(left - 2e-4)
        while time.monotonic() < t_s:
            pass

    def _parse(self, buf: bytes) -> bytes:
        while True:
            start = buf.find(b"\xff\xff")
            if start < 0:
                return buf[-1:] if buf.endswith(b"\xff") else b""
            buf = buf[start:]
            if len(buf) < 4:
                return buf
            length = buf[3]
            if len(buf) < 4 + length:
                return buf
            pkt, buf = buf[:4 + length], buf[4 + length:]
            if self.keep_packets:
                self.packets.append(pkt)
            self._handle(pkt)
            self._seen_s = time.monotonic()  # a packet that follows: seen from here on

    def _reply(self, s: EmulatedServo, error: int, params: bytes = b"", instr: int = READ,
               level: int | None = None, reply_id: int | None = None) -> None:
        level = s.table[STATUS_LEVEL] if level is None else level
        # The status answers the id the instruction was addressed to (a write to the ID
        # register is answered from the old id); otherwise the present ID register.
        sid = s.table[ID] if reply_id is None else reply_id
        if sid in self.silent or (level == 0 and instr != PING) or (level == 1 and instr not in (PING, READ)):
            return
        if self.lose.get(sid, 0) > 0:  # noise on the wire: this one never arrives
            self.lose[sid] -= 1
            return
        if s.overload:
            error |= ERR_OVERLOAD
        if s.table[VOLTAGE] < s.table[MIN_VOLTAGE] or s.table[VOLTAGE] > s.table[MAX_VOLTAGE]:
            error |= ERR_VOLTAGE
        out = packet(sid, error, params)
        if sid in self.corrupt:
            out = out[:-1] + bytes([(out[-1] + 1) & 0xFF])
        if self._collided is not None:  # another servo answers on this id too
            self._collided.append((out, s.table[RETURN_DELAY]))
            return
        self._send(out, s.table[RETURN_DELAY])

    def _send(self, out: bytes, return_delay: int) -> None:
        # Return Delay Time (2 us a unit), then the status packet on the wire, then (a USB
        # adapter) its latency timer before the host has it.
        done = self._wire(len(out), after_s=return_delay * 2e-6)
        if self.usb_latency_s:
            self._until(max(done if self.wire_timing else 0.0, time.monotonic()) + self.usb_latency_s)
        elif self.wire_timing:
            self._until(done)
        os.write(self._master, out)

    def _send_collided(self) -> None:
        """Status packets sent at once by servos sharing an id: bitwise AND on the wire."""
        outs, self._collided = self._collided or [], None
        if not outs:
            return
        n = max(len(o) for o, _ in outs)
        mixed = bytearray(b"\xff" * n)
        for o, _ in outs:
            for i, b in enumerate(o):
                mixed[i] &= b
        self._send(bytes(mixed), min(d for _, d in outs))

    def _handle(self, pkt: bytes) -> None:
        sid, instr, params = pkt[2], pkt[4], pkt[5:-1]
        self._wire(len(pkt))  # the servos act once its last byte is in: their answers start after it
        with self._lock:
            self.instructions += 1
            # Addressed by the ID register (set-id changes it), not by how it was created.
            targets = list(self.servos.values()) if sid == BROADCAST else [
                s for s in self.servos.values() if s.table[ID] == sid]
            if checksum(pkt[2:-1]) != pkt[-1]:
                for s in targets:
                    if sid != BROADCAST:
                        self._reply(s, ERR_CHECKSUM, instr=instr)
                return
            if instr == SYNC_WRITE:
                addr, n = params[0], params[1]
                by_id = {s.table[ID]: s for s in self.servos.values()}
                for k in range(2, len(params), n + 1):
                    target = by_id.get(params[k])
                    if target is not None:
                        target.write(addr, params[k + 1:k + 1 + n])
                return
            if sid != BROADCAST and len(targets) > 1:
                self._collided = []
            try:
                self._answer(targets, sid, instr, params)
            finally:
                self._send_collided()

    def _answer(self, targets: list[EmulatedServo], sid: int, instr: int, params: bytes) -> None:
        for s in targets:
            reply = sid != BROADCAST
            if instr == PING:
                if reply:
                    self._reply(s, 0, instr=PING)
            elif instr == READ:
                addr, n = params[0], params[1]
                if addr + n > TABLE_SIZE:
                    if reply:
                        self._reply(s, ERR_RANGE)
                    continue
                if reply:
                    self._reply(s, 0, bytes(s.table[addr:addr + n]))
            elif instr == WRITE:
                level = s.table[STATUS_LEVEL]  # the answer follows the level in force on arrival
                err = s.write(params[0], params[1:])
                if reply:
                    self._reply(s, err, instr=WRITE, level=level, reply_id=sid)
            elif instr == REG_WRITE:
                s.registered[params[0]] = bytes(params[1:])
                s.table[REGISTERED] = 1
                if reply:
                    self._reply(s, 0, instr=REG_WRITE)
            elif instr == ACTION:
                for addr, data in s.registered.items():
                    s.write(addr, data)
                s.registered.clear()
                s.table[REGISTERED] = 0
            elif instr == RESET:
                s.reset()
                if reply:
                    self._reply(s, 0, instr=RESET)
            elif reply:
                self._reply(s, ERR_INSTRUCTION, instr=instr)
