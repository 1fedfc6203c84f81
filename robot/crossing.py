"""What the legs' reach and statics allow across a trench and down a step: the widest
trench the robot can cross with every supporting foot outside it, and the deepest step
down a foot can reach (docs/model.md, "Trenches and step-downs").

Geometry and statics only, on flat ground: each leg's reach within its joint limits at a
body height, the centre of gravity of the body and legs against the feet down. Not
counted: the foot's slip at an edge, the servos' compliance, the time a crossing takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot import ax12a
from robot.description import Robot
from robot.kinematics import GRAVITY_M_S2, cog_body, ik, ik_unchecked, stance_torques_nm, total_mass_kg
from robot.support import stability_margin_m

GRID_M = 0.002          # the resolution of the reach scans and of the crossing's body and footholds
LATERAL_STEP_M = 0.005  # the lateral foot positions searched for each leg's longest stroke
# A foot holds where its leg reaches it within the joint limits and its servos carry a
# fifth of the robot's weight there (one leg in the air) within this fraction of their
# stall torque at the supply. Ours: the rest is for moving and for an uneven share.
LOAD_FRACTION = 0.5
UP = np.array([0.0, 0.0, 1.0])


def holds(robot: Robot, feet: np.ndarray, load_fraction: float = LOAD_FRACTION,
          voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> np.ndarray:
    """(6,) per leg: its foot at feet[i] (body frame, flat ground) is within reach and its
    servos hold a fifth of the weight there within load_fraction of stall."""
    q, reasons = ik_unchecked(robot, feet)
    weight = np.array([0.0, 0.0, total_mass_kg(robot) * GRAVITY_M_S2 / 5])
    tau = np.abs(stance_torques_nm(robot, q, weight, UP))
    strong = (tau <= load_fraction * ax12a.stall_torque_nm(voltage_v)).all(axis=1)
    return np.array([r is None for r in reasons]) & strong


def _reach_runs(ok: np.ndarray, xs: np.ndarray, centre: float) -> tuple[float, float] | None:
    """The contiguous run of True in ok nearest centre, as its end values of xs."""
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return None
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    run = min(runs, key=lambda r: float(np.min(np.abs(xs[r] - centre))))
    return float(xs[run[0]]), float(xs[run[-1]])


@dataclass(frozen=True)
class Stroke:
    """Each leg's reach along x where its foot holds, at a body height, and the lateral
    position it has it at."""
    y_m: np.ndarray        # (6,) body-frame y of each foot
    lo_m: np.ndarray       # (6,) body-frame x reach, back end
    hi_m: np.ndarray       # (6,) front end

    @property
    def span_m(self) -> np.ndarray:
        return self.hi_m - self.lo_m


def strokes_at(robot: Robot, offsets_m: np.ndarray, height_m: float, load_fraction: float = LOAD_FRACTION,
               voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> list[tuple[float, float] | None]:
    """Per leg, the x interval (body frame, about its mount) where its foot holds with the
    foot offsets_m[i] out from the mount across the body, at the body height."""
    dx = np.arange(-0.4, 0.4 + GRID_M / 2, GRID_M)
    side = np.sign(robot.mounts[:, 1])
    ok = np.empty((len(dx), len(robot.legs)), dtype=bool)
    for k, d in enumerate(dx):
        feet = np.c_[robot.mounts[:, 0] + d, robot.mounts[:, 1] + side * offsets_m, np.full(6, -height_m)]
        ok[k] = holds(robot, feet, load_fraction, voltage_v)
    return [_reach_runs(ok[:, i], robot.mounts[i, 0] + dx, float(robot.mounts[i, 0])) for i in range(len(robot.legs))]


def longest_strokes(robot: Robot, height_m: float | None = None, load_fraction: float = LOAD_FRACTION,
                    voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> Stroke:
    """Per leg, the lateral foot position (out from its mount, across the body) with the
    longest reach along x where the foot holds, and that reach."""
    h = robot.stance_height_m if height_m is None else height_m
    best: list[tuple[float, float, float] | None] = [None] * len(robot.legs)
    side = np.sign(robot.mounts[:, 1])
    for off in np.arange(robot.coxa_m, robot.coxa_m + robot.femur_m + robot.tibia_m, LATERAL_STEP_M):
        for i, r in enumerate(strokes_at(robot, np.full(6, off), h, load_fraction, voltage_v)):
            b = best[i]
            if r is not None and (b is None or r[1] - r[0] > b[2] - b[1]):
                best[i] = (float(robot.mounts[i, 1] + side[i] * off), r[0], r[1])
    found = [b for b in best if b is not None]
    if len(found) < len(best):
        raise ValueError(f"{robot.legs[best.index(None)].name}'s foot holds nowhere at a body height of {h} m")
    return Stroke(*(np.array(col) for col in zip(*found, strict=True)))


def stance_strokes(robot: Robot, height_m: float | None = None, load_fraction: float = LOAD_FRACTION,
                   voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> Stroke:
    """The same along the gait's own foot lines: each foot as far across as it stands."""
    h = robot.stance_height_m if height_m is None else height_m
    home = robot.stance_feet(h)
    off = np.abs(home[:, 1] - robot.mounts[:, 1])
    runs = strokes_at(robot, off, h, load_fraction, voltage_v)
    for i, r in enumerate(runs):
        if r is None:
            raise ValueError(f"{robot.legs[i].name}'s foot holds nowhere on its stance line at {h} m")
    return Stroke(home[:, 1].copy(), np.array([r[0] for r in runs if r]), np.array([r[1] for r in runs if r]))


