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

The adapter between the host and the bus (`adapter`): `plain` passes every byte through
(a U2D2, a USB2Dynamixel, a native UART). Two adapters answer SYNC_READ (0x84) themselves,
as their firmwares do, by READs of each servo in turn:
- `usb2ax` (Xevel's USB2AX, firmware v05: AX.c, USB2AX.c, advanced_commands.txt): id 0xFD,
  a PING and READs of its own table at 0xFD (model 0x4201); SYNC_READ on 0xFD or 0xFE,
  answered from 0xFD; 1..6 bytes a servo (else a status packet with the range bit); a
  length byte of 35 or more (over 30 servos) is not its own and passes to the bus; a servo
  that does not answer within 1 ms (its USART_TIMEOUT, 50 x 20 us), or answers garbled,
  reads as 0xFF bytes; error byte always 0 (the servos' error bits are not passed on).
- `arbotix` (an ArbotiX-M with vanadiumlabs/arbotix_ros's firmware): SYNC_READ on 0xFE
  only, answered from 0xFE, a missing servo as 0xFF bytes; its own table at id 253 (READ:
  model 300); a servo READ is passed through and its status packet forwarded; a WRITE of
  1 or 2 bytes is passed on and answered by the ArbotiX itself (error 0, whatever the
  servo did); PING and other instructions to a servo are dropped; anything else on 0xFE
  (SYNC_WRITE) passes to the bus. It talks to the host over its own serial link, 115200
  baud (`host_baud`), store and forward.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the emulator runs without a world too; sim is imported only with one
    from services.sim.variation import BusFaults
    from services.sim.world import SimWorld

import os
import select
from collections import deque
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable

from robot import ax12a
from robot.ax12a import (ADAPTER_ID, ADAPTER_READ_TIMEOUT_S, ADAPTERS, ARBOTIX_HOST_BAUD, ARBOTIX_MODEL, SYNC_READ,
                         SYNC_READ_MAX, USB2AX_MODEL, checksum, packet)

BROADCAST = 254
PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x83
# USB2AX firmware v05: model 0x4201, firmware 5, id 0xFD, then its timeouts in 20 us units
# (USART 50: the wait for a servo's answer; SEND 4; RECEIVE 100). 18 bytes in all.
USB2AX_TABLE = bytes([USB2AX_MODEL & 0xFF, USB2AX_MODEL >> 8, 0x05, ADAPTER_ID, 50, 4, 100]) + bytes(11)
USB2AX_MAX_SERVOS, USB2AX_MAX_DATA = SYNC_READ_MAX["usb2ax"]
ARBOTIX_TABLE = bytes([ARBOTIX_MODEL & 0xFF, ARBOTIX_MODEL >> 8, 0, ADAPTER_ID])  # model, version 0, id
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
# A host too busy to run the physics in real time: the bus thread steps at most this many
# periods before it looks at the pty again, and past this lag the physics' clock slips
# (`slipped_s`) instead. Servos answer whatever the host's load; catching up in one go
# would hold every status packet back for the whole catch-up, and the bridge would take
# a starved emulator for a loose cable.
CATCH_UP_STEPS = 2
SLIP_PERIODS = 5
# The bus thread's nice value, where the OS allows it (root, CAP_SYS_NICE): the servos it
# stands for have processors of their own and answer whatever the host is doing.
BUS_NICE = -10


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
        # Moving Speed, at most the no-load speed at its Present Voltage (0 = as fast as it goes).
        top = float(ax12a.no_load_speed_rad_s(self.table[VOLTAGE] / 10.0))
        rad_s = min(speed * ax12a.SPEED_UNIT_RAD_S, top) if speed else top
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
                 usb_latency_s: float = 0.0, adapter: str = "plain", host_baud: int | None = None,
                 faults: BusFaults | None = None) -> None:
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
        this pty as it is, whose own round trip the bus benchmark measures). Replies wait
        in an outbox, so that a host may send its next instruction before the last reply
        is in (the adapters above handle instructions one after another).

        `adapter`: plain, usb2ax or arbotix (the module's docstring); `host_baud`: the
        ArbotiX's serial link to the host (default 115200; the USB adapters' is not a
        bottleneck and is not modelled).
        `faults`: a randomized robot's bus (services.sim.variation): each servo's status
        packet lost one time in N, and each reaching the host up to its jitter later."""
        if not 0.0 <= usb_latency_s <= 0.255:  # the FTDI latency timer's range, 0..255 ms
            raise ValueError(f"the USB latency timer must be within 0..255 ms, got {usb_latency_s * 1e3:g} ms")
        if adapter not in ADAPTERS:
            raise ValueError(f"unknown adapter {adapter!r}: one of {', '.join(ADAPTERS)}")
        if host_baud is not None and (adapter != "arbotix" or not 9600 <= host_baud <= 4_000_000):
            raise ValueError(f"host_baud is the ArbotiX's host link, 9600..4000000 baud; got {host_baud} "
                             f"with adapter {adapter}")
        if ADAPTER_ID in ids and adapter != "plain":
            raise ValueError(f"id {ADAPTER_ID} is the {adapter}'s own: no servo can have it")
        self.usb_latency_s = usb_latency_s
        self.faults = faults
        self.adapter = adapter
        self.host_byte_s = 10.0 / (host_baud or ARBOTIX_HOST_BAUD) if adapter == "arbotix" else 0.0
        self.usb2ax_table = bytearray(USB2AX_TABLE)
        self.sync_reads = 0                # SYNC_READs the adapter answered
        self._outbox: deque[tuple[float, bytes]] = deque()  # (when the host has it, the bytes)
        self._host_in_free_s = 0.0         # the ArbotiX's host link, each way: when it is free
        self._host_out_free_s = 0.0
        self.servos = {i: EmulatedServo(i) for i in ids}
        if world is not None:  # the supply the physics runs on is what the servos report
            for s in self.servos.values():
                s.table[VOLTAGE] = int(round(world.voltage_v * 10))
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
        self.slipped_s = 0.0               # physics time dropped on a starved host (CATCH_UP_STEPS)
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

    def stray_status(self, servo_id: int, params: bytes = b"") -> None:
        """A status packet of this id sent to the host now, unasked: a late answer to an
        instruction the host gave up on, arriving after it cleared its input for the next."""
        with self._lock:
            self._to_host(packet(servo_id, 0, params), time.monotonic())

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
        """Sim-driven: advance the MuJoCo world to wall-clock time, 10 ms at a time (a few
        periods a call: CATCH_UP_STEPS)."""
        if now < self._next_step:  # most packets: no step due
            return
        import numpy as np
        w = self.world
        assert w is not None, "stepped only with a world"
        order = list(self.servos.values())
        for _ in range(CATCH_UP_STEPS):
            if now < self._next_step:
                break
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
        behind = now - self._next_step
        if behind > SLIP_PERIODS * self.period_s:
            self._next_step += behind
            self.slipped_s += behind

    def _run(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BUS_NICE)
        except OSError:  # an unprivileged user: the default priority
            pass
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
            self._flush()
            now = time.monotonic()
            timeout = 0.0 if now < hot_until else idle_timeout
            if self._outbox:  # wake in time to hand the next reply over (spinning its last 0.3 ms)
                timeout = min(timeout, max(0.0, self._outbox[0][0] - now - 3e-4))
            r, _, _ = select.select([self._master], [], [], timeout)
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

    def _flush(self) -> None:
        """Hand the host every reply due within 0.3 ms, each at its time."""
        while self._outbox and self._outbox[0][0] - time.monotonic() <= 3e-4:
            t_s, out = self._outbox.popleft()
            self._until(t_s)
            os.write(self._master, out)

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
        if self.faults is not None and self.faults.lose(1)[0]:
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
        """A status packet from the bus: Return Delay Time (2 us a unit), its bytes on the
        wire, then to the host."""
        self._to_host(out, self._wire(len(out), after_s=return_delay * 2e-6))

    def _to_host(self, out: bytes, ready_s: float, streamed_s: float | None = None) -> None:
        """`out` goes to the host once its last byte is at the adapter (`ready_s`, with wire
        timing): over the ArbotiX's serial link (store and forward, or streamed from
        `streamed_s` as its SYNC_READ is), then a USB adapter's latency timer. Without
        wire timing or latency, at once."""
        if self.host_byte_s and self.wire_timing:
            begin = max(self._host_out_free_s, ready_s if streamed_s is None else streamed_s)
            ready_s = self._host_out_free_s = max(begin + len(out) * self.host_byte_s, ready_s + self.host_byte_s)
        jitter_s = self.faults.delay_s() if self.faults is not None else 0.0
        if not self.wire_timing and not self.usb_latency_s and not jitter_s and not self._outbox:
            os.write(self._master, out)
            return
        release = max(ready_s if self.wire_timing else 0.0, time.monotonic()) + self.usb_latency_s + jitter_s
        if self._outbox:
            release = max(release, self._outbox[-1][0])  # in order, as the link delivers them
        self._outbox.append((release, out))

    def _combined(self) -> tuple[bytes, int] | None:
        """The status packets collected in `_collided`, as they arrive on the wire (several
        servos on one id at once: bitwise AND), and the shortest return delay; or None."""
        outs, self._collided = self._collided or [], None
        if len(outs) <= 1:
            return outs[0] if outs else None
        n = max(len(o) for o, _ in outs)
        mixed = bytearray(b"\xff" * n)
        for o, _ in outs:
            for i, b in enumerate(o):
                mixed[i] &= b
        return bytes(mixed), min(d for _, d in outs)

    def _send_collided(self) -> None:
        got = self._combined()
        if got is not None:
            self._send(*got)

    def _handle(self, pkt: bytes) -> None:
        sid, instr, params = pkt[2], pkt[4], pkt[5:-1]
        with self._lock:
            self.instructions += 1
            if self.adapter == "arbotix":
                self._arbotix(pkt, sid, instr, params)
            elif self.adapter != "usb2ax" or not self._usb2ax(pkt, sid, instr, params):
                self._on_bus(pkt, sid, instr, params)

    def _on_bus(self, pkt: bytes, sid: int, instr: int, params: bytes) -> None:
        """An instruction on the wire, as the servos take it."""
        self._wire(len(pkt))  # the servos act once its last byte is in: their answers start after it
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
            if self.faults is not None and addr == GOAL:
                self.faults.armed = True  # goals: the bridge's start-up checks are over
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

    # ---- the adapters ----
    def _bus_read(self, sid: int, params: bytes) -> bytes | None:
        """An adapter's own READ of one servo on the wire: the status packet that comes
        back (garbled, if several servos answer), or None."""
        self._wire(8)
        self._collided = []
        self._answer([s for s in self.servos.values() if s.table[ID] == sid], sid, READ, params)
        got = self._combined()
        if got is None:
            return None
        self._wire(len(got[0]), after_s=got[1] * 2e-6)
        return got[0]

    def _sync_read(self, reply_id: int, addr: int, n: int, ids: bytes) -> bytes:
        """SYNC_READ as both adapters' firmwares do it: a READ of `n` bytes at `addr` from
        each servo in turn; a servo with no valid answer within the adapter's timeout
        reads as n bytes of 0xFF; error byte 0."""
        data = bytearray()
        for sid in ids:
            status = self._bus_read(sid, bytes([addr, n])) or b""
            if len(status) < n + 6:  # waited for bytes that never came
                self._bus_free_s += ADAPTER_READ_TIMEOUT_S
            valid = len(status) == n + 6 and status[2] == sid and checksum(status[2:-1]) == status[-1]
            data += status[5:5 + n] if valid else b"\xff" * n
        self.sync_reads += 1
        return packet(reply_id, 0, bytes(data))

    def _usb2ax(self, pkt: bytes, sid: int, instr: int, params: bytes) -> bool:
        """What the USB2AX takes as its own (True); anything else it passes to the bus."""
        ours = (instr == SYNC_READ and sid in (ADAPTER_ID, BROADCAST)) or (
            sid == ADAPTER_ID and instr in (PING, READ, WRITE))
        if not ours or not 1 < pkt[3] <= USB2AX_MAX_SERVOS + 4 or checksum(pkt[2:-1]) != pkt[-1]:
            return False  # on to the bus as it came (no servo answers 0xFD; the others ignore 0x84)
        table, here = self.usb2ax_table, self._seen_s  # its own answers: no bus time
        if instr == SYNC_READ:
            if len(params) < 2 or not 1 <= params[1] <= USB2AX_MAX_DATA:
                self._to_host(packet(ADAPTER_ID, ERR_RANGE), here)
            else:
                self._to_host(self._sync_read(ADAPTER_ID, params[0], params[1], params[2:]), self._bus_free_s)
        elif instr == PING:
            self._to_host(packet(ADAPTER_ID, 0), here)
        elif instr == READ:
            ok = len(params) == 2 and params[1] > 0 and params[0] + params[1] <= len(table)
            self._to_host(packet(ADAPTER_ID, 0, bytes(table[params[0]:params[0] + params[1]])) if ok
                          else packet(ADAPTER_ID, ERR_RANGE), here)
        else:  # WRITE: only its timeouts (4..17), none below its minimum (USART 8, SEND 0, RECEIVE 10)
            addr, data = (params[0], params[1:]) if params else (0, b"")
            minimum = bytes([8, 0, 10]) + bytes(11)
            ok = bool(data) and 4 <= addr and addr + len(data) <= len(table) and all(
                v >= minimum[addr - 4 + k] for k, v in enumerate(data))
            if ok:
                table[addr:addr + len(data)] = data
            self._to_host(packet(ADAPTER_ID, 0 if ok else ERR_RANGE), here)
        return True

    def _arbotix(self, pkt: bytes, sid: int, instr: int, params: bytes) -> None:
        """The ArbotiX-M's ROS firmware: it reads every packet off its host link, then acts."""
        if self.host_byte_s and self.wire_timing:  # the packet's bytes over the host link first
            self._seen_s = self._host_in_free_s = max(self._seen_s, self._host_in_free_s) + len(pkt) * self.host_byte_s
        here = self._seen_s
        if checksum(pkt[2:-1]) != pkt[-1]:
            self._to_host(packet(sid, ERR_CHECKSUM), here)
        elif sid == ADAPTER_ID:  # its own table: READ only (its other instructions are not emulated)
            if instr == READ and len(params) == 2:
                data = bytes(ARBOTIX_TABLE[a] if a < len(ARBOTIX_TABLE) else 0 for a in range(params[0], params[0] + params[1]))
                self._to_host(packet(ADAPTER_ID, 0, data), here)
        elif sid == BROADCAST:
            if instr == SYNC_READ and len(params) >= 2:
                out = self._sync_read(BROADCAST, params[0], params[1], params[2:])
                self._to_host(out, self._bus_free_s, streamed_s=here)
            else:
                self._on_bus(pkt, sid, instr, params)  # SYNC_WRITE and the rest: passed on
        elif instr == READ and len(params) == 2:  # passed through, the servo's status forwarded as it came
            status = self._bus_read(sid, params)
            if status is not None:
                self._to_host(status, self._bus_free_s)
        elif instr == WRITE and len(params) >= 2:  # 1 byte, or 2 (ax12SetRegister2): answered by the ArbotiX
            data = params[1:2] if pkt[3] == 4 else params[1:3]
            self._wire(len(data) + 7)
            for s in self.servos.values():
                if s.table[ID] == sid:
                    s.write(params[0], data)
            self._to_host(packet(sid, 0), self._bus_free_s)
        # PING, REG_WRITE, ACTION, RESET to a servo: dropped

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
