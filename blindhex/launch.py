"""Start the services as child processes around a zenoh router, supervise them, stop them.

Supervision policy: if any child dies, every other child is stopped and the supervisor
exits non-zero, printing the dead child's last log lines. No restart: a gait restarted
mid-walk would begin from its stand phase while the robot is mid-step, and a bridge
restarted would reset the robot; on a real robot a restart must be a deliberate act.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING

from robot import load_robot
from services.runloop import DIE_WITH_ENV, GRPC_PORT, WEB_PORT
from services.runloop import STOP_GRACE_S as SERVICE_STOP_GRACE_S
from services.transport import Transport, ZenohOptions

if TYPE_CHECKING:  # imported when asked for (--record, --view): rerun and mcap load only then
    from services.logger.live import LiveView
    from services.logger.recorder import Recorder

# A stopped child gets past its own watchdog (services.runloop.STOP_GRACE_S: it ends itself
# then, its threads' stacks in its log) before it is killed: the servo bridge sits the
# robot down on its way out (1.5 s of it a fixed wait), and on a loaded machine 3 s was
# not always enough; killed mid-sit-down, a real robot drops.
STOP_GRACE_S = SERVICE_STOP_GRACE_S + 2.0
EMULATOR_START_S = 30.0
EMULATOR_PORT = "<the emulator's pty>"  # in the bridge's argv until the emulator has said it


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now (the OS's pick)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_endpoint(host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{free_port(host)}"


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path | None  # None: the child writes to the supervisor's stderr (the journal under systemd)
    stop_last: bool = False  # stopped after the others (the emulator: the bridge sits down through it)
    proc: subprocess.Popen | None = None
    _log: IO[bytes] | None = None

    @property
    def returncode(self) -> int | None:
        """The exit code once it has exited (None: running, or never started)."""
        return None if self.proc is None else self.proc.poll()

    def start(self, env: dict[str, str]) -> None:
        """In a process group of its own: a Ctrl-C at the terminal reaches the supervisor
        only, which stops the children in order (the emulator after the bridge)."""
        self._log = self.log_path.open("ab") if self.log_path is not None else None
        # The child dies with its supervisor, even one SIGKILLed (blindhex.cli: PDEATHSIG).
        env = {**env, DIE_WITH_ENV: str(os.getpid())}
        self.proc = subprocess.Popen(self.argv, stdout=self._log if self._log is not None else sys.stderr,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, process_group=0)

    def tail(self, n: int = 15) -> str:
        if self.log_path is None:
            return f"(its lines are in this command's own output, each starting with its time and {self.name})\n"
        try:
            return "".join(deque(self.log_path.read_text(errors="replace").splitlines(True), n))
        except OSError:
            return ""


@dataclass
class ServiceSet:
    """servo-bridge (sim, emulated or the real AX-12As), gait and leveling, all connected as
    clients to one router."""

    robot: str = "phantomx"           # a robot name, or the path of a robot file (as --robot takes)
    terrain: str = "flat"
    gait: str = "adaptive"
    realtime: bool = False
    seed: int = 0
    friction: float | None = None
    voltage_v: float | None = None    # the simulated servos' supply (None: the bridge's default)
    randomize: int = 0                # a randomized robot's seed (services.sim.variation); 0: the nominal one
    endpoints: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    scouting: bool = False
    config_file: str | None = None  # the router's zenoh JSON5 config (flags override it)
    log_dir: Path | None = None
    logs_to_stderr: bool = False      # the children's logs in this process's stderr, not log_dir's files
    backend: str = "sim"
    adapter: str = "plain"            # backends "dynamixel", "emulated": the adapter between bridge and servos
    usb_latency_ms: float = 0.0       # backend "emulated": the emulated USB adapter's latency timer
    port: str | None = None           # backend "dynamixel": the serial port
    bridge_args: tuple[str, ...] = ()
    gait_args: tuple[str, ...] = ()  # e.g. step_argv(cfg): the gait service's step flags
    record: str | Path | None = None  # an MCAP of every key, recorded at the router
    view: bool = False                # a live Rerun web viewer on the router
    view_ports: tuple[int, int] = (WEB_PORT, GRPC_PORT)  # its web page and data server
    children: list[Child] = field(default_factory=list)
    router: Transport | None = None
    recorder: Recorder | None = None  # with `record`
    live: LiveView | None = None      # with `view`

    def client_args(self) -> list[str]:
        """Children connect to the router's first endpoint; one listening on every
        interface (0.0.0.0 / [::]) is reached on loopback (which `auth init`'s certificates
        name)."""
        ep = self.endpoints[0].replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")
        return ZenohOptions(mode="client", connect=(ep,), scouting=False, config_file=self.child_config()).as_args()

    def child_config(self) -> str | None:
        """The children's zenoh config: with a router config from `blindhex auth init`, the
        robot's own credentials beside it (robot.json5), so that the children pass the
        router's access control as the robot; else none."""
        if self.config_file is None:
            return None
        robot = Path(self.config_file).with_name("robot.json5")
        return str(robot) if robot.exists() else None

    def plan(self) -> list[Child]:
        """The children, in start order. Backend "emulated": the emulator (`dxl emulate
        --sim`: the MuJoCo robot behind an AX-12A bus on a pty, in real time, publishing
        its ground truth) in its own process, and a servo bridge that drives that pty as
        it would a real bus (its port is filled in by start(), once the emulator runs)."""
        if self.log_dir is None:
            self.log_dir = Path(tempfile.mkdtemp(prefix="blindhex-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        py = [sys.executable, "-m", "blindhex.cli"]

        def log(name: str) -> Path | None:
            assert self.log_dir is not None
            return None if self.logs_to_stderr else self.log_dir / f"{name}.log"

        common = ["--robot", self.robot, *self.client_args()]
        world = ["--terrain", self.terrain, "--seed", str(self.seed),
                 *(("--friction", str(self.friction)) if self.friction is not None else ()),
                 *(("--voltage", str(self.voltage_v)) if self.voltage_v is not None else ()),
                 *(("--randomize", str(self.randomize)) if self.randomize else ())]
        # A lockstep sim: the gait takes each leveling answer a tick after asking (the same
        # walk as in one process); on a paced bridge it never waits for one.
        lockstep_gait = ("--lockstep",) if self.backend == "sim" and not self.realtime else ()
        children = [Child("leveling", [*py, "leveling", *common], log("leveling")),
                    Child("gait", [*py, "gait", "--gait", self.gait, *self.gait_args, *lockstep_gait, *common],
                          log("gait"))]
        if self.backend == "emulated":
            adapter = ("--adapter", self.adapter)
            usb = ("--usb-latency-ms", f"{self.usb_latency_ms:g}") if self.usb_latency_ms else ()
            children.append(Child("emulator", [*py, "dxl", "emulate", "--sim", "--wire-timing", "--hot-poll-us", "0",
                                               "--port-file", str(self.port_file), *adapter, *usb, *world, *common],
                                  log("emulator"), stop_last=True))
            bridge = [*py, "servo-bridge", "--backend", "dynamixel", "--port", EMULATOR_PORT, "--latency-ms",
                      f"{max(2.0, self.usb_latency_ms):g}", *adapter, *self.bridge_args, *common]
        elif self.backend == "dynamixel":
            if not self.port:
                raise ValueError("the dynamixel backend needs a serial port")
            bridge = [*py, "servo-bridge", "--backend", "dynamixel", "--port", self.port, "--adapter", self.adapter,
                      *self.bridge_args, *common]
        else:
            bridge = [*py, "servo-bridge", "--backend", self.backend, *world,
                      *(("--realtime" if self.realtime else "--lockstep",) if self.backend == "sim" else ()),
                      *self.bridge_args, *common]
        children.append(Child("servo_bridge", bridge, log("servo_bridge")))
        return children

    def run_metadata(self) -> dict[str, str]:
        """What a recording of this run says about it (the recorder adds robot, keys and
        the software revision)."""
        meta = {"gait": self.gait, "backend": self.backend, "mode": "realtime" if self.realtime else "lockstep"}
        if self.backend != "dynamixel":  # the real robot's ground is not known
            meta.update(terrain=self.terrain, seed=str(self.seed))
        if self.friction is not None:
            meta["friction"] = str(self.friction)
        if self.voltage_v is not None and self.backend != "dynamixel":
            meta["voltage_v"] = str(self.voltage_v)
        if self.randomize and self.backend != "dynamixel":
            meta["randomize"] = str(self.randomize)
        return meta

    @property
    def port_file(self) -> Path:
        """Where the emulator writes the pty it serves (backend "emulated")."""
        assert self.log_dir is not None, "plan() first"
        return self.log_dir / "emulator.port"

    def _emulator_port(self, emulator: Child, stop: threading.Event | None) -> str:
        """The pty the emulator serves, from its --port-file; RuntimeError with its last
        lines if it dies or takes longer than EMULATOR_START_S, or if `stop` is set."""
        path = self.port_file
        deadline = time.monotonic() + EMULATOR_START_S
        while time.monotonic() < deadline:
            if stop is not None and stop.is_set():
                raise RuntimeError("stopped while the emulator was starting")
            text = path.read_text() if path.exists() else ""
            if text.endswith("\n"):
                return text.strip()
            if emulator.proc is not None and emulator.proc.poll() is not None:
                raise RuntimeError(f"emulator exited with code {emulator.proc.returncode}:\n{emulator.tail()}")
            time.sleep(0.05)
        raise RuntimeError(f"the emulator gave no port within {EMULATOR_START_S:g} s:\n{emulator.tail()}")

    def open_router(self) -> Transport:
        """The router, and on it the recorder and viewer asked for (a file that cannot be
        written fails here, before any service starts)."""
        self.router = Transport(ZenohOptions(mode="router", listen=self.endpoints, scouting=self.scouting,
                                             config_file=self.config_file), load_robot(self.robot).name)
        try:
            self.router.announce("up")
            if self.record is not None:
                from services.logger.recorder import Recorder
                self.recorder = Recorder(self.router, self.record, metadata=self.run_metadata())
            if self.view:
                from services.logger.live import LiveView
                self.live = LiveView(self.router, None if self.backend == "dynamixel" else self.terrain,
                                     web_port=self.view_ports[0],
                                     grpc_port=self.view_ports[1])
        except BaseException:
            self.finish()
            raise
        return self.router

    def start(self, stop: threading.Event | None = None) -> None:
        """Start the children in order; `stop` (Ctrl-C, SIGTERM) ends a wait for the emulator."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.children = self.plan()
        emulator = None
        for c in self.children:
            if c.name == "emulator":
                self.port_file.unlink(missing_ok=True)  # a last run's
                emulator = c
            if EMULATOR_PORT in c.argv and emulator is not None:
                c.argv[c.argv.index(EMULATOR_PORT)] = self._emulator_port(emulator, stop)
            c.start(env)

    def dead(self) -> Child | None:
        for c in self.children:
            if c.proc is not None and c.proc.poll() is not None:
                return c
        return None

    def stop(self, close_router: bool = True) -> dict[str, int | None]:
        """SIGTERM every child, wait up to STOP_GRACE_S, SIGKILL what is left; then close
        the router (unless the caller still drains something through it)."""
        codes: dict[str, int | None] = {}
        for last in (False, True):  # the emulator after the bridge that sits down through it
            group = [(c, c.proc) for c in self.children if c.stop_last == last and c.proc is not None]
            for _, p in group:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + STOP_GRACE_S
            for c, p in group:
                try:
                    codes[c.name] = p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.kill()
                    codes[c.name] = p.wait()
                if c._log is not None:
                    c._log.close()
        if close_router and self.router is not None:
            self.router.close()
            self.router = None
        return codes

    def finish(self) -> tuple[dict[str, int | None], int | None, str | None]:
        """End a run in the one safe order: stop the children; finish the recording (all
        that arrived is written); close the viewer, then the router. Returns (exit codes,
        messages recorded or None, why the recording failed or None: the file then holds
        what was written)."""
        try:
            codes = self.stop(close_router=False)
        finally:  # even if stopping failed: the recording finished, the router closed
            recorded, error = self._finish_router_side()
        return codes, recorded, error

    def _finish_router_side(self) -> tuple[int | None, str | None]:
        recorded = error = None
        try:
            if self.recorder is not None:
                try:
                    recorded = self.recorder.close()
                except RuntimeError as e:  # WriterFailed says why
                    error = str(e)
        finally:
            if self.live is not None:
                self.live.close()
            if self.router is not None:
                self.router.close()
                self.router = None
        return recorded, error
