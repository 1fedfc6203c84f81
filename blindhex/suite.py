"""The paper's scenario table: both gaits over every terrain, a Markdown table and a figure."""

from __future__ import annotations

import contextlib
import json
import os
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

from blindhex.experiment import Result, Trace, run_walk, stop_reason_of
from services.gait.config import GaitConfig, REGULAR_STEP_HEIGHT_M, default_config
from services.errors import MissingExtra
from services.sim.terrain import FRICTION

# The paper's forward body offset "slightly forward" (section 4) gives no figure; 2 cm is
# ours: a fifth of the body height.
MANUAL_OFFSET_M = 0.02
# The gaits a suite walks: the adaptive gait at its defaults (auto offset), with the
# paper's eq. 7 alone (offset off), with the paper's fixed forward offset and without the
# press of feet that carry no weight and the lift guard (GaitConfig.press_depth_m: both
# go with it) or without the lean of its
# attitude estimate (GaitConfig.gravity_lean), or with its pace modes on (legs in flight by
# the ground, the descent to the map's ground, the swing at the servos' speed); the paper's baseline
# (minimal lift), the same baseline with the adaptive gait's 5 cm lift, and the open-loop
# tripod of the PhantomX firmwares (the speed anchor).
VARIANTS: dict[str, tuple[str, GaitConfig]] = {
    "adaptive": ("adaptive", default_config("adaptive")),
    "adaptive offset off": ("adaptive", replace(default_config("adaptive"), body_offset_mode="off")),
    f"adaptive offset {MANUAL_OFFSET_M:g}": ("adaptive", replace(default_config("adaptive"), body_offset_mode="manual",
                                                                body_offset_m=MANUAL_OFFSET_M)),
    "adaptive press off": ("adaptive", replace(default_config("adaptive"), press_depth_m=0.0)),
    "adaptive lean off": ("adaptive", replace(default_config("adaptive"), gravity_lean=0.0)),
    "adaptive pace on": ("adaptive", replace(default_config("adaptive"), legs_in_flight="auto", map_descent=True,
                                             fast_swing=True)),
    "adaptive sway rough": ("adaptive", replace(default_config("adaptive"), sway="rough")),
    "adaptive sway rough level guard": ("adaptive", replace(default_config("adaptive"), sway="rough",
                                                            level_guard=True)),
    "adaptive sway rough level guard touchdown load": ("adaptive", replace(default_config("adaptive"), sway="rough",
                                                                           level_guard=True, touchdown_load=True)),
    "regular": ("regular", default_config("regular")),
    "regular 5 cm lift": ("regular", replace(default_config("regular"), step_height_m=0.05)),
    "tripod": ("tripod", default_config("tripod")),
}
COLOURS = {"adaptive": "tab:blue", "adaptive offset off": "tab:cyan", f"adaptive offset {MANUAL_OFFSET_M:g}": "tab:purple",
           "adaptive press off": "tab:green", "adaptive lean off": "tab:olive",
           "adaptive pace on": "tab:pink", "adaptive sway rough": "tab:gray",
           "adaptive sway rough level guard": "black", "adaptive sway rough level guard touchdown load": "black",
           "regular": "tab:red",
           "regular 5 cm lift": "tab:orange", "tripod": "tab:brown"}
# The paper table walks five of them; the sweeps walk the offsets and baselines (SWEEP_VARIANTS);
# the seeds suite (blindhex.sweep) the adaptive gait, without its press (and guard), and with its attitude
# estimate from leg odometry alone (no lean toward the vertical its servos weigh).
PAPER_VARIANTS = ("adaptive", "adaptive offset off", "regular", "regular 5 cm lift", "tripod")
SWEEP_VARIANTS = ("adaptive", "adaptive offset off", f"adaptive offset {MANUAL_OFFSET_M:g}", "regular",
                  "regular 5 cm lift", "tripod")
CLUSTER_CONNECT_TIMEOUT_S = 10.0

BLOCK_SEEDS = (1, 2, 3, 4, 5)
PAPER = ["flat", "slope:10", "slope:20", "stairs:3"] + [f"blocks:4:{s}" for s in BLOCK_SEEDS]
STRETCH = ["slope:25", "slope:30", "stairs:5", "blocks:6:1", "slope:-20", "stairs:-3"]
SUITES = {"paper": PAPER + STRETCH, "quick": ["flat", "slope:20", "stairs:3", "blocks:4:1"],
          # Sensitivity: the paper's wooden incline was "a bit slippery".
          "friction": ["slope:10", "slope:20", "stairs:3", "blocks:4:1"]}


@dataclass(frozen=True)
class Job:
    terrain: str
    variant: str  # a key of VARIANTS
    seed: int
    distance_m: float
    friction: float
    servo_law: str = "native"  # SimWorld's: the AX-12A law in MuJoCo, or in Python
    randomize: int = 0         # a randomized robot's seed (services.sim.variation); 0: the nominal one


