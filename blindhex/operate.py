"""`blindhex drive` and `blindhex estop`: a person (or a script) commanding the robot from
a laptop, over zenoh like any service. drive publishes WalkCommand at 10 Hz (the gait
stops the walk when they stop: their deadline); estop engages or releases the servo
bridge's latched e-stop and prints the bridge's safety state as it answers."""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import time
from dataclasses import dataclass
from typing import Callable

from schemas import BridgeSafety, EStop, GaitStatus, WalkCommand
from schemas.messages import MAX_TURN_DEG_S, MAX_WALK_SPEED_M_S, WALK_MODES, WalkMode
from schemas.topics import BRIDGE_SAFETY, ESTOP, ESTOP_RELEASE, GAIT_STATUS, WALK_COMMAND
from services.runloop import positive, within
from services.transport import Transport, add_zenoh_args, options_from_args

RATE_HZ = 10.0
STOP_REPEATS = 5  # a stop is sent this many times (0.5 s) at the end: a lost packet is no run-away
# Keyboard teleop: each press of an arrow or WASD changes the speed or turn by one step:
# a STEPS_TO_TOP-th of the running gait's top speed and turn (its GaitStatus), or these
# until a gait has been heard.
SPEED_STEP_M_S = 0.005
TURN_STEP_DEG_S = 1.0
STEPS_TO_TOP = 5
SENDER = f"drive@{os.uname().nodename}"
SPEED = within(-MAX_WALK_SPEED_M_S, MAX_WALK_SPEED_M_S, "m/s")
TURN = within(-MAX_TURN_DEG_S, MAX_TURN_DEG_S, "deg/s")


def add_drive_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="phantomx")
    p.add_argument("--speed-m-s", type=SPEED, default=None, help="forward speed (scripted: with --for)")
    p.add_argument("--sideways-m-s", type=SPEED, default=0.0, help="leftward speed (scripted)")
    p.add_argument("--turn-deg-s", type=TURN, default=0.0, help="turn rate, + = left (scripted)")
    p.add_argument("--mode", choices=WALK_MODES, default="walk",
                   help="scripted: what to send for --for seconds (default walk)")
    p.add_argument("--for", dest="for_s", type=positive("seconds"), default=None, metavar="S",
                   help="scripted: send for S seconds of wall clock, then stop; without it, keyboard teleop")
    add_zenoh_args(p)


def add_estop_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="phantomx")
    p.add_argument("--release", action="store_true", help="release the latched e-stop (an operator's right)")
    p.add_argument("--wait", type=positive("seconds"), default=2.0, help="seconds to wait for the bridge to confirm")
    add_zenoh_args(p)


@dataclass(frozen=True)
class Ask:
    """What drive sends now."""

    mode: WalkMode = "stop"
    forward_m_s: float = 0.0
    sideways_m_s: float = 0.0
    turn_deg_s: float = 0.0

    def line(self) -> str:
        return (f"{self.mode:5s}  forward {self.forward_m_s * 100:+5.1f} cm/s  sideways {self.sideways_m_s * 100:+5.1f} "
                f"cm/s  turn {self.turn_deg_s:+5.1f} deg/s")


@dataclass(frozen=True)
class Steps:
    """The keyboard's steps and limits: a gait's top speed and turn, when one was heard."""

    speed_m_s: float = SPEED_STEP_M_S
    turn_deg_s: float = TURN_STEP_DEG_S
    top_m_s: float = MAX_WALK_SPEED_M_S
    top_deg_s: float = MAX_TURN_DEG_S
    gait: str | None = None
    refused: str | None = None  # why the gait refuses to go on (GaitStatus.refused)

    @classmethod
    def of(cls, s: GaitStatus) -> Steps:
        if s.top_speed_m_s is None or s.top_turn_deg_s is None:  # a gait from before they were said
            return cls(gait=s.gait, refused=s.refused)
        return cls(s.top_speed_m_s / STEPS_TO_TOP, s.top_turn_deg_s / STEPS_TO_TOP, s.top_speed_m_s,
                   s.top_turn_deg_s, s.gait, s.refused)

    def line(self) -> str:
        stopped = "" if self.refused is None else f"  STOPPED, no way forward: {self.refused}; back off or turn"
        if self.gait is None or self.top_m_s == MAX_WALK_SPEED_M_S:
            return stopped
        return f"  (the {self.gait} gait: up to {self.top_m_s * 100:.1f} cm/s, {self.top_deg_s:.1f} deg/s){stopped}"


