"""`blindhex experiment --distributed`: the same walk through separate processes over zenoh,
scored by the same WalkWatch from the bridge's ground-truth messages."""

from __future__ import annotations

import queue
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from blindhex.experiment import Result, Scorer, Trace, WalkWatch
from blindhex.launch import ServiceSet, free_endpoint
from schemas import GaitStatus, SimTruth
from schemas.topics import GAIT_ATTITUDE, GAIT_EVENTS, GAIT_STATUS, SIM_TRUTH
from services.gait import GaitConfig
from services.gait.config import default_config, step_argv, step_config_only
from services.runloop import GRPC_PORT, WEB_PORT
from services.sim.terrain import FRICTION, SUPPLY_VOLTAGE_V
from services.sim.variation import for_robot
from robot import load_robot

NO_MESSAGE_S = 30.0  # lockstep never pauses this long unless a service is stuck


def run_distributed(terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
                    robot_name: str = "phantomx", friction: float = FRICTION,
                    progress: Callable[[float, float], None] | None = None,
                    record: str | Path | None = None,
                    view: bool = False, cfg: GaitConfig | None = None,
                    view_ports: tuple[int, int] = (WEB_PORT, GRPC_PORT),
                    voltage_v: float = SUPPLY_VOLTAGE_V, randomize: int = 0) -> tuple[Result, Trace]:
    """The walk through separate processes; `randomize`: a randomized robot's seed (0: the
    nominal one; its supply in place of voltage_v). `record`: an MCAP of every key; `view`: a live
    Rerun web viewer while it runs (web page and data server on `view_ports`); `cfg`: its
    step settings go to the gait service (the rest of its config is its own default)."""
    cfg = cfg or default_config(gait)
    if step_config_only(cfg, gait) != cfg:
        raise ValueError("the distributed walk passes the gait service its step settings only "
                         "(step_length_m, step_height_m, direction_rad, body offset, press_depth_m, gravity_lean); the rest of this "
                         "GaitConfig differs")
    scorer = Scorer(distance_m, cfg.stand_time_s)
    voltage_v = for_robot(load_robot(robot_name), randomize).voltage_v or voltage_v
    logs = tempfile.TemporaryDirectory(prefix="blindhex-")
    services = ServiceSet(robot=robot_name, terrain=terrain, gait=gait, realtime=False, seed=seed,
                          friction=friction, voltage_v=voltage_v, randomize=randomize, endpoints=(free_endpoint(),),
                          log_dir=Path(logs.name),
                          gait_args=tuple(step_argv(cfg)), record=record, view=view, view_ports=view_ports)
    router = services.open_router()
    if services.live is not None:
        print(f"rerun web viewer: {services.live.url}", file=sys.stderr, flush=True)
    truths: queue.Queue[SimTruth] = queue.Queue()
    watch = WalkWatch(scorer, progress, robot_name, voltage_v)
    status: dict[int, GaitStatus] = {}
    cv = threading.Condition()

    def on_status(s: GaitStatus) -> None:
        with cv:
            status[s.stamp_ns] = s
            watch.on_status(s)
            cv.notify_all()

    router.subscribe(SIM_TRUTH, truths.put)  # scored on this thread, in order
    router.subscribe(GAIT_STATUS, on_status)
    router.subscribe(GAIT_EVENTS, watch.on_event)
    router.subscribe(GAIT_ATTITUDE, watch.on_attitude)
    wall0 = time.perf_counter()
    try:
        services.start()
        while True:
            waited = 0.0
            while True:
                try:
                    truth = truths.get(timeout=1.0)
                    break
                except queue.Empty:
                    waited += 1.0
                    dead = services.dead()
                    if dead is not None:
                        raise RuntimeError(f"{dead.name} exited with code {dead.returncode}:\n{dead.tail()}") from None
                    if waited >= NO_MESSAGE_S:
                        raise RuntimeError(f"no ground truth for {NO_MESSAGE_S:g} s (logs in {services.log_dir})") from None
            watch.on_truth(truth)
            if watch.done:
                break
        # The gait's counts after the tick that answered the last state it saw.
        answered = watch.answered_ns
        if answered is None:
            raise RuntimeError("the walk ended before its first state")
        with cv:
            if not cv.wait_for(lambda: answered in status, timeout=5.0):
                raise RuntimeError(f"no gait status for stamp {answered}")
            last = status[answered]
    finally:
        try:
            _, _, record_error = services.finish()
        finally:
            logs.cleanup()
    if record_error is not None:  # the file holds what was written
        raise RuntimeError(record_error)
    res = watch.result(terrain, gait, seed, friction, time.perf_counter() - wall0, last.touchdowns,
                       last.leg_steps, cfg)
    return replace(res, randomize=randomize), scorer.trace
