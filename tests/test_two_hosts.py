"""Robot computer and laptop as two network namespaces joined by a veth pair: the robot
side runs `blindhex up` (router, servo bridge, gait, leveling), the laptop side a zenoh
client. Messages cross, the link is cut for 3 s, and the flow resumes with nothing
restarted. Needs root and iproute2 (CI runs as root here); skipped otherwise."""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

HERE = Path(__file__).parent
ROBOT_IP, LAPTOP_IP = "10.77.0.1", "10.77.0.2"  # addresses inside this test's own namespaces only


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def netns_available() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    r = subprocess.run(["ip", "netns", "add", "bh_probe"], capture_output=True)
    subprocess.run(["ip", "netns", "del", "bh_probe"], capture_output=True)
    return r.returncode == 0


pytestmark = [pytest.mark.slow,  # every test here starts processes
              pytest.mark.skipif(not netns_available(), reason="needs root and ip netns")]


@pytest.fixture
def hosts():
    tag = str(os.getpid())
    robot, laptop = f"bh_robot_{tag}", f"bh_laptop_{tag}"
    vr, vl = f"bhr{tag}"[:15], f"bhl{tag}"[:15]
    sh("ip", "netns", "add", robot)
    sh("ip", "netns", "add", laptop)
    try:
        sh("ip", "link", "add", vr, "type", "veth", "peer", "name", vl)
        sh("ip", "link", "set", vr, "netns", robot)
        sh("ip", "link", "set", vl, "netns", laptop)
        for ns, dev, ip in ((robot, vr, ROBOT_IP), (laptop, vl, LAPTOP_IP)):
            sh("ip", "-n", ns, "addr", "add", f"{ip}/30", "dev", dev)
            sh("ip", "-n", ns, "link", "set", dev, "up")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield robot, laptop, vl
    finally:
        subprocess.run(["ip", "netns", "del", robot], capture_output=True)
        subprocess.run(["ip", "netns", "del", laptop], capture_output=True)


def test_messages_cross_survive_a_cut_link_and_resume(hosts):
    robot, laptop, laptop_dev = hosts
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    endpoint = f"tcp/{ROBOT_IP}:7447"
    up = subprocess.Popen(["ip", "netns", "exec", robot, sys.executable, "-m", "blindhex.cli", "up",
                           "--terrain", "flat", "--realtime", "--zenoh-listen", endpoint, "--no-scouting"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    listener = None
    try:
        listener = subprocess.Popen(["ip", "netns", "exec", laptop, sys.executable, str(HERE / "laptop_listener.py"),
                                     endpoint, "10"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        assert json.loads(listener.stdout.readline())["ready"]  # the robot's states reach the laptop
        robot_pids = sorted(c.pid for c in psutil.Process(up.pid).children(recursive=True))
        time.sleep(3.0)
        sh("ip", "-n", laptop, "link", "set", laptop_dev, "down")   # cut at t ~ 3 s
        time.sleep(3.0)
        sh("ip", "-n", laptop, "link", "set", laptop_dev, "up")     # back at t ~ 6 s
        out, err = listener.communicate(timeout=30)
        buckets = json.loads(out.strip().splitlines()[-1])["buckets"]
        assert listener.returncode == 0, err
        assert sorted(c.pid for c in psutil.Process(up.pid).children(recursive=True)) == robot_pids
        assert up.poll() is None  # nothing restarted, nothing died
    finally:
        if listener is not None and listener.poll() is None:
            listener.kill()
        up.send_signal(signal.SIGTERM)
        code = up.wait(15)
    before, during, after = buckets[2:11], buckets[14:23], buckets[30:39]
    # 100 Hz servo states: ~25 per 0.25 s bucket before the cut; none while it is cut
    # (bucket edges allowed); flowing again within ~1.5 s of the link coming back.
    assert min(before) >= 15, buckets
    assert max(during) == 0, buckets
    assert min(after) >= 15, buckets
    assert code == 0


def test_the_deadman_holds_the_robot_when_the_laptops_link_is_cut(hosts):
    """The servo bridge on the robot, the gait on the laptop: the link cut mid-walk, and
    the bridge holds every servo within its command timeout; the link back, and the
    gait's stream unlatches it with nothing restarted."""
    robot, laptop, laptop_dev = hosts
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    endpoint = f"tcp/{ROBOT_IP}:7447"
    client = ["--zenoh-mode", "client", "--zenoh-connect", endpoint, "--no-scouting"]

    def run(ns: str, *args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *args], env=env, text=True, **kw)
    procs = [run(robot, "-m", "blindhex.cli", "servo-bridge", "--backend", "sim", "--terrain", "flat", "--realtime",
                 "--zenoh-mode", "router", "--zenoh-listen", endpoint, "--no-scouting",
                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    listener = run(robot, str(HERE / "safety_listener.py"), endpoint, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                   stderr=subprocess.DEVNULL)
    lines: list[dict] = []

    def next_line(what: str, pred, timeout_s: float = 30.0) -> dict:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            r, _, _ = select.select([listener.stdout], [], [], 0.2)
            if r:
                line = listener.stdout.readline()
                if not line:
                    break
                lines.append(json.loads(line))
                if pred(lines[-1]):
                    return lines[-1]
        raise AssertionError(f"no {what} within {timeout_s:g} s; seen: {lines}")
    try:
        next_line("safety state from the bridge", lambda m: "state" in m, 60.0)  # its router listens
        procs += [run(robot, "-m", "blindhex.cli", "leveling", *client, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL),
                  run(laptop, "-m", "blindhex.cli", "gait", *client, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL)]
        next_line("command from the laptop's gait", lambda m: m.get("commanded"), 60.0)
        time.sleep(3.0)  # walking
        sh("ip", "-n", laptop, "link", "set", laptop_dev, "down")
        cut = time.monotonic()
        held = next_line("deadman", lambda m: m.get("state") == "deadman", 5.0)
        time.sleep(max(0.0, cut + 3.0 - time.monotonic()))
        sh("ip", "-n", laptop, "link", "set", laptop_dev, "up")
        back = time.monotonic()
        resumed = next_line("ok again", lambda m: m.get("state") == "ok" and m["changes"] > held["changes"], 20.0)
        assert all(p.poll() is None for p in procs)  # nothing died, nothing restarted
    finally:
        listener.stdin.close()
        for p in procs[::-1]:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        listener.kill()
    print(f"deadman {held['t'] - cut:.3f} s after the cut; ok again {resumed['t'] - back:.2f} s after the link came back")
    assert held["state"] == "deadman" and held["t"] - cut < 0.3 + 0.2, held
    assert resumed["t"] - back < 10.0, resumed
