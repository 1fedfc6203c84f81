"""The limits sweep: its scenarios, the success boundary, its outputs, the slid verdict,
and the same walks on a real local Dask cluster as in local worker processes."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from blindhex import suite, sweep
from blindhex.experiment import Result, Scorer, run_walk
from services.gait.config import default_config

BASE = Result(terrain="flat", gait="adaptive", seed=0, friction=0.5, success=True, distance_m=1.0,
              sim_time_s=100.0, wall_time_s=5.0, max_tilt_deg=1.0, min_support_legs=4, touchdowns=96,
              fell=False, stuck=False, slid=False, leg_steps=96, no_ground=0, budget_s=280.0, speed_m_s=0.01,
              real_time_factor=20.0, step_height_m=0.05, body_offset="auto", min_stability_margin_m=0.1,
              low_margin_fraction=0.0, max_foot_slip_m=0.007, attitude_error_deg=1.0)


def walk(deg: int, ok: bool, mu: float = 0.5, **kw) -> Result:
    return replace(BASE, terrain=sweep.slope_spec(deg), friction=mu, success=ok, stuck=not ok, **kw)


def test_scenarios_cover_the_issue_grid():
    s = sweep.scenarios("sweep")
    slopes = [x for x in s if x.terrain == "flat" or x.terrain.startswith("slope:")]
    assert len(slopes) == 15 * 4 and {x.friction for x in slopes} == {0.3, 0.5, 0.7, 0.9}
    assert {x.terrain for x in slopes} >= {"slope:-30", "flat", "slope:40"}
    assert [x.terrain for x in s if x.terrain.startswith("stairs:")] == [f"stairs:{r}" for r in range(1, 8)]
    assert [x.terrain for x in s if x.terrain.startswith("blocks:")] == [f"blocks:{h}:1" for h in range(2, 9)]
    jobs = sweep.sweep_jobs("sweep")
    assert len(jobs) == len(s) * 6 and {j.variant for j in jobs} == set(suite.SWEEP_VARIANTS)
    assert sweep.scenarios("slopes") == slopes
    with pytest.raises(ValueError, match="unknown sweep 'x'"):
        sweep.scenarios("x")


def test_boundary_is_the_edge_of_the_region_walked():
    rs = [walk(d, ok) for d, ok in [(-20, False), (-15, True), (-10, True), (0, True), (10, True),
                                   (20, False), (30, True)]]  # 30 ok but 20 not: the edge is 10
    rs.append(walk(30, True, mu=0.9))
    assert sweep.boundary(rs, "adaptive", 0.5) == (10, -15)
    assert sweep.boundary([walk(0, False), walk(10, True)], "adaptive", 0.5) == (None, None)
    assert sweep.boundary(rs, "regular", 0.5) == (None, None)
    assert sweep.static_foot_limit_deg(0.5) == pytest.approx(26.565, abs=1e-3)


def test_outputs_table_figure_and_results(tmp_path):
    rs = [walk(d, d < 25, mu) for mu in (0.3, 0.9) for d in (-10, 0, 10, 20, 30)]
    rs += [replace(BASE, terrain="stairs:3", success=False, stuck=True, distance_m=0.06, gait="regular",
                   step_height_m=0.02, body_offset="off", speed_m_s=0.0006),
           replace(BASE, terrain="blocks:4:1", pace_limit_m_s=0.0914, pace_fraction=0.1094)]
    table = sweep.write_outputs(rs, tmp_path, "test", 12.0, 2)
    assert "| 0.3 | 16.7 | 20 / -10 | - / - |" in table
    # each walk's pace, and its fraction of the physical limit where the result has one
    assert "| `stairs:3` | 0.5 | - | stuck 0.06 m, 0.1 cm/s |" in table
    assert "| `blocks:4:1` | 0.5 | **ok** 1.0 cm/s (11%) |" in table
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["wall_time_s"] == 12.0 and len(data["results"]) == len(rs)
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_the_seeds_suite_walks_each_scenario_over_its_seeds_with_and_without_the_press_the_lean_and_the_pace(tmp_path):
    s = sweep.scenarios("seeds")
    assert [(x.terrain, x.seed) for x in s if x.terrain.startswith("blocks:")] == [(f"blocks:4:{k}", k) for k in range(1, 11)]
    assert [(x.terrain, x.seed) for x in s if x.terrain == "stairs:3"] == [("stairs:3", k) for k in range(5)]
    jobs = sweep.sweep_jobs("seeds")
    assert len(jobs) == 4 * len(s)
    assert {j.variant for j in jobs} == {"adaptive", "adaptive press off", "adaptive lean off", "adaptive pace on"}
    pace_on = suite.VARIANTS["adaptive pace on"][1]
    assert (pace_on.legs_in_flight, pace_on.map_descent, pace_on.fast_swing) == ("auto", True, True)
    assert suite.variant_of(replace(BASE, legs_in_flight="auto", map_descent=True, fast_swing=True)) == "adaptive pace on"
    assert suite.variant_of(replace(BASE, legs_in_flight="auto")) == "adaptive"  # one mode alone is not the variant
    assert suite.VARIANTS["adaptive press off"][1].press_depth_m == 0.0
    assert suite.VARIANTS["adaptive lean off"][1].gravity_lean == 0.0
    off = replace(BASE, press_depth_m=0.0)
    assert suite.variant_of(BASE) == "adaptive" and suite.variant_of(off) == "adaptive press off"
    assert suite.variant_of(replace(BASE, gravity_lean=0.0)) == "adaptive lean off"
    rs = [replace(BASE, terrain=f"blocks:4:{k}", seed=k, attitude_error_deg=a, min_stability_margin_m=m,
                  low_margin_fraction=0.01) for k, a, m in ((1, 2.0, 0.01), (2, 4.0, -0.01), (3, 3.0, 0.02))]
    rs += [replace(off, terrain="blocks:4:1", seed=1, attitude_error_deg=6.0, min_stability_margin_m=-0.02,
                   low_margin_fraction=0.03, success=False, stuck=True)]
    table = sweep.write_outputs(rs, tmp_path, "test", 60.0, 2, name="seeds")
    assert "| `blocks:4 (fields 1-10)` | adaptive | 3/3 | 3.0 / 4.0 deg | 2/3 | 2/3 | 1.0 cm | 1.00 % | 100 s |" in table
    assert "| `blocks:4 (fields 1-10)` | adaptive press off | 0/1 | 6.0 / 6.0 deg | 0/1 | 0/1 | -2.0 cm | 3.00 % |" in table
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_the_hazards_suite_crosses_or_stops_safely_and_says_which(tmp_path):
    """Trenches, step-downs and the platform's edge, the adaptive gait one leg at a time and
    with its pace on; each walk's outcome judged from its margin and support too: a crossing
    or a refusal that dipped below 0 or to two feet is unsafe."""
    s = sweep.scenarios("hazards")
    assert [x.terrain for x in s if x.terrain.startswith("gap:")] == [f"gap:{w}" for w in sweep.HAZARD_TRENCHES_CM]
    assert sweep.HAZARD_PLATFORM in [x.terrain for x in s] and "stairs:-8" in [x.terrain for x in s]
    assert {j.variant for j in sweep.sweep_jobs("hazards")} == {"adaptive", "adaptive pace on"}
    pace = dict(legs_in_flight="auto", map_descent=True, fast_swing=True)
    refused = replace(BASE, terrain="gap:40", success=False, stop_reason="no_way_forward", distance_m=0.11,
                      min_stability_margin_m=0.02, min_support_legs=3)
    rs = [replace(BASE, terrain="gap:4", min_stability_margin_m=0.01, min_support_legs=3),
          replace(BASE, terrain="gap:4", min_stability_margin_m=-0.01, min_support_legs=3, **pace),
          replace(refused, terrain="gap:8"), replace(refused, terrain="gap:8", min_support_legs=2, **pace),
          replace(BASE, terrain="stairs:-5", success=False, stuck=True, stop_reason="stuck", distance_m=0.3,
                  min_stability_margin_m=0.03, min_support_legs=4),
          replace(BASE, terrain=sweep.HAZARD_PLATFORM, min_stability_margin_m=0.02, min_support_legs=3)]
    assert [sweep.safe_outcome(r) for r in rs] == ["crossed", "unsafe", "stopped safely", "unsafe", "short", "crossed"]
    assert sweep.hazard_x(rs[0]) == ("trench", 4.0) and sweep.hazard_x(rs[4]) == ("step down", 5.0)
    assert sweep.hazard_x(rs[5]) is None
    table = sweep.write_outputs(rs, tmp_path, "test", 60.0, 2, name="hazards")
    assert "| `gap:8` | **stopped safely**, no way forward, 0.11 m, margin +2.0 cm, support 3 | unsafe," in table
    assert "Crossed or stopped safely: 3 of 6." in table
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_the_randomized_suite_walks_twenty_robots_over_the_papers_terrains(tmp_path):
    """20 randomized robots (seeds 1-20) x the paper's nine terrains, the adaptive gait; a
    walk counts when it got there with the margin above 0 throughout; per robot its drawn
    figures; the curves against gear play and calibration error."""
    from blindhex import randomized
    jobs = sweep.sweep_jobs("randomized")
    assert len(jobs) == 180 and {j.randomize for j in jobs} == set(range(1, 21))
    assert {j.terrain for j in jobs} == set(suite.PAPER) and {j.variant for j in jobs} == {"adaptive"}
    assert all(j.seed == suite.seed_of(j.terrain) for j in jobs)
    rs = [replace(BASE, terrain=t, randomize=k, min_stability_margin_m=0.05 if (k, t) != (2, "stairs:3") else -0.01)
          for k in (1, 2) for t in ("flat", "stairs:3")]
    rs[0] = replace(rs[0], success=False, stuck=True, stop_reason="stuck")
    rs[3] = replace(rs[3], worst_margin={"t_s": 70.35, "x_m": 0.55, "phase": "press", "legs": "right_front",
                                         "feet_down": 2, "below_zero_for_s": 0.12})
    assert [randomized.walked_safely(r) for r in rs] == [False, True, True, False]
    table = sweep.write_outputs(rs, tmp_path, "test", 60.0, 2, name="randomized")
    assert "**2 of 4 (50%)**" in table and "| `stairs:3` | 1/2 | 2/2 | 1/2 | 2/2 | -1.0 cm |" in table
    drawn = randomized.robot_figures(2)
    assert f"| 2 | {drawn['backlash_deg']:.2f} deg | {drawn['calibration_rms_deg']:.2f} deg |" in table
    assert "`stairs:3` reached, margin -1.0 cm (press, 120 ms)" in table  # the gait's phase at the worst
    assert "`flat` stuck, margin +5.0 cm |" in table  # above 0: no phase said
    at_zero = replace(rs[3], min_stability_margin_m=-0.0)  # not above 0, so not safe: its phase is said
    assert not randomized.walked_safely(at_zero) and randomized.dip_phase(at_zero) == " (press, 120 ms)"
    assert "every ground contact of the legs" not in table  # results from before it: no line
    # A shin on an edge carried the robot at the worst moment: said, and counted in the legs' line.
    shin = replace(rs[3], min_margin_legs_m=0.02, worst_margin={**rs[3].worst_margin, "shins_down": 1})
    assert randomized.dip_phase(shin) == " (press, 120 ms, 1 shin down)"
    legs = randomized.legs_lines([replace(r, min_margin_legs_m=r.min_stability_margin_m) for r in rs[:3]] + [shin])
    assert "3 of 4 walked safely; of the 1 walks that reached the distance with the feet's margin at 0 or below, " \
           "1 kept it above 0" in legs[1]
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert json.loads((tmp_path / "results.json").read_text())["results"][1]["randomize"] == 1


def test_the_randomized_sway_suite_walks_the_same_robots_with_sway_rough(tmp_path):
    """The same 180 walks, the gait with --sway rough; its results say so, its table too."""
    plain, swayed = sweep.sweep_jobs("randomized"), sweep.sweep_jobs("randomized-sway")
    assert [replace(j, variant="adaptive") for j in swayed] == plain
    assert {j.variant for j in swayed} == {"adaptive sway rough"}
    assert suite.VARIANTS["adaptive sway rough"][1].sway == "rough"
    guarded = sweep.sweep_jobs("randomized-guard")  # and the level guard and touchdown by load on
    assert [replace(j, variant="adaptive") for j in guarded] == plain
    name = "adaptive sway rough level guard touchdown load"
    cfg = suite.VARIANTS[name][1]
    assert {j.variant for j in guarded} == {name} and cfg.sway == "rough" and cfg.level_guard and cfg.touchdown_load
    r = replace(BASE, terrain="flat", randomize=1, sway="rough", min_stability_margin_m=0.05)
    assert suite.variant_of(r) == "adaptive sway rough" and suite.variant_of(replace(r, sway="off")) == "adaptive"
    assert suite.variant_of(replace(r, level_guard=True)) == "adaptive sway rough level guard"
    assert suite.variant_of(replace(r, level_guard=True, touchdown_load=True)) == name
    table = sweep.write_outputs([r], tmp_path, "test", 60.0, 2, name="randomized-sway")
    assert "Gait: `adaptive sway rough`." in table and "**1 of 1 (100%)**" in table
    assert "support hold" not in table  # results from before the holds were kept: no line
    flicker = replace(r, randomize=2, min_stability_margin_m=0.01, min_margin_by_hold_m={"0": -0.02, "50": 0.01})
    table = sweep.write_outputs([r, flicker], tmp_path, "test", 60.0, 2, name="randomized-sway")
    assert "against the support hold" in table and "of 1: 0 ms: 0, **50 ms: 1**." in table


def test_a_walk_says_why_it_stopped():
    """`stop_reason`: null on success, else the one reason, the gait's refusal first; a
    result recorded before the field says it from its flags, as the tables do."""
    from blindhex.experiment import STOP_REASONS, stop_reason_of
    assert stop_reason_of(True, False, False, False) is None
    assert stop_reason_of(False, True, False, False) == "slid"
    assert stop_reason_of(False, False, True, True) == "fell"
    assert stop_reason_of(False, False, False, True) == "stuck"
    assert stop_reason_of(False, False, False, False) == "out_of_time"
    assert stop_reason_of(False, False, False, True, no_way_forward=True) == "no_way_forward"
    assert stop_reason_of(True, False, False, False, no_way_forward=True) is None
    assert {stop_reason_of(*f) for f in ((0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1), (0, 0, 0, 0))} \
        | {stop_reason_of(False, False, False, False, True)} == set(STOP_REASONS)
    old = replace(BASE, success=False, stuck=True, stop_reason=None)
    assert suite.verdict(old) == "stuck" and suite.verdict(replace(BASE, success=False)) == "out of time"

    s = Scorer(1.0, stand_time_s=0.0, budget_s=5.0)  # a robot that stands still until its budget runs out
    s.start(0.0)
    t = 0.0
    while not s.observe(t, np.array([0.0, 0.0, 0.1]), np.eye(3), 6, 0.0):
        t += 0.01
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    assert r.stop_reason == "out_of_time" and r.to_json()["stop_reason"] == "out_of_time"
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    tipped = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90 degrees about x
    assert s.observe(0.0, np.array([0.0, 0.0, 0.1]), tipped, 2, 0.0)
    assert s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive")).stop_reason == "fell"


def test_the_min_margin_is_kept_at_each_support_hold():
    """A foot off the ground for 30 ms still counts in the polygon at the verdict's hold
    (SUPPORT_HOLD_S, 50 ms) and longer, not at 0 or 20 ms: there the centre of gravity,
    off towards that foot, is outside the other feet's polygon."""
    from blindhex.experiment import SUPPORT_HOLD_S, SUPPORT_HOLDS_S
    feet = np.array([[0.1, 0.1, 0.0], [0.1, -0.1, 0.0], [-0.1, 0.1, 0.0], [-0.1, -0.1, 0.0],
                     [0.25, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    cog = np.array([0.12, 0.0, 0.1])  # inside the six feet, outside the four without feet[4]
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    for k in range(100):
        t = 0.5 + k * 0.01
        on = np.ones(6, dtype=bool)
        on[4] = not (60 <= k < 63)  # off for three control periods
        s.observe(t, np.array([0.0, 0.0, 0.1]), np.eye(3), int(on.sum()), 0.0, cog=cog, feet=feet, contact=on)
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    by = r.min_margin_by_hold_m
    assert by is not None and list(by) == [f"{h * 1000:g}" for h in SUPPORT_HOLDS_S]
    assert by["0"] < 0 and by["20"] < 0 and by["50"] > 0 and by["100"] > 0
    assert by[f"{SUPPORT_HOLD_S * 1000:g}"] == r.min_stability_margin_m
    assert by["0"] == pytest.approx(-0.02, abs=1e-9)  # 2 cm beyond the four feet's edge at x = 0.1


def test_the_worst_moment_says_when_where_and_in_which_phase():
    """Foot 4 off the ground for 100 ms (past the 50 ms hold) while the gait says it swings
    the left rear leg: the worst margin is in that episode, at its time and place, with
    five feet down, the margin below 0 for the 50 ms the hold no longer covers
    it; a second, shallower dip later adds to the time below 0 but is not the worst."""
    feet = np.array([[0.1, 0.1, 0.0], [0.1, -0.1, 0.0], [-0.1, 0.1, 0.0], [-0.1, -0.1, 0.0],
                     [0.25, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    for k in range(200):
        t = 0.5 + k * 0.01
        s.phase, s.legs = ("swing", "left_rear") if 50 <= k < 60 else ("level", "left_front")
        on = np.ones(6, dtype=bool)
        on[4] = not (50 <= k < 60 or 120 <= k < 127)
        cog = np.array([0.12 if k < 100 else 0.105, 0.0, 0.1])  # the second dip: 0.5 cm out, not 2
        s.observe(t, np.array([k * 0.001, 0.0, 0.1]), np.eye(3), int(on.sum()), 0.0, cog=cog, feet=feet,
                  contact=on)
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    w = r.worst_margin
    assert r.min_stability_margin_m == pytest.approx(-0.02, abs=1e-9)
    assert w is not None and w["phase"] == "swing" and w["legs"] == "left_rear" and w["feet_down"] == 5
    assert 0.5 + 55 * 0.01 <= w["t_s"] <= 0.5 + 59 * 0.01 + 1e-9
    assert w["x_m"] == pytest.approx(round(w["t_s"] - 0.5, 3) / 10, abs=1e-3)
    assert w["below_zero_for_s"] == pytest.approx(0.05, abs=1e-6)  # 5 samples past the hold
    assert r.below_zero_s == pytest.approx(0.05 + 0.02, abs=1e-6)  # and 2 of the second dip's
    assert r.dip == w


def test_a_walk_that_never_dips_has_a_worst_moment_above_zero():
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    feet = np.array([[0.1, 0.1, 0.0], [0.1, -0.1, 0.0], [-0.1, 0.1, 0.0], [-0.1, -0.1, 0.0],
                     [0.25, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    for k in range(100):
        s.observe(0.5 + k * 0.01, np.zeros(3), np.eye(3), 6, 0.0, cog=np.array([0.0, 0.0, 0.1]), feet=feet,
                  contact=np.ones(6, dtype=bool))
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    assert r.min_stability_margin_m > 0 and r.below_zero_s == 0.0
    assert r.worst_margin is not None and r.worst_margin["below_zero_for_s"] == 0.0
    assert r.dip is None  # nothing to report: the margin stayed above 0
    assert r.min_margin_legs_m is None  # the truth gave no shins
    assert replace(r, min_stability_margin_m=0.0).dip == r.worst_margin  # -0.0 cm is no safe walk


def test_a_shin_on_the_ground_counts_in_the_legs_margin_not_the_verdict():
    """Foot 4 off the ground for 100 ms while leg 4's shin rests on an edge beyond the CoG:
    the verdict's margin (the feet's polygon) goes 2 cm below 0, the margin over every
    ground contact of the legs stays above it, and the worst moment says a shin was down."""
    feet = np.array([[0.1, 0.1, 0.0], [0.1, -0.1, 0.0], [-0.1, 0.1, 0.0], [-0.1, -0.1, 0.0],
                     [0.25, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    for k in range(200):
        on = np.ones(6, dtype=bool)
        on[4] = not 50 <= k < 60
        shins: list[list[float] | None] = [None] * 6
        if 50 <= k < 60:
            shins[4] = [0.2, 0.0, 0.01]
        s.observe(0.5 + k * 0.01, np.zeros(3), np.eye(3), int(on.sum()), 0.0, cog=np.array([0.12, 0.0, 0.1]),
                  feet=feet, contact=on, shins=shins)
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    assert r.min_stability_margin_m == pytest.approx(-0.02, abs=1e-9)
    assert r.min_margin_legs_m is not None and r.min_margin_legs_m > 0
    assert r.dip is not None and r.dip["shins_down"] == 1 and r.dip["feet_down"] == 5
    # The shin lifted while the foot stays off: past the hold it no longer counts.
    s = Scorer(1.0, stand_time_s=0.0)
    s.start(0.0)
    for k in range(200):
        on = np.ones(6, dtype=bool)
        on[4] = not 50 <= k < 90
        shins = [None] * 6
        if 50 <= k < 60:
            shins[4] = [0.2, 0.0, 0.01]
        s.observe(0.5 + k * 0.01, np.zeros(3), np.eye(3), int(on.sum()), 0.0, cog=np.array([0.12, 0.0, 0.1]),
                  feet=feet, contact=on, shins=shins)
    r = s.result("flat", "adaptive", 0, 0.5, 1.0, 0, 0, 0, default_config("adaptive"))
    assert r.min_margin_legs_m == pytest.approx(-0.02, abs=1e-9) == r.min_stability_margin_m


def test_getting_there_by_sliding_is_no_success():
    """The scorer calls a walk slid where the feet in contact carried the body more than
    SLID_FRACTION of the way, whatever the gait: a fast tripod's few long steps are a
    walk, many steps with the feet sliding along the ground are not."""
    from blindhex.experiment import SLID_FRACTION
    offsets = np.array([[0.12, 0.1], [0.0, 0.14], [-0.12, 0.1], [0.12, -0.1], [0.0, -0.14], [-0.12, -0.1]])
    tripods = np.array([0, 1, 0, 1, 0, 1])

    def score(toboggan: bool, leg_steps: int) -> Result:
        s = Scorer(1.0, stand_time_s=1.0)
        s.start(0.0)
        t, feet = 0.0, np.c_[offsets, np.zeros(6)]
        while True:
            x = t / 20
            if toboggan:  # every foot on the ground, moving with the body
                on = np.ones(6, dtype=bool)
                feet[:, 0] = x + offsets[:, 0]
            else:         # tripods take turns: 0.25 s in the air, each stance foot stays put
                swinging = int(t / 0.25) % 2
                on = tripods != swinging
                feet[~on, 0] = x + 0.03 + offsets[~on, 0]
            if s.observe(t, np.array([x, 0.0, 0.1]), np.eye(3), int(on.sum()), 0.0, feet=feet.copy(), contact=on):
                break
            t += 0.01
        return s.result("slope:-30", "adaptive", 0, 0.3, 1.0, 0, leg_steps, 0, default_config("adaptive"))
    tobogganed, walked = score(True, leg_steps=200), score(False, leg_steps=20)
    assert tobogganed.slid and not tobogganed.success and suite.verdict(tobogganed) == "slid"
    assert tobogganed.stop_reason == "slid" and walked.stop_reason is None
    assert tobogganed.slide_m > SLID_FRACTION * tobogganed.distance_m
    assert walked.success and not walked.slid and abs(walked.slide_m) < 0.01


@pytest.mark.slow
def test_a_dask_cluster_walks_what_local_workers_walk():
    """Two short walks on a real local Dask cluster (two worker processes) and on this
    machine's process pool: the same results, deterministic for a seed."""
    distributed = pytest.importorskip("distributed")
    todo = [suite.Job("flat", "adaptive", 0, 0.03, 0.5), suite.Job("stairs:3", "regular", 0, 0.03, 0.5)]
    lines: list[str] = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        on_cluster = suite.run_jobs(todo, cluster=cluster.scheduler_address, progress=lines.append)
    local = suite.run_jobs(todo, jobs=2, progress=lambda _: None)
    strip = lambda r: {k: v for k, v in r.to_json().items() if k not in ("wall_time_s", "real_time_factor")}  # noqa: E731
    assert [strip(r) for r, _ in on_cluster] == [strip(r) for r, _ in local]
    assert len(lines) == 2 and all(line.startswith("[  ") for line in lines)


def test_a_cluster_that_is_not_there_is_a_clear_error(monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(suite, "CLUSTER_CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(ValueError, match="could not reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
        suite.run_jobs([suite.Job("flat", "adaptive", 0, 0.03, 0.5)], cluster="tcp://127.0.0.1:9")


def blindhex(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "blindhex.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_sweep_cli_refuses_its_own_parameters():
    r = blindhex("experiment", "--suite", "slopes", "--friction", "0.4")
    assert r.returncode == 2 and "walks its own frictions (0.3, 0.5, 0.7, 0.9); drop --friction" in r.stderr
    r = blindhex("experiment", "--suite", "seeds", "--friction", "0.4")
    assert r.returncode == 2 and "the seeds suite walks its own frictions (0.5); drop --friction" in r.stderr
    r = blindhex("experiment", "--suite", "nope")
    assert r.returncode == 2 and "unknown suite 'nope'" in r.stderr and "sweep" in r.stderr
    r = blindhex("experiment", "--terrain", "flat", "--cluster", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and "--cluster runs a suite's walks" in r.stderr


def test_a_real_walk_is_not_slid():
    res, _ = run_walk("flat", "regular", distance_m=0.05, seed=0)
    assert res.success and not res.slid


def test_a_walk_the_gait_refuses_ends_as_no_way_forward():
    """`gap:40`: the front foot finds no ground ahead; the gait refuses, and the walk ends
    there as no_way_forward (not stuck, not out of time), every foot down."""
    r, trace = run_walk("gap:40", "adaptive", 1.0, 0)
    assert r.stop_reason == "no_way_forward" and suite.verdict(r) == "no way forward"
    assert not r.success and not r.stuck and not r.fell and r.distance_m < 0.3
    assert r.sim_time_s < 40.0 and trace.support[-1] == 6
