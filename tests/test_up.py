"""`blindhex up`, `blindhex status` and `experiment --distributed`, as a user runs them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import psutil
import pytest

from blindhex.distributed import run_distributed
from blindhex.experiment import run_walk
from services_helpers import free_endpoint, peer, start, wait_for


def up(*extra: str, endpoint: str) -> subprocess.Popen:
    return start("up", "--terrain", "flat", "--gait", "adaptive", "--lockstep", *extra, endpoint=endpoint)


@pytest.mark.slow
def test_up_publishes_to_any_peer_and_stops_on_sigterm():
    ep = free_endpoint()
    proc = up(endpoint=ep)
    t = peer(ep)  # scouting off, explicit endpoint: what the interface promises
    keys: dict[str, int] = {}
    t.subscribe_raw("hexapod/phantomx/**", lambda r: keys.__setitem__(r.key, keys.get(r.key, 0) + 1))
    try:
        wait_for(lambda: {"servo_bridge", "gait", "leveling", "up"} <= set(t.alive(0.3)), 20, "all services alive")
        wait_for(lambda: keys.get("hexapod/phantomx/servo/command", 0) > 50, 20, "commands flowing")
        assert {"hexapod/phantomx/servo/state", "hexapod/phantomx/sim/truth",
                "hexapod/phantomx/gait/status", "hexapod/phantomx/gait/feet"} <= set(keys)
        st = subprocess.run([sys.executable, "-m", "blindhex.cli", "status", "--zenoh-connect", ep,
                             "--no-scouting", "--duration", "1"], capture_output=True, text=True, timeout=30)
        assert st.returncode == 0, st.stderr
        for s in ("servo_bridge", "gait", "leveling", "up"):
            assert f"  {s}" in st.stdout
        assert "hexapod/phantomx/servo/state" in st.stdout and "ServoState" in st.stdout and "Hz" in st.stdout
        children = psutil.Process(proc.pid).children()
        assert len(children) == 3
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(10)
        out, err = proc.communicate()
    assert code == 0, err
    assert "walked" in out and "adaptive" in out  # the live status line
    assert "servo_bridge 0" in err and "gait 0" in err and "leveling 0" in err
    assert not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE for c in children)
    wait_for(lambda: t.alive(0.3) == [], 5, "liveliness tokens gone")
    t.close()


@pytest.mark.slow
def test_up_stops_everything_when_a_child_dies():
    ep = free_endpoint()
    proc = up(endpoint=ep)
    t = peer(ep)
    try:
        wait_for(lambda: {"servo_bridge", "gait", "leveling"} <= set(t.alive(0.3)), 20, "all services alive")
        gait = next(c for c in psutil.Process(proc.pid).children() if "gait" in c.cmdline())
        others = [c for c in psutil.Process(proc.pid).children() if c.pid != gait.pid]
        gait.send_signal(signal.SIGKILL)
        code = proc.wait(15)
        _, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
        t.close()
    assert code == 1
    assert "gait exited with code -9; stopping everything" in err
    assert all(not c.is_running() or c.status() == psutil.STATUS_ZOMBIE for c in others)


@pytest.mark.slow
def test_distributed_matches_in_process():
    """Same seed, lockstep, the same step settings (not the defaults: the gait service
    must get them): the same walk, through three processes and a router."""
    from services.gait import GaitConfig
    cfg = GaitConfig(step_length_m=0.05, step_height_m=0.045)
    a, _ = run_walk("stairs:3", "adaptive", 0.25, seed=4, cfg=cfg)
    b, _ = run_distributed("stairs:3", "adaptive", 0.25, seed=4, cfg=cfg)
    assert a.success == b.success and a.touchdowns == b.touchdowns
    assert abs(a.distance_m - b.distance_m) < 0.01
    assert (a.sim_time_s, a.max_tilt_deg, a.min_support_legs) == (b.sim_time_s, b.max_tilt_deg, b.min_support_legs)


@pytest.mark.slow
def test_cli_distributed_json():
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "experiment", "--terrain", "flat", "--gait", "regular",
                        "--distance", "0.03", "--distributed", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["success"] is True and out["gait"] == "regular"


@pytest.mark.parametrize("path, mode", [("config/robot-router.json5", "router"),
                                        ("config/laptop-client.json5", "client")])
def test_example_configs_keep_their_mode(path, mode):
    from pathlib import Path

    from blindhex.services_cli import config_listen
    from services.transport import ZenohOptions
    root = Path(__file__).resolve().parent.parent
    cfg = ZenohOptions(config_file=str(root / path)).config()
    assert json.loads(cfg.get_json("mode")) == mode
    assert json.loads(ZenohOptions(mode="peer", config_file=str(root / path)).config().get_json("mode")) == "peer"
    if mode == "router":
        assert config_listen(str(root / path)) == ("tcp/0.0.0.0:7447",)


@pytest.mark.slow
def test_port_in_use_is_a_clear_error():
    ep = free_endpoint()
    first = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "leveling", "--zenoh-listen", ep, "--no-scouting"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t = peer(ep)
    try:
        wait_for(lambda: "leveling" in t.alive(0.3), 10, "first leveling up")
        r = subprocess.run([sys.executable, "-m", "blindhex.cli", "leveling", "--zenoh-listen", ep, "--no-scouting"],
                           capture_output=True, text=True, timeout=30)
    finally:
        t.close()
        first.send_signal(signal.SIGTERM)
        first.wait(5)
    assert r.returncode == 2  # a resource that is not there: the error contract (tests/test_cli_errors.py)
    assert "cannot open a zenoh session" in r.stderr and ep in r.stderr and "port in use" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_step_flags_round_trip_and_a_suite_refuses_them():
    import argparse
    import math

    from services.gait import GaitConfig
    from services.gait.config import add_step_args, step_argv, step_config
    p = argparse.ArgumentParser()
    add_step_args(p)
    for cfg in (GaitConfig(step_length_m=0.045, step_height_m=0.03, direction_rad=math.radians(30)),
                GaitConfig(body_offset_mode="manual", body_offset_m=0.015),
                GaitConfig(body_offset_mode="off"), GaitConfig(press_depth_m=0.0, gravity_lean=0.0)):
        back = step_config(p.parse_args(step_argv(cfg)))
        assert (back.press_depth_m, back.gravity_lean) == (cfg.press_depth_m, cfg.gravity_lean)
        assert (back.step_length_m, back.step_height_m) == (cfg.step_length_m, cfg.step_height_m)
        assert (back.body_offset_mode, back.body_offset_m) == (cfg.body_offset_mode, cfg.body_offset_m)
        assert math.isclose(back.direction_rad, cfg.direction_rad)
    # Left out, each flag takes the gait's own default: the regular baseline's minimal lift.
    assert step_config(p.parse_args([]), "regular").step_height_m == 0.02
    assert step_config(p.parse_args([]), "adaptive") == GaitConfig()
    with pytest.raises(ValueError, match="step_length_m must be within"):
        step_config(p.parse_args(["--step-length", "0.5"]))
    with pytest.raises(ValueError, match="step settings only"):  # before any process starts
        run_distributed("flat", "adaptive", 0.1, cfg=GaitConfig(descend_speed_m_s=0.2))
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "experiment", "--suite", "quick", "--step-length", "0.04"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "a suite walks each gait's defaults; drop --step-length" in r.stderr


@pytest.mark.slow
def test_a_sigkilled_up_takes_its_children_with_it():
    """No orphans: `up` SIGKILLed (no chance to stop anyone) and every service it started
    stops within its own stop time (PR_SET_PDEATHSIG: each gets a SIGTERM)."""
    import time
    ep = free_endpoint()
    proc = up(endpoint=ep)
    t = peer(ep)
    try:
        wait_for(lambda: {"servo_bridge", "gait", "leveling"} <= set(t.alive(0.3)), 20, "all services alive")
        children = psutil.Process(proc.pid).children()
        assert len(children) == 3
        proc.kill()
        proc.wait(5)
        killed = time.monotonic()
        gone, alive = psutil.wait_procs(children, timeout=15)
        print(f"children gone {time.monotonic() - killed:.2f} s after up was killed")
        took = time.monotonic() - killed
    finally:
        t.close()
        for c in psutil.Process().children(recursive=True):
            if c.pid != proc.pid:
                c.kill()
    assert not alive, [c.cmdline() for c in alive]
    # 1.3-1.9 s alone on this machine; a service closing its zenoh session while the link
    # to the dead router is torn down can take several seconds more under load.
    assert took < 12.0 and len(gone) == 3  # (their exit codes go to init: they are not ours)


def test_a_robot_file_path_names_the_keys_by_the_robot_in_it(tmp_path):
    """`up --robot PATH` (a calibrated robot file kept outside the install) hands the path
    to its children and keys its own router by the robot's name, as the services do."""
    from blindhex.launch import ServiceSet
    from robot.description import robot_file
    path = tmp_path / "calibrated.toml"
    path.write_text(robot_file("phantomx").read_text())
    services = ServiceSet(robot=str(path), endpoints=(free_endpoint(),), log_dir=tmp_path)
    router = services.open_router()
    try:
        assert router.robot == "phantomx"
        bridge = next(c for c in services.plan() if c.name == "servo_bridge")
        assert bridge.argv[bridge.argv.index("--robot") + 1] == str(path)
    finally:
        services.finish()