@dataclass(frozen=True)
class Crossing:
    width_m: float
    crossed: bool
    min_margin_m: float   # the least static stability margin of the crossing (nan if not crossed)
    leg_steps: int
    where: str            # on failure: where the plan found no move
    # After each leg step: the body's x and every foot's x (world, the trench at [0, width]).
    plan: tuple[tuple[float, tuple[float, ...]], ...] = ()


def _margin(cog_xy: np.ndarray, feet_xy: np.ndarray) -> float:
    return stability_margin_m(cog_xy, feet_xy) if len(feet_xy) >= 3 else -np.inf


def cross_trench(robot: Robot, width_m: float, floor_m: float = 0.0, height_m: float | None = None,
                 strokes: Stroke | None = None, max_moves: int = 20_000) -> Crossing:
    """Plan a static crossing of a trench [0, width_m] across the path (world x), one leg at
    a time with the body still, the body moving only with six feet down, every foot down
    at least a foot radius from the trench's edges and within reach, the margin of the feet
    down never below floor_m. The plan: advance the body while it can; else step the leg
    closest to the back of its reach to the most forward foothold it can take that keeps
    the margin. A plan found is a witness that the width is crossable; one not found
    bounds nothing (another plan might cross it)."""
    h = robot.stance_height_m if height_m is None else height_m
    st = longest_strokes(robot, h) if strokes is None else strokes
    r = robot.foot_radius_m
    home = robot.stance_feet(h)
    home[:, 1] = st.y_m
    cog = cog_body(robot, ik(robot, home))[:2]  # the legs' mass moves little with the feet: held at home

    def allowed(x: float) -> bool:
        return x <= -r + 1e-9 or x >= width_m + r - 1e-9

    # Start with the front feet a foot radius before the trench, each at the front of its reach.
    body_x = -r - float(st.hi_m.max())
    feet_x = body_x + st.hi_m.copy()
    moves, steps, least = 0, 0, np.inf
    plan: list[tuple[float, tuple[float, ...]]] = []
    while True:
        if feet_x.min() >= width_m + r - 1e-9:
            return Crossing(width_m, True, float(least), steps, "", tuple(plan))
        moves += 1
        if moves > max_moves:
            return Crossing(width_m, False, float("nan"), steps, f"no progress in {max_moves} moves", tuple(plan))
        rel = feet_x - (body_x + GRID_M)
        feet_xy = np.c_[feet_x - (body_x + GRID_M), st.y_m]
        if np.all(rel >= st.lo_m - 1e-9) and _margin(cog, feet_xy) >= floor_m:
            body_x += GRID_M
            least = min(least, _margin(cog, feet_xy))
            continue
        stepped = False
        for i in np.argsort(feet_x - body_x - st.lo_m):  # the leg nearest the back of its reach first
            others = np.arange(6) != i
            held = _margin(cog, np.c_[feet_x[others] - body_x, st.y_m[others]])
            if held < floor_m:
                continue
            for x in np.arange(body_x + st.hi_m[i], body_x + st.lo_m[i] - 1e-9, -GRID_M):
                if x <= feet_x[i] + 1e-9:
                    break  # no foothold ahead of where it stands: no use stepping it
                if not allowed(float(x)):
                    continue
                trial = feet_x.copy()
                trial[i] = x
                m = _margin(cog, np.c_[trial - body_x, st.y_m])
                if m >= floor_m:
                    feet_x = trial
                    least = min(least, held, m)
                    steps += 1
                    plan.append((body_x, tuple(float(v) for v in feet_x)))
                    stepped = True
                    break
            if stepped:
                break
        if not stepped:
            where = f"body at {body_x * 100:+.1f} cm from the trench's near edge, feet at " + \
                    ", ".join(f"{x * 100:+.1f}" for x in feet_x) + " cm"
            return Crossing(width_m, False, float("nan"), steps, where, tuple(plan))


