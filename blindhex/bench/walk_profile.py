"""Where an in-process walk's control tick goes: one walk under cProfile, every function's
own time (not its callees') summed by the part of the project it belongs to, per tick.

Measurement only: it reads the profiler's table and touches nothing of the walk. The
profiler slows Python calls more than C, so the shares overstate Python a little; the
bench's cost ratio (without the profiler) is the figure that counts.
"""

from __future__ import annotations

import cProfile
import pstats
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from blindhex.bench import fixed_time_walk

PHYSICS = "physics: mj_step"
# (what a file's path or a built-in's name contains, the part it belongs to), first match.
AREAS: tuple[tuple[str, str], ...] = (
    ("mj_step", PHYSICS),
    ("services/gait/", "gait: plan, touchdown, weighing (services/gait)"),
    ("robot/kinematics", "leg kinematics: IK, FK, foot forces (robot/kinematics)"),
    ("robot/support", "support polygon: margin (robot/support; scorer and gait)"),
    ("blindhex/experiment", "scorer: ground truth (blindhex/experiment, stability)"),
    ("blindhex/stability", "scorer: ground truth (blindhex/experiment, stability)"),
    ("services/sim/", "simulated servos: set-point, readout, truth (services/sim)"),
    ("robot/ax12a", "AX-12A units (robot/ax12a)"),
    ("schemas/", "messages: codec, checks, in-memory bus"),
    ("services/messaging", "messages: codec, checks, in-memory bus"),
    ("msgspec", "messages: codec, checks, in-memory bus"),
    ("services/servo_bridge/", "servo bridge: validation, goals (services/servo_bridge)"),
    ("services/leveling/", "leveling (services/leveling)"),
    ("numpy", "numpy's own calls (made by all of the above)"),
)
OTHER = "other Python (builtins, dataclasses, the loop)"


def area_of(file: str, func: str) -> str:
    where = f"{file} {func}"
    return next((area for key, area in AREAS if key in where), OTHER)


@dataclass(frozen=True)
class TickProfile:
    ticks: int
    areas: list[tuple[str, float]]  # (part, us per tick), largest first

    @property
    def total_us(self) -> float:
        return sum(us for _, us in self.areas)

    @property
    def physics_us(self) -> float:
        return dict(self.areas).get(PHYSICS, 0.0)


def profile_walk(terrain: str, sim_s: float) -> TickProfile:
    """One walk of sim_s under cProfile, its time per tick by part."""
    walk = fixed_time_walk(terrain, sim_s)
    prof = cProfile.Profile()
    prof.enable()
    res, _ = walk.run()
    prof.disable()
    ticks = round(res.sim_time_s / walk.cfg.control_period_s)
    by_area: Counter[str] = Counter()
    for (file, _line, func), row in pstats.Stats(prof).stats.items():  # type: ignore[attr-defined]
        by_area[area_of(file, func)] += row[2]  # tottime: the function's own
    return TickProfile(ticks, [(a, t / ticks * 1e6) for a, t in by_area.most_common()])


def plot(prof: TickProfile, path: Path, title: str) -> None:
    """Two stacked bars: a tick of the walk, part by part, and a tick of a walk at 1.5x
    its physics (the physics and half of it again for everything else)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    physics = prof.physics_us
    rest = [(a, us) for a, us in prof.areas if a != PHYSICS]
    fig, ax = plt.subplots(figsize=(12, 4.2))
    tab20 = plt.get_cmap("tab20")
    colours = [tab20(i) for i in range(20) if i not in (2, 3)]  # orange is physics
    ax.barh([1, 0], [physics, physics], color="tab:orange", label=PHYSICS)
    left = physics
    for k, (a, us) in enumerate(rest):
        ax.barh(1, us, left=left, color=colours[k % len(colours)], label=a)
        left += us
    ax.barh(0, 0.5 * physics, left=physics, color="0.75", hatch="//", label="1.5x: everything else within this")
    ax.set_yticks([1, 0], ["the walk", "a walk at 1.5x\nits physics"])
    ax.set_xlabel("µs per 10 ms control tick (own time, under cProfile)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def report(terrain: str, sim_s: float, figure: Path | None) -> list[str]:
    prof = profile_walk(terrain, sim_s)
    total, physics = prof.total_us, prof.physics_us
    lines = ["", f"### Where a tick goes (`{terrain}`, {sim_s:.0f} s, one walk under cProfile)", "",
             "Each function's own time, summed by the part it belongs to. The profiler slows Python "
             "more than C, so Python's share is overstated a little. For a walk within 1.5x of its "
             f"physics, everything but physics would have to fit in {0.5 * physics:.0f} us a tick "
             "(half the physics' own, as profiled).", "",
             "| part | us per tick | share |", "|---|---|---|"]
    lines += [f"| {a} | {us:.0f} | {us / total:.0%} |" for a, us in prof.areas]
    lines.append(f"| all | {total:.0f} | 100% |")
    if figure is not None:
        plot(prof, figure, f"In-process walk on {terrain}: where a control tick goes")
        lines += ["", f"![time per tick by part]({figure.name})"]
    print(f"profile {terrain}: {total:.0f} us a tick under cProfile, physics {physics:.0f} us", flush=True)
    return lines
