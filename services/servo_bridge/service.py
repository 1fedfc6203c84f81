"""The servo bridge service: owns the servo bus, publishes what the servos report, applies
commands that pass validation. Backend `sim` hosts the MuJoCo physics and also publishes
ground truth on its own key.

Clocks: --lockstep (default) advances the physics one control period only when the
command answering the last state has arrived (deterministic, faster than real time);
--realtime paces the physics to the wall clock and applies the latest command each period.
Paced loops (--realtime, and the AX-12A backends) run with automatic GC off; --sched
fifo also asks for SCHED_FIFO. It is the default for the sim only: an AX-12A bus's bytes
pass through the kernel's tty workers, which a SCHED_FIFO loop holds off its own CPU: against
the emulator it made the bus cycle up to 1.67x slower (docs/performance.md).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
import time

from robot import Robot, load_robot
from robot.ax12a import ADAPTERS
from schemas import BridgeSafety, EStop, ServoCommand, ServoState, WalkCommand
from schemas.topics import BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, SERVO_COMMAND, SERVO_STATE, SIM_TRUTH, WALK_COMMAND
from services.errors import require
from services.messaging import BurstLog, MessageBus
from services.runloop import RATE_HZ, STOP_GRACE_S, add_common_args, within, collect_young, realtime_process, setup_logging, stop_on_signals
from services.servo_bridge.bus import LimpBus, ServoBus, World, checked_command
from services.servo_bridge.safety import Change, SafetyGate
from services.sim.terrain import add_world_args
from services.transport import Transport, add_zenoh_args, options_from_args

log = logging.getLogger("blindhex.servo_bridge")

# In lockstep, a state not answered within this time is published again: a gait that
# started late, or missed it, picks up from there.
LOCKSTEP_REPEAT_S = 0.25
# The deadman's default: 30 control periods at 100 Hz. A gait misses a period now and then
# (a leveling query, a GC pause: 2-4 periods measured); a laptop gone misses them all.
COMMAND_TIMEOUT_MS = 300.0
SAFETY_REPEAT_S = 1.0  # the safety state is published on each change and this often


def _must(ok: bool, why: str) -> None:
    if not ok:
        raise ValueError(why)


class ServoBridgeService:
    """The one process that owns the servo bus. `bus` is any ServoBus (MuJoCo's, or AX-12As
    through dynamixel-sdk); `world` is the simulated world behind it when there is one:
    lockstep and the paced sim advance its clock, and its truth is published (an emulated
    bus has a world whose clock the emulator keeps). `fifo`: paced loops ask for
    SCHED_FIFO. `limp` (an AX-12A bus started with its torque off, as at boot): the
    robot stays where it lies until a stand or walk command comes on cmd/walk; then the
    bridge turns torque on, holding the present positions, and applies commands."""

    def __init__(self, transport: MessageBus, robot: Robot, bus: ServoBus, period_s: float = 0.01,
                 world: World | None = None, fifo: bool = True,
                 command_timeout_s: float | None = COMMAND_TIMEOUT_MS * 1e-3, limp: bool = False) -> None:
        """command_timeout_s: the deadman's (paced loops only; None: no deadman)."""
        if limp and not isinstance(bus, LimpBus):
            raise ValueError("a limp start needs an AX-12A bus (--backend dynamixel or emulated)")
        self.transport = transport
        self.robot = robot
        self.bus = bus
        self.world = world
        self.period_s = period_s
        self._last_state: ServoState | None = None
        self._cv = threading.Condition()
        self._cmd: ServoCommand | None = None
        self.applied = 0
        self.missed_cycles = 0
        self.cycles = 0
        self.max_overrun_s = 0.0
        self.fifo = fifo
        self.safety = SafetyGate(command_timeout_s, limp=limp)
        self.held = 0  # commands not applied: e-stop or deadman
        self.stale = 0  # commands older than one already received: never applied
        self._stale_log = transport.rejected.setdefault("servo/command (stale)",
                                                        BurstLog(f"{robot.name}/servo/command (stale)"))
        self._safety_said_s = -1e9
        # Validation runs in the subscriber: a malformed or out-of-limit command is
        # counted and logged there and never reaches the bus.
        transport.subscribe(SERVO_COMMAND, self._on_command, check=lambda c: checked_command(robot, c))
        transport.subscribe(ESTOP, self._on_estop, check=lambda m: _must(m.engage, "an e-stop on cmd/estop engages "
                                                                                   "(a release goes on cmd/release)"))
        transport.subscribe(ESTOP_RELEASE, self._on_estop,
                            check=lambda m: _must(not m.engage, "cmd/release carries releases (engage=false)"))
        if limp:
            transport.subscribe(WALK_COMMAND, self._on_walk)
        transport.announce("servo_bridge")

    def _on_walk(self, cmd: WalkCommand) -> None:
        with self._cv:
            change = self.safety.walk(cmd.mode, cmd.sender)
        self._say(change)

    def _on_command(self, cmd: ServoCommand) -> None:
        with self._cv:
            stale = self._cmd is not None and cmd.stamp_ns < self._cmd.stamp_ns
            if stale:
                self.stale += 1  # older than one already here: late, or replayed; never applied
        if stale:
            self._stale_log.reject(f"command stamped {cmd.stamp_ns} ns, older than one already received: "
                                   "stale, ignored")
            return
        with self._cv:
            self._cmd = cmd
            change = self.safety.command(time.monotonic())
            self._cv.notify()
        self._say(change)

    def _on_estop(self, msg: EStop) -> None:
        with self._cv:
            change = self.safety.estop(msg.engage, msg.sender)
        self._say(change)

    def _stamp_ns(self) -> int:
        state = self._last_state
        return state.stamp_ns if state is not None else time.monotonic_ns()

    def _say(self, change: Change | None) -> None:
        """A safety state change on its key and in the log (and the state once a second)."""
        now = time.monotonic()
        if change is None and now - self._safety_said_s < SAFETY_REPEAT_S:
            return
        self._safety_said_s = now
        g = self.safety
        if change is not None:
            (log.warning if change.state != "ok" else log.info)("safety: %s: %s", change.state, change.detail)
        self.transport.publish(BRIDGE_SAFETY, BridgeSafety(robot=self.robot.name, stamp_ns=self._stamp_ns(),
                                                           state=g.state, detail=g.detail, changes=g.changes))

    def _may_apply(self) -> bool:
        with self._cv:
            ok = self.safety.may_apply()
        if not ok:
            self.held += 1
        return ok

    def _publish(self) -> int:
        """Read the bus; publish the truth (if there is a world), then the state."""
        state = self._last_state = self.bus.read()
        if self.world is not None:
            self.transport.publish(SIM_TRUTH, self.world.truth())
        self.transport.publish(SERVO_STATE, state)
        return state.stamp_ns

    def _sim(self) -> World:
        if self.world is None:
            raise ValueError("lockstep and the paced sim need the simulated world (world=)")
        return self.world

    def _answered(self) -> ServoCommand | None:
        """The command answering the last state published, if it has come (call under _cv)."""
        cmd, last = self._cmd, self._last_state
        return cmd if cmd is not None and last is not None and cmd.stamp_ns == last.stamp_ns else None

    def lockstep_begin(self) -> None:
        """Lockstep's first state (and truth): the gait answers it."""
        self._sim()
        self._publish()

    def lockstep_step(self) -> bool:
        """One lockstep cycle, if the gait has answered the last state: apply its command,
        advance the world one period, publish the new truth and state. False: no answer
        yet (nothing done). The same cycle in one process (experiment.run_walk, on the
        in-memory bus) and in the bridge's own (run_lockstep)."""
        world = self._sim()
        with self._cv:
            cmd = self._answered()
        if cmd is None:
            return False
        if self._may_apply():  # held (e-stop): time goes on, the servos keep their goals
            self.bus.write(cmd)
            self.applied += 1
        world.advance(self.period_s)
        self.cycles += 1
        self._publish()
        self._say(None)
        return True

    def run_lockstep(self, stop: threading.Event) -> None:
        self.lockstep_begin()
        last_sent = time.monotonic()
        while not stop.is_set():
            with self._cv:
                if self._answered() is None:
                    self._cv.wait(0.05)
            if self.lockstep_step():
                last_sent = time.monotonic()
                continue
            self._say(None)  # its safety state once a second, also while no gait answers
            if time.monotonic() - last_sent > LOCKSTEP_REPEAT_S and self._last_state is not None:
                self.transport.publish(SERVO_STATE, self._last_state)  # the same state again
                last_sent = time.monotonic()

    def run_hardware(self, stop: threading.Event) -> None:
        """A real (or emulated) bus: each period, write the latest command, read, publish.
        Time is the bridge's monotonic clock; ground truth only from an emulated robot."""
        def cycle() -> None:
            self.transport.publish(SERVO_STATE, self.bus.read())
            if self.world is not None:  # an emulated robot: its truth, its clock the emulator's
                self.transport.publish(SIM_TRUTH, self.world.truth())
        self._run_paced(stop, cycle)

    def run_realtime(self, stop: threading.Event) -> None:
        """The sim paced to the wall clock: advance one period, publish."""
        world = self._sim()

        def cycle() -> None:
            world.advance(self.period_s)
            self._publish()
        self._run_paced(stop, cycle)

    def _run_paced(self, stop: threading.Event, cycle) -> None:
        """Every period: apply the newest command (once), run `cycle`, wait for the next
        deadline. A cycle a whole period late is counted as missed."""
        realtime_process(log, self.fifo)
        next_t = time.monotonic()
        applied_seq = -1
        gc_every = int(max(1, round(1.0 / self.period_s)))  # cycles: about once a second
        while not stop.is_set():
            with self._cv:
                cmd = self._cmd
                change = self.safety.check(time.monotonic())
                torque_on = self.safety.limp and self.safety.state == "ok"
            self._say(change)
            if torque_on:  # on this thread, the bus's only one
                assert isinstance(self.bus, LimpBus)
                self.bus.torque_on()
                with self._cv:
                    self.safety.torque_is_on()
                log.info("torque on: the robot is the operator's")
            if cmd is not None and cmd.seq != applied_seq and self._may_apply():
                self.bus.write(cmd)
                applied_seq = cmd.seq
                self.applied += 1
            cycle()
            self.cycles += 1
            if self.cycles % gc_every == 0:
                collect_young()
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                self.max_overrun_s = max(self.max_overrun_s, -delay)
                if -delay > self.period_s:
                    self.missed_cycles += 1
                    next_t = time.monotonic()


