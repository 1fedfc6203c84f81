"""`blindhex experiment --distributed`: the same walk through separate processes over zenoh,
scored by the same Scorer from the bridge's ground-truth messages."""

from __future__ import annotations

import queue
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from blindhex.experiment import Result, Scorer, Trace
from blindhex.launch import ServiceSet, free_endpoint
from robot.kinematics import quat_to_matrix
from schemas import AttitudeEstimate, GaitEvent, GaitStatus, SimTruth
from schemas.topics import GAIT_ATTITUDE, GAIT_EVENTS, GAIT_STATUS, SIM_TRUTH
from services.gait import GaitConfig
from services.gait.config import default_config, step_argv, step_config_only
from services.runloop import GRPC_PORT, WEB_PORT
from services.sim.terrain import FRICTION

NO_MESSAGE_S = 30.0  # lockstep never pauses this long unless a service is stuck


def run_distributed(terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
                    robot_name: str = "phantomx", friction: float = FRICTION,
                    progress: Callable[[float, float], None] | None = None,
                    record: str | Path | None = None,
                    view: bool = False, cfg: GaitConfig | None = None,
                    view_ports: tuple[int, int] = (WEB_PORT, GRPC_PORT)) -> tuple[Result, Trace]:
    """The walk through separate processes. `record`: an MCAP of every key; `view`: a live
    Rerun web viewer while it runs (web page and data server on `view_ports`); `cfg`: its
    step settings go to the gait service (the rest of its config is its own default)."""
    cfg = cfg or default_config(gait)
    if step_config_only(cfg, gait) != cfg:
        raise ValueError("the distributed walk passes the gait service its step settings only "
                         "(step_length_m, step_height_m, direction_rad, body offset); the rest of this "
                         "GaitConfig differs")
    scorer = Scorer(distance_m, cfg.stand_time_s)
    logs = tempfile.TemporaryDirectory(prefix="blindhex-")
    services = ServiceSet(robot=robot_name, terrain=terrain, gait=gait, realtime=False, seed=seed,
                          friction=friction, endpoints=(free_endpoint(),), log_dir=Path(logs.name),
                          gait_args=tuple(step_argv(cfg)), record=record, view=view, view_ports=view_ports)
    router = services.open_router()
    if services.live is not None:
        print(f"rerun web viewer: {services.live.url}", file=sys.stderr, flush=True)
    truths: queue.Queue[SimTruth] = queue.Queue()
    status: dict[int, GaitStatus] = {}
    no_ground: list[int] = []
    cv = threading.Condition()

    def on_status(s: GaitStatus) -> None:
        with cv:
            status[s.stamp_ns] = s
            cv.notify_all()

    def on_event(e: GaitEvent) -> None:
        if e.kind == "no_ground":
            no_ground.append(e.stamp_ns)

    attitudes: list[AttitudeEstimate] = []

    def on_attitude(a: AttitudeEstimate) -> None:
        attitudes.append(a)
        scorer.estimate = a  # for the trace; the result takes the one of the last tick

    router.subscribe(SIM_TRUTH, truths.put)
    router.subscribe(GAIT_STATUS, on_status)
    router.subscribe(GAIT_EVENTS, on_event)
    router.subscribe(GAIT_ATTITUDE, on_attitude)
    wall0 = time.perf_counter()
    try:
        services.start()
        prev_stamp: int | None = None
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
            t = truth.stamp_ns * 1e-9
            p = np.array(truth.p_world_body_m)
            if scorer.x0 is None:
                scorer.start(float(p[0]))
                prev_stamp = truth.stamp_ns
                continue
            n_trace = len(scorer.trace.t_s)
            done = scorer.observe(t, p, quat_to_matrix(truth.q_world_body), int(sum(truth.foot_contact)),
                                  truth.terrain_height_m,
                                  cog=None if truth.p_world_cog_m is None else np.array(truth.p_world_cog_m),
                                  feet=np.array(truth.p_world_foot_m), contact=np.array(truth.foot_contact))
            if progress is not None and len(scorer.trace.t_s) > n_trace:
                progress(scorer.t_s, scorer.x_m)
            if done:
                break
            prev_stamp = truth.stamp_ns
        # The gait's counts after the tick that produced this state (stamped prev_stamp).
        assert prev_stamp is not None, "the walk ended before its first state"
        with cv:
            if not cv.wait_for(lambda: prev_stamp in status, timeout=5.0):
                raise RuntimeError(f"no gait status for stamp {prev_stamp}")
            last = status[prev_stamp]
    finally:
        try:
            _, _, record_error = services.finish()
        finally:
            logs.cleanup()
    if record_error is not None:  # the file holds what was written
        raise RuntimeError(record_error)
    scorer.estimate = next((a for a in reversed(attitudes) if a.stamp_ns <= prev_stamp), None)
    res = scorer.result(terrain, gait, seed, friction, time.perf_counter() - wall0, last.touchdowns,
                        last.leg_steps, sum(1 for s in no_ground if s <= prev_stamp), cfg)
    return res, scorer.trace
