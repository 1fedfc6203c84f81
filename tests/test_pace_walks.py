"""Pace in walks, in-process on the MuJoCo robot: the tripod reference, several legs in
flight on benign ground and one at a time on rough, and each pace mechanism turned off."""

from dataclasses import replace

import pytest

from blindhex.experiment import InProcessWalk, pace_limit_m_s, run_walk
from schemas.topics import GAIT_EVENTS, GAIT_STATUS
from services.gait import GaitConfig
from tests.parallel import side_by_side

PACE = replace(GaitConfig(), legs_in_flight="auto", map_descent=True, fast_swing=True)


def test_the_tripod_reference_walks_flat_ground_at_8_cm_s():
    """Open loop, like the PhantomX firmware's tripod: a metre at 8 cm/s or more, upright,
    its feet stepping (not sliding), on three feet or more."""
    r, _ = run_walk("flat", "tripod", 1.0)
    assert r.success and not (r.fell or r.slid or r.stuck) and abs(r.slide_m) < 0.05
    assert r.speed_m_s >= 0.08 and r.min_support_legs >= 3 and r.min_stability_margin_m > 0
    # its pace against the tripods' physical limit (robot.pace_limit)
    assert r.pace_limit_m_s == pytest.approx(pace_limit_m_s("phantomx", 3, 11.1), abs=1e-4)
    assert r.pace_fraction == pytest.approx(r.speed_m_s / r.pace_limit_m_s, abs=1e-3) and 0 < r.pace_fraction < 1


def test_each_servo_reports_its_time_averaged_load():
    """The heat a servo takes: each servo's drive averaged over the walk, a fraction of
    stall; on three feet a tripod's femurs carry more than the ripple's on five."""
    import numpy as np
    tripod, _ = run_walk("flat", "tripod", 0.3)
    ripple, _ = run_walk("flat", "regular", 0.1)
    a, b = np.array(tripod.servo_load_mean), np.array(ripple.servo_load_mean)
    assert a.shape == b.shape == (18,) and ((a > 0) & (a < 1)).all() and ((b > 0) & (b < 1)).all()
    assert a[1::3].mean() > 1.2 * b[1::3].mean()


def walk(terrain: str, distance_m: float, cfg: GaitConfig, seed: int = 0):
    w = InProcessWalk(terrain, "adaptive", distance_m=distance_m, cfg=cfg, seed=seed)
    flying, modes = set(), []
    w.bus.subscribe(GAIT_STATUS, lambda s: flying.add(len(s.in_flight)))
    w.bus.subscribe(GAIT_EVENTS, lambda e: modes.append(e.detail) if e.kind == "mode" and "in flight" in e.detail else None)
    r, _ = w.run()
    return r, flying, modes


@pytest.mark.slow
def test_benign_ground_walks_on_tripods_and_each_mechanism_matters():
    """Flat ground: tripods from the start (the six feet stand on a plane), as stable as
    one leg at a time, and faster than with any one mechanism turned off."""
    offs = (({"legs_in_flight": "1"}, 1.5), ({"map_descent": False}, 1.1), ({"fast_swing": False}, 1.05))
    cfgs = [PACE, *(replace(PACE, **off) for off, _ in offs), GaitConfig()]
    (r, flying, modes), *slowed, (paper, flying1, _) = side_by_side(
        walk, [{"terrain": "flat", "distance_m": 1.0, "cfg": c} for c in cfgs])
    assert r.success and r.min_stability_margin_m > 0.03 and r.min_support_legs >= 3
    # the limit weighted by the time on tripods and one leg at a time lies between the two
    assert pace_limit_m_s("phantomx", 1, 11.1) < r.pace_limit_m_s <= pace_limit_m_s("phantomx", 3, 11.1)
    assert 3 in flying and modes[0].startswith("3 legs in flight")
    for (off, by), (slower, _, _) in zip(offs, slowed, strict=True):
        assert slower.success and slower.sim_time_s > by * r.sim_time_s, off
    assert flying1 <= {0, 1} and paper.sim_time_s > 2.5 * r.sim_time_s


@pytest.mark.slow
def test_rough_ground_goes_back_to_one_leg_at_a_time():
    """A block field after the flat run-up: the first touchdowns off the map's plane end
    the tripods, and the field is walked one leg at a time, on three feet or more."""
    r, flying, modes = walk("blocks:4:3", 0.6, PACE)
    assert r.success
    assert modes[0].startswith("3 legs") and any(m.startswith("1 leg") for m in modes[1:])
    assert 1 in flying and 3 in flying


@pytest.mark.slow
@pytest.mark.parametrize("terrain, gait, cfg", [("flat", "tripod", None), ("flat", "adaptive", PACE),
                                                ("blocks:4:1", "adaptive", None)],
                         ids=["tripod", "adaptive-pace", "adaptive-blocks"])
