"""Limits as curves: every gait over slopes x friction, stairs and block fields, in parallel.

`blindhex experiment --suite sweep` walks all of it, `--suite slopes` the slopes alone.
Each scenario is one walk per gait variant (blindhex.suite.SWEEP_VARIANTS); the outputs are a
table, the raw results and two figures: each gait's success boundary on slopes against
the limit of a static foot (atan mu), and how far each gait got against a stair's rise
and a block field's height. The dimensions swept are ours, not the paper's: it names
none but a 10 deg incline that stopped its regular gait and one "greater than 20 deg"
that its adaptive gait climbed.

`--suite seeds` is the other kind of curve: one scenario over many seeds (ten block fields,
the stairs under three to five readout-noise seeds), the adaptive gait with and without its press of
feet that carry no weight (and the lift guard that goes with it), summarised per terrain: a single walk's attitude error and
stability margin vary too much from seed to seed to compare two gaits on one.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from blindhex.experiment import Result
from blindhex.randomized import RANDOM_ROBOTS, RANDOMIZED_TERRAINS, randomized_figure, randomized_markdown
from blindhex.suite import COLOURS, SWEEP_VARIANTS, Job, default_workers, pace, run_jobs, seed_of, variant_of, verdict
from services.sim.terrain import FRICTION

SLOPES_DEG = tuple(range(-30, 45, 5))        # 0 is `flat`
FRICTIONS = (0.3, 0.5, 0.7, 0.9)
STAIR_RISES_CM = tuple(range(1, 8))
BLOCK_HEIGHTS_CM = tuple(range(2, 9))
BLOCK_SEED = 1                               # one field per height: the paper suite walks five seeds at 4 cm
PARTS = {"slopes": ("slopes",), "sweep": ("slopes", "stairs", "blocks"), "seeds": ("seeds",),
         "hazards": ("hazards",), "randomized": ("randomized",), "randomized-sway": ("randomized",),
         "randomized-guard": ("randomized",)}
# The hazards suite: ground a blind robot meets beyond the paper's, to be crossed or refused
# with a safe stop: trenches 10 cm deep, step-downs, and a platform that ends in a 10 cm
# drop (a 10 cm step down with a tread longer than the walk); the adaptive gait one leg at a
# time and with its pace modes on.
HAZARD_TRENCHES_CM = (2, 4, 6, 8, 10, 12, 14)
HAZARD_STEP_DOWNS_CM = (1, 2, 3, 4, 5, 6, 7, 8)
HAZARD_PLATFORM = "stairs:-10:100"
HAZARD_VARIANTS = ("adaptive", "adaptive pace on")
# The seeds suite: every 4 cm block field of the paper suite and five more, and the stairs
# of the paper suite under several readout-noise seeds; the adaptive gait at its defaults,
# without its press, without its lean, and with its pace modes on.
SEED_BLOCK_FIELDS = tuple(range(1, 11))
SEED_STAIRS = {"stairs:3": 5, "stairs:5": 3, "stairs:-3": 3}
SEED_VARIANTS = ("adaptive", "adaptive press off", "adaptive lean off", "adaptive pace on")
LOW_ATTITUDE_ERROR_DEG = 3.0
MIN_PACE_CM_S = 0.01  # the pace panels' floor (log scale): a walk that went backwards or nowhere  # the attitude estimate's target at the end of 1 m


def slope_spec(deg: int) -> str:
    return "flat" if deg == 0 else f"slope:{deg}"


@dataclass(frozen=True)
class Scenario:
    terrain: str
    friction: float
    seed: int = 0
    randomize: int = 0  # a randomized robot's seed (blindhex.randomized); 0: the nominal one


def scenarios(name: str) -> list[Scenario]:
    if name not in PARTS:
        raise ValueError(f"unknown sweep {name!r} (known: {', '.join(PARTS)})")
    out: list[Scenario] = []
    for part in PARTS[name]:
        if part == "slopes":
            out += [Scenario(slope_spec(d), mu) for mu in FRICTIONS for d in SLOPES_DEG]
        elif part == "seeds":
            out += [Scenario(f"blocks:4:{k}", FRICTION, k) for k in SEED_BLOCK_FIELDS]
            out += [Scenario(t, FRICTION, k) for t, n in SEED_STAIRS.items() for k in range(n)]
        elif part == "hazards":
            out += [Scenario(f"gap:{w}", FRICTION) for w in HAZARD_TRENCHES_CM]
            out += [Scenario(f"stairs:-{d}", FRICTION) for d in HAZARD_STEP_DOWNS_CM]
            out.append(Scenario(HAZARD_PLATFORM, FRICTION))
        elif part == "randomized":
            out += [Scenario(t, FRICTION, seed_of(t), robot) for robot in RANDOM_ROBOTS for t in RANDOMIZED_TERRAINS]
        elif part == "stairs":
            out += [Scenario(f"stairs:{r}", FRICTION) for r in STAIR_RISES_CM]
        else:
            out += [Scenario(f"blocks:{h}:{BLOCK_SEED}", FRICTION, BLOCK_SEED) for h in BLOCK_HEIGHTS_CM]
    return out


def variants(name: str) -> tuple[str, ...]:
    return {"seeds": SEED_VARIANTS, "hazards": HAZARD_VARIANTS, "randomized": ("adaptive",),
            "randomized-sway": ("adaptive sway rough",),
            "randomized-guard": ("adaptive sway rough level guard touchdown load",)}.get(name, SWEEP_VARIANTS)


def sweep_jobs(name: str, distance_m: float = 1.0, servo_law: str = "native") -> list[Job]:
    return [Job(s.terrain, v, s.seed, distance_m, s.friction, servo_law, s.randomize) for s in scenarios(name)
            for v in variants(name)]


def run_sweep(name: str, distance_m: float = 1.0, jobs: int | None = None,
              progress: Callable[[str], None] = print, cluster: str | None = None,
              servo_law: str = "native") -> tuple[list[Result], float, int]:
    """(results in job order, wall time in s, workers used)."""
    todo = sweep_jobs(name, distance_m, servo_law)
    workers = default_workers(jobs, len(todo))
    progress(f"sweep {name}: {len(todo)} walks on "
             + (f"the Dask cluster at {cluster}" if cluster else f"{workers} worker processes"))
    t0 = time.perf_counter()
    runs = run_jobs(todo, workers, progress, cluster)
    return [r for r, _ in runs], time.perf_counter() - t0, workers


def slope_deg(r: Result) -> int | None:
    if r.terrain == "flat":
        return 0
    kind, _, arg = r.terrain.partition(":")
    return int(float(arg)) if kind == "slope" else None


def boundary(results: list[Result], variant: str, friction: float) -> tuple[int | None, int | None]:
    """(steepest uphill, steepest downhill) slope the variant walked at this friction, with
    every gentler slope on that side walked too: the edge of the region it succeeds in.
    None on a side where it failed already at the gentlest slope (or flat)."""
    ok = {deg: r.success for r in results
          if variant_of(r) == variant and r.friction == friction and (deg := slope_deg(r)) is not None}
    edges: list[int | None] = []
    for side in (1, -1):
        last = None
        for d in sorted((d for d in ok if d * side >= 0), key=abs):
            if not ok[d]:
                break
            last = d
        edges.append(last)
    return edges[0], edges[1]


def static_foot_limit_deg(mu: float) -> float:
    """The slope a static foot holds on by Coulomb friction alone: atan mu."""
    return math.degrees(math.atan(mu))


def markdown(results: list[Result], command: str, wall_s: float, where: str) -> str:
    names = [v for v in SWEEP_VARIANTS if any(variant_of(r) == v for r in results)]
    frictions = sorted({r.friction for r in results if slope_deg(r) is not None})
    lines = [f"Made by `{command}`: {len(results)} walks in {wall_s / 60:.1f} min wall on {where}.", ""]
    if frictions:
        lines += ["Success boundary on slopes: the steepest slope walked with every gentler one on that "
                  "side walked too (uphill / downhill, deg), beside the limit of a static foot, atan mu.", "",
                  "| friction mu | atan mu | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
        for mu in frictions:
            cells = []
            for v in names:
                up, down = boundary(results, v, mu)
                cells.append(f"{'-' if up is None else up} / {'-' if down is None else down}")
            lines.append(f"| {mu:g} | {static_foot_limit_deg(mu):.1f} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["Every walk: **ok** (reached the distance), or the verdict and the distance reached; its "
              "speed, and in brackets its fraction of the physical limit for the legs it had in flight "
              "(docs/tuning.md, \"The pace limit\").", "",
              "| terrain | mu | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
    by = {(r.terrain, r.friction, variant_of(r)): r for r in results}
    for terrain, mu in dict.fromkeys((r.terrain, r.friction) for r in results):
        cells = []
        for v in names:
            r = by.get((terrain, mu, v))
            cells.append("-" if r is None else f"**ok** {pace(r)}" if r.success
                         else f"{verdict(r)} {r.distance_m:.2f} m, {pace(r)}")
        lines.append(f"| `{terrain}` | {mu:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(results: list[Result], path: Path) -> None:
    """Left: each gait's slope boundary against friction, with atan mu. Right: distance
    reached against a stair's rise and a block field's height."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [v for v in SWEEP_VARIANTS if any(variant_of(r) == v for r in results)]
    frictions = sorted({r.friction for r in results if slope_deg(r) is not None})
    fig, grid = plt.subplots(2, 3, figsize=(16, 9.5))
    axes, paces = grid[0], grid[1]
    ax = axes[0]
    if frictions:
        import numpy as np
        mus = np.linspace(min(frictions) - 0.05, max(frictions) + 0.05, 50)
        lim = np.degrees(np.arctan(mus))
        ax.fill_between(mus, -lim, lim, color="0.92", label="a static foot holds (|slope| < atan mu)")
        ax.plot(mus, lim, "k:", lw=1)
        ax.plot(mus, -lim, "k:", lw=1)
        for k, v in enumerate(names):
            ups, downs = zip(*(boundary(results, v, mu) for mu in frictions), strict=True)
            dx = (k - len(names) / 2) * 0.006  # a little apart, so equal lines stay visible
            x = [mu + dx for mu in frictions]
            ax.plot(x, [math.nan if u is None else u for u in ups], "o-", color=COLOURS.get(v), label=v)
            ax.plot(x, [math.nan if d is None else d for d in downs], "o--", color=COLOURS.get(v))
        ax.axhline(0, color="0.5", lw=0.6)
        ax.set_xlabel("contact friction mu")
        ax.set_ylabel("slope walked (deg): uphill solid, downhill dashed")
        ax.set_title("success boundary on slopes")
        ax.legend(fontsize=7, loc="lower left")
        ax.grid(alpha=0.3)
    for ax, kind, unit in ((axes[1], "stairs", "stair rise (cm), tread 20 cm"),
                           (axes[2], "blocks", f"block field max height (cm), seed {BLOCK_SEED}")):
        for k, v in enumerate(names):
            pts = sorted((float(r.terrain.split(":")[1]), r.distance_m, r.success) for r in results
                         if variant_of(r) == v and r.terrain.startswith(kind + ":"))
            if not pts:
                continue
            x = [p[0] + (k - len(names) / 2) * 0.06 for p in pts]
            ax.plot(x, [p[1] for p in pts], "-", color=COLOURS.get(v), lw=1, label=v)
            ax.scatter(x, [p[1] for p in pts], color=COLOURS.get(v),
                       marker="o", s=[30 if p[2] else 14 for p in pts],
                       facecolors=[COLOURS.get(v) if p[2] else "none" for p in pts])
        ax.set_xlabel(unit)
        ax.set_ylabel("distance reached (m); filled: success")
        ax.set_title(kind)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    pace_panels(results, names, paces)
    save(fig, path)