def sim_world(robot: Robot, a: argparse.Namespace):
    """The MuJoCo world the sim and emulated backends run: --terrain, --seed, --friction,
    --voltage, --randomize (the robot drawn, its supply in place of --voltage)."""
    from services.sim.terrain import FRICTION, parse_terrain
    from services.sim.variation import for_robot
    from services.sim.world import SimWorld
    if a.randomize and a.friction is not None:
        raise ValueError("--randomize draws each foot's friction: drop --friction")
    variation = for_robot(robot, a.randomize)
    return SimWorld(robot, parse_terrain(a.terrain), seed=a.seed, friction=FRICTION if a.friction is None else a.friction,
                    voltage_v=a.voltage, variation=variation)


def say_slipped(emulator) -> None:
    """At exit: how far the emulator's physics fell behind wall time, if it did."""
    if emulator.slipped_s:
        log.warning("emulator: the physics fell %.2f s behind wall time (a host too busy for real time)",
                    emulator.slipped_s)


def bus_faults(world, armed: bool = True):
    """A randomized robot's lost status packets and USB jitter (None: the nominal robot's
    bus); an emulated bus arms them at the bridge's first goals (BusFaults)."""
    from services.sim.variation import BusFaults
    return None if world.variation.nominal else BusFaults(world.variation, armed)


