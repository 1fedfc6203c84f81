"""The gait is blind: it imports no simulator and reads no ground truth."""

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import services.gait
from schemas import ServoState, decode, encode

GAIT_DIR = Path(services.gait.__file__).parent
FORBIDDEN_MODULES = ("mujoco", "services.sim", "services.servo_bridge", "blindhex")
FORBIDDEN_NAMES = ("SimTruth", "SimWorld", "truth", "feet_world", "foot_contacts", "body_pose",
                   "qpos", "qvel", "xpos", "xquat", "SIM_TRUTH", "subscribe_raw")


def gait_sources():
    files = sorted(GAIT_DIR.glob("*.py"))
    assert len(files) >= 6
    return files


def test_gait_imports_no_simulator_and_names_no_ground_truth():
    for f in gait_sources():
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                mods = []
            for m in mods:
                assert not any(m == b or m.startswith(b + ".") for b in FORBIDDEN_MODULES), f"{f.name} imports {m}"
            if isinstance(node, (ast.Import, ast.ImportFrom)):  # an alias must not hide a name
                for a in node.names:
                    assert a.name.split(".")[-1] not in FORBIDDEN_NAMES, f"{f.name}:{node.lineno} imports {a.name}"
            if isinstance(node, (ast.Name, ast.Attribute)):
                name = node.id if isinstance(node, ast.Name) else node.attr
                assert name not in FORBIDDEN_NAMES, f"{f.name}:{node.lineno} uses {name}"
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                text = node.value.lower()
                assert "sim/truth" not in text and "mujoco" not in text and "services.sim" not in text, \
                    f"{f.name}:{node.lineno} names {node.value!r}"


@pytest.mark.slow
def test_importing_the_gait_and_its_service_loads_no_simulator():
    code = ("import sys, services.gait, services.gait.service, services.leveling; "
            "bad = [m for m in sys.modules if m == 'mujoco' or m.startswith('services.sim')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_gait_runs_on_wire_messages_alone(robot):
    """Drive the gait with ServoState decoded from JSON bytes (what zenoh will carry) and
    nothing else: it stands, presses the feet its servos say carry no weight (every Present
    Load here reads 0) and puts them back, starts lifting the first leg, is sent back down
    by its lift guard (no foot loaded), presses again, and swings."""
    from robot import ax12a
    from robot.kinematics import ik
    from services.gait import AdaptiveGait

    gait = AdaptiveGait(robot)
    q = ik(robot, robot.stance_feet()).reshape(-1)
    ticks = ax12a.angle_to_ticks(q, robot.directions, robot.zero_offsets_rad)
    phases = []
    for k in range(600):
        t = k * 10_000_000
        msg = ServoState(robot="phantomx", stamp_ns=t, ids=robot.servo_ids.tolist(),
                         position_ticks=ticks.tolist(), speed_raw=[0] * 18, load_raw=[0] * 18,
                         voltage_dv=[111] * 18, temperature_c=[38] * 18, read_ns=[t] * 18)
        out = gait.tick(decode(ServoState, encode(msg)))
        ticks = np.array(out.command.goal_ticks)  # a perfect servo: present = goal
        phases.append(out.status.phase)
    assert phases[0] == "stand" and "lift" in phases and "swing" in phases
    assert phases.index("stand") < phases.index("press") < phases.index("lift") < phases.index("replant") \
        < phases.index("swing")


def test_the_tactile_map_is_built_from_servo_states_alone():
    """The map a walk published (gait/map) is what a fresh gait builds from that walk's
    servo states and nothing else: no ground truth reaches it. And the map module imports
    nothing of a simulator or of the services that touch one."""
    from blindhex.experiment import InProcessWalk
    from schemas.topics import GAIT_MAP, SERVO_STATE
    from services.gait import AdaptiveGait, tick_inline

    tree = ast.parse((GAIT_DIR / "tactile_map.py").read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | \
        {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported <= {"__future__", "math", "dataclasses", "numpy", "schemas", "robot.kinematics"}, imported

    walk = InProcessWalk("blocks:4", "adaptive", distance_m=1.0, budget_s=6.0)
    states, maps = [], []
    walk.bus.subscribe(SERVO_STATE, lambda s: states.append(s) if not states or s.stamp_ns > states[-1].stamp_ns else None)
    walk.bus.subscribe(GAIT_MAP, maps.append)
    walk.run()
    assert len(maps) >= 3 and len(maps[-1].ix) > 6  # the stance, and the touchdowns since

    gait = AdaptiveGait(walk.gait.gait.robot, walk.cfg)
    again = [m for m in (tick_inline(gait, s).terrain_map for s in states) if m is not None]
    assert again[:len(maps)] == maps
