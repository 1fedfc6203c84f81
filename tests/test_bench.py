"""The bench's walk baseline: the walk's own physics replayed as bare mj_step."""

import numpy as np
import pytest

from blindhex.bench import PhysicsLog, fixed_time_walk
from blindhex.experiment import InProcessWalk


def _walk(seconds: float) -> tuple[InProcessWalk, PhysicsLog]:
    walk = fixed_time_walk("blocks:4:1", seconds)
    log = PhysicsLog(walk.world)
    walk.run()
    return walk, log


def test_the_replay_is_the_walks_physics_bit_for_bit():
    """Every mj_step of a walk (standing up, then stepping on blocks) replayed with its
    ctrl and nothing else ends where the walk ended: the baseline has the walk's contacts."""
    walk, log = _walk(4.0)
    assert len(log.calls) == pytest.approx(400, abs=2)  # one advance per 10 ms control period
    wall, same = log.replay()
    assert same and wall > 0
    # ...and the check can fail: one servo's ctrl a hair off halfway diverges.
    n, ctrl, params = log.calls[200]
    nudged = ctrl.copy()
    nudged[4] += 1e-6
    log.calls[200] = (n, nudged, params)
    assert not log.replay()[1]


def test_the_replay_needs_the_native_law():
    walk = InProcessWalk("flat", "adaptive", budget_s=1.0, servo_law="python")
    with pytest.raises(ValueError, match="native servo law"):
        PhysicsLog(walk.world)


def test_the_replay_restores_the_actuators_it_started_with():
    """The replay starts from the actuators the walk started with, whatever the model holds
    by then (here: every torque limit halved after the walk)."""
    walk, log = _walk(1.0)
    m = walk.world.model
    m.actuator_forcerange[:] *= 0.5  # as if changed after the walk
    assert log.replay()[1]
    assert np.array_equal(m.actuator_forcerange, log.start_params[2])


def test_the_tick_profile_sums_to_its_total_and_draws_the_two_bars(tmp_path):
    """A short walk under cProfile: physics and the gait are there, the parts add up to
    the total, and the figure is written."""
    from blindhex.bench.walk_profile import OTHER, PHYSICS, area_of, profile_walk, report
    assert area_of("~", "<built-in method mujoco._functions.mj_step>") == PHYSICS
    assert area_of("/x/services/gait/adaptive.py", "plan").startswith("gait")
    assert area_of("/usr/lib/python3.11/dataclasses.py", "__init__") == OTHER
    prof = profile_walk("flat", 2.0)
    areas = dict(prof.areas)
    assert prof.ticks == 200 and areas[PHYSICS] > 0
    assert any(a.startswith("gait") and us > 0 for a, us in areas.items())
    assert sum(areas.values()) == pytest.approx(prof.total_us)
    lines = report("flat", 2.0, tmp_path / "bench_walk.png")
    assert (tmp_path / "bench_walk.png").stat().st_size > 10_000
    assert any(line.startswith(f"| {PHYSICS} |") for line in lines)


def _git_checkout() -> bool:
    import shutil
    import subprocess

    from blindhex.bench.against import REPO
    return shutil.which("git") is not None and subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True).returncode == 0


needs_git = pytest.mark.skipif(not _git_checkout(), reason="--against needs git and a git checkout")


@pytest.mark.slow
@needs_git
def test_against_a_revision_runs_both_sides_and_cleans_up():
    """`bench --against HEAD`: both walks run, each side's CPU time is there, a clean
    checkout walks the same walk at HEAD bit for bit, and the temporary worktree is gone."""
    import subprocess

    from blindhex.bench.against import REPO, compare, report
    r = compare("HEAD", sim_s=1.0, rounds=1, progress=False)
    assert len(r["ref_cpu_s"]) == len(r["here_cpu_s"]) == 1 and r["ratio"] > 0
    assert r["same_walk"] or r["dirty"]
    trees = subprocess.run(["git", "-C", str(REPO), "worktree", "list"], capture_output=True, text=True).stdout
    assert "blindhex-against-" not in trees
    assert any("bit for bit" in line or "**different**" in line for line in report(r))
    # per metre walked, on a chosen terrain: each side to the distance, CPU over metres
    m = compare("HEAD", terrain="stairs:3", rounds=1, progress=False, distance_m=0.02)
    assert m["walked"]["ref"][0] >= 0.02 and m["walked"]["here"][0] >= 0.02
    assert any("CPU per metre walked" in line for line in report(m)) and "`stairs:3`, 0.02 m" in report(m)[2]


@pytest.mark.slow
@needs_git
def test_against_names_a_revision_git_does_not_know():
    from blindhex.bench.against import compare
    with pytest.raises(ValueError, match="'no-such-ref-xyz': not a commit"):
        compare("no-such-ref-xyz", sim_s=1.0, rounds=1, progress=False)
    with pytest.raises(ValueError, match="rounds must be at least 1"):
        compare("HEAD", rounds=0)
    with pytest.raises(ValueError, match="--distance must be within 0..10 m"):
        compare("HEAD", rounds=1, distance_m=0.0)


def test_the_replay_applies_an_actuator_change_where_it_came():
    """A torque limit written halfway (SimWorld reconfigures its actuators) is replayed at
    that step; without it the replay ends elsewhere."""
    from services.sim.terrain import parse_terrain
    from services.sim.world import SimWorld
    from robot import load_robot
    world = SimWorld(load_robot(), parse_terrain("flat"))
    log = PhysicsLog(world)
    for k in range(60):
        if k == 30:
            world.settings.torque_limit[:] = 300.0
        world.advance(0.01)
    assert [k for k, (_, _, params) in enumerate(log.calls) if params is not None] == [30]
    assert log.replay()[1]
    n, ctrl, _ = log.calls[30]
    log.calls[30] = (n, ctrl, None)
    assert not log.replay()[1]


@pytest.mark.slow
def test_the_pace_section_puts_each_gait_against_its_limit():
    """bench's pace table: the limit per legs in flight, and each gait's flat-ground pace
    as a fraction of the limit for the legs it had in flight, under 100 %."""
    import re

    from blindhex.bench.pace import GAITS, report
    lines = report(quick=True)
    limits = [ln for ln in lines if re.match(r"\| [123] \| 0\.\d\d \|", ln)]
    assert len(limits) == 3
    rows = {ln.split(" | ")[0][2:]: ln for ln in lines if ln.startswith("| ") and " | ok | " in ln}
    assert set(rows) == set(GAITS)
    for row in rows.values():
        pct = int(re.search(r"\*\*(\d+)%\*\*", row).group(1))
        assert 0 < pct < 100, row
