"""Walk commands: the gait follows speeds, turn rates and modes from
hexapod/<robot>/cmd/walk, and stops when they stop coming. In-process walks (the real
services on the in-memory bus), commands published at 10 Hz of simulated time, the body
measured from ground truth."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from blindhex.experiment import InProcessWalk
from robot.kinematics import quat_to_matrix
from schemas import GaitEvent, GaitStatus, SimTruth, WalkCommand
from schemas.topics import GAIT_EVENTS, GAIT_STATUS, SIM_TRUTH, WALK_COMMAND

Schedule = list[tuple[float, dict]]  # (from sim time s, WalkCommand fields); {} sends nothing


class Driven:
    """An in-process walk driven by a schedule of commands, with what happened."""

    def __init__(self, gait: str, schedule: Schedule, seconds: float, terrain: str = "flat",
                 end_on_refusal: bool = True) -> None:
        self.walk = InProcessWalk(terrain, gait, distance_m=5.0, budget_s=seconds, end_on_refusal=end_on_refusal)
        self.schedule = schedule
        self.t: list[float] = []
        self.xy: list[tuple[float, float]] = []
        self.yaw_deg: list[float] = []
        self.height: list[float] = []
        self.events: list[GaitEvent] = []
        self.status: list[GaitStatus] = []
        self._next_send = 0.0
        self._seq = 0
        bus = self.walk.bus
        bus.subscribe(SIM_TRUTH, self._on_truth)
        bus.subscribe(GAIT_EVENTS, self.events.append)
        bus.subscribe(GAIT_STATUS, self.status.append)

    def _on_truth(self, tr: SimTruth) -> None:
        ts = tr.stamp_ns * 1e-9
        r = quat_to_matrix(tr.q_world_body)
        self.t.append(ts)
        self.xy.append((tr.p_world_body_m[0], tr.p_world_body_m[1]))
        self.yaw_deg.append(math.degrees(math.atan2(r[1, 0], r[0, 0])))
        self.height.append(tr.p_world_body_m[2] - tr.terrain_height_m)
        if ts + 1e-9 >= self._next_send:
            self._next_send += 0.1
            fields = next((f for t0, f in reversed(self.schedule) if ts >= t0), {})
            if fields:
                self._seq += 1
                self.walk.bus.publish(WALK_COMMAND, WalkCommand(robot="phantomx", stamp_ns=tr.stamp_ns, seq=self._seq,
                                                                **fields))

    def run(self) -> "Driven":
        self.walk.run()
        return self

    def at(self, t_s: float) -> int:
        return int(np.searchsorted(self.t, t_s))

    def yaw_rate_deg_s(self, t0: float, t1: float) -> float:
        yaw = np.degrees(np.unwrap(np.radians(self.yaw_deg)))
        i, j = self.at(t0), self.at(t1)
        return float((yaw[j] - yaw[i]) / (self.t[j] - self.t[i]))

    def velocity_m_s(self, t0: float, t1: float) -> np.ndarray:
        """World-frame body velocity; the body starts facing +x."""
        i, j = self.at(t0), self.at(t1)
        return (np.array(self.xy[j]) - np.array(self.xy[i])) / (self.t[j] - self.t[i])

    def phases(self, t0: float, t1: float) -> set[str]:
        return {s.phase for s in self.status if t0 <= s.stamp_ns * 1e-9 <= t1}


def walk_cmd(forward=0.0, sideways=0.0, turn=0.0, mode="walk") -> dict:
    return {"mode": mode, "forward_m_s": forward, "sideways_m_s": sideways, "turn_deg_s": turn}


@pytest.mark.slow
@pytest.mark.parametrize("gait, turn_deg_s", [("adaptive", 1.5), ("regular", 3.0)])
def test_the_robot_turns_in_place_at_the_rate_asked(gait, turn_deg_s):
    d = Driven(gait, [(0.0, walk_cmd(turn=turn_deg_s))], seconds=40.0).run()
    rate = d.yaw_rate_deg_s(5.0, 40.0)
    assert rate == pytest.approx(turn_deg_s, rel=0.3)
    assert np.linalg.norm(d.velocity_m_s(5.0, 40.0)) < 0.002  # on the spot


@pytest.mark.slow
@pytest.mark.parametrize("gait, speed", [("adaptive", 0.006), ("regular", 0.012)])
def test_the_robot_walks_forward_sideways_and_right_turning(gait, speed):
    d = Driven(gait, [(0.0, walk_cmd(forward=speed)), (20.0, walk_cmd(sideways=speed)),
                      (40.0, walk_cmd(forward=speed, turn=-1.0))], seconds=60.0).run()
    vx, vy = d.velocity_m_s(5.0, 20.0)
    assert vx == pytest.approx(speed, rel=0.3) and abs(vy) < 0.3 * speed
    vx, vy = d.velocity_m_s(25.0, 40.0)
    assert vy == pytest.approx(speed, rel=0.3) and abs(vx) < 0.3 * speed
    assert d.yaw_rate_deg_s(45.0, 60.0) == pytest.approx(-1.0, rel=0.3)


@pytest.mark.parametrize("gait", ["adaptive", "regular"])
def test_stop_finishes_the_step_then_holds(gait):
    d = Driven(gait, [(0.0, walk_cmd(forward=0.01)), (10.0, walk_cmd(mode="stop"))], seconds=20.0).run()
    kinds = [(e.kind, e.detail) for e in d.events if e.kind == "mode"]
    assert kinds and kinds[-1] == ("mode", "stop")
    assert d.phases(13.0, 20.0) == {"hold"}  # the step under way finished within 3 s
    assert np.linalg.norm(np.array(d.xy[d.at(20.0) - 1]) - np.array(d.xy[d.at(13.0)])) < 0.002


@pytest.mark.parametrize("gait", ["adaptive", "regular"])
def test_a_command_stream_that_stops_stops_the_walk(gait):
    """Commands every 0.1 s until 7.9 s, then none: after their 0.5 s deadline the gait says so and
    stops as for a stop command."""
    d = Driven(gait, [(0.0, walk_cmd(forward=0.01)), (8.0, {})], seconds=16.0).run()
    timeouts = [e for e in d.events if e.kind == "command_timeout"]
    assert len(timeouts) == 1 and 8.4 <= timeouts[0].stamp_ns * 1e-9 <= 8.5  # the last came at 7.9 s
    assert "deadline 500 ms" in timeouts[0].detail
    assert d.phases(12.0, 16.0) == {"hold"}


@pytest.mark.parametrize("gait", ["adaptive", "regular"])
def test_sit_then_stand_then_walk_again(gait):
    d = Driven(gait, [(0.0, walk_cmd(forward=0.01)), (6.0, walk_cmd(mode="sit")), (14.0, walk_cmd(mode="stand")),
                      (20.0, walk_cmd(forward=0.01))], seconds=30.0).run()
    standing = d.height[d.at(5.0)]
    assert standing > 0.09
    assert "sit" in d.phases(8.0, 13.0) and max(d.height[d.at(11.0):d.at(14.0)]) < 0.06  # on its belly
    assert d.phases(17.0, 19.5) == {"hold"} and d.height[d.at(19.0)] == pytest.approx(standing, abs=0.01)
    assert d.velocity_m_s(22.0, 30.0)[0] > 0.004  # and off again


def test_no_command_is_the_configured_walk():
    """Without any walk command the gait walks as configured and says nothing about modes."""
    d = Driven("adaptive", [], seconds=12.0).run()
    assert not [e for e in d.events if e.kind in ("mode", "command_timeout")]
    assert d.velocity_m_s(3.0, 12.0)[0] > 0.005


def test_an_estop_in_lockstep_holds_and_a_release_carries_on():
    """In lockstep the bridge advances only on an answer to its own state: while it holds,
    the paused gait answers each state with the same goals, so time goes on; the walk
    carries on after the release."""
    from schemas import EStop
    from schemas.topics import ESTOP, ESTOP_RELEASE
    walk = InProcessWalk("flat", "adaptive", distance_m=5.0, budget_s=20.0)
    xs: list[tuple[float, float]] = []
    said: set[str] = set()

    def on_truth(tr: SimTruth) -> None:
        t = tr.stamp_ns * 1e-9
        xs.append((t, tr.p_world_body_m[0]))
        if t >= 5.0 and "engage" not in said:
            said.add("engage")
            walk.bus.publish(ESTOP, EStop(robot="phantomx", stamp_ns=tr.stamp_ns, engage=True, sender="test"))
        if t >= 9.0 and "release" not in said:
            said.add("release")
            walk.bus.publish(ESTOP_RELEASE, EStop(robot="phantomx", stamp_ns=tr.stamp_ns, engage=False, sender="test"))
    walk.bus.subscribe(SIM_TRUTH, on_truth)
    walk.run()
    a = np.array(xs)

    def x_at(t: float) -> float:
        return float(a[np.searchsorted(a[:, 0], t), 1])
    assert a[-1, 0] >= 19.9  # time went on throughout
    assert abs(x_at(9.0) - x_at(5.5)) < 0.002  # held
    assert x_at(20.0) - x_at(9.0) > 0.03  # and walking again


def test_the_keyboard_steps_follow_the_gaits_top_speeds():
    """Five presses from a stop reach the running gait's top speed (its status says it),
    and no press goes beyond it: the gait would clamp it anyway."""
    from blindhex.operate import STEPS_TO_TOP, Ask, Steps, key_to_ask
    status = GaitStatus(robot="phantomx", stamp_ns=1, gait="adaptive", leg="left_front", phase="hold",
                        leg_steps=0, touchdowns=0, support_legs=6, top_speed_m_s=0.0092, top_turn_deg_s=1.88)
    steps = Steps.of(status)
    ask = Ask("stop")
    for _ in range(STEPS_TO_TOP + 3):
        ask = key_to_ask("w", ask, steps)
        ask = key_to_ask("a", ask, steps)
    assert ask.forward_m_s == pytest.approx(0.0092) and ask.turn_deg_s == pytest.approx(1.88)
    assert key_to_ask("w", Ask("stop"), steps).forward_m_s == pytest.approx(0.0092 / STEPS_TO_TOP)
    assert "up to 0.9 cm/s, 1.9 deg/s" in steps.line()
    old = msgspec.structs.replace(status, top_speed_m_s=None, top_turn_deg_s=None)  # a gait from before: the fixed steps
    assert key_to_ask("w", Ask("stop"), Steps.of(old)).forward_m_s == pytest.approx(0.005)


@pytest.mark.slow
@pytest.mark.parametrize("gait", ["regular", "tripod", "adaptive"])
def test_each_gait_says_the_top_speed_it_walks(gait):
    """The top speed in the gait's status is the clamp at its own step timing: walking as
    configured (a full step each stance cycle), the body goes that fast."""
    w = InProcessWalk("flat", gait, distance_m=0.25 if gait == "adaptive" else 0.3)
    said: list[GaitStatus] = []
    w.bus.subscribe(GAIT_STATUS, said.append)
    r, _ = w.run()
    assert r.success
    top = said[-1].top_speed_m_s
    assert top is not None and r.speed_m_s == pytest.approx(top, rel=0.1)


@pytest.mark.slow
def test_at_a_trench_too_wide_the_robot_stops_on_its_feet_and_backs_off_when_asked():
    """`gap:40`, wider than any step, walked as configured: the front foot finds no ground
    ahead, goes back to its foothold, and the gait refuses to go on (a no_way_forward event,
    GaitStatus.refused, drive's line). A walk forward asked then changes nothing; a walk
    back is taken: the robot walks away from the edge at the speed asked, every foot down
    and the centre of gravity inside them throughout."""
    from blindhex.operate import Steps
    d = Driven("adaptive", [(0.0, {}), (22.0, walk_cmd(forward=0.008)), (27.0, walk_cmd(forward=-0.008))],
               seconds=45.0, terrain="gap:40", end_on_refusal=False)
    d.run()
    refusals = [e for e in d.events if e.kind == "no_way_forward"]
    assert len(refusals) == 1 and "found no ground ahead" in refusals[0].detail
    t_refused = refusals[0].stamp_ns * 1e-9
    assert t_refused < 21.0
    assert d.phases(t_refused + 0.1, 26.9) == {"hold"}
    held = [s for s in d.status if t_refused < s.stamp_ns * 1e-9 < 26.9]
    assert held and all(s.refused == refusals[0].detail and s.support_legs == 6 for s in held)
    assert "no way forward" in Steps.of(held[-1]).line()
    x_stop = d.xy[d.at(26.9)][0]
    assert abs(x_stop - d.xy[d.at(t_refused + 1.0)][0]) < 0.003  # forward asked from 22 s: it stayed
    assert any(e.kind == "mode" and "away from where there was no way" in e.detail for e in d.events)
    assert "lift" in d.phases(27.0, 45.0) and d.status[-1].refused is None
    assert d.xy[-1][0] < x_stop - 0.08  # backed off: 8 cm in 18 s asked at 0.8 cm/s
    sc = d.walk.watch.scorer
    assert sc.margin_samples > 0 and sc.min_margin > 0 and sc.min_support >= 3


def test_a_refusal_holds_against_any_way_along_it_and_yields_to_sideways_back_or_a_turn():
    """Pure: the heading refused is the step's, not what was asked meanwhile; forward and
    forward-diagonal walks, and the configured walk, are refused; sideways (its heading's
    cosine is rounding, not 0), back and a turn on the spot end it; a start over forgets it."""
    from gait_helpers import standing_gait
    from services.gait import GaitConfig
    from services.gait.motion import Motion, configured
    g = standing_gait(GaitConfig())
    g._step_heading = np.array([1.0, 0.0, 0.0])
    g.motion = Motion("walk", math.pi, 0.01)  # asked back while the forward step was searching
    g.refuse(0.0, 1, 0, "no ground ahead")
    assert g.phase == "hold" and g.refused == "no ground ahead" and g._events[-1].kind == "no_way_forward"
    for along in (Motion("walk", 0.0, 0.01), Motion("walk", math.radians(60), 0.01), configured(g.cfg)):
        g.motion = along
        assert g._refuses(2) and g.refused is not None
    for away in (Motion("walk", math.atan2(0.01, 0.0), 0.01), Motion("walk", math.pi, 0.01),
                 Motion("walk", 0.0, 0.0, 0.05)):
        g.refuse(0.0, 3, 0, "no ground ahead")
        g.motion = away
        assert not g._refuses(4) and g.refused is None
    g.refuse(0.0, 5, 0, "no ground ahead")
    g.start_over()
    assert g.refused is None and g._no_way is None
