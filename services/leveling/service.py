"""The leveling service: the paper's solver as a zenoh queryable (LevelingRequest -> LevelingResult)."""

from __future__ import annotations

import argparse

from robot import load_robot
from schemas import LevelingRequest, LevelingResult
from schemas.topics import LEVELING, LEVELING_REQUEST_LOG, LEVELING_RESULT_LOG
from services.leveling.plane import level
from services.messaging import MessageBus
from services.runloop import STOP_GRACE_S, add_common_args, setup_logging, stop_on_signals
from services.transport import Transport, add_zenoh_args, options_from_args


def solve(req: LevelingRequest) -> LevelingResult:
    """One request -> one result; ValueError (degenerate feet) names what is wrong."""
    lev = level(req.p_body_foot_m, req.height_m, req.support)
    return LevelingResult(robot=req.robot, stamp_ns=req.stamp_ns, request_id=req.request_id,
                          plane=lev.plane.tolist(), rotation=lev.rotation.reshape(-1).tolist(),
                          translation_m=lev.translation.tolist(), p_body_foot_m=lev.feet.tolist())


class LevelingService:
    def __init__(self, transport: MessageBus) -> None:
        self.transport = transport
        self.solved = 0
        transport.serve(LEVELING, LevelingResult, self._handle, after_reply=self._log_copy)
        transport.announce("leveling")

    def _handle(self, req: LevelingRequest) -> LevelingResult:
        self.solved += 1
        return solve(req)

    def _log_copy(self, req: LevelingRequest, res: LevelingResult) -> None:
        """After the reply: copies for the recorder and viewer (queries are invisible)."""
        self.transport.publish(LEVELING_REQUEST_LOG, req)
        self.transport.publish(LEVELING_RESULT_LOG, res)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex leveling", description=__doc__)
    add_common_args(p)
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    log = setup_logging("leveling", a.verbose)
    robot = load_robot(a.robot)
    stop = stop_on_signals(STOP_GRACE_S)
    transport = Transport(options_from_args(a), robot.name)
    try:
        svc = LevelingService(transport)
        log.info("serving %s", LEVELING.key(robot.name))
        while not stop.wait(1.0):
            pass
        log.info("stopping after %d solves, %d bad requests", svc.solved,
                 sum(b.count for b in transport.rejected.values()))
    finally:
        transport.close()
    return 0
