"""End-to-end: short walks in simulation, scored by ground truth; determinism; the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from blindhex.experiment import run_walk

KEYS = {"terrain", "gait", "seed", "success", "distance_m", "sim_time_s", "wall_time_s",
        "max_tilt_deg", "min_support_legs", "touchdowns", "fell", "min_stability_margin_m",
        "low_margin_fraction", "max_foot_slip_m", "body_offset", "attitude_error_deg", "step_height_m"}


@pytest.mark.parametrize("terrain, gait", [("flat", "adaptive"), ("flat", "regular"),
                                           ("stairs:3", "adaptive"), ("blocks:4:2", "adaptive")])
def test_short_walk(terrain, gait):
    res, trace = run_walk(terrain, gait, distance_m=0.12, seed=1)
    assert res.success and not res.fell, res
    assert res.distance_m >= 0.12
    assert res.min_support_legs >= 2
    if gait == "adaptive":
        assert res.touchdowns >= res.leg_steps > 6  # every step found the ground
        assert res.no_ground == 0
    else:
        assert res.touchdowns == 0
    assert max(trace.height_m) < 0.14 and min(trace.height_m) > 0.08


def test_deterministic_for_a_seed():
    a, _ = run_walk("blocks:4:1", "adaptive", 0.05, seed=3)
    b, _ = run_walk("blocks:4:1", "adaptive", 0.05, seed=3)
    assert (a.distance_m, a.touchdowns, a.sim_time_s) == (b.distance_m, b.touchdowns, b.sim_time_s)


def blindhex(*args):
    return subprocess.run([sys.executable, "-m", "blindhex.cli", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_cli_json_contract():
    r = blindhex("experiment", "--terrain", "flat", "--gait", "adaptive", "--distance", "0.03",
                 "--seed", "2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert KEYS <= set(out)
    assert out["terrain"] == "flat" and out["gait"] == "adaptive" and out["seed"] == 2
    assert out["success"] is True and out["fell"] is False
    assert "progress" in r.stderr  # progress goes to stderr, JSON stays last on stdout
    assert out["body_offset"] == "auto" and out["step_height_m"] == 0.05  # the adaptive gait's defaults
    assert out["min_stability_margin_m"] > 0.05 and 0 <= out["max_foot_slip_m"] < 0.02
    assert 0 <= out["attitude_error_deg"] < 2.0


@pytest.mark.slow
@pytest.mark.parametrize("args, message", [
    (("--terrain", "stairs:x"), "RISE_CM must be a number"),
    (("--terrain", "flat", "--distance", "-1"), "distance"),
    (("--terrain", "flat", "--robot", "nonesuch"), "unknown robot"),
    (("--terrain", "flat", "--friction", "5"), "friction must be within"),
])
def test_cli_bad_input_is_a_clear_error(args, message):
    r = blindhex("experiment", *args, "--json")
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_the_papers_baseline_is_stuck_on_stairs_and_walks_flat():
    """--gait regular with no other flags: the minimal lift (2 cm) strikes a 3 cm riser, as
    the paper's default gait did; the same gait walks flat ground."""
    stairs, _ = run_walk("stairs:3", "regular", 1.0, 0)
    assert stairs.step_height_m == 0.02 and stairs.body_offset == "off"
    assert stairs.stuck and not stairs.success and stairs.distance_m < 0.15
    flat, _ = run_walk("flat", "regular", 0.2, 0)
    assert flat.success and not flat.fell


@pytest.mark.slow
def test_no_ground_is_searched_again_then_refused():
    """A trench deeper than the search and wider than a step: the foot over it searches
    again halfway, then back on its foothold, and the gait refuses to go on; the walk ends
    as no_way_forward, with no foot left out as no ground, every foot down before the edge."""
    from blindhex.experiment import InProcessWalk
    from schemas.topics import GAIT_EVENTS, SIM_TRUTH
    from services.sim.terrain import RUNUP_M

    kinds: dict[str, int] = {}
    last = {}
    walk = InProcessWalk("gap:20:40", "adaptive", 1.0, 0, budget_s=60.0)
    walk.bus.subscribe(GAIT_EVENTS, lambda e: kinds.__setitem__(e.kind, kinds.get(e.kind, 0) + 1))
    walk.bus.subscribe(SIM_TRUTH, lambda t: last.__setitem__("truth", t))
    res, _ = walk.run()
    # A front foot's low touch (chosen again) and another's two searches, or the two alone.
    assert kinds.get("search_again", 0) >= 2 and kinds.get("no_way_forward", 0) == 1
    assert res.stop_reason == "no_way_forward" and res.no_ground == kinds.get("no_ground", 0) == 0
    assert res.min_stability_margin_m > 0 and res.min_support_legs >= 3
    truth = last["truth"]
    assert all(truth.foot_contact) and (np.array(truth.p_world_foot_m)[:, 0] < RUNUP_M).all()


