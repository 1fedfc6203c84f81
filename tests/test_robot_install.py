"""The robot computer's install: the wheel with the core dependencies only (`[robot]`),
in a fresh venv. No MuJoCo, Rerun or matplotlib there; what needs them says which extra
to install; and the robot side runs against a plain Protocol 1.0 bus with no physics
(`dxl emulate`): `dxl scan` finds every servo, and `servo-bridge --backend dynamixel`
starts, holds and sits down.

pip installs from the package registry (or its cache) under requirements.lock's pins."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot import ax12a, load_robot
from schemas import ServoState
from schemas.topics import SERVO_STATE
from services_helpers import accepts, free_endpoint, peer, wait_for

pytestmark = pytest.mark.slow  # builds a wheel and a venv, and starts processes

ROOT = Path(__file__).resolve().parents[1]
ROBOT = load_robot()
SOURCES = ("blindhex", "robot", "schemas", "services", "pyproject.toml", "README.md", "LICENSE")


def run(*cmd: str | Path, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def robot_venv(tmp_path_factory) -> Path:
    """A venv holding blindhex[robot] from a wheel built from this checkout: its bin/."""
    tmp = tmp_path_factory.mktemp("robot-install")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:  # a copy, so that the build leaves nothing in the checkout
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy)(ROOT / name, src / name)
    build = run(sys.executable, "-c", f"from setuptools import build_meta; print(build_meta.build_wheel({str(tmp)!r}))",
                cwd=src)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel = tmp / build.stdout.strip().splitlines()[-1]
    run(sys.executable, "-m", "venv", tmp / "venv").check_returncode()
    bin_ = tmp / "venv" / "bin"
    pip = run(bin_ / "python", "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
              "-c", ROOT / "requirements.lock", f"{wheel}[robot]")
    assert pip.returncode == 0, pip.stderr[-3000:]
    return bin_


def test_the_robot_install_has_no_simulator_viewer_or_plots(robot_venv):
    for module in ("mujoco", "rerun", "matplotlib", "dask", "psutil"):
        r = run(robot_venv / "python", "-c", f"import {module}")
        assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr, f"{module} is in the robot install"
    r = run(robot_venv / "python", "-c", "import blindhex, services.gait, services.servo_bridge.dynamixel_backend")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("argv, extra", [
    (("up",), "sim"), (("servo-bridge",), "sim"), (("experiment", "--terrain", "flat"), "sim"),
    (("dxl", "emulate", "--sim"), "sim"), (("demo",), "sim"),
    (("up", "--backend", "dynamixel", "--port", "/dev/null", "--view"), "viewer"),
    (("logger", "view", "x.mcap"), "viewer"),
], ids=lambda v: " ".join(v) if isinstance(v, tuple) else v)
def test_what_needs_an_extra_names_it(robot_venv, argv, extra, tmp_path):
    r = run(robot_venv / "blindhex", *argv, timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"add the {extra} extra (pip install -e '.[{extra}]'" in lines[0], r.stderr


def test_the_robot_side_runs_on_a_plain_bus_with_no_physics(robot_venv, tmp_path):
    port_file = tmp_path / "port"
    emu = subprocess.Popen([robot_venv / "blindhex", "dxl", "emulate", "--port-file", str(port_file)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bridge = None
    try:
        wait_for(lambda: port_file.exists() and port_file.read_text().endswith("\n"), 30, "the emulator's port")
        port = port_file.read_text().strip()
        scan = run(robot_venv / "blindhex", "dxl", "scan", "--port", port, "--json", "--last", "20",
                   "--latency-ms", "2", timeout=120)
        assert scan.returncode == 0, scan.stderr
        found = json.loads(scan.stdout.strip().splitlines()[-1])
        assert [s["id"] for s in found["servos"]] == sorted(int(i) for i in ROBOT.servo_ids)

        ep = free_endpoint()
        bridge = subprocess.Popen([robot_venv / "blindhex", "servo-bridge", "--backend", "dynamixel", "--port", port,
                                   "--latency-ms", "2", "--rate-hz", "50", "--zenoh-listen", ep, "--no-scouting"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=dict(os.environ, PYTHONUNBUFFERED="1"))
        wait_for(lambda: bridge.poll() is not None or accepts(ep), 30, "the bridge listening")
        t = peer(ep)
        try:
            states: list[ServoState] = []
            t.subscribe(SERVO_STATE, states.append)
            wait_for(lambda: len(states) >= 50, 30, "servo states from the bus")
            first, last = states[10], states[-1]
            assert first.position_ticks == last.position_ticks  # held where it was, with no command
        finally:
            t.close()
        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(30) == 0
        err = bridge.stderr.read() if bridge.stderr else ""
        assert ", torque on" in err.split("started 18 servos")[1].splitlines()[0] and "sat down, torque off" in err, err
        # What the bus holds now, read back through the SDK: the sit-down pose, torque off.
        femur = int(ROBOT.servo_ids[1])  # the left front femur
        sit = int(ax12a.angle_to_ticks(np.array([ROBOT.sit_femur_rad]), ROBOT.directions[1:2],
                                       ROBOT.zero_offsets_rad[1:2])[0])
        for register, want in (("Torque_Enable", 0), ("Goal_Position", sit)):
            r = run(robot_venv / "blindhex", "dxl", "read", "--port", port, "--latency-ms", "2", str(femur), register,
                    timeout=60)
            assert r.returncode == 0 and int(r.stdout.split()[-1]) == want, (register, r.stdout, r.stderr)
    finally:
        for p in (bridge, emu):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGKILL if p is bridge else signal.SIGINT)
                p.wait(10)


def test_up_on_hardware_with_the_operator_commands_and_a_recording(robot_venv, tmp_path):
    """The robot computer's whole side, from the core install: `up --backend dynamixel
    --boot --record` on the emulated bus (no physics), `status` from another process,
    `drive` standing the robot up, `estop` and its release; the recording read back."""
    port_file, record = tmp_path / "port", tmp_path / "run.mcap"
    bh = robot_venv / "blindhex"
    emu = subprocess.Popen([bh, "dxl", "emulate", "--port-file", str(port_file)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    up = None
    try:
        wait_for(lambda: port_file.exists() and port_file.read_text().endswith("\n"), 30, "the emulator's port")
        ep = free_endpoint()
        up = subprocess.Popen([bh, "up", "--backend", "dynamixel", "--port", port_file.read_text().strip(),
                               "--latency-ms", "2", "--boot", "--log-dir", "-", "--record", str(record), "--zenoh-listen", ep,
                               "--no-scouting"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_for(lambda: up.poll() is not None or accepts(ep), 30, "up's router")
        client = ("--zenoh-connect", ep, "--no-scouting")
        wait_for(lambda: all(s in run(bh, "status", *client, "--duration", "0.5", timeout=60).stdout
                             for s in ("gait", "leveling", "servo_bridge")), 60, "every service up")
        for argv in (("drive", "--mode", "stand", "--for", "1"), ("estop",), ("estop", "--release")):
            r = run(bh, *argv, *client, timeout=60)
            assert r.returncode == 0, (argv, r.stdout + r.stderr)
        up.send_signal(signal.SIGTERM)
        out, err = up.communicate(timeout=60)
        assert up.returncode == 0, err
    finally:
        for p in (up, emu):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGKILL if p is up else signal.SIGINT)
                p.wait(10)
    assert "sat down, torque off" in err
    from services.logger.mcap_io import read
    keys = {m.key.removeprefix("hexapod/phantomx/") for m in read(record)}
    assert {"servo/state", "servo/command", "gait/status", "bridge/safety", "cmd/walk", "cmd/estop"} <= keys, keys
