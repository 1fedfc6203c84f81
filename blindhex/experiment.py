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
from services.gait import AdaptiveGait, GaitBase, GaitConfig, RegularGait
from services.leveling import level
from services.servo_bridge.sim_backend import SimServoBus
from services.sim.terrain import FRICTION, parse_terrain
from services.sim.world import SimWorld

GAITS = ("adaptive", "regular")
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


def make_gait(name: str, robot, cfg: GaitConfig) -> GaitBase:
    if name == "adaptive":
        return AdaptiveGait(robot, leveler=lambda feet, h: level(feet, h), cfg=cfg)
    if name == "regular":
        return RegularGait(robot, cfg)
    raise ValueError(f"unknown gait {name!r} (known: {', '.join(GAITS)})")


def tilt_pitch_roll_deg(rot: np.ndarray) -> tuple[float, float, float]:
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, rot[2, 2]))))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, rot[2, 0]))))   # nose up +
    roll = math.degrees(math.atan2(-rot[2, 1], rot[2, 2]))           # left side up +
    return tilt, pitch, roll


def run_walk(terrain: str, gait: str, distance_m: float = 1.0, seed: int = 0,
             robot_name: str = "phantomx", cfg: GaitConfig = GaitConfig(),
             friction: float = FRICTION,
             progress: Callable[[float, float], None] | None = None,
             on_tick: Callable[[object, object], None] | None = None) -> tuple[Result, Trace]:
    if not (distance_m > 0 and math.isfinite(distance_m)):
        raise ValueError(f"distance must be a positive number of metres, got {distance_m!r}")
    robot = load_robot(robot_name)
    world = SimWorld(robot, parse_terrain(terrain), seed=seed, friction=friction)
    bus = SimServoBus(world)
    planner = make_gait(gait, robot, cfg)
    budget = BUDGET_EXTRA_S + BUDGET_S_PER_M * distance_m
    x0 = float(world.body_pose()[0][0])
    trace = Trace()
    max_tilt, min_support = 0.0, 6
    no_ground = 0
    fell = stuck = success = False
    best_x, best_t = x0, 0.0
    next_trace = 0.0
    dt = cfg.control_period_s
    wall0 = time.perf_counter()
    while world.time_s < budget:
        out = planner.tick(bus.read())
        bus.write(out.command)
        no_ground += sum(1 for e in out.events if e.kind == "no_ground")
        if on_tick is not None:
            on_tick(world, out)
        world.advance(dt)
        t = world.time_s
        if t + 1e-9 >= next_trace:
            next_trace += TRACE_PERIOD_S
            p, _ = world.body_pose()
            rot = world.body_rotation()
            tilt, pitch, roll = tilt_pitch_roll_deg(rot)
            support = int(world.foot_contacts().sum())
            x = float(p[0])
            trace.t_s.append(t)
            trace.x_m.append(x - x0)
            trace.height_m.append(float(p[2] - world.terrain.height_m(p[0], p[1])))
            trace.pitch_deg.append(pitch)
            trace.roll_deg.append(roll)
            trace.support.append(support)
            max_tilt = max(max_tilt, tilt)
            if t > cfg.stand_time_s + 0.5:
                min_support = min(min_support, support)
            if progress is not None:
                progress(t, x - x0)
            if tilt > FALL_TILT_DEG:
                fell = True
                break
            if x - x0 >= distance_m:
                success = True
                break
            if x > best_x + STUCK_PROGRESS_M:
                best_x, best_t = x, t
            elif t - best_t > STUCK_WINDOW_S:
                stuck = True
                break
    wall = time.perf_counter() - wall0
    dist = float(world.body_pose()[0][0]) - x0
    sim_t = world.time_s
    res = Result(terrain=terrain, gait=gait, seed=seed, friction=friction, success=success, distance_m=round(dist, 4),
                 sim_time_s=round(sim_t, 2), wall_time_s=round(wall, 2),
                 max_tilt_deg=round(max_tilt, 1), min_support_legs=min_support,
                 touchdowns=planner.touchdowns, fell=fell, stuck=stuck and not success,
                 leg_steps=planner.leg_steps, no_ground=no_ground, budget_s=budget,
                 speed_m_s=round(dist / max(sim_t - cfg.stand_time_s, 1e-9), 4),
                 real_time_factor=round(sim_t / max(wall, 1e-9), 1))
    return res, trace