def pace_panels(results: list[Result], names: list[str], axes: Any) -> None:
    """The second row: each walk's pace against slope (at the default friction), stair rise
    and block height; filled where it walked the distance."""
    from matplotlib.ticker import FormatStrFormatter
    def x_of(r: Result, kind: str) -> float | None:
        if kind == "slopes":
            deg = slope_deg(r)
            return None if deg is None or r.friction != FRICTION else float(deg)
        return float(r.terrain.split(":")[1]) if r.terrain.startswith(kind + ":") else None
    for ax, kind, unit in ((axes[0], "slopes", f"slope (deg), mu {FRICTION:g}"), (axes[1], "stairs", "stair rise (cm)"),
                           (axes[2], "blocks", "block field max height (cm)")):
        for v in names:
            pts = sorted((x, max(r.speed_m_s * 100, MIN_PACE_CM_S), r.success) for r in results
                         if variant_of(r) == v and (x := x_of(r, kind)) is not None)
            if not pts:
                continue
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", color=COLOURS.get(v), lw=1, label=v)
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], color=COLOURS.get(v), s=[30 if p[2] else 14 for p in pts],
                       facecolors=[COLOURS.get(v) if p[2] else "none" for p in pts])
        ax.set_yscale("log")
        for axis in (ax.yaxis.set_major_formatter, ax.yaxis.set_minor_formatter):
            axis(FormatStrFormatter("%g"))
        ax.set_xlabel(unit)
        ax.set_ylabel("pace (cm/s, log); filled: success")
        ax.set_title(f"pace: {kind}")
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)