def test_suite_outputs_table_figure_and_results(tmp_path):
    """The suite's writer on two short real walks: table, figure and raw results."""
    from blindhex.suite import write_outputs

    runs = [run_walk("flat", g, distance_m=0.02, seed=0) for g in ("adaptive", "regular")]
    runs.append(run_walk("flat", "regular", distance_m=0.02, seed=0, friction=0.3))
    table = write_outputs(runs, tmp_path, "test")
    assert "| `flat` | **success**" in table and "`flat mu=0.3`" in table and "ratio" in table
    assert "adaptive min stability margin" in table.splitlines()[0]
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["results"]) == 3 and "flat mu=0.3/regular" in data["traces"]
    assert "est_pitch_deg" in data["traces"]["flat/adaptive"]
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.slow
@pytest.mark.parametrize("direction_deg", [90.0, 180.0])
def test_walking_direction_is_a_parameter(direction_deg):
    """Walk left, then backwards: the ground-truth body moves that way."""
    import math

    from services.gait import GaitConfig

    from blindhex.experiment import InProcessWalk
    from schemas.topics import SIM_TRUTH

    ys, xs = [], []
    cfg = GaitConfig(direction_rad=math.radians(direction_deg))
    walk = InProcessWalk("flat", "adaptive", distance_m=1.0, seed=0, cfg=cfg)
    walk.bus.subscribe(SIM_TRUTH, lambda t: (xs.append(t.p_world_body_m[0]), ys.append(t.p_world_body_m[1])))
    walk.run()
    # The walk ends as "stuck" (no +x progress for 60 s): long enough to see where it went.
    heading = np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))])
    moved = np.array([xs[-1] - xs[0], ys[-1] - ys[0]])
    assert moved @ heading > 0.2
    sideways = heading[0] * moved[1] - heading[1] * moved[0]
    assert abs(sideways) < 0.05 * np.linalg.norm(moved) + 0.01


@pytest.mark.slow
def test_cli_gait_parameters():
    r = blindhex("experiment", "--terrain", "flat", "--distance", "0.03", "--step-length", "0.04",
                 "--step-height", "0.03", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["success"] is True
    r = blindhex("experiment", "--terrain", "flat", "--step-length", "0.5")
    assert r.returncode == 2 and "step_length_m" in r.stderr
    r = blindhex("experiment", "--terrain", "flat", "--distance", "0.01", "--press-depth", "0", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["press_depth_m"] == 0.0
    r = blindhex("experiment", "--terrain", "flat", "--press-depth", "0.2")
    assert r.returncode == 2 and "press_depth_m" in r.stderr
    r = blindhex("experiment", "--terrain", "flat", "--distance", "0.01", "--gravity-lean", "0", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["gravity_lean"] == 0.0
    r = blindhex("experiment", "--terrain", "flat", "--gravity-lean", "2")
    assert r.returncode == 2 and "gravity_lean" in r.stderr


@pytest.mark.slow
def test_the_adaptive_gait_climbs_22_degrees_at_friction_half_only_levelling_gently():
    """On slope:22 at friction 0.5 (a static foot holds up to 26.6 deg) the feet slid back
    while the body levelled at flat-ground speed, a few cm each stance, and the walk
    stalled at 0.52 m. At the defaults (held to a tenth of g on a tilt, and 22 deg is in
    the steep-ground stance's band: gentler still, feet drawn in) it climbs the metre;
    brisk, with neither, it stalls as before (the squeeze alone takes it to 0.9 m)."""
    from dataclasses import replace

    from blindhex.experiment import default_config
    from tests.parallel import side_by_side, walk_result
    walk = {"terrain": "slope:22", "gait": "adaptive", "friction": 0.5}
    gentle, brisk = side_by_side(walk_result, [walk, {**walk, "cfg": replace(
        default_config("adaptive"), level_accel_tilt_deg=90.0, stance_squeeze_m=0.0)}])
    assert gentle.success and not gentle.slid, gentle
    assert not brisk.success and brisk.distance_m < 0.7, brisk
