"""The bench's pace section: the physical limit per number of legs in flight
(robot.pace_limit), and each gait's pace on flat ground as a fraction of it. Sim time,
not wall time: the same on any machine."""

from __future__ import annotations

from dataclasses import replace

from blindhex.experiment import run_walk
from robot import load_robot
from robot.pace_limit import pace_limit
from services.gait.adaptive import GROUPS
from services.gait.config import default_config
from services.sim.terrain import SUPPLY_VOLTAGE_V

GAITS = {
    "tripod": ("tripod", default_config("tripod")),
    "regular (the paper's baseline)": ("regular", default_config("regular")),
    "adaptive (defaults)": ("adaptive", default_config("adaptive")),
    "adaptive, pace on": ("adaptive", replace(default_config("adaptive"), legs_in_flight="auto",
                                              map_descent=True, fast_swing=True)),
}


def report(quick: bool = False) -> list[str]:
    robot = load_robot("phantomx")
    names = robot.joint_names
    lines = ["", f"## Pace against the physical limit (flat ground, {SUPPLY_VOLTAGE_V:g} V)", "",
             "The limit: the fastest statically stable wave gait the legs' reach and the AX-12A's "
             "torque-speed line allow (robot/pace_limit.py; docs/tuning.md, \"The pace limit\").", "",
             "| legs in flight | duty factor | limit | stride | swing | held by |", "|---|---|---|---|---|---|"]
    for k, groups in GROUPS.items():
        lim = pace_limit(robot, groups, SUPPLY_VOLTAGE_V)
        lines.append(f"| {k} | {lim.duty_factor:.2f} | {lim.speed_m_s * 100:.1f} cm/s | {lim.stride_m * 100:.1f} cm "
                     f"| {lim.swing_time_s:.2f} s | {lim.bound} |")
    distance = 0.3 if quick else 1.0
    lines += ["", f"Each gait {distance:g} m, seed 0; the limit weighted by the time it walked with each number "
              "of legs in flight; the busiest servo's drive averaged over the walk, of stall.", "",
              "| gait | verdict | sim time | pace | its limit | fraction | busiest servo |", "|---|---|---|---|---|---|---|"]
    for label, (gait, cfg) in GAITS.items():
        r, _ = run_walk("flat", gait, distance, cfg=cfg)
        load = r.servo_load_mean or [0.0]
        i = max(range(len(load)), key=load.__getitem__)
        frac = "-" if r.pace_fraction is None else f"{r.pace_fraction:.0%}"
        limit = "-" if r.pace_limit_m_s is None else f"{r.pace_limit_m_s * 100:.1f} cm/s"
        print(f"pace {label}: {r.speed_m_s * 100:.2f} cm/s, {frac} of {limit}", flush=True)
        lines.append(f"| {label} | {'ok' if r.success else 'failed'} | {r.sim_time_s:.1f} s | "
                     f"{r.speed_m_s * 100:.2f} cm/s | {limit} | **{frac}** | {names[i]} {load[i]:.0%} |")
    return lines
