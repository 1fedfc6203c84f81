"""The gait service: servo state in, servo commands, status, feet and events out; leveling
by query. One worker thread does all the work; the main thread waits for the stop signal."""

from __future__ import annotations

import argparse
import logging
import math
import threading

import numpy as np

from robot import Robot, load_robot
from schemas import LevelingRequest, LevelingResult, ServoCommand, ServoState
from schemas.topics import (GAIT_ATTITUDE, GAIT_EVENTS, GAIT_FEET, GAIT_STATUS, GAIT_TOUCHDOWN, LEVELING, SERVO_COMMAND,
                            SERVO_STATE)
from services.gait.config import GaitConfig, add_step_args, step_config
from services.gait.planner import GaitBase
from services.gait import GAIT_NAMES, make_gait
from services.leveling.plane import Leveling
from services.runloop import add_common_args, setup_logging, stop_on_signals
from services.messaging import Closed, MessageBus
from services.transport import Transport, add_zenoh_args, options_from_args

log = logging.getLogger("blindhex.gait")


class RemoteLeveler:
    """The gait's leveler over zenoh. A timeout raises TimeoutError, which the gait
    handles by keeping every foot where it is (a `leveling_failed` event), and is logged."""

    def __init__(self, transport: MessageBus, robot: Robot, timeout_s: float) -> None:
        self.transport, self.robot, self.timeout_s = transport, robot, timeout_s
        self.stamp_ns = 0
        self.request_id = 0

    def __call__(self, feet: np.ndarray, height: float, support: np.ndarray | None = None) -> Leveling:
        self.request_id += 1
        on = [True] * 6 if support is None else [bool(v) for v in support]
        req = LevelingRequest(robot=self.robot.name, stamp_ns=self.stamp_ns, request_id=self.request_id,
                              p_body_foot_m=np.asarray(feet).tolist(), height_m=height, support=on)
        try:
            res = self.transport.query(LEVELING, req, LevelingResult, self.timeout_s)
        except (TimeoutError, ValueError) as e:
            log.warning("leveling request %d failed (%s): feet stay where they are", self.request_id, e)
            raise
        if res.request_id != self.request_id:
            raise ValueError(f"leveling reply {res.request_id} for request {self.request_id}")
        return Leveling(plane=np.array(res.plane), rotation=np.array(res.rotation).reshape(3, 3),
                        translation=np.array(res.translation_m), feet=np.array(res.p_body_foot_m))


class GaitService:
    """One worker thread takes servo states from the inbox and does all the work (tick,
    leveling query, publishing); the main thread only waits for the stop signal."""

    def __init__(self, transport: MessageBus, gait: GaitBase, leveler: RemoteLeveler | None = None) -> None:
        """leveler: the gait's RemoteLeveler, stamped with each state's time for its requests."""
        self.transport = transport
        self.gait = gait
        self.leveler = leveler
        self.last_stamp = -1
        self.last_command: ServoCommand | None = None
        self.ticks = 0
        self.error: BaseException | None = None
        # A state that names the wrong servos is bad input, rejected like a malformed one.
        self.inbox = transport.inbox(SERVO_STATE, check=lambda st: gait.map.order(st.ids))
        transport.announce("gait")

    def run(self, stop: threading.Event) -> None:
        """Serve until stop is set (then the inbox closes and the worker ends)."""
        worker = threading.Thread(target=self._work, name="gait-worker", daemon=True)
        worker.start()
        while not stop.wait(0.1):
            if not worker.is_alive():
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

    def step(self, state: ServoState) -> None:
        """One control tick for one servo state: the command first (the bridge waits for
        it), then events, status and feet."""
        if state.stamp_ns == self.last_stamp:
            # The same state again (the lockstep bridge repeats it until answered).
            if self.last_command is not None:
                self.transport.publish(SERVO_COMMAND, self.last_command)
            return
        if state.stamp_ns < self.last_stamp:
            raise RuntimeError(f"servo state time went backwards ({self.last_stamp} -> {state.stamp_ns} ns): "
                               "the servo bridge restarted; restart the gait so it stands up afresh")
        if self.leveler is not None:
            self.leveler.stamp_ns = state.stamp_ns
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
        self.transport.publish(GAIT_STATUS, out.status)
        self.transport.publish(GAIT_FEET, out.feet)


def build_service(name: str, robot: Robot, cfg: GaitConfig, transport: Transport, timeout_s: float) -> GaitService:
    """Over zenoh: the adaptive gait asks the leveling service."""
    leveler = RemoteLeveler(transport, robot, timeout_s) if name == "adaptive" else None  # the regular gait has none
    return GaitService(transport, make_gait(name, robot, cfg, leveler=leveler), leveler)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex gait", description=__doc__)
    add_common_args(p)
    p.add_argument("--gait", choices=GAIT_NAMES, default="adaptive")
    add_step_args(p)
    p.add_argument("--leveling-timeout", type=float, default=1.0, help="s to wait for the leveling service")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    setup_logging("gait", a.verbose)
    if not (math.isfinite(a.leveling_timeout) and a.leveling_timeout > 0):
        raise ValueError(f"--leveling-timeout must be a positive number of seconds, got {a.leveling_timeout!r}")
    robot = load_robot(a.robot)
    cfg = step_config(a)
    stop = stop_on_signals()
    transport = Transport(options_from_args(a), robot.name)
    try:
        svc = build_service(a.gait, robot, cfg, transport, a.leveling_timeout)
        log.info("%s gait on %s", a.gait, SERVO_STATE.key(robot.name))
        svc.run(stop)
        log.info("stopping after %d ticks", svc.ticks)
    finally:
        transport.close()
    return 0