def save(fig: Any, path: Path) -> None:
    """Lay out, write and close a figure (its folder made if missing)."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def terrain_group(r: Result) -> str:
    """A seeds-suite row: the terrain without the block field's seed."""
    return "blocks:4 (fields 1-10)" if r.terrain.startswith("blocks:4:") else r.terrain


def seeds_markdown(results: list[Result], command: str, wall_s: float, where: str) -> str:
    """Per terrain and gait over its seeds: walked, the attitude estimate's error at the end
    (mean, worst, within LOW_ATTITUDE_ERROR_DEG), the min stability margin (walks that kept
    it above 0, median) and the time below 1 cm of margin."""
    names = [v for v in SEED_VARIANTS if any(variant_of(r) == v for r in results)]
    lines = [f"Made by `{command}`: {len(results)} walks in {wall_s / 60:.1f} min wall on {where}.", "",
             "| terrain | gait | walked | attitude error: mean / worst | within "
             f"{LOW_ATTITUDE_ERROR_DEG:g} deg | min margin above 0 | min margin, median | time below 1 cm of margin | "
             "sim time, mean |", "|---" * 9 + "|"]
    for group in dict.fromkeys(terrain_group(r) for r in results):
        for v in names:
            rs = [r for r in results if terrain_group(r) == group and variant_of(r) == v]
            if not rs:
                continue
            n = len(rs)
            att = sorted(r.attitude_error_deg for r in rs if r.attitude_error_deg is not None)
            margins = sorted(r.min_stability_margin_m for r in rs if r.min_stability_margin_m is not None)
            low = [r.low_margin_fraction for r in rs if r.low_margin_fraction is not None]
            att_cell = f"{sum(att) / len(att):.1f} / {att[-1]:.1f} deg" if att else "-"
            lines.append(
                f"| `{group}` | {v} | {sum(r.success for r in rs)}/{n} | {att_cell} | "
                f"{sum(a <= LOW_ATTITUDE_ERROR_DEG for a in att)}/{n} | {sum(m > 0 for m in margins)}/{n} | "
                + (f"{margins[len(margins) // 2] * 100:.1f} cm" if margins else "-") + " | "
                + (f"{100 * sum(low) / len(low):.2f} %" if low else "-") + " | "
                f"{sum(r.sim_time_s for r in rs) / n:.0f} s |")
    return "\n".join(lines)