LATENCY_MS = 16.0  # an FTDI adapter's latency timer, as it comes: set it to 1 (docs/hardware.md)


def add_bus_args(p: argparse.ArgumentParser, passed_on: bool = False) -> None:
    """--port, --latency-ms, --adapter: the AX-12A bus's, the bridge's own flags and `up`'s
    (`passed_on`: left out, the bridge's default)."""
    p.add_argument("--port", help="dynamixel: the serial port (best its /dev/serial/by-id/... path)")
    p.add_argument("--latency-ms", type=float, default=None if passed_on else LATENCY_MS,
                   help=f"dynamixel: the USB adapter's latency timer (default {LATENCY_MS:g}, the FTDI default; set "
                        "the adapter's to 1 and say so here)")
    p.add_argument("--adapter", choices=ADAPTERS, default="plain",
                   help="dynamixel, emulated: what sits between this computer and the servos: plain (U2D2, "
                        "USB2Dynamixel, a native UART: a READ per servo), usb2ax or arbotix (they answer SYNC_READ: "
                        "every servo read every cycle). `blindhex dxl scan` says which you have")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex servo-bridge", description=__doc__)
    add_common_args(p)
    p.add_argument("--backend", choices=("sim", "dynamixel", "emulated"), default="sim",
                   help="sim: MuJoCo; dynamixel: real AX-12As through dynamixel-sdk (needs --port); "
                        "emulated: the MuJoCo robot behind an emulated AX-12A bus on a pty, driven "
                        "through dynamixel-sdk like real hardware")
    add_bus_args(p)
    p.add_argument("--baud", type=int, default=None,
                   help="dynamixel: the host link's baud rate (default 1000000; 115200 with --adapter arbotix)")
    p.add_argument("--spin-us", type=within(0.0, 5000.0, "us (a status packet is due within ~1 ms)"), default=0.0,
                   help="dynamixel: poll without sleeping this long for each status packet (0: never; "
                        "~300 for a native UART at 1 Mbps, useless behind a USB adapter's latency timer)")
    p.add_argument("--reads-per-cycle", type=int, default=None,
                   help="dynamixel: servos read per cycle: the moving leg's femur and tibia, then the "
                        "others in turn (default 6; 18 reads every servo every cycle)")
    add_world_args(p, "sim")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="realtime", action="store_false", default=False,
                       help="advance only when the gait has answered (default)")
    clock.add_argument("--realtime", dest="realtime", action="store_true", help="pace to the wall clock")
    p.add_argument("--rate-hz", type=RATE_HZ, default=100.0, help="control rate (default 100)")
    p.add_argument("--command-timeout-ms", type=within(20.0, 10_000.0, "ms"), default=COMMAND_TIMEOUT_MS,
                   help=f"deadman (real time and AX-12A backends): hold every servo when no valid command has "
                        f"come for this long, until a fresh stream (default {COMMAND_TIMEOUT_MS:g})")
    p.add_argument("--start-limp", action="store_true",
                   help="dynamixel/emulated: start with every servo's torque off, the robot where it lies (as at "
                        "boot), until an operator's stand or walk command on cmd/walk (blindhex drive: x)")
    p.add_argument("--sched", choices=("fifo", "normal"), default=None,
                   help="paced loops: SCHED_FIFO or normal priority (default: fifo for the sim, normal for "
                        "the AX-12A backends, whose serial I/O a FIFO loop slows: see docs/performance.md)")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    log_ = setup_logging("servo_bridge", a.verbose)
    robot = load_robot(a.robot)
    stop = stop_on_signals(STOP_GRACE_S)
    # Closed in reverse order on the way out, errors and signals included: the bus first
    # (the AX-12A backends sit the robot down and take torque off), then zenoh (or its
    # threads keep the process alive), then an emulator. Each runs even if one before failed.
    if a.adapter != "plain" and a.backend == "sim":
        raise ValueError(f"--adapter {a.adapter} is for an AX-12A bus: --backend dynamixel or emulated")
    if a.backend in ("sim", "emulated"):  # on the robot computer: --backend dynamixel
        require("mujoco", hint=f"--backend {a.backend}{' (the default)' if a.backend == 'sim' else ''}")
    if a.start_limp and a.backend == "sim":
        raise ValueError("--start-limp is for an AX-12A bus: --backend dynamixel or emulated")
    if a.backend == "dynamixel" and not a.port:
        raise ValueError("--backend dynamixel needs --port (e.g. /dev/ttyUSB0)")
    if a.backend == "dynamixel" and a.randomize:
        raise ValueError("--randomize draws a simulated robot: --backend sim or emulated")
    with contextlib.ExitStack() as closing:
        world: World | None = None
        bus: ServoBus
        if a.backend in ("dynamixel", "emulated"):
            from services.servo_bridge.dynamixel_backend import DynamixelServoBus
            port = a.port
            if a.backend == "emulated":
                from services.sim.ax12_emulator import Ax12Bus
                world = emulated = sim_world(robot, a)
                emulator = Ax12Bus([int(i) for i in robot.servo_ids], world=emulated, keep_packets=False,
                                   adapter=a.adapter, faults=bus_faults(emulated, armed=False))
                closing.callback(emulator.close)
                closing.callback(say_slipped, emulator)
                port = emulator.path
            transport = Transport(options_from_args(a), robot.name)
            closing.callback(transport.close)
            hw = DynamixelServoBus(robot, port, a.baud, a.latency_ms, a.reads_per_cycle, a.spin_us, a.adapter)
            bus, fifo, where = hw, a.sched == "fifo", f"on {port}"
        else:
            from services.servo_bridge.sim_backend import SimServoBus  # MuJoCo: the sim extra
            world = sim = sim_world(robot, a)
            transport = Transport(options_from_args(a), robot.name)
            closing.callback(transport.close)
            bus, fifo = SimServoBus(sim, bus_faults(sim)), a.sched != "normal"
            where = f"on {a.terrain}, {'real time' if a.realtime else 'lockstep'}"
        closing.callback(bus.close)
        svc = ServoBridgeService(transport, robot, bus, 1.0 / a.rate_hz, world=world, fifo=fifo,
                                 command_timeout_s=a.command_timeout_ms * 1e-3, limp=a.start_limp)
        if a.backend == "sim":
            log_.info("sim backend %s, %s", where, SERVO_STATE.key(robot.name))
            (svc.run_realtime if a.realtime else svc.run_lockstep)(stop)
        else:
            hw.start(torque=not a.start_limp)
            log_.info("%s backend %s, %g Hz%s", a.backend, where, a.rate_hz,
                      ", limp until an operator stands the robot" if a.start_limp else "")
            svc.run_hardware(stop)
        lost = f", {hw.missed_reads} status packets lost" if a.backend != "sim" else ""
        log_.info("stopping after %d cycles (%d commands applied, %d bad, %d missed cycles, max overrun %.1f ms%s)",
                  svc.cycles, svc.applied, sum(b.count for b in transport.rejected.values()),
                  svc.missed_cycles, svc.max_overrun_s * 1e3, lost)
    return 0