def seed_of(terrain: str) -> int:
    """Walks over a block field use the field's seed, so seed N means one scenario."""
    parts = terrain.split(":")
    return int(parts[2]) if parts[0] == "blocks" and len(parts) == 3 else 0


def _run(job: Job) -> tuple[Result, Trace]:
    gait, cfg = VARIANTS[job.variant]
    return run_walk(job.terrain, gait, job.distance_m, job.seed, cfg=cfg, friction=job.friction,
                    servo_law=job.servo_law, randomize=job.randomize)


def variant_of(r: Result) -> str:
    """The name a result's gait and settings go by in the tables."""
    if r.gait == "adaptive":
        name = "adaptive" if r.body_offset == "auto" else f"adaptive offset {r.body_offset}"
        name = name if r.press_depth_m > 0 else f"{name} press off"
        name = name if r.gravity_lean > 0 else f"{name} lean off"
        name = name if r.sway == GaitConfig.sway else f"{name} sway {r.sway}"
        name = f"{name} level guard" if r.level_guard else name
        name = f"{name} touchdown load" if r.touchdown_load else name
        return f"{name} pace on" if (r.legs_in_flight, r.map_descent, r.fast_swing) == ("auto", True, True) else name
    if r.gait == "tripod":
        return "tripod"
    return "regular" if r.step_height_m == REGULAR_STEP_HEIGHT_M else f"regular {r.step_height_m * 100:g} cm lift"


def run_suite(name: str, distance_m: float = 1.0, jobs: int | None = None,
              progress: Callable[[str], None] = print,
              frictions: tuple[float, ...] = (FRICTION,), cluster: str | None = None,
              servo_law: str = "native") -> list[tuple[Result, Trace]]:
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r} (known: {', '.join(SUITES)})")
    todo = [Job(t, v, seed_of(t), distance_m, mu, servo_law) for mu in frictions for t in SUITES[name]
            for v in PAPER_VARIANTS]
    return run_jobs(todo, jobs, progress, cluster)


def default_workers(jobs: int | None, n_todo: int) -> int:
    """`jobs`, or one worker process per core (no more than there are walks)."""
    return jobs or max(1, min(n_todo, os.cpu_count() or 1))


@contextlib.contextmanager
def executor(jobs: int | None, n_todo: int, cluster: str | None) -> Iterator[Executor]:
    """Worker processes on this machine (one per core by default), or a Dask cluster's
    workers when `cluster` is its scheduler's address (the optional `cluster` extra)."""
    if cluster is None:
        with ProcessPoolExecutor(max_workers=default_workers(jobs, n_todo)) as pool:
            yield pool
        return
    try:
        from distributed import Client
    except ImportError:
        raise MissingExtra("distributed", "--cluster") from None
    try:
        client = Client(cluster, timeout=CLUSTER_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"could not reach the Dask scheduler at {cluster!r} ({e}); "
                         "start one with `dask scheduler` and workers with `dask worker ADDRESS --nthreads 1`") from None
    with client, client.get_executor(pure=False) as pool:
        yield pool


def run_jobs(todo: list[Job], jobs: int | None = None, progress: Callable[[str], None] = print,
             cluster: str | None = None) -> list[tuple[Result, Trace]]:
    """Every walk, in parallel; results in the order of `todo`, one progress line per walk
    as it ends."""
    out: dict[int, tuple[Result, Trace]] = {}
    with executor(jobs, len(todo), cluster) as pool:
        futures = {pool.submit(_run, j): k for k, j in enumerate(todo)}
        for n, fut in enumerate(as_completed(futures), 1):
            k = futures[fut]
            j = todo[k]
            res, tr = out[k] = fut.result()
            mu = f" mu={j.friction:g}" if j.friction != FRICTION else ""
            mu += f" robot {j.randomize}" if j.randomize else ""
            progress(f"[{n:3d}/{len(todo)}] {j.terrain:12s} {j.variant:20s}{mu} {verdict(res):11s} "
                     f"{res.distance_m:+.2f} m in {res.sim_time_s:5.1f} s sim ({res.wall_time_s:.1f} s wall)")
    return [out[k] for k in range(len(todo))]


def verdict(r: Result) -> str:
    """The walk's outcome in words: success, or its stop reason."""
    reason = r.stop_reason or stop_reason_of(r.success, r.slid, r.fell, r.stuck)
    return "success" if reason is None else reason.replace("_", " ")


def label(r: Result) -> str:
    """A scenario's name: the terrain spec, with the friction when not the default."""
    return r.terrain if r.friction == FRICTION else f"{r.terrain} mu={r.friction:g}"


def pace(r: Result) -> str:
    """A walk's speed, and its fraction of the physical limit when known."""
    return f"{r.speed_m_s * 100:.1f} cm/s" + ("" if r.pace_fraction is None else f" ({r.pace_fraction:.0%})")


