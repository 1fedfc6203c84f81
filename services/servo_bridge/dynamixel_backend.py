"""The real AX-12A backend of the servo bus: dynamixel-sdk, Protocol 1.0 (docs/design.md, "The AX-12A").

Per cycle: one SYNC_WRITE for all 18 servos, of Goal Position and Moving Speed (30..33)
when a speed changed, else of Goal Position alone (30..31); then READs of 36..43 (8
bytes: position, speed, load, voltage, temperature), servo by servo (no sync read on
Protocol 1.0), `reads_per_cycle` of them: first the servos the command watches (the
moving leg's femur and tibia), then the others in turn (`read_schedule`). The state
message carries each value's read time, so the gait sees how old it is. One READ a cycle
(of the servo checked longest ago) starts at 24 instead (20 bytes): the health check below.
Start-up: ping all (models checked), status return level 2, read every servo (voltage,
temperature and error bits checked before any torque), return delay 0, compliance and
torque limit, goals := present positions, torque on (no jump; the gait's stand phase
ramps to the stance); or, started limp (as at boot), torque off until torque_on. Shutdown: lower the body slowly, then torque off. Safety stops:
low voltage (under 10 V, PhantomX firmware's threshold), over-temperature, and the
overload / overheating error bits raise RuntimeError after a safe shutdown attempt.
A status packet lost on the wire (nothing, or a corrupt one, within the timeout) is not a
stop: the servo keeps its last reading, whose read time tells the gait how old it is,
and the miss is counted and logged; MAX_MISSED_READS of one servo in a row (a servo gone
quiet, a loose cable) stop the bridge with its id. Start-up tolerates no miss.

Behind an adapter that answers SYNC_READ itself (`adapter` usb2ax or arbotix, see
dynamixel_port), a cycle is instead: the SYNC_WRITE; one SYNC_READ of 36..41 (6 bytes:
position, speed, load, the most a USB2AX takes) of all 18; and right behind it, before its
reply, the health READ of one servo in turn (24..43, which also brings that servo's
voltage and temperature). Every servo is fresh in every state message, all stamped when
the reply came in (read within the few ms before it). The adapter drops the servos' error
bits from a SYNC_READ; the health READ still sees them, each servo every 18th cycle. A
servo the adapter marks as not answering (0xFF bytes) is a lost status packet, as below.

Brown-outs (the battery sagging under load): an AX-12A whose supply dips resets, and
comes back with its RAM at factory values, torque off, the leg limp; one that was
writing its EEPROM at the time can come back with the factory id 1, so that two servos
answer at id 1 and one id is missing. Start-up checks every servo's voltage and, when
ids are missing, whether id 1 answers garbled (two servos on it); in the loop, the
health READ finds a servo whose torque went off without being told to.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from robot import Robot, ax12a
from schemas import ServoCommand, ServoState
from services.servo_bridge.bus import checked_command
from services.servo_bridge.dynamixel_port import SYNC_READ_ID, Bus, LostStatus

T = TypeVar("T")

log = logging.getLogger("blindhex.servo_bridge")

LOW_VOLTAGE_DV = 100        # 10.0 V: where the PhantomX firmwares stop (a 3S LiPo at 3.3 V a cell)
MAX_TEMPERATURE_C = 70      # the AX-12A's own default temperature limit
READ_ADDR, READ_LEN = ax12a.CONTROL_TABLE["Present_Position"][0], 8  # .. Present Temperature (43)
HEALTH_ADDR = ax12a.CONTROL_TABLE["Torque_Enable"][0]  # 24..43: 20 bytes, one servo a cycle
HEALTH_LEN = READ_ADDR + READ_LEN - HEALTH_ADDR
SYNC_LEN = 6                 # 36..41 in one SYNC_READ: position, speed, load
WORDS = struct.Struct("<HHH")  # 36..41 as they read: position, speed, load
GOAL_ADDR = ax12a.CONTROL_TABLE["Goal_Position"][0]    # 30..33 with Moving Speed
MAX_MISSED_READS = 3         # one servo's READs unanswered in a row before the bridge stops
START_TRIES = 3              # tries of a start-up PING, READ or WRITE whose status packet is lost
# A start-up PING, READ or WRITE unanswered is tried again after this pause times the tries
# so far: a host or emulator busy for a few milliseconds misses back-to-back tries all at once.
START_PAUSE_S = 0.02
SIT_SPEED = 60               # Moving Speed units (~6.7 rpm) for the sit-down on shutdown
# 2 watched + 4 in turn: the moving leg fresh every cycle, every other servo every 4th;
# 206 bytes a cycle with the health READ (2 ms at 1 Mbps): 100 Hz fits with room for USB latency.
READS_PER_CYCLE = 6


def read_schedule(n: int, budget: int, watch: list[int], cursor: int) -> tuple[list[int], int]:
    """Which servos (joint indices 0..n-1) to read this cycle: the watched ones, then the
    others in turn from `cursor`, `budget` in all (the watched ones even beyond it), and
    always at least one of the others: with a tripod's six servos watched, the stance
    legs' servos, which carry the weight and heat, would else go unread (and unchecked).
    Returns (indices, the cursor for the next cycle)."""
    picks = list(watch)
    k, seen = cursor % n, 0
    while (len(picks) < budget or len(picks) == len(watch)) and seen < n:
        if k not in watch:
            picks.append(k)
        k, seen = (k + 1) % n, seen + 1
    return picks, k


class DynamixelServoBus:
    def __init__(self, robot: Robot, port: str, baud: int | None = None, latency_ms: float = 16.0,
                 reads_per_cycle: int | None = None, spin_us: float = 0.0, adapter: str = "plain") -> None:
        self.robot = robot
        self.ids = [int(i) for i in robot.servo_ids]
        self.adapter = adapter
        n = len(self.ids)
        if adapter != "plain" and reads_per_cycle is not None:
            raise ValueError(f"reads per cycle are for a plain adapter: a {adapter} reads every servo every cycle")
        self.reads_per_cycle = min(n, READS_PER_CYCLE if reads_per_cycle is None else reads_per_cycle)
        if self.reads_per_cycle < 1:
            raise ValueError(f"reads per cycle must be 1..{n}, got {reads_per_cycle}")
        self.bus = Bus(port, baud, latency_ms, spin_us, adapter)
        self._index = {sid: k for k, sid in enumerate(self.ids)}
        self._watch: list[int] = []
        self._speed_sent: list[int] | None = None
        self._regs = np.zeros((n, 5), dtype=np.int64)  # position, speed, load, voltage, temp
        self._read_ns = np.zeros(n, dtype=np.int64)
        self._health_cycle = [-1] * n  # the cycle of each servo's last health READ
        self._misses = [0] * n         # each servo's READs unanswered in a row
        self._warned_ns = [-(10 ** 18)] * n
        self.missed_reads = 0          # lost status packets in all
        self._next = 0
        self._t0 = time.monotonic_ns()
        self.cycles = 0
        self.started = False

    def now_ns(self) -> int:
        return time.monotonic_ns() - self._t0

    def start(self, torque: bool = True) -> None:
        """Bring the bus up and, with `torque`, hold every servo where it is (torque_on);
        without, every servo stays limp until torque_on."""
        models = {i: self._ping(i) for i in self.ids}
        missing = [i for i, m in models.items() if m is None]
        if missing:
            raise ConnectionError(self._missing_message(missing))
        wrong = {i: m for i, m in models.items() if m != ax12a.MODEL_NUMBER}
        if wrong:
            raise RuntimeError(f"start-up on {self.bus.name}: not AX-12As (model {ax12a.MODEL_NUMBER}): "
                               + ", ".join(f"id {i} is model {m}" for i, m in wrong.items()))
        # Every servo answers every instruction from here on (a status packet for WRITEs too).
        self.bus.sync_write("Status_Return_Level", {i: 2 for i in self.ids})
        for k in range(len(self.ids)):  # voltage, temperature, error bits: all checked before torque on
            self._again_if_lost(self._read_one, k)
        if self.adapter != "plain":
            self._check_sync_read()
        for i in self.ids:
            self._again_if_lost(self.bus.write, i, "Return_Delay_Time", 0)
            for reg, v in (("CW_Compliance_Margin", ax12a.DEFAULT_COMPLIANCE_MARGIN_TICKS),
                           ("CCW_Compliance_Margin", ax12a.DEFAULT_COMPLIANCE_MARGIN_TICKS),
                           ("CW_Compliance_Slope", ax12a.DEFAULT_COMPLIANCE_SLOPE_TICKS),
                           ("CCW_Compliance_Slope", ax12a.DEFAULT_COMPLIANCE_SLOPE_TICKS),
                           ("Torque_Limit", ax12a.DEFAULT_TORQUE_LIMIT)):
                self._again_if_lost(self.bus.write, i, reg, v)
        if torque:
            self.torque_on(fresh=True)
        else:
            self.bus.sync_write("Torque_Enable", {i: 0 for i in self.ids})
        log.info("started %d servos on %s, torque %s", len(self.ids), self.bus.name, "on" if torque else "off")

    def torque_on(self, fresh: bool = False) -> None:
        """Goal Position := Present Position, then torque on: no jump. `fresh`: every
        servo was just read (start-up); else each is read again now, the robot having lain
        limp meanwhile."""
        if not fresh:
            for k in range(len(self.ids)):
                self._again_if_lost(self._read_one, k)
        present = dict(zip(self.ids, self._regs[:, 0].tolist(), strict=True))
        self.bus.sync_write("Goal_Position", present)
        self.bus.sync_write("Torque_Enable", {i: 1 for i in self.ids})
        self.started = True  # from here on, close() sits down and turns torque off

    # Start-up (and torque on after lying limp): one lost status packet must not stop the
    # bring-up. Each PING, READ and WRITE is the same if done twice, so it is done again,
    # START_TRIES in all.
    def _ping(self, servo_id: int) -> int | None:
        """The model number, or None when START_TRIES PINGs went unanswered."""
        def once() -> int:
            if (m := self.bus.ping(servo_id)) is None:
                raise LostStatus(f"no answer from servo {servo_id} to PING", corrupt=False)
            return m
        try:
            return self._again_if_lost(once)
        except LostStatus:
            return None

    @staticmethod
    def _again_if_lost(op: Callable[..., T], *args: object) -> T:
        """`op` done again while its status packet is lost, after a pause of START_PAUSE_S
        times the tries so far; the last loss raises."""
        for attempt in range(1, START_TRIES):
            try:
                return op(*args)
            except LostStatus:
                time.sleep(START_PAUSE_S * attempt)
        return op(*args)

    def _check_sync_read(self) -> None:
        """One SYNC_READ before torque on: the adapter answers it, with every servo."""
        sid = SYNC_READ_ID[self.adapter]
        try:
            got = self.bus.sync_read(READ_ADDR, SYNC_LEN, self.ids)
        except LostStatus as e:
            raise ConnectionError(f"start-up on {self.bus.name}: {e}: no {self.adapter} answers SYNC_READ at id "
                                  f"{sid:#04x} (is that the adapter? `blindhex dxl scan` says which it is; a U2D2 "
                                  "or USB2Dynamixel is --adapter plain)") from None
        missing = [i for i, d in zip(self.ids, got, strict=True) if d is None]
        if missing:
            raise ConnectionError(f"start-up on {self.bus.name}: the {self.adapter} reads no answer from servo ids "
                                  f"{missing} in a SYNC_READ, though each answered a READ: check their cables")

    def _missing_message(self, missing: list[int]) -> str:
        """Missing ids, and whether the brown-out signature is there: id 1 answering garbled."""
        text = (f"start-up on {self.bus.name}: no answer from servo ids {missing} "
                "(power, wiring, baud rate, ids: try `blindhex dxl scan`)")
        try:
            self.bus.read_block(1, READ_ADDR, READ_LEN)
        except LostStatus as e:
            if e.corrupt:
                text += (f". Id 1 answers garbled: two servos answer at id 1. A servo that browned out while "
                         f"writing its EEPROM comes back with the factory id 1; connect servo "
                         f"{missing[0]} alone and run `blindhex dxl set-id 1 {missing[0]}`")
        except (ConnectionError, RuntimeError):
            pass
        return text

    def write(self, cmd: ServoCommand) -> None:
        goal, speed = checked_command(self.robot, cmd)
        g, v = goal.tolist(), speed.tolist()
        if v == self._speed_sent:  # Moving Speed as last sent: Goal Position alone
            self.bus.sync_write("Goal_Position", dict(zip(self.ids, g, strict=True)))
        else:
            self._sync_goal_speed(g, v)
            self._speed_sent = v
        self._watch = [self._index[i] for i in cmd.watch_ids]

    def _sync_goal_speed(self, goals: list[int], speeds: list[int]) -> None:
        """One SYNC_WRITE of Goal Position and Moving Speed (30..33) for every servo."""
        self.bus.sync_write_block(GOAL_ADDR, 4, {sid: struct.pack("<HH", g, v)
                                                 for sid, g, v in zip(self.ids, goals, speeds, strict=True)})

    def _read_one(self, k: int, health: bool = False) -> None:
        sid = self.ids[k]
        if health:
            self._take_health(k, self.bus.read_block(sid, HEALTH_ADDR, HEALTH_LEN))
        else:
            self._take(k, self.bus.read_block(sid, READ_ADDR, READ_LEN))  # error bits raise RuntimeError

    def _take_health(self, k: int, h: bytes) -> None:
        """24..43 of servo k: Torque Enable (a reset servo's is off), then 36..43."""
        d = h[READ_ADDR - HEALTH_ADDR:]
        if h[0] == 0 and self.started:  # torque off when it was turned on
            raise RuntimeError(f"brown-out: id {self.ids[k]} ({self.robot.joint_names[k]}) has reset, its torque off "
                               f"(reading {d[6] / 10:.1f} V now): the battery sagged under load, or a loose "
                               "power lead; check both, then restart")
        self._take(k, d)

    def _take(self, k: int, d: bytes) -> None:
        """36..43 of servo k, read now; a safety stop on low voltage or heat."""
        sid = self.ids[k]
        self._regs[k] = (*WORDS.unpack_from(d), d[6], d[7])
        self._read_ns[k] = self.now_ns()
        if d[6] < LOW_VOLTAGE_DV:
            raise RuntimeError(f"low voltage: id {sid} reads {d[6] / 10:.1f} V (stop at 10 V): charge the battery")
        if d[7] > MAX_TEMPERATURE_C:
            raise RuntimeError(f"over temperature: id {sid} at {d[7]} C (limit {MAX_TEMPERATURE_C}): let it cool")

    def read(self) -> ServoState:
        (self._read_each if self.adapter == "plain" else self._read_sync)()
        self.cycles += 1
        r = self._regs
        return ServoState(robot=self.robot.name, stamp_ns=self.now_ns(), ids=self.ids,
                          position_ticks=r[:, 0].tolist(), speed_raw=r[:, 1].tolist(), load_raw=r[:, 2].tolist(),
                          voltage_dv=r[:, 3].tolist(), temperature_c=r[:, 4].tolist(), read_ns=self._read_ns.tolist())

    def _read_each(self) -> None:
        picks, self._next = read_schedule(len(self.ids), self.reads_per_cycle, self._watch, self._next)
        # The health READ: of this cycle's servos, the one checked longest ago.
        health = min(picks, key=self._health_cycle.__getitem__)
        for k in picks:
            try:
                self._read_one(k, health=k == health)
            except LostStatus as e:
                self._missed(k, e)  # a lost health READ: that servo stays first in line for one
            else:
                self._misses[k] = 0
                if k == health:
                    self._health_cycle[k] = self.cycles

    def _read_sync(self) -> None:
        """One SYNC_READ of 36..41 of every servo, the health READ of one right behind it."""
        k = min(range(len(self.ids)), key=self._health_cycle.__getitem__)  # checked longest ago
        sid = self.ids[k]
        try:
            got = self.bus.sync_read(READ_ADDR, SYNC_LEN, self.ids, then_read=(sid, HEALTH_ADDR, HEALTH_LEN))
        except LostStatus as e:  # the reply lost: no servo is fresh this cycle
            for j in range(len(self.ids)):
                self._missed(j, e)
            return
        now = self.now_ns()
        for j, d in enumerate(got):
            if d is None:
                self._missed(j, LostStatus(f"sync read through the {self.adapter}: id {self.ids[j]} did not answer",
                                           corrupt=False))
            else:
                self._regs[j, :3] = WORDS.unpack_from(d)
                self._read_ns[j] = now
                self._misses[j] = 0
        try:
            self._take_health(k, self.bus.read_reply(sid, HEALTH_ADDR, HEALTH_LEN))
        except LostStatus as e:
            self._missed(k, e)  # that servo stays first in line
        else:
            self._health_cycle[k] = self.cycles

    def _missed(self, k: int, e: LostStatus) -> None:
        """A status packet lost: keep the servo's last reading; stop once it has missed
        MAX_MISSED_READS in a row. Logged at most once a second a servo."""
        self._misses[k] += 1
        self.missed_reads += 1
        sid, now = self.ids[k], self.now_ns()
        if self._misses[k] >= MAX_MISSED_READS:
            raise ConnectionError(f"id {sid} ({self.robot.joint_names[k]}) did not answer {self._misses[k]} "
                                  f"READs in a row (last: {e}): a loose cable or connector, or the servo has lost "
                                  "power; check its wiring, then `blindhex dxl scan`") from None
        if now - self._warned_ns[k] > 1_000_000_000:
            self._warned_ns[k] = now
            log.warning("%s; keeping its reading from %.0f ms ago (%d lost in all)", e,
                        (now - self._read_ns[k]) / 1e6, self.missed_reads)

    def close(self) -> None:
        """Sit down (femurs up slowly, the body settles), then torque off; always closes the port."""
        try:
            if self.started:
                q_sit = np.zeros((6, 3))  # the robot file's [sit] pose
                q_sit[:, 1] = self.robot.sit_femur_rad
                q_sit[:, 2] = self.robot.sit_tibia_rad
                ticks = ax12a.angle_to_ticks(q_sit.reshape(-1), self.robot.directions, self.robot.zero_offsets_rad)
                self._sync_goal_speed(ticks.tolist(), [SIT_SPEED] * len(self.ids))
                time.sleep(1.5)
                self.bus.sync_write("Torque_Enable", {i: 0 for i in self.ids})
                log.info("sat down, torque off")
        finally:
            self.bus.close()