def _clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


def key_to_ask(key: str, ask: Ask, steps: Steps = Steps()) -> Ask | None:
    """The new ask after a key, or None for a key that quits. Unknown keys change nothing.
    A speed or turn stays within the gait's top (what it would be clamped to anyway)."""
    v, s, w = ask.forward_m_s, ask.sideways_m_s, ask.turn_deg_s
    dv, dw = steps.speed_m_s, steps.turn_deg_s
    moves = {"w": (dv, 0, 0), "\x1b[A": (dv, 0, 0), "s": (-dv, 0, 0), "\x1b[B": (-dv, 0, 0),
             "a": (0, 0, dw), "\x1b[D": (0, 0, dw), "d": (0, 0, -dw), "\x1b[C": (0, 0, -dw),
             "q": (0, dv, 0), "e": (0, -dv, 0)}
    if key in moves:
        mv, ms, mw = moves[key]
        return Ask("walk", _clamp(v + mv, steps.top_m_s), _clamp(s + ms, steps.top_m_s),
                   _clamp(w + mw, steps.top_deg_s))
    if key == " ":
        return Ask("stop")
    if key == "z":
        return Ask("sit")
    if key == "x":
        return Ask("stand")
    if key in ("\x03", "\x04", "\x1b"):  # Ctrl-C, Ctrl-D, Esc
        return None
    return ask


KEYS_HELP = ("w/s or up/down: faster/slower   a/d or left/right: turn left/right   q/e: sideways\n"
             "space: stop   z: sit   x: stand   Esc or Ctrl-C: stop and quit")


