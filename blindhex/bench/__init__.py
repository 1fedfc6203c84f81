"""Benchmarks: real-time factor of the in-process lockstep walk and its cost beside bare
mj_step of the same model in the same run; leveling solve beside np.linalg.lstsq.
Ratios within one run are the result; absolute times depend on the machine (noted)."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from blindhex.experiment import InProcessWalk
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


def fixed_time_walk(terrain: str, sim_s: float) -> InProcessWalk:
    """The bench's walk: the adaptive gait, seed 0, for sim_s of sim time (the budget ends
    it; its 100 m are never reached)."""
    return InProcessWalk(terrain, "adaptive", distance_m=100.0, seed=0, budget_s=sim_s)


class PhysicsLog:
    """What a walk asked of MuJoCo, to replay it as bare mj_step: the physics state at the
    start, then per SimWorld.advance its steps, its ctrl and (when SimWorld reconfigured
    its actuators in that call) the actuators' parameters. Wraps `world.advance` (the
    native law sets ctrl once per call) and `world._configure_actuators`, so the walk pays
    one ctrl copy a control period and nothing else."""

    def __init__(self, world: SimWorld) -> None:
        if world.law_name != "native":
            raise ValueError("the physics replay needs the native servo law (ctrl set once per advance)")
        self.world, m, d = world, world.model, world.data
        self.spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.start = np.empty(mujoco.mj_stateSize(m, self.spec))
        mujoco.mj_getState(m, d, self.start, self.spec)
        self.start_params = self._params()
        self.calls: list[tuple[int, np.ndarray, tuple[np.ndarray, ...] | None]] = []
        advance, configure, h = world.advance, world._configure_actuators, m.opt.timestep
        changed: list[tuple[np.ndarray, ...] | None] = [None]  # set in this advance, if any

        def configured() -> None:
            configure()
            changed[0] = self._params()

        def advanced(dt_s: float) -> None:
            advance(dt_s)
            self.calls.append((max(1, int(round(dt_s / h))), d.ctrl.copy(), changed[0]))
            changed[0] = None

        world._configure_actuators = configured  # type: ignore[method-assign]
        world.advance = advanced  # type: ignore[method-assign]

    def _params(self) -> tuple[np.ndarray, ...]:
        m = self.world.model
        return m.actuator_gainprm.copy(), m.actuator_biasprm.copy(), m.actuator_forcerange.copy()

    def _set_params(self, params: tuple[np.ndarray, ...]) -> None:
        m = self.world.model
        m.actuator_gainprm[:], m.actuator_biasprm[:], m.actuator_forcerange[:] = params

    def replay(self) -> tuple[float, bool]:
        """The walk's physics again, on fresh MjData, as bare mj_step: (wall seconds, whether
        it ended in the walk's own state bit for bit: the same contacts all the way)."""
        world = self.world
        m, end = world.model, world.data
        d = mujoco.MjData(m)
        self._set_params(self.start_params)
        mujoco.mj_setState(m, d, self.start, self.spec)
        t0 = time.perf_counter()
        for n, ctrl, params in self.calls:
            if params is not None:
                self._set_params(params)
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d, nstep=n)
        wall = time.perf_counter() - t0
        same = bool(np.array_equal(d.qpos, end.qpos) and np.array_equal(d.qvel, end.qvel))
        return wall, same