def seeds_figure(results: list[Result], path: Path) -> None:
    """Each walk's attitude error at the end and its min stability margin, per terrain,
    the adaptive gait with and without its press, without its lean, and with its pace on."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(dict.fromkeys(terrain_group(r) for r in results))
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.5))
    for k, v in enumerate(SEED_VARIANTS):
        rs = [r for r in results if variant_of(r) == v]
        x = [groups.index(terrain_group(r)) + (k - (len(SEED_VARIANTS) - 1) / 2) * 0.2 for r in rs]
        axes[0].scatter(x, [math.nan if r.attitude_error_deg is None else r.attitude_error_deg for r in rs],
                        color=COLOURS.get(v), s=18, label=v)
        axes[1].scatter(x, [math.nan if r.min_stability_margin_m is None else r.min_stability_margin_m * 100
                            for r in rs], color=COLOURS.get(v), s=18, label=v)
    axes[0].axhline(LOW_ATTITUDE_ERROR_DEG, color="0.4", ls=":", lw=1, label=f"{LOW_ATTITUDE_ERROR_DEG:g} deg")
    axes[1].axhline(0, color="0.4", ls=":", lw=1)
    for ax, title in ((axes[0], "attitude estimate against the truth at the end (deg)"),
                      (axes[1], "min static stability margin over the walk (cm)")):
        ax.set_xticks(range(len(groups)), groups, fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save(fig, path)


def safe_outcome(r: Result) -> str:
    """A hazard walk's outcome: crossed (the distance walked), stopped safely (refused with
    no way forward), each only with the margin above 0 and three feet down throughout;
    else unsafe, or short (stuck or out of time with a safe margin)."""
    margin_ok = r.min_stability_margin_m is not None and r.min_stability_margin_m > 0 and r.min_support_legs >= 3
    if not margin_ok or r.fell:
        return "unsafe"
    if r.success:
        return "crossed"
    return "stopped safely" if r.stop_reason == "no_way_forward" else "short"


def hazard_x(r: Result) -> tuple[str, float] | None:
    """(panel, value): a trench's width or a step down's depth (cm); None for the platform."""
    if r.terrain == HAZARD_PLATFORM:
        return None
    kind, _, arg = r.terrain.partition(":")
    if kind == "gap":
        return "trench", float(arg.split(":")[0])
    if kind == "stairs" and float(arg.split(":")[0]) < 0:
        return "step down", -float(arg.split(":")[0])
    return None


def hazards_markdown(results: list[Result], command: str, wall_s: float, where: str) -> str:
    names = [v for v in HAZARD_VARIANTS if any(variant_of(r) == v for r in results)]
    lines = [f"Made by `{command}`: {len(results)} walks in {wall_s / 60:.1f} min wall on {where}.", "",
             "Each walk: its outcome (**crossed**, **stopped safely**, short, or unsafe: the margin at or "
             "below 0 or fewer than three feet down at some moment), its stop reason, the distance reached, "
             "the min static stability margin and the fewest feet down.", "",
             "| terrain | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    by = {(r.terrain, variant_of(r)): r for r in results}
    for terrain in dict.fromkeys(r.terrain for r in results):
        cells = []
        for v in names:
            r = by.get((terrain, v))
            if r is None:
                cells.append("-")
                continue
            out = safe_outcome(r)
            margin = "-" if r.min_stability_margin_m is None else f"{r.min_stability_margin_m * 100:+.1f} cm"
            cells.append(f"{'**' + out + '**' if out in ('crossed', 'stopped safely') else out}, "
                         f"{verdict(r)}, {r.distance_m:.2f} m, margin {margin}, support {r.min_support_legs}")
        lines.append(f"| `{terrain}` | " + " | ".join(cells) + " |")
    n_safe = sum(safe_outcome(r) in ("crossed", "stopped safely") for r in results)
    lines += ["", f"Crossed or stopped safely: {n_safe} of {len(results)}."]
    return "\n".join(lines)


HAZARD_MARKERS = {"crossed": "o", "stopped safely": "s", "short": "^", "unsafe": "x"}


def hazards_figure(results: list[Result], path: Path) -> None:
    """Per panel (trench width, step-down depth): each walk's min stability margin and the
    distance it reached, marked by its outcome."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(2, 2, figsize=(12, 8))
    for col, panel, unit in ((0, "trench", "trench width (cm), 10 cm deep"), (1, "step down", "step down (cm)")):
        for k, v in enumerate(HAZARD_VARIANTS):
            pts = sorted(((h[1], r) for r in results if variant_of(r) == v and (h := hazard_x(r)) is not None
                          and h[0] == panel), key=lambda p: p[0])
            if not pts:
                continue
            xs = [at + (k - 0.5) * 0.15 for at, _ in pts]
            for row, y_of in ((0, lambda r: math.nan if r.min_stability_margin_m is None
                               else r.min_stability_margin_m * 100), (1, lambda r: r.distance_m)):
                ax = grid[row, col]
                ax.plot(xs, [y_of(r) for _, r in pts], "-", color=COLOURS.get(v), lw=1, label=v)
                for at, (_, r) in zip(xs, pts, strict=True):
                    ax.scatter([at], [y_of(r)], color=COLOURS.get(v), marker=HAZARD_MARKERS[safe_outcome(r)], s=36)
        grid[0, col].axhline(0, color="0.4", ls=":", lw=1)
        grid[0, col].set_ylabel("min stability margin (cm)")
        grid[1, col].set_ylabel("distance reached (m)")
        for row in (0, 1):
            grid[row, col].set_xlabel(unit)
            grid[row, col].set_title(f"{panel}: " + ("margin" if row == 0 else "distance"), fontsize=10)
            grid[row, col].grid(alpha=0.3)
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=COLOURS.get(v), label=v) for v in HAZARD_VARIANTS]
    handles += [Line2D([], [], color="0.3", marker=m, ls="", label=o) for o, m in HAZARD_MARKERS.items()]
    grid[0, 0].legend(handles=handles, fontsize=7)
    save(fig, path)


def write_outputs(results: list[Result], out_dir: Path, command: str, wall_s: float, workers: int,
                  cluster: str | None = None, name: str = "sweep") -> str:
    """results.json and table.md first, then the figure: a plotting failure loses no run."""
    where = (f"the Dask cluster at {cluster}" if cluster else
             f"{workers} worker processes, {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(
        {"command": command, "wall_time_s": round(wall_s, 1), "workers": workers, "where": where,
         "results": [r.to_json() for r in results]}, indent=0))
    tables = {"seeds": (seeds_markdown, seeds_figure), "hazards": (hazards_markdown, hazards_figure),
              "randomized": (randomized_markdown, randomized_figure),
              "randomized-sway": (randomized_markdown, randomized_figure),
              "randomized-guard": (randomized_markdown, randomized_figure)}
    write_table, draw = tables.get(name, (markdown, figure))
    table = write_table(results, command, wall_s, where)
    (out_dir / "table.md").write_text(table + "\n")
    draw(results, out_dir / "figure.png")
    return table