def cm(m: float | None) -> str:
    """Metres as centimetres for a table; None as '-'."""
    return "-" if m is None else f"{m * 100:.1f} cm"


def markdown_table(results: list[Result]) -> str:
    by = {(label(r), variant_of(r)): r for r in results}
    terrains = list(dict.fromkeys(label(r) for r in results))
    names = list(dict.fromkeys([v for v in VARIANTS if any(variant_of(r) == v for r in results)]
                               + [variant_of(r) for r in results]))
    lines = ["| terrain | " + " | ".join(names) + " | adaptive max tilt | adaptive min support | "
             "adaptive min stability margin | adaptive max foot slip | attitude estimate error |",
             "|---" * (len(names) + 6) + "|"]

    def cell(r: Result | None) -> str:
        if r is None:
            return "-"
        v = verdict(r)
        return f"{'**success**' if r.success else v}, {r.distance_m:.2f} m / {r.sim_time_s:.0f} s, {pace(r)}"

    for t in terrains:
        a = by.get((t, "adaptive"))
        lines.append(f"| `{t}` | " + " | ".join(cell(by.get((t, n))) for n in names) + " | "
                     + (f"{a.max_tilt_deg} deg | {a.min_support_legs} | {cm(a.min_stability_margin_m)} | "
                        f"{cm(a.max_foot_slip_m)} | "
                        + ("-" if a.attitude_error_deg is None else f"{a.attitude_error_deg} deg") + " |"
                        if a else "- | - | - | - | - |"))
    flat_a, flat_r = by.get(("flat", "adaptive")), by.get(("flat", "regular"))
    if flat_a and flat_r and flat_r.speed_m_s > 0:
        lines.append("")
        lines.append(f"Speed on `flat`: adaptive {flat_a.speed_m_s * 100:.2f} cm/s, regular "
                     f"{flat_r.speed_m_s * 100:.2f} cm/s, ratio {flat_a.speed_m_s / flat_r.speed_m_s:.2f}.")
    return "\n".join(lines)


def figure(runs: list[tuple[Result, Trace]], path: Path) -> None:
    """Forward progress, body height above terrain and body pitch against time, one row
    per terrain, both gaits."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terrains = list(dict.fromkeys(label(r) for r, _ in runs))
    fig, axes = plt.subplots(len(terrains), 3, figsize=(13, 2.1 * len(terrains) + 0.6),
                             squeeze=False, sharex="row")
    for row, t in enumerate(terrains):
        for res, tr in runs:
            if label(res) != t:
                continue
            c = COLOURS.get(variant_of(res), "tab:gray")
            axes[row, 0].plot(tr.t_s, tr.x_m, c, label=f"{variant_of(res)} ({verdict(res)})")
            axes[row, 1].plot(tr.t_s, [h * 100 for h in tr.height_m], c)
            axes[row, 2].plot(tr.t_s, tr.pitch_deg, c)
            if variant_of(res) == "adaptive":  # the legs' own estimate against the truth
                axes[row, 2].plot(tr.t_s, tr.est_pitch_deg, c, ls="--", lw=0.9, label="adaptive: own estimate")
                axes[row, 2].legend(fontsize=7, loc="upper left")
        axes[row, 0].set_ylabel(t, fontsize=10, fontweight="bold")
        axes[row, 0].legend(fontsize=7, loc="upper left")
        for ax in axes[row]:
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
    for ax, title in zip(axes[0], ("forward progress (m)", "body above terrain (cm)", "body pitch (deg, nose up +)"), strict=True):
        ax.set_title(title, fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("sim time (s)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


TRACE_DIGITS = {"t_s": 2, "x_m": 4, "height_m": 4, "pitch_deg": 2, "roll_deg": 2, "support": 0,
                "margin_m": 4, "est_pitch_deg": 2}


def rounded_trace(trace: dict[str, list]) -> dict[str, list]:
    """Traces at the resolution that matters (0.1 mm, 0.01 deg): a third of the bytes.
    A sample that was not given (NaN) is null, so the file stays strict JSON."""
    return {k: [None if v != v else round(v, TRACE_DIGITS[k]) if TRACE_DIGITS[k] else v for v in vals]
            for k, vals in trace.items()}


def write_outputs(runs: list[tuple[Result, Trace]], out_dir: Path, command: str) -> str:
    """results.json and table.md first, then the figure: a plotting failure loses no run."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = markdown_table([r for r, _ in runs])
    (out_dir / "results.json").write_text(json.dumps(
        {"command": command, "results": [r.to_json() for r, _ in runs],
         "traces": {f"{label(r)}/{variant_of(r)}": rounded_trace(asdict(t)) for r, t in runs}},
        separators=(",", ":")))
    (out_dir / "table.md").write_text(f"Made by `{command}`\n\n{table}\n")
    figure(runs, out_dir / "figure.png")
    return table