def widest_trench_m(robot: Robot, strokes: Stroke | None = None, floor_m: float = 0.0,
                    height_m: float | None = None, step_m: float = 0.005) -> tuple[float, float]:
    """(crossed, bound) for the legs' strokes (default: each leg's longest): the widest
    trench a static plan crossed (cross_trench, searched in step_m), and the bound from
    reach: no foot steps over more than its leg's stroke less a foot radius at each edge."""
    st = longest_strokes(robot, height_m) if strokes is None else strokes
    bound = float(st.span_m.min() - 2 * robot.foot_radius_m)
    best = 0.0
    for w in np.arange(step_m, bound + 1e-9, step_m):
        if not cross_trench(robot, float(w), floor_m, height_m, st).crossed:
            break
        best = float(w)
    return best, bound


def reach_heights_m(robot: Robot, load_fraction: float = LOAD_FRACTION,
                    voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> tuple[np.ndarray, np.ndarray]:
    """Per leg, the lowest and the highest body height above its foot at which the foot
    holds at its standing point (the stance's reach along its mount): (6,), (6,)."""
    hs = np.arange(0.0, robot.femur_m + robot.tibia_m + GRID_M, GRID_M / 2)
    ok = np.stack([holds(robot, robot.stance_feet(float(h)), load_fraction, voltage_v) for h in hs])
    lows, highs = [], []
    for i in range(len(robot.legs)):
        run = _reach_runs(ok[:, i], hs, robot.stance_height_m)
        if run is None:
            raise ValueError(f"{robot.legs[i].name}'s foot holds at its standing point at no body height")
        lows.append(run[0])
        highs.append(run[1])
    return np.array(lows), np.array(highs)


def deepest_step_down_m(robot: Robot, belly_clearance_m: float = 0.0, load_fraction: float = LOAD_FRACTION,
                        voltage_v: float = ax12a.RECOMMENDED_VOLTAGE_V) -> tuple[float, float]:
    """(depth, body height): the deepest step down a leg at its standing point reaches
    while the legs still on the upper level stand, and the body's height over the upper
    level for it. The legs above need the body at least at their lowest height and its
    underside belly_clearance_m over that level; the legs below, at most their highest
    height over the lower level."""
    lows, highs = reach_heights_m(robot, load_fraction, voltage_v)
    body_h = max(float(lows.max()), robot.body_size_m[2] / 2 + belly_clearance_m)
    return float(highs.min()) - body_h, body_h
