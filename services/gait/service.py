"""The gait service: servo state in, servo commands, status, feet and events out; leveling
by query, asked without waiting. One worker thread does all the work; the main thread
waits for the stop signal."""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from typing import Callable

import msgspec
import numpy as np

from robot import load_robot
from schemas import BridgeSafety, LevelingRequest, LevelingResult, ServoCommand, ServoState, WalkCommand
from schemas.messages import SafetyState
from schemas.topics import (BRIDGE_SAFETY, GAIT_ATTITUDE, GAIT_EVENTS, GAIT_FEET, GAIT_MAP, GAIT_STATUS, GAIT_TOUCHDOWN,
                            LEVELING, SERVO_COMMAND, SERVO_STATE, WALK_COMMAND)
from services.gait.config import add_step_args, step_config
from services.gait.motion import STOP, from_command
from services.gait.planner import GaitBase
from services.gait import GAIT_NAMES, LevelingReply, make_gait
from services.leveling.plane import Leveling
from services.runloop import STOP_GRACE_S, add_common_args, positive, setup_logging, stop_on_signals
from services.messaging import Closed, MessageBus
from services.transport import Transport, add_zenoh_args, options_from_args

log = logging.getLogger("blindhex.gait")

# Servo states older than the last one in a row before the gait concludes the bridge
# restarted (its clock began again) and stops: half a second at 100 Hz. Fewer are strays.
STALE_RESTART_STATES = 50
# Lockstep: how long past the leveling timeout a tick waits for the query's own timeout
# answer before it counts the question unanswered itself.
LOCKSTEP_MARGIN_S = 0.5


def leveling_reply(req: LevelingRequest, res: LevelingResult | Exception) -> LevelingReply:
    """The leveling service's answer as the gait takes it; a reply to another request, or
    an exception other than a timeout, is a ValueError that says so."""
    if isinstance(res, TimeoutError):
        return res
    if isinstance(res, Exception):
        return res if isinstance(res, ValueError) else ValueError(f"leveling request {req.request_id}: {res}")
    if res.request_id != req.request_id:
        return ValueError(f"leveling reply {res.request_id} for request {req.request_id}")
    return Leveling(plane=np.array(res.plane), rotation=np.array(res.rotation).reshape(3, 3),
                    translation=np.array(res.translation_m), feet=np.array(res.p_body_foot_m))