def test_no_goal_moves_faster_than_its_servo_can_follow(terrain, gait, cfg):
    """Every tick, every joint's goal moves at most as fast as its AX-12A turns under the
    load it reported the tick before: against its output torque, the torque-speed line at
    its Present Voltage (11.1 V here); with it, the no-load speed; but for the goal of a
    servo pressing near stall (the gait's floor), and a tick's rounding."""
    import numpy as np

    from robot import ax12a
    from schemas.topics import SERVO_COMMAND, SERVO_STATE
    from services.gait.planner import RATE_FLOOR_RAD_S

    w = InProcessWalk(terrain, gait, distance_m=0.4, cfg=cfg)
    robot = w.world.robot
    states, pairs = {}, []
    w.bus.subscribe(SERVO_STATE, lambda s: states.__setitem__(s.stamp_ns, s))
    w.bus.subscribe(SERVO_COMMAND, lambda c: pairs.append((c, states.get(c.stamp_ns))))
    w.run()
    order = robot.joint_order(robot.servo_ids.tolist())
    worst = 0.0
    for (c0, _), (c1, s) in zip(pairs, pairs[1:], strict=False):
        if s is None or c1.stamp_ns == c0.stamp_ns:
            continue
        dt = (c1.stamp_ns - c0.stamp_ns) * 1e-9
        delta = np.subtract(c1.goal_ticks, c0.goal_ticks, dtype=float)[order] * ax12a.RAD_PER_TICK * robot.directions
        moved = np.abs(delta)
        idx = robot.joint_order(s.ids)
        load = ax12a.decode_load(np.asarray(s.load_raw)[idx])
        speed = ax12a.decode_speed(np.asarray(s.speed_raw)[idx])
        volts = np.asarray(s.voltage_dv)[idx] * 0.1
        assert volts.min() == pytest.approx(11.1)
        torque = ax12a.shaft_torque_nm(load * robot.directions, speed * robot.directions, volts)
        line = np.where(np.sign(delta) * np.sign(torque) > 0, ax12a.max_speed_rad_s(torque, volts),
                        ax12a.no_load_speed_rad_s(volts))
        can = np.maximum(line, RATE_FLOOR_RAD_S)
        worst = max(worst, float(np.max((moved - ax12a.RAD_PER_TICK) / (can * dt))))
    assert worst <= 1.0, f"a goal moved {worst:.2f} times as fast as its servo could follow"


@pytest.mark.parametrize("gait, cfg", [("tripod", None), ("adaptive", PACE)], ids=["tripod", "adaptive-pace"])
def test_an_estop_at_pace_holds_with_a_tripod_in_the_air(gait, cfg):
    """At pace, the e-stop arriving while three legs swing: the very next cycle applies
    nothing, and the robot stands where it was on the three feet down, upright, the body
    still, until released."""
    import numpy as np

    from schemas import EStop
    from schemas.topics import ESTOP, SIM_TRUTH

    w = InProcessWalk("flat", gait, distance_m=10.0, cfg=cfg)
    flying: list[int] = []
    bodies: list[tuple[float, list[float]]] = []
    w.bus.subscribe(GAIT_STATUS, lambda s: flying.append(len(s.in_flight)))
    w.bus.subscribe(SIM_TRUTH, lambda t: bodies.append((t.stamp_ns * 1e-9, t.p_world_body_m)))
    w.bridge.lockstep_begin()

    def cycle() -> None:
        w.gait.step(w.gait.inbox.recv())
        assert w.bridge.lockstep_step()
    while not (w.world.time_s > 4.0 and flying and flying[-1] == 3):
        cycle()
    w.bus.publish(ESTOP, EStop(robot="phantomx", stamp_ns=1, engage=True, sender="test"))
    applied, engaged_s = w.bridge.applied, w.world.time_s
    while w.world.time_s < engaged_s + 1.5:
        cycle()
    assert w.bridge.applied == applied and w.bridge.held > 100
    held = np.array([p for t, p in bodies if t > engaged_s + 0.3])
    assert np.ptp(held[:, :2], axis=0).max() < 0.002 and np.ptp(held[:, 2]) < 0.002
    sc = w.watch.scorer
    assert not sc.fell and sc.margin > 0.01  # on the three feet down


def touchdown_heights(law: str, guard: bool, monkeypatch) -> tuple[float, list[float]]:
    """A half metre of flat ground with the pace on under a servo law: its sim time, and
    how far above the floor (truth) each foot was when the gait said it touched down."""
    from schemas.topics import SIM_TRUTH
    from services.gait.adaptive import AdaptiveGait
    if not guard:
        monkeypatch.setattr(AdaptiveGait, "_joint_goal_catching_up", lambda self, i: False)
    w = InProcessWalk("flat", "adaptive", distance_m=0.5, cfg=PACE, servo_law=law)
    legs = [leg.name for leg in w.world.robot.legs]
    truth: dict[int, list] = {}
    heights: list[float] = []
    w.bus.subscribe(SIM_TRUTH, lambda t: truth.__setitem__(t.stamp_ns, t.p_world_foot_m))
    w.bus.subscribe(GAIT_EVENTS, lambda e: heights.append(truth[e.stamp_ns][legs.index(e.leg)][2])
                    if e.kind == "touchdown" else None)
    r, _ = w.run()
    assert r.success
    return r.sim_time_s, heights


@pytest.mark.slow
def test_map_descent_feels_the_ground_under_the_firmware_servo_law_too(monkeypatch):
    """Under the AX-12A firmware's law (compliance margin and punch, in Python) the fast
    descent's end left the femur's goal closing on the plan at the fast pace; a detector
    fed that read its slowing as a foot held back. Waiting for it to catch up, every
    touchdown is on the floor (the foot sphere's centre at its 1 cm radius) and the pace
    is the native law's; without the wait, feet 'touch down' centimetres in the air."""
    native_s, native = touchdown_heights("native", True, monkeypatch)
    firmware_s, firmware = touchdown_heights("python", True, monkeypatch)
    assert max(native) < 0.012 and max(firmware) < 0.012
    assert firmware_s < 1.15 * native_s
    monkeypatch.undo()
    _, unguarded = touchdown_heights("python", False, monkeypatch)
    assert max(unguarded) > 0.02
