"""`--suite randomized`: 20 randomized robots (services.sim.variation) over the paper's
terrains, the adaptive gait at its defaults; a table and curves of success against the two
ranges that are ours, gear play and calibration error.

A walk counts when it reaches the distance with the stability margin above 0 throughout
(the suite's target: 95 % of them). The robot's figures come from its seed: the same
seed draws the same robot, here and in the table.
"""

from __future__ import annotations

import math
from pathlib import Path

from blindhex.experiment import SUPPORT_HOLD_S, Result
from blindhex.suite import BLOCK_SEEDS, variant_of, verdict
from robot import load_robot
from services.sim.variation import for_robot

RANDOM_ROBOTS = tuple(range(1, 21))
RANDOMIZED_TERRAINS = ("flat", "slope:10", "slope:20", "stairs:3", *(f"blocks:4:{s}" for s in BLOCK_SEEDS))
TARGET = 0.95


def walked_safely(r: Result) -> bool:
    return r.success and r.min_stability_margin_m is not None and r.min_stability_margin_m > 0


def robot_figures(seed: int) -> dict[str, float]:
    return for_robot(load_robot("phantomx"), seed).summary()


def randomized_markdown(results: list[Result], command: str, wall_s: float, where: str) -> str:
    n_ok = sum(walked_safely(r) for r in results)
    share = n_ok / len(results) if results else math.nan
    gaits = ", ".join(f"`{v}`" for v in dict.fromkeys(map(variant_of, results)))
    lines = [f"Made by `{command}`: {len(results)} walks in {wall_s / 60:.1f} min wall on {where}. Gait: {gaits}.", "",
             f"Walked safely (the distance reached, the stability margin above 0 throughout): **{n_ok} of "
             f"{len(results)} ({share:.0%})**; target {TARGET:.0%}.", "",
             "| terrain | walked safely | reached the distance | margin above 0 | three feet down throughout "
             "| min margin, worst | sim time, mean |", "|---" * 7 + "|"]
    for terrain in dict.fromkeys(r.terrain for r in results):
        rs = [r for r in results if r.terrain == terrain]
        margins = [r.min_stability_margin_m for r in rs if r.min_stability_margin_m is not None]
        n = len(rs)
        lines.append(f"| `{terrain}` | {sum(map(walked_safely, rs))}/{n} | {sum(r.success for r in rs)}/{n} | "
                     f"{sum(m > 0 for m in margins)}/{n} | {sum(r.min_support_legs >= 3 for r in rs)}/{n} | "
                     + (f"{min(margins) * 100:+.1f} cm" if margins else "-") + " | "
                     f"{sum(r.sim_time_s for r in rs) / n:.0f} s |")
    lines += hold_lines(results) + legs_lines(results)
    lines += ["", "Each robot (its figures drawn from its seed): gear play (mean over its servos), calibration "
              "error (RMS over its joints), battery, the least friction of its feet, one status packet lost in "
              "N; its walks, and those that were not walked safely.", "",
              "| robot | gear play | calibration | battery | friction, least | lost one in | walked safely | not |",
              "|---" * 8 + "|"]
    for seed in dict.fromkeys(r.randomize for r in results):
        rs = [r for r in results if r.randomize == seed]
        f = robot_figures(seed)
        bad = ", ".join(f"`{r.terrain}` " + ("reached" if r.success else verdict(r))
                        + ("" if r.min_stability_margin_m is None else f", margin {r.min_stability_margin_m * 100:+.1f} cm")
                        + dip_phase(r) for r in rs if not walked_safely(r))
        lines.append(f"| {seed} | {f['backlash_deg']:.2f} deg | {f['calibration_rms_deg']:.2f} deg | "
                     f"{f['voltage_v']:.1f} V | {f['friction_min']:.2f} | {f['lost_one_in']:.0f} | "
                     f"{sum(map(walked_safely, rs))}/{len(rs)} | {bad or '-'} |")
    return "\n".join(lines)


def dip_phase(r: Result) -> str:
    """' (press, 120 ms)': the gait's phase when the margin was at its worst below 0, and
    how long it stayed below; '' where the walk kept the margin above 0 or the result does
    not say."""
    w = r.dip
    if w is None:
        return ""
    shins = int(w.get("shins_down", 0))
    return (f" ({w['phase'] or '?'}, {float(w['below_zero_for_s']) * 1000:.0f} ms"
            + (f", {shins} shin{'s' if shins > 1 else ''} down" if shins else "") + ")")


