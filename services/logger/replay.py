"""`blindhex logger replay`: a recording back onto zenoh with its original timing.

Samples are republished byte for byte on their keys, with the encoding their schema
names. Recorded leveling requests are sent as queries to the live leveling service (a
fresh one re-runs against what really happened), and each reply is compared with the
reply that was recorded.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from schemas import LevelingRequest, LevelingResult, decode
from schemas.topics import LEVELING, LEVELING_REQUEST_LOG, LEVELING_RESULT_LOG
from services.logger.mcap_io import Recorded, read
from services.transport import Transport, key_matches



@dataclass
class ReplayReport:
    published: int = 0
    queries: int = 0
    replies_matching: int = 0
    replies_differing: list[str] = field(default_factory=list)


def check_speed(speed: float) -> None:
    if not speed >= 0:  # NaN too
        raise ValueError(f"--speed must be >= 0 (0: as fast as possible), got {speed:g}")


def replay(transport: Transport, path: str | Path, speed: float = 1.0, keys: str | None = None,
           stop: threading.Event | None = None, loop: bool = False, query_timeout_s: float = 2.0) -> ReplayReport:
    check_speed(speed)
    msgs = [m for m in read(path) if keys is None or key_matches(keys, m.key)]
    if not msgs:
        raise ValueError(f"{path}: no messages" + (f" on {keys}" if keys else ""))
    robot = transport.robot
    req_key, res_key = LEVELING_REQUEST_LOG.key(robot), LEVELING_RESULT_LOG.key(robot)
    recorded_results = {decode(LevelingResult, m.data).request_id: m.data for m in msgs if m.key == res_key}
    rep = ReplayReport()
    stop = stop or threading.Event()
    while not stop.is_set():
        t0_log, t0_wall = msgs[0].log_time_ns, time.monotonic()
        for m in msgs:
            if stop.is_set():
                break
            if speed > 0:
                due = t0_wall + (m.log_time_ns - t0_log) * 1e-9 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
            if m.key == req_key:
                _requery(transport, m, recorded_results, rep, query_timeout_s)
            elif m.key != res_key:  # recorded replies are compared, not republished
                transport.put_raw(m.key, m.data, m.schema)
                rep.published += 1
        if not loop:
            break
    return rep


def _requery(transport: Transport, m: Recorded, recorded: dict[int, bytes], rep: ReplayReport,
             timeout_s: float) -> None:
    req = decode(LevelingRequest, m.data)
    rep.queries += 1
    try:
        got = transport.query_raw(LEVELING.key(transport.robot), m.data, m.schema, timeout_s)
    except (TimeoutError, ValueError) as e:
        rep.replies_differing.append(f"request {req.request_id}: {e}")
        return
    want = recorded.get(req.request_id)
    if want is None:
        rep.replies_differing.append(f"request {req.request_id}: no recorded reply to compare")
    elif got == want:
        rep.replies_matching += 1
    else:
        rep.replies_differing.append(f"request {req.request_id}: reply differs from the recording")
