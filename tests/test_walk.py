"""End-to-end: short walks in simulation, scored by ground truth; determinism; the CLI."""

import json
import subprocess
import sys

import pytest

from blindhex.experiment import run_walk

KEYS = {"terrain", "gait", "seed", "success", "distance_m", "sim_time_s", "wall_time_s",
        "max_tilt_deg", "min_support_legs", "touchdowns", "fell"}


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


def test_cli_json_contract():
    r = blindhex("experiment", "--terrain", "flat", "--gait", "adaptive", "--distance", "0.03",
                 "--seed", "2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert KEYS <= set(out)
    assert out["terrain"] == "flat" and out["gait"] == "adaptive" and out["seed"] == 2
    assert out["success"] is True and out["fell"] is False
    assert "progress" in r.stderr  # progress goes to stderr, JSON stays last on stdout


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


def test_suite_outputs_table_figure_and_results(tmp_path):
    """The suite's writer on two short real walks: table, figure and raw results."""
    from blindhex.suite import write_outputs

    runs = [run_walk("flat", g, distance_m=0.02, seed=0) for g in ("adaptive", "regular")]
    runs.append(run_walk("flat", "regular", distance_m=0.02, seed=0, friction=0.3))
    table = write_outputs(runs, tmp_path, "test")
    assert "| `flat` | **success**" in table and "`flat mu=0.3`" in table and "ratio" in table
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["results"]) == 3 and "flat mu=0.3/regular" in data["traces"]
    png = (tmp_path / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