def bench_walk(terrain: str, sim_s: float, rounds: int = 3) -> dict[str, Any]:
    """Rounds of: the lockstep walk, then its own physics replayed as bare mj_step (the
    same model, the same contacts, step for step). The cost ratio is each round's walk
    over its replay, the median of the rounds (a shared VM's speed drifts between them);
    bare mj_step on the same model standing is for reference."""
    walls, replays, ratios, identical = [], [], [], True
    for _ in range(rounds):
        walk = fixed_time_walk(terrain, sim_s)
        log = PhysicsLog(walk.world)
        t0 = time.perf_counter()
        res, _ = walk.run()
        walls.append(time.perf_counter() - t0)
        wall_replay, same = log.replay()
        replays.append(wall_replay)
        ratios.append(walls[-1] / wall_replay)
        identical &= same
    # For reference: the same model standing, its servos (native law) holding the stance:
    # six feet in contact, nothing moving.
    world = SimWorld(walk.world.robot, parse_terrain(terrain))
    world.advance(0.5)
    m, d = world.model, world.data
    n = int(round(res.sim_time_s / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    wall_bare = time.perf_counter() - t0
    wall_walk, wall_replay = float(np.median(walls)), float(np.median(replays))
    return {"sim_s": res.sim_time_s, "physics_hz": 1.0 / m.opt.timestep, "steps": n, "rounds": rounds,
            "wall_walk_s": wall_walk, "wall_replay_s": wall_replay, "replay_identical": identical,
            "wall_bare_s": wall_bare,
            "rtf_walk": res.sim_time_s / wall_walk, "rtf_replay": res.sim_time_s / wall_replay,
            "rtf_bare": res.sim_time_s / wall_bare,
            "cost_ratio": float(np.median(ratios)), "round_ratios": ratios,
            "standing_ratio": wall_walk / wall_bare, "distance_m": res.distance_m}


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
    rounds = 1 if quick else 3
    lines = ["# blindhex benchmarks", "", f"Machine: {machine()}", "",
             "Made by `blindhex bench`" + (" --quick" if quick else "") + ". Ratios are measured "
             "in one run; absolute times are this machine's.", "",
             "## In-process lockstep walk (adaptive gait, control 100 Hz)", "",
             "The baseline is the walk's own physics: every `mj_step` the walk made, replayed on "
             "fresh MjData with the same ctrl and actuator settings and nothing else (the same "
             "model, the same contacts, step for step; it ends in the walk's state bit for bit). "
             f"{rounds} round{'s' if rounds > 1 else ''} of walk then replay; the cost is each "
             "round's walk over its replay, the median. Bare `mj_step` of the robot standing still "
             "(six feet down, nothing moving) is for reference: standing costs less than walking.", "",
             "| terrain | sim time | physics | walk: real-time factor | its physics replayed: real-time factor "
             "| replay identical | walk cost / its physics (rounds) | standing: real-time factor | walk cost / standing |",
             "|---|---|---|---|---|---|---|---|---|"]
    for terrain in ("flat", "blocks:4:1"):
        r = bench_walk(terrain, sim_s, rounds)
        print(f"walk {terrain}: {r['rtf_walk']:.1f}x real time; its physics replayed {r['rtf_replay']:.1f}x "
              f"(identical: {r['replay_identical']}); cost ratio {r['cost_ratio']:.2f}; "
              f"standing {r['rtf_bare']:.1f}x", flush=True)
        per = ", ".join(f"{x:.2f}" for x in r["round_ratios"])
        lines.append(f"| `{terrain}` | {r['sim_s']:.0f} s | {r['physics_hz']:.0f} Hz | {r['rtf_walk']:.1f}x | "
                     f"{r['rtf_replay']:.1f}x | {'yes' if r['replay_identical'] else '**no**'} | "
                     f"**{r['cost_ratio']:.2f}** ({per}) | {r['rtf_bare']:.1f}x | {r['standing_ratio']:.2f} |")
    from blindhex.bench.walk_profile import report as profile_report
    lines += profile_report("flat", sim_s, Path(out).parent / "bench_walk.png" if out else None)
    lv = bench_leveling(20000 if quick else 100000)
    print(f"leveling: level() {lv['level_us']:.1f} us, lstsq plane fit alone {lv['lstsq_us']:.1f} us", flush=True)
    lines += ["", "## Leveling solve", "",
              "| solver | time per solve | relative |", "|---|---|---|",
              f"| `services.leveling.level`: checks, plane fit, R (eq. 3), t (eq. 7), new feet (eq. 2) | {lv['level_us']:.1f} us | {lv['ratio']:.2f} |",
              f"| `services.leveling.fit_plane` alone (closed form) | {lv['fit_us']:.1f} us | {lv['fit_ratio']:.2f} |",
              f"| `np.linalg.lstsq` plane fit alone | {lv['lstsq_us']:.1f} us | 1.00 |", ""]
    from blindhex.bench.bus import report as bus_report
    from blindhex.bench.logger import report as logger_report
    from blindhex.bench.pace import report as pace_report
    from blindhex.bench.services import report
    lines += pace_report(quick)
    lines += report(quick)
    lines += logger_report(quick)
    lines += bus_report(quick)
    text = "\n".join(lines)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
    return 0
