"""`blindhex bench --against REF`: the in-process walk as this checkout has it against the
same walk at another git revision, in one session, the two alternating.

A speed-up is a ratio against the code before it, and a shared machine's speed drifts
between days and within a run: so both sides run here, round after round, each walk in
its own interpreter (nothing cached between them), timed by process CPU time. REF is
checked out into a temporary git worktree and removed afterwards; this side is the
working tree as it is on disk, uncommitted changes included. Each walk also reports a
hash of its final physics state, so the table says whether a change moved the walk.
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Run in a fresh interpreter with the tree to measure first on sys.path: a fixed sim time
# (distance 0: 100 m never reached) or a walk to a distance (its own time budget).
WALK = """
import hashlib, sys, time
sys.path.insert(0, sys.argv[1])
from blindhex.experiment import InProcessWalk
distance = float(sys.argv[4])
if distance > 0:
    w = InProcessWalk(sys.argv[2], "adaptive", distance_m=distance, seed=0)
else:
    w = InProcessWalk(sys.argv[2], "adaptive", distance_m=100.0, seed=0, budget_s=float(sys.argv[3]))
c0 = time.process_time()
res, _ = w.run()
cpu = time.process_time() - c0
d = w.world.data
print(cpu, hashlib.sha1(d.qpos.tobytes() + d.qvel.tobytes()).hexdigest()[:12], res.distance_m, res.sim_time_s)
"""


def _git(*args: str) -> str:
    out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise ValueError(f"git {' '.join(args)}: {out.stderr.strip() or 'failed'}")
    return out.stdout.strip()


def _walk(tree: Path, terrain: str, sim_s: float, distance_m: float) -> tuple[float, str, float, float]:
    """(CPU s, the final physics state's hash, metres walked, sim s) of one walk at `tree`."""
    out = subprocess.run([sys.executable, "-c", WALK, str(tree), terrain, str(sim_s), str(distance_m)],
                         capture_output=True, text=True, cwd=tree)
    if out.returncode != 0:
        tail = "\n".join(out.stderr.strip().splitlines()[-3:])
        raise RuntimeError(f"the walk at {tree} failed (an older revision may lack InProcessWalk):\n{tail}")
    cpu, digest, walked, sim = out.stdout.strip().splitlines()[-1].split()  # the last line: the walk's own
    return float(cpu), digest, float(walked), float(sim)


def compare(ref: str, terrain: str = "flat", sim_s: float = 60.0, rounds: int = 3,
            progress: bool = True, distance_m: float | None = None) -> dict[str, object]:
    """Rounds of: the walk at REF, then the walk here: for sim_s of sim time, or (distance_m)
    each to that distance, compared per metre walked. ValueError naming REF when git does
    not know it (or this is not a git checkout)."""
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    if distance_m is not None and not 0 < distance_m <= 10:
        raise ValueError(f"--distance must be within 0..10 m (exclusive of 0), got {distance_m:g}")
    if shutil.which("git") is None:
        raise ValueError("--against needs git, and no git command was found")
    try:
        commit = _git("rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}")
    except ValueError:
        raise ValueError(f"--against {ref!r}: not a commit of the git checkout at {REPO}") from None
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    here_cpu: list[float] = []
    ref_cpu: list[float] = []
    digests: set[tuple[str, str]] = set()
    walked: dict[str, tuple[float, float]] = {}  # side: (metres, sim s) of its last walk
    with tempfile.TemporaryDirectory(prefix="blindhex-against-") as tmp:
        tree = Path(tmp) / "ref"
        _git("worktree", "add", "--detach", "--quiet", str(tree), commit)
        try:
            for k in range(rounds):
                a, da, *ra = _walk(tree, terrain, sim_s, distance_m or 0.0)
                b, db, *rb = _walk(REPO, terrain, sim_s, distance_m or 0.0)
                walked["ref"], walked["here"] = (ra[0], ra[1]), (rb[0], rb[1])
                if distance_m is not None:  # per metre walked: the sides may walk at different paces
                    a, b = a / max(walked["ref"][0], 1e-3), b / max(walked["here"][0], 1e-3)
                ref_cpu.append(a)
                here_cpu.append(b)
                digests.add((da, db))
                if progress:
                    unit = " per metre" if distance_m is not None else ""
                    print(f"round {k + 1}/{rounds}: {ref} {a:.2f} s CPU{unit}, here {b:.2f} s", flush=True)
        finally:
            _git("worktree", "remove", "--force", str(tree))
    ref_med, here_med = statistics.median(ref_cpu), statistics.median(here_cpu)
    return {"ref": ref, "commit": commit[:12], "dirty": dirty, "terrain": terrain, "sim_s": sim_s,
            "distance_m": distance_m, "walked": walked, "rounds": rounds, "ref_cpu_s": ref_cpu, "here_cpu_s": here_cpu,
            "ref_median_s": ref_med, "here_median_s": here_med, "ratio": here_med / ref_med,
            "same_walk": all(da == db for da, db in digests)}


def report(r: dict[str, object]) -> list[str]:
    here = "this working tree" + (" (uncommitted changes included)" if r["dirty"] else "")
    ref_cpu: list[float] = r["ref_cpu_s"]  # type: ignore[assignment]
    here_cpu: list[float] = r["here_cpu_s"]  # type: ignore[assignment]
    ratio: float = r["ratio"]  # type: ignore[assignment]
    walked: dict[str, tuple[float, float]] = r["walked"]  # type: ignore[assignment]
    if r["distance_m"] is None:
        what, per = f"{r['sim_s']:g} s of sim", "walk"
    else:
        what = (f"{r['distance_m']:g} m (`{r['ref']}`: {walked['ref'][0]:.2f} m in {walked['ref'][1]:.1f} s of sim; "
                f"here: {walked['here'][0]:.2f} m in {walked['here'][1]:.1f} s)")
        per = "metre walked"
    return [f"## The in-process walk against `{r['ref']}` ({r['commit']})", "",
            f"`{r['terrain']}`, {what}, adaptive gait; {r['rounds']} rounds of the walk at "
            f"`{r['ref']}` then the walk in {here}, each in its own interpreter; process CPU time.", "",
            f"| side | CPU per {per}, median | rounds |", "|---|---|---|",
            f"| `{r['ref']}` | {r['ref_median_s']:.2f} s | {', '.join(f'{x:.2f}' for x in ref_cpu)} |",
            f"| here | {r['here_median_s']:.2f} s | {', '.join(f'{x:.2f}' for x in here_cpu)} |", "",
            f"Here / `{r['ref']}`: **{ratio:.2f}** ({ratio - 1:+.0%} CPU). The walks end in "
            + ("the same physics state, bit for bit." if r["same_walk"] else
               "**different** physics states: the change moved the walk (re-run the suites)."), ""]
