"""One walk, in-process and lockstep: servo bus <- gait -> servo bus, scored by ground truth.

Deterministic for a seed (readout noise and block fields are seeded; MuJoCo is
deterministic on one machine). Ground truth is read here, for scoring, never by the gait.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from robot import load_robot
from robot.kinematics import tilt_pitch_roll_deg
from services.gait import GaitConfig, make_gait
from services.leveling import level
from services.servo_bridge.sim_backend import SimServoBus
from services.sim.terrain import FRICTION, parse_terrain
from services.sim.world import SimWorld

# Time budget: the adaptive gait needs ~110 s of sim time per metre on flat ground; we
# allow 2.5 times that (slopes shorten the forward part of each step, stairs cost steps).
BUDGET_S_PER_M = 270.0
BUDGET_EXTRA_S = 10.0
# Stuck: less than this progress over the window ends the walk early (not a success).
STUCK_WINDOW_S = 60.0
STUCK_PROGRESS_M = 0.02
FALL_TILT_DEG = 60.0  # the body tipped past this from upright: fallen or flipped
TRACE_PERIOD_S = 0.1


@dataclass
class Trace:
    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    height_m: list[float] = field(default_factory=list)  # body above the terrain under it
    pitch_deg: list[float] = field(default_factory=list)
    roll_deg: list[float] = field(default_factory=list)
    support: list[int] = field(default_factory=list)


@dataclass
class Result:
    terrain: str
    gait: str
    seed: int
    friction: float
    success: bool
    distance_m: float
    sim_time_s: float
    wall_time_s: float
    max_tilt_deg: float
    min_support_legs: int
    touchdowns: int
    fell: bool
    stuck: bool
    leg_steps: int
    no_ground: int
    budget_s: float
    speed_m_s: float
    real_time_factor: float

    def to_json(self) -> dict:
        return asdict(self)


class Scorer:
    """Scores a walk from ground truth samples: the same rules in-process and distributed.
    Feed it every control period's truth; it keeps one trace sample per TRACE_PERIOD_S and
    says when the walk is over (success, fall, stuck or out of time)."""

    def __init__(self, distance_m: float, stand_time_s: float, budget_s: float | None = None) -> None:
        """budget_s: the sim time allowed (default BUDGET_EXTRA_S + BUDGET_S_PER_M per metre)."""
        if not (distance_m > 0 and math.isfinite(distance_m)):
            raise ValueError(f"distance must be a positive number of metres, got {distance_m!r}")
        self.distance_m = distance_m
        self.stand_time_s = stand_time_s
        self.budget_s = BUDGET_EXTRA_S + BUDGET_S_PER_M * distance_m if budget_s is None else budget_s
        self.trace = Trace()
        self.x0: float | None = None
        self.max_tilt, self.min_support = 0.0, 6
        self.fell = self.stuck = self.success = False
        self.best_x, self.best_t = 0.0, 0.0
        self.next_trace = 0.0
        self.t_s = 0.0
        self.x_m = 0.0

    def start(self, x0: float) -> None:
        self.x0 = self.best_x = x0

    def observe(self, t: float, p_body: np.ndarray, rot: np.ndarray, support: int,
                terrain_height: float) -> bool:
        """One truth sample after a control period; True when the walk is over."""
        assert self.x0 is not None, "start() first"
        self.t_s = t
        self.x_m = float(p_body[0]) - self.x0
        if t + 1e-9 >= self.next_trace:
            self.next_trace += TRACE_PERIOD_S
            tilt, pitch, roll = tilt_pitch_roll_deg(rot)
            x = float(p_body[0])
            tr = self.trace
            tr.t_s.append(t)
            tr.x_m.append(x - self.x0)
            tr.height_m.append(float(p_body[2] - terrain_height))
            tr.pitch_deg.append(pitch)
            tr.roll_deg.append(roll)
            tr.support.append(support)
            self.max_tilt = max(self.max_tilt, tilt)
            if t > self.stand_time_s + 0.5:
                self.min_support = min(self.min_support, support)
            if tilt > FALL_TILT_DEG:
                self.fell = True
                return True
            if x - self.x0 >= self.distance_m:
                self.success = True
                return True
            if x > self.best_x + STUCK_PROGRESS_M:
                self.best_x, self.best_t = x, t
            elif t - self.best_t > STUCK_WINDOW_S:
                self.stuck = True
                return True
        return t >= self.budget_s

    def result(self, terrain: str, gait: str, seed: int, friction: float, wall_s: float,
               touchdowns: int, leg_steps: int, no_ground: int) -> Result:
        dist, sim_t = self.x_m, self.t_s
        return Result(terrain=terrain, gait=gait, seed=seed, friction=friction, success=self.success,
                      distance_m=round(dist, 4), sim_time_s=round(sim_t, 2), wall_time_s=round(wall_s, 2),
                      max_tilt_deg=round(self.max_tilt, 1), min_support_legs=self.min_support,
                      touchdowns=touchdowns, fell=self.fell, stuck=self.stuck and not self.success,
                      leg_steps=leg_steps, no_ground=no_ground, budget_s=self.budget_s,
                      speed_m_s=round(dist / max(sim_t - self.stand_time_s, 1e-9), 4),
                      real_time_factor=round(sim_t / max(wall_s, 1e-9), 1))


def run_walk(terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
             robot_name: str = "phantomx", cfg: GaitConfig = GaitConfig(),
             friction: float = FRICTION,
             progress: Callable[[float, float], None] | None = None,
             on_tick: Callable[[object, object], None] | None = None,
             budget_s: float | None = None) -> tuple[Result, Trace]:
    """One walk, in-process and lockstep: read, tick, write, advance, score."""
    scorer = Scorer(distance_m, cfg.stand_time_s, budget_s)
    robot = load_robot(robot_name)
    world = SimWorld(robot, parse_terrain(terrain), seed=seed, friction=friction)
    bus = SimServoBus(world)
    planner = make_gait(gait, robot, cfg, leveler=level)  # in-process: the solver called directly
    scorer.start(float(world.body_pose()[0][0]))
    no_ground = 0
    wall0 = time.perf_counter()
    while True:
        out = planner.tick(bus.read())
        bus.write(out.command)
        no_ground += sum(1 for e in out.events if e.kind == "no_ground")
        if on_tick is not None:
            on_tick(world, out)
        world.advance(cfg.control_period_s)
        p, _ = world.body_pose()
        n_trace = len(scorer.trace.t_s)
        done = scorer.observe(world.time_s, p, world.body_rotation(), int(world.foot_contacts().sum()),
                              float(world.terrain.height_m(p[0], p[1])))
        if progress is not None and len(scorer.trace.t_s) > n_trace:
            progress(scorer.t_s, scorer.x_m)
        if done:
            break
    res = scorer.result(terrain, gait, seed, friction, time.perf_counter() - wall0,
                        planner.touchdowns, planner.leg_steps, no_ground)
    return res, scorer.trace
