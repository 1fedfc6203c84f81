"""Benchmarks: real-time factor of the in-process lockstep walk and its cost beside bare
mj_step of the same model in the same run; leveling solve beside np.linalg.lstsq.
Ratios within one run are the result; absolute times depend on the machine (noted)."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from blindhex.experiment import run_walk
from robot import load_robot
from services.leveling import fit_plane, level
from services.sim.terrain import parse_terrain
from services.sim.world import SimWorld


def machine() -> str:
    cpu = platform.processor() or "unknown cpu"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    blas = {k: os.environ[k] for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE") if k in os.environ}
    return (f"{cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, numpy {np.__version__}, "
            f"mujoco {mujoco.__version__}" + (f"; env {blas}" if blas else ""))


def bench_walk(terrain: str, sim_s: float) -> dict[str, float]:
    """The lockstep walk, then bare mj_step on the same model, standing."""
    robot = load_robot()
    # A walk of fixed sim time: the budget ends it; the distance is never reached.
    t0 = time.perf_counter()
    res, _ = run_walk(terrain, "adaptive", distance_m=100.0, seed=0, budget_s=sim_s)
    wall_walk = time.perf_counter() - t0
    # The baseline: the same model standing, its servos (native law) holding the stance:
    # six feet in contact as in the walk, not the body on its belly.
    world = SimWorld(robot, parse_terrain(terrain))
    world.advance(0.5)
    m, d = world.model, world.data
    n = int(round(res.sim_time_s / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    wall_bare = time.perf_counter() - t0
    return {"sim_s": res.sim_time_s, "physics_hz": 1.0 / m.opt.timestep, "steps": n,
            "wall_walk_s": wall_walk, "wall_bare_s": wall_bare,
            "rtf_walk": res.sim_time_s / wall_walk, "rtf_bare": res.sim_time_s / wall_bare,
            "cost_ratio": wall_walk / wall_bare, "distance_m": res.distance_m}


def _lstsq_plane(feet: np.ndarray) -> np.ndarray:
    a = np.column_stack([feet[:, 0], feet[:, 1], np.ones(6)])
    return np.linalg.lstsq(a, feet[:, 2], rcond=None)[0]


def bench_leveling(n: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    base = load_robot().stance_feet()
    feet = [base + rng.normal(0, 0.01, (6, 3)) for _ in range(256)]
    for f in feet[:8]:  # warm up, and check the two fits agree
        assert np.allclose(level(f).plane, _lstsq_plane(f), atol=1e-10)
    t0 = time.perf_counter()
    for k in range(n):
        level(feet[k & 255], 0.1)
    t_level = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for k in range(n):
        fit_plane(feet[k & 255])
    t_fit = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for k in range(n):
        _lstsq_plane(feet[k & 255])
    t_lstsq = (time.perf_counter() - t0) / n
    return {"level_us": t_level * 1e6, "fit_us": t_fit * 1e6, "lstsq_us": t_lstsq * 1e6,
            "ratio": t_level / t_lstsq, "fit_ratio": t_fit / t_lstsq}


def main(out: str | None = None, quick: bool = False) -> int:
    sim_s = 10.0 if quick else 60.0
    lines = ["# blindhex benchmarks", "", f"Machine: {machine()}", "",
             "Made by `blindhex bench`" + (" --quick" if quick else "") + ". Ratios are measured "
             "in one run; absolute times are this machine's. The bare `mj_step` baseline steps the same "
             "model with the robot standing, its servos (the native law) holding the stance: six feet in "
             "contact, as in the walk.", "",
             "## In-process lockstep walk (adaptive gait, control 100 Hz)", "",
             "| terrain | sim time | physics | walk: real-time factor | bare mj_step: real-time factor | walk cost / bare mj_step |",
             "|---|---|---|---|---|---|"]
    for terrain in ("flat", "blocks:4:1"):
        r = bench_walk(terrain, sim_s)
        print(f"walk {terrain}: {r['rtf_walk']:.1f}x real time; bare mj_step {r['rtf_bare']:.1f}x; "
              f"cost ratio {r['cost_ratio']:.2f}", flush=True)
        lines.append(f"| `{terrain}` | {r['sim_s']:.0f} s | {r['physics_hz']:.0f} Hz | {r['rtf_walk']:.1f}x | "
                     f"{r['rtf_bare']:.1f}x | {r['cost_ratio']:.2f} |")
    lv = bench_leveling(20000 if quick else 100000)
    print(f"leveling: level() {lv['level_us']:.1f} us, lstsq plane fit alone {lv['lstsq_us']:.1f} us", flush=True)
    lines += ["", "## Leveling solve", "",
              "| solver | time per solve | relative |", "|---|---|---|",
              f"| `services.leveling.level`: checks, plane fit, R (eq. 3), t (eq. 7), new feet (eq. 2) | {lv['level_us']:.1f} us | {lv['ratio']:.2f} |",
              f"| `services.leveling.fit_plane` alone (closed form) | {lv['fit_us']:.1f} us | {lv['fit_ratio']:.2f} |",
              f"| `np.linalg.lstsq` plane fit alone | {lv['lstsq_us']:.1f} us | 1.00 |", ""]
    from blindhex.bench.bus import report as bus_report
    from blindhex.bench.logger import report as logger_report
    from blindhex.bench.services import report
    lines += report(quick)
    lines += logger_report(quick)
    lines += bus_report(quick)
    text = "\n".join(lines)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
    return 0