class GaitService:
    """The gait on a message bus. step() is one control tick for one servo state: it never
    waits on the network. A leveling the gait asks for goes out as a query without waiting
    (MessageBus.query_async); the answer is handed to the gait before a later tick, and a
    question unanswered for `timeout_s` is a TimeoutError the gait handles by keeping every
    foot where it is (a `leveling_failed` event).

    lockstep=True (a lockstep bridge: simulated time stands still until the gait answers)
    makes a tick whose gait awaits an answer wait for it first, up to `timeout_s`: the
    answer is then always taken one tick after the question, as in-process, so a walk is
    the same walk in one process and across several. On a real robot (lockstep=False) the
    gait ticks on and holds its feet until the answer is in.

    Walk commands (cmd/walk) go to the gait before each tick, or a stop once the latest is
    older than its deadline. While the servo bridge holds the servos (bridge/safety: e-stop
    or deadman) the gait pauses: each state is answered with its last goals, and it carries
    on from where it was when the bridge applies commands again. While the bridge keeps
    torque off (limp, as at boot) the gait sends nothing (the bridge applies none of what
    it sent before it heard so), and stands up from the pose measured once torque is on.

    run() serves from a worker thread; the main thread only waits for the stop signal."""

    def __init__(self, transport: MessageBus, gait: GaitBase, timeout_s: float = 1.0, lockstep: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """clock: what a walk command's deadline is measured on (seconds): the wall clock,
        as a person's commands come; an in-process walk passes its simulated one."""
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"the leveling timeout must be a positive number of seconds, got {timeout_s!r}")
        self.transport = transport
        self.gait = gait
        self.timeout_s = timeout_s
        self.lockstep = lockstep
        self.last_stamp = -1
        self.last_command: ServoCommand | None = None
        self.ticks = 0
        self.error: BaseException | None = None
        self._answer = threading.Condition()
        self._reply: tuple[int, LevelingReply] | None = None
        self._asked_id = -1   # the open question
        self.clock = clock
        self._walk: tuple[WalkCommand, float] | None = None  # the latest, and when it came
        self._walk_lock = threading.Lock()
        self._walk_expired = False
        # A state that names the wrong servos is bad input, rejected like a malformed one;
        # so is one older than the last (a stray or replayed packet), until there have been
        # STALE_RESTART_STATES in a row: then the bridge restarted, and the gait stops.
        self.stale_in_a_row = 0
        self.inbox = transport.inbox(SERVO_STATE, check=self._check_state)
        transport.subscribe(WALK_COMMAND, self._on_walk)
        # The bridge holding the servos (e-stop, deadman): the gait pauses with them.
        self.bridge_state: SafetyState = "ok"
        self._paused = False
        transport.subscribe(BRIDGE_SAFETY, self._on_safety)
        transport.announce("gait")

    def _on_safety(self, msg: BridgeSafety) -> None:
        self.bridge_state = msg.state

    def _check_state(self, st: ServoState) -> None:
        self.gait.map.order(st.ids)
        if st.stamp_ns < self.last_stamp:
            self.stale_in_a_row += 1
            if self.stale_in_a_row >= STALE_RESTART_STATES and self.error is None:
                self.error = RuntimeError(
                    f"servo state time went backwards ({self.last_stamp} -> {st.stamp_ns} ns) for "
                    f"{self.stale_in_a_row} states in a row: the servo bridge restarted; restart the gait so it "
                    "stands up afresh")
            raise ValueError(f"servo state stamped {st.stamp_ns} ns, older than the last one ({self.last_stamp} ns): "
                             "stale, ignored")
        self.stale_in_a_row = 0

    def _on_walk(self, cmd: WalkCommand) -> None:
        with self._walk_lock:
            self._walk = (cmd, self.clock())

    def _follow_walk_command(self, stamp_ns: int) -> None:
        """Before a tick: the latest walk command to the gait, or a stop once it is older
        than its deadline (said once, as a command_timeout event). None ever: the gait
        walks as configured."""
        with self._walk_lock:
            got = self._walk
        if got is None:
            return
        cmd, at = got
        age_s = self.clock() - at
        if age_s > cmd.deadline_ms * 1e-3:
            if not self._walk_expired:
                self._walk_expired = True
                self.gait.event(stamp_ns, "command_timeout", None,
                                f"no walk command for {age_s * 1e3:.0f} ms (deadline {cmd.deadline_ms} ms): stopping")
                log.warning("no walk command for %.0f ms (deadline %d ms): stopping", age_s * 1e3, cmd.deadline_ms)
            self.gait.follow(STOP)
            return
        self._walk_expired = False
        self.gait.follow(from_command(cmd))

    def run(self, stop: threading.Event) -> None:
        """Serve until stop is set (then the inbox closes and the worker ends)."""
        worker = threading.Thread(target=self._work, name="gait-worker", daemon=True)
        worker.start()
        while not stop.wait(0.1):
            if not worker.is_alive() or self.error is not None:
                break
        self.inbox.close()
        worker.join(1.5)
        if self.error is not None:
            raise self.error

    def _work(self) -> None:
        try:
            while True:
                self.step(self.inbox.recv())
        except Closed:
            pass
        except BaseException as e:  # surfaced by run(): the process ends non-zero
            self.error = e

    def _ask(self, req: LevelingRequest) -> None:
        def on_reply(res: LevelingResult | Exception) -> None:
            reply = leveling_reply(req, res)
            if isinstance(reply, Exception):
                log.warning("leveling request %d failed (%s): feet stay where they are", req.request_id, reply)
            with self._answer:
                if req.request_id == self._asked_id:  # not a late answer to an earlier question
                    self._reply = (req.request_id, reply)
                    self._answer.notify_all()
        with self._answer:
            self._reply = None
            self._asked_id = req.request_id
        self.transport.query_async(LEVELING, req, LevelingResult, self.timeout_s, on_reply)

    def _hand_over_answer(self) -> None:
        """Before a tick: the answer to the gait's open question, if it is in. The query
        itself ends by its timeout (a TimeoutError answer), so an answer always comes."""
        asked = self.gait.awaiting
        if asked is None:
            return
        with self._answer:
            if self._reply is None and self.lockstep:
                # Simulated time stands still meanwhile; past the query's own timeout (and
                # a margin for its thread) the question counts as unanswered.
                if not self._answer.wait_for(lambda: self._reply is not None, self.timeout_s + LOCKSTEP_MARGIN_S):
                    self._reply = (asked.request_id, TimeoutError(
                        f"{LEVELING.suffix}: no reply within {self.timeout_s:g} s"))
            reply, self._reply = self._reply, None
        if reply is not None:
            self.gait.leveled(*reply)

    def step(self, state: ServoState) -> None:
        """One control tick for one servo state: the command first (the bridge waits for
        it), then events, status and feet, then the leveling question, if any."""
        if state.stamp_ns == self.last_stamp:
            # The same state again (the lockstep bridge repeats it until answered).
            if self.last_command is not None:
                self.transport.publish(SERVO_COMMAND, self.last_command)
            return
        if self.bridge_state == "limp":
            # Torque off, the robot where it lies: nothing to command. The gait stands up
            # from the pose measured once the bridge turns torque on, not from one before.
            if not self._paused:
                self._paused = True
                log.info("the servo bridge keeps torque off until an operator stands the robot: the gait waits")
            self.gait.start_over()
            self.last_stamp = state.stamp_ns
            self.last_command = None
            return
        if self.bridge_state != "ok":
            # Held by the bridge: the gait's plan waits (the same command again answers the
            # state), and carries on from where it was once the bridge applies commands again.
            if not self._paused:
                self._paused = True
                log.warning("the servo bridge holds the servos (%s): the gait pauses", self.bridge_state)
            self.last_stamp = state.stamp_ns
            if self.last_command is not None:
                # The same goals, answering this state (a lockstep bridge advances only on an
                # answer to its own state); the same seq (a paced bridge applies a seq once).
                self.last_command = msgspec.structs.replace(self.last_command, stamp_ns=state.stamp_ns)
                self.transport.publish(SERVO_COMMAND, self.last_command)
            return
        if self._paused:
            self._paused = False
            log.info("the servo bridge applies commands again: the gait carries on")
            self.gait.resume(state.stamp_ns)
        self._hand_over_answer()
        self._follow_walk_command(state.stamp_ns)
        out = self.gait.tick(state)
        self.last_stamp = state.stamp_ns
        self.ticks += 1
        self.transport.publish(SERVO_COMMAND, out.command)
        self.last_command = out.command
        for e in out.events:
            self.transport.publish(GAIT_EVENTS, e)
        if out.attitude is not None:
            self.transport.publish(GAIT_ATTITUDE, out.attitude)
        if out.touchdown is not None:
            self.transport.publish(GAIT_TOUCHDOWN, out.touchdown)
        if out.terrain_map is not None:
            self.transport.publish(GAIT_MAP, out.terrain_map)
        self.transport.publish(GAIT_STATUS, out.status)
        self.transport.publish(GAIT_FEET, out.feet)
        if out.leveling is not None:
            self._ask(out.leveling)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex gait", description=__doc__)
    add_common_args(p)
    p.add_argument("--gait", choices=GAIT_NAMES, default="adaptive")
    add_step_args(p)
    p.add_argument("--leveling-timeout", type=positive("seconds"), default=1.0,
                   help="s to wait for the leveling service's answer (the feet hold meanwhile)")
    p.add_argument("--lockstep", action="store_true",
                   help="the bridge runs lockstep: take each leveling answer one tick after asking, waiting "
                        "for it if need be (the same walk as in one process); never on a real robot")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    setup_logging("gait", a.verbose)
    robot = load_robot(a.robot)
    cfg = step_config(a)
    stop = stop_on_signals(STOP_GRACE_S)
    transport = Transport(options_from_args(a), robot.name)
    try:
        svc = GaitService(transport, make_gait(a.gait, robot, cfg), a.leveling_timeout, lockstep=a.lockstep)
        log.info("%s gait on %s", a.gait, SERVO_STATE.key(robot.name))
        svc.run(stop)
        log.info("stopping after %d ticks", svc.ticks)
    finally:
        transport.close()
    return 0