class Driver:
    def __init__(self, transport: Transport, robot: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.transport, self.robot, self.clock = transport, robot, clock
        self.seq = 0
        self.steps = Steps()  # the running gait's, from its status
        transport.subscribe(GAIT_STATUS, self._on_status)

    def _on_status(self, s: GaitStatus) -> None:
        self.steps = Steps.of(s)

    def beyond_top(self, ask: Ask, wait_s: float = 1.0) -> str | None:
        """What the gait will clamp of `ask`, once its status is heard (within wait_s)."""
        t_end = self.clock() + wait_s
        while self.steps.gait is None and self.clock() < t_end:
            time.sleep(0.05)
        st = self.steps
        if st.gait is None or st.top_m_s == MAX_WALK_SPEED_M_S:
            return None
        speed = math.hypot(ask.forward_m_s, ask.sideways_m_s)
        if ask.mode != "walk" or (speed <= st.top_m_s * 1.001 and abs(ask.turn_deg_s) <= st.top_deg_s * 1.001):
            return None
        return (f"the {st.gait} gait walks at most {st.top_m_s * 100:.1f} cm/s and turns at most "
                f"{st.top_deg_s:.1f} deg/s now (one at a time; together less): it scales this down")

    def send(self, ask: Ask) -> None:
        self.seq += 1
        self.transport.publish(WALK_COMMAND, WalkCommand(
            robot=self.robot, stamp_ns=time.time_ns(), seq=self.seq, mode=ask.mode,
            forward_m_s=ask.forward_m_s, sideways_m_s=ask.sideways_m_s, turn_deg_s=ask.turn_deg_s, sender=SENDER))

    def scripted(self, ask: Ask, seconds: float) -> int:
        """Send `ask` at RATE_HZ for `seconds`, then a stop; the number sent."""
        t_end = self.clock() + seconds
        n, next_t = 0, self.clock()
        while self.clock() < t_end:
            self.send(ask)
            n += 1
            next_t += 1.0 / RATE_HZ
            time.sleep(max(0.0, next_t - self.clock()))
        for _ in range(STOP_REPEATS):
            self.send(Ask("stop"))
            time.sleep(1.0 / RATE_HZ)
        return n + STOP_REPEATS


def read_key(fd: int, timeout_s: float) -> str | None:
    """One key (an arrow's escape sequence whole) within timeout_s, else None."""
    r, _, _ = select.select([fd], [], [], timeout_s)
    if not r:
        return None
    data = os.read(fd, 1)
    if data == b"\x1b":  # an arrow key sends three bytes, Esc alone one
        r, _, _ = select.select([fd], [], [], 0.02)
        if r:
            data += os.read(fd, 2)
    return data.decode(errors="replace")


def teleop(driver: Driver, fd: int, out=sys.stdout) -> int:
    """Keyboard teleop on a terminal: the ask shown on one line, sent at RATE_HZ."""
    import termios
    import tty
    old = termios.tcgetattr(fd)
    ask = Ask("stop")
    print(KEYS_HELP, file=out, flush=True)
    try:
        tty.setcbreak(fd)
        next_t = driver.clock()
        while True:
            driver.send(ask)
            print(f"\r{ask.line()}{driver.steps.line()}   ", end="", file=out, flush=True)
            next_t += 1.0 / RATE_HZ
            while (left := next_t - driver.clock()) > 0:
                key = read_key(fd, left)
                if key is None:
                    break
                new = key_to_ask(key, ask, driver.steps)
                if new is None:
                    raise KeyboardInterrupt
                ask = new
    except KeyboardInterrupt:
        pass
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
        for _ in range(STOP_REPEATS):
            driver.send(Ask("stop"))
            time.sleep(1.0 / RATE_HZ)
        print(f"\r{Ask('stop').line()}   \nstopped", file=out, flush=True)
    return 0


def cmd_drive(a: argparse.Namespace) -> int:
    if a.for_s is None and (a.speed_m_s is not None or a.sideways_m_s or a.turn_deg_s or a.mode != "walk"):
        raise ValueError("--speed-m-s, --sideways-m-s, --turn-deg-s and --mode are for a scripted drive: give --for S")
    if a.for_s is None and not sys.stdin.isatty():
        raise ValueError("keyboard teleop needs a terminal; for a script give --for S (and the speeds)")
    transport = Transport(options_from_args(a), a.robot)
    try:
        transport.require_connected()
        driver = Driver(transport, a.robot)
        if a.for_s is None:
            return teleop(driver, sys.stdin.fileno())
        mode = next(m for m in WALK_MODES if m == a.mode)  # argparse checked it
        ask = Ask(mode, a.speed_m_s or 0.0, a.sideways_m_s, a.turn_deg_s)
        print(f"drive: {ask.line()} for {a.for_s:g} s, then stop", file=sys.stderr, flush=True)
        note = driver.beyond_top(ask)
        if note:
            print(f"drive: {note}", file=sys.stderr, flush=True)
        n = driver.scripted(ask, a.for_s)
        print(f"drive: sent {n} commands, the last ones stop", file=sys.stderr)
        if driver.steps.refused is not None:
            print(f"drive: the gait stopped, no way forward: {driver.steps.refused}; back off or turn",
                  file=sys.stderr)
    finally:
        transport.close()
    return 0


def cmd_estop(a: argparse.Namespace) -> int:
    transport = Transport(options_from_args(a), a.robot)
    got: list[BridgeSafety] = []
    try:
        transport.require_connected()
        transport.subscribe(BRIDGE_SAFETY, got.append)
        engage = not a.release
        transport.publish(ESTOP if engage else ESTOP_RELEASE,
                          EStop(robot=a.robot, stamp_ns=time.time_ns(), engage=engage,
                                sender=SENDER.replace("drive@", "estop@")))
        want = ("estop",) if engage else ("ok", "deadman", "limp")
        t_end = time.monotonic() + a.wait
        while time.monotonic() < t_end:
            if got and got[-1].state in want:
                print(f"bridge: {got[-1].state}: {got[-1].detail}")
                return 0
            time.sleep(0.02)
        seen = f"the bridge says {got[-1].state}: {got[-1].detail}" if got else "no answer from the servo bridge"
        raise RuntimeError(f"{'e-stop' if engage else 'release'} not confirmed within {a.wait:g} s ({seen})")
    finally:
        transport.close()