def legs_lines(results: list[Result]) -> list[str]:
    """The verdict counting every ground contact of the legs (Result.min_margin_legs_m): a
    shin resting on an edge carries weight as a foot does, which the feet's polygon leaves
    out; no lines where no result carries it."""
    rs = [r for r in results if r.min_margin_legs_m is not None]
    if not rs:
        return []
    ok = sum(r.success and (r.min_margin_legs_m or 0.0) > 0 for r in rs)
    dipped = [r for r in rs if r.success and r.dip is not None]
    held = sum((r.min_margin_legs_m or 0.0) > 0 for r in dipped)
    return ["", f"Counting every ground contact of the legs, not only the feet (a shin resting on an edge carries "
                f"weight; physics' support, not the verdict): {ok} of {len(rs)} walked safely; of the {len(dipped)} "
                f"walks that reached the distance with the feet's margin at 0 or below, {held} kept it above 0."]


def hold_lines(results: list[Result]) -> list[str]:
    """The verdict against the support hold, a value of ours (a foot that touched the ground
    within it still counts in the support polygon): how many walks are walked safely at each
    hold the results carry; no lines where no result carries them."""
    held = [r for r in results if r.min_margin_by_hold_m]
    if not held:
        return []
    holds = list(held[0].min_margin_by_hold_m or {})
    verdict_ms = f"{SUPPORT_HOLD_S * 1000:g}"
    counts = [f"{'**' if h == verdict_ms else ''}{h} ms: "
              f"{sum(r.success and (r.min_margin_by_hold_m or {}).get(h, -1.0) > 0 for r in held)}"
              f"{'**' if h == verdict_ms else ''}" for h in holds]
    return ["", f"Walked safely against the support hold (a foot that touched the ground within it still counts "
                f"in the polygon; the verdict's in bold), of {len(held)}: " + ", ".join(counts) + "."]


def _binned(xs: list[float], ys: list[float], edges: list[float]) -> tuple[list[float], list[float]]:
    mids, means = [], []
    for lo, hi in zip(edges, edges[1:], strict=False):
        sel = [y for x, y in zip(xs, ys, strict=True) if lo <= x < hi or (hi == edges[-1] and x == hi)]
        if sel:
            mids.append((lo + hi) / 2)
            means.append(sum(sel) / len(sel))
    return mids, means


def randomized_figure(results: list[Result], path: Path) -> None:
    """Each robot's share of walks walked safely against its gear play and against its
    calibration error, with the share over all walks in bins of each."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from blindhex.sweep import save

    robots = list(dict.fromkeys(r.randomize for r in results))
    share = {s: sum(walked_safely(r) for r in results if r.randomize == s)
             / max(1, sum(1 for r in results if r.randomize == s)) for s in robots}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for ax, key, unit in ((axes[0], "backlash_deg", "gear play, mean over the servos (deg)"),
                          (axes[1], "calibration_rms_deg", "calibration error, RMS over the joints (deg)")):
        xs = [robot_figures(s)[key] for s in robots]
        ys = [share[s] * 100 for s in robots]
        ax.scatter(xs, ys, color="tab:blue", s=24, label="one robot (its 9 walks)")
        hi = max(xs, default=1.0)
        mids, means = _binned(xs, ys, [hi * k / 4 for k in range(5)])
        ax.plot(mids, means, "-o", color="tab:orange", lw=1.5, ms=4, label="robots in each quarter of the range")
        ax.axhline(TARGET * 100, color="0.4", ls=":", lw=1, label=f"target {TARGET:.0%}")
        ax.set_xlabel(unit)
        ax.set_ylabel("walked safely (%)")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    terrains = list(dict.fromkeys(r.terrain for r in results))
    ok = [sum(walked_safely(r) for r in results if r.terrain == t) for t in terrains]
    n = [sum(1 for r in results if r.terrain == t) for t in terrains]
    axes[2].bar(range(len(terrains)), [100 * a / max(b, 1) for a, b in zip(ok, n, strict=True)], color="tab:blue")
    axes[2].axhline(TARGET * 100, color="0.4", ls=":", lw=1)
    axes[2].set_xticks(range(len(terrains)), terrains, rotation=45, ha="right", fontsize=8)
    axes[2].set_ylabel("robots that walked it safely (%)")
    axes[2].set_ylim(0, 105)
    axes[2].grid(alpha=0.3, axis="y")
    for ax, title in zip(axes, ("against gear play", "against calibration error", "per terrain"), strict=True):
        ax.set_title(title, fontsize=10)
    save(fig, path)
