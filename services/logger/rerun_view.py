"""Messages to Rerun archetypes: the only module that imports rerun.

One small function per message type; `RerunView.on(key, payload)` dispatches. Entities:
world/terrain, world/robot (true body pose, sim only), world/robot/legs, feet, support,
plane, leveled, world/footholds, world/map (the gait's tactile map); plots/...; events.
"""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from robot import Robot, ax12a
from robot.kinematics import leg_points, quat_to_matrix, tilt_pitch_roll_deg
from schemas import (AttitudeEstimate, BridgeSafety, FootState, GaitEvent, GaitStatus, LevelingRequest, LevelingResult,
                     ServoCommand, ServoState, SimTruth, TerrainMap, TouchdownSignals, WalkCommand, decode)
from schemas.messages import PHASES
from schemas.topics import (BRIDGE_SAFETY, GAIT_ATTITUDE, GAIT_EVENTS, GAIT_FEET, GAIT_MAP, GAIT_STATUS, GAIT_TOUCHDOWN,
                            LEVELING_REQUEST_LOG, LEVELING_RESULT_LOG, ROOT, SERVO_COMMAND, SERVO_STATE, SIM_TRUTH,
                            WALK_COMMAND)
from services.errors import Unreachable
from services.runloop import GRPC_PORT, WEB_PORT

# The 3D scene is drawn at this rate (plots keep every sample): plenty to watch, and it
# keeps an offline conversion far faster than real time.
SCENE_HZ = 30.0
CONTACT = (60, 200, 80, 255)
AIR = (240, 140, 40, 255)
SHIN = (200, 40, 40, 255)  # truth: a leg resting on the ground with more than its foot
TIMELINE = "sim_time"
# The tactile map: ground cells coloured from low to high over MAP_HEIGHT_SPAN_M about the
# body's feet, no-ground cells in NO_GROUND.
MAP_LOW, MAP_HIGH, NO_GROUND = (40, 90, 200), (250, 210, 60), (220, 40, 40, 255)
MAP_HEIGHT_SPAN_M = 0.08
BAD_SHOWN = 20  # bad payloads shown one by one in the event log; after that every 100th


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="robot", origin="world"),
                         rrb.TextLogView(name="events", origin="events"), row_shares=[3, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="pitch (deg)", origin="plots/pitch"),
                rrb.TimeSeriesView(name="roll (deg)", origin="plots/roll"),
                rrb.TimeSeriesView(name="height above plane (m)", origin="plots/height"),
                rrb.TimeSeriesView(name="body offset (cm)", origin="plots/body_offset"),
                rrb.TimeSeriesView(name="femur error, goal - present (ticks)", origin="plots/femur_error"),
                rrb.TimeSeriesView(name="touchdown: the detector's rise (ticks), speed ratio and loads (N), with thresholds",
                                   origin="plots/touchdown"),
                rrb.TimeSeriesView(name="femur load", origin="plots/femur_load"),
                rrb.TimeSeriesView(name="leg phase", origin="plots/phase")),
            column_shares=[3, 2]),
        collapse_panels=True)


class Columns:
    """Rows buffered per entity and sent with send_columns: one call per entity per
    flush instead of one rr.log per message (which costs tens of microseconds)."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.scalars: dict[str, tuple[list[float], list[float]]] = {}
        self.points: dict[str, tuple[list[float], list[np.ndarray], list[list[tuple[int, int, int, int]]]]] = {}
        self.strips: dict[str, tuple[list[float], list[list[np.ndarray]]]] = {}
        self.poses: dict[str, tuple[list[float], list[list[float]], list[list[float]]]] = {}
        self._last: dict[str, float] = {}

    def due(self, path: str, t: float) -> bool:
        """Is a scene row for path due at t (at SCENE_HZ)?"""
        if t - self._last.get(path, -1e9) >= 1.0 / SCENE_HZ - 1e-9:
            self._last[path] = t
            return True
        return False

    def scalar(self, path: str, t: float, v: float) -> None:
        ts, vs = self.scalars.setdefault(path, ([], []))
        ts.append(t)
        vs.append(v)

    def point_set(self, path: str, t: float, pts: np.ndarray, colors: list) -> None:
        ts, ps, cs = self.points.setdefault(path, ([], [], []))
        ts.append(t)
        ps.append(pts)
        cs.append(colors)

    def strip_set(self, path: str, t: float, strips: list[np.ndarray]) -> None:
        ts, ss = self.strips.setdefault(path, ([], []))
        ts.append(t)
        ss.append(strips)

    def pose(self, path: str, t: float, translation: list[float], quat_xyzw: list[float]) -> None:
        ts, tr, qs = self.poses.setdefault(path, ([], [], []))
        ts.append(t)
        tr.append(translation)
        qs.append(quat_xyzw)

    def flush(self) -> None:
        send = self.rec.send_columns

        def index(ts: list[float]) -> list[rr.TimeColumn]:
            return [rr.TimeColumn(TIMELINE, duration=np.asarray(ts, dtype=np.float64))]
        for path, (ts, vs) in self.scalars.items():
            if ts:
                send(path, indexes=index(ts), columns=rr.Scalars.columns(scalars=np.asarray(vs)))
        for path, (ts, ps, cs) in self.points.items():
            if ts:
                send(path, indexes=index(ts),
                     columns=rr.Points3D.columns(positions=np.concatenate(ps), colors=[c for row in cs for c in row])
                     .partition([len(p) for p in ps]))
        for path, (ts, ss) in self.strips.items():
            if ts:
                send(path, indexes=index(ts),
                     columns=rr.LineStrips3D.columns(strips=[x for row in ss for x in row]).partition([len(r) for r in ss]))
        for path, (ts, tr, qs) in self.poses.items():
            if ts:
                send(path, indexes=index(ts),
                     columns=rr.Transform3D.columns(translation=tr, quaternion=qs))
        for d in (self.scalars, self.points, self.strips, self.poses):
            for v in d.values():
                for lst in v:
                    lst.clear()


class RerunView:
    def __init__(self, robot: Robot, rec: rr.RecordingStream, terrain: str | None = None) -> None:
        self.robot, self.rec = robot, rec
        self.legs = [leg.name for leg in robot.legs]
        self.present_ticks: np.ndarray | None = None
        self.pose: tuple[np.ndarray, np.ndarray] | None = None  # true body pose (sim)
        self.feet: np.ndarray | None = None
        self.footholds: list[list[float]] = []
        self.count = 0
        self.bad = 0  # payloads that are no valid message of their key's type
        self.cols = Columns(rec)
        self.t = 0.0
        rec.send_blueprint(blueprint())
        body = robot.body_size_m
        rec.log("world/robot/body", rr.Boxes3D(half_sizes=[(body[0] / 2, body[1] / 2, body[2] / 2)],
                                               colors=[(50, 90, 160, 255)], fill_mode="solid"), static=True)
        rec.log("world/robot/legs", rr.LineStrips3D.from_fields(radii=0.006, colors=[(40, 40, 48)]), static=True)
        rec.log("world/robot/support", rr.LineStrips3D.from_fields(radii=0.003, colors=[(60, 200, 80)]), static=True)
        rec.log("world/robot/feet", rr.Points3D.from_fields(radii=0.012), static=True)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # The detector's own signals (gait/touchdown) against the thresholds it applies.
        for what, colour, label in (("rise", (200, 40, 40), "residual rise (ticks)"),
                                    ("rise_threshold", (200, 40, 40), "rise threshold"),
                                    ("speed_ratio", (40, 110, 200), "speed ratio"),
                                    ("speed_ratio_threshold", (40, 110, 200), "speed ratio threshold"),
                                    ("load_rise", (40, 150, 60), "foot load over baseline (N)"),
                                    ("load_threshold", (40, 150, 60), "load threshold"),
                                    ("weight_drop", (150, 90, 30), "standing feet's load under baseline (N)"),
                                    ("weight_threshold", (150, 90, 30), "weight threshold")):
            rec.log(f"plots/touchdown/{what}", rr.SeriesLines(colors=[colour], names=[label],
                                                              widths=[0.8 if "threshold" in what else 2.0]),
                    static=True)
        for what in ("pitch", "roll", "height"):
            rec.log(f"plots/{what}/truth", rr.SeriesLines(colors=[(30, 30, 30)], names=["truth (sim)"]), static=True)
            rec.log(f"plots/{what}/estimate", rr.SeriesLines(colors=[(30, 120, 230)], names=["robot's estimate"]),
                    static=True)
        # The robot's own attitude comes on gait/attitude (leg odometry, services/gait/attitude.py).
        rec.log("plots/body_offset/x", rr.SeriesLines(colors=[(30, 120, 230)], names=["offset x (cm)"]), static=True)
        rec.log("plots/body_offset/y", rr.SeriesLines(colors=[(230, 120, 30)], names=["offset y (cm)"]), static=True)
        if terrain:
            self.log_terrain(terrain)
        p = f"{ROOT}/{robot.name}/"
        self._handlers = {p + SERVO_STATE.suffix: self.servo_state, p + SERVO_COMMAND.suffix: self.servo_command,
                          p + SIM_TRUTH.suffix: self.truth, p + GAIT_FEET.suffix: self.foot_state,
                          p + GAIT_STATUS.suffix: self.status, p + GAIT_EVENTS.suffix: self.event,
                          p + LEVELING_RESULT_LOG.suffix: self.leveling, p + GAIT_ATTITUDE.suffix: self.attitude,
                          p + LEVELING_REQUEST_LOG.suffix: self.leveling_request,
                          p + GAIT_TOUCHDOWN.suffix: self.touchdown, p + BRIDGE_SAFETY.suffix: self.safety,
                          p + WALK_COMMAND.suffix: self.walk_command, p + GAIT_MAP.suffix: self.terrain_map}
        self._safety_changes = 0
        self._walk_mode: str | None = None

    def log_terrain(self, spec: str) -> None:
        from services.sim.terrain import parse_terrain  # numpy only: no simulator
        t = parse_terrain(spec)
        if t.boxes:
            quats = [(0.0, math.sin(b.pitch_rad / 2), 0.0, math.cos(b.pitch_rad / 2)) for b in t.boxes]
            self.rec.log("world/terrain", rr.Boxes3D(centers=[b.center for b in t.boxes],
                                                     half_sizes=[b.half for b in t.boxes], quaternions=quats,
                                                     colors=[(184, 140, 92, 255)], fill_mode="solid"), static=True)
        self.rec.log("world/floor", rr.Boxes3D(centers=[(1.0, 0.0, t.floor_z_m - 0.005)],
                                               half_sizes=[(2.5, 1.0, 0.005)], colors=[(90, 100, 115, 255)],
                                               fill_mode="solid"), static=True)

    # ---- dispatch ----
    def on(self, key: str, payload: bytes) -> None:
        """One message. A bad one (recordings keep bad input as it came) becomes a warning
        in the event log, not the end of the view."""
        h = self._handlers.get(key)
        if h is None:
            return
        try:
            h(payload)
        except ValueError as e:  # DecodeError, or a state naming the wrong servos
            self.bad += 1
            if self.bad <= BAD_SHOWN or self.bad % 100 == 0:
                self.rec.log("events", rr.TextLog(f"bad input on {key} (#{self.bad}): {e}",
                                                  level=rr.TextLogLevel.WARN))
            return
        self.count += 1

    def _time(self, stamp_ns: int) -> None:
        """For the rare messages logged directly (events, leveling)."""
        self.t = stamp_ns * 1e-9
        self.rec.set_time(TIMELINE, duration=self.t)

    def flush(self) -> None:
        self.cols.flush()

    # ---- one function per message type ----
    def servo_state(self, payload: bytes) -> None:
        m = decode(ServoState, payload)
        t = m.stamp_ns * 1e-9
        idx = self.robot.joint_order(m.ids)
        ticks = np.asarray(m.position_ticks)[idx]
        self.present_ticks = ticks
        if self.cols.due("world/robot/legs", t):
            q = ax12a.ticks_to_angle(ticks, self.robot.directions, self.robot.zero_offsets_rad)
            self.cols.strip_set("world/robot/legs", t, list(leg_points(self.robot, q)))
        load = ax12a.decode_load(np.asarray(m.load_raw)[idx]) * self.robot.directions
        for k, name in enumerate(self.legs):
            self.cols.scalar(f"plots/femur_load/{name}", t, float(load[3 * k + 1]))

    def servo_command(self, payload: bytes) -> None:
        m = decode(ServoCommand, payload)
        if self.present_ticks is None:
            return
        t = m.stamp_ns * 1e-9
        g = np.asarray(m.goal_ticks)[self.robot.joint_order(m.ids)]
        # femur error in the joint convention (+ = foot held above its goal)
        err = (self.present_ticks - g) * self.robot.directions
        for k, name in enumerate(self.legs):
            self.cols.scalar(f"plots/femur_error/{name}", t, float(err[3 * k + 1]))

    def truth(self, payload: bytes) -> None:
        m = decode(SimTruth, payload)
        t = m.stamp_ns * 1e-9
        w, x, y, z = m.q_world_body
        self.pose = (np.array(m.p_world_body_m), quat_to_matrix(m.q_world_body))
        if self.cols.due("world/robot", t):
            self.cols.pose("world/robot", t, m.p_world_body_m, [x, y, z, w])
        _, pitch, roll = tilt_pitch_roll_deg(self.pose[1])
        self.cols.scalar("plots/pitch/truth", t, pitch)
        self.cols.scalar("plots/roll/truth", t, roll)
        self.cols.scalar("plots/height/truth", t, m.p_world_body_m[2] - m.terrain_height_m)
        if m.p_world_shin_m is not None and self.cols.due("world/shins", t):
            pts = np.array([p for p in m.p_world_shin_m if p is not None], dtype=float).reshape(-1, 3)
            self.cols.point_set("world/shins", t, pts, [SHIN] * len(pts))

    def foot_state(self, payload: bytes) -> None:
        m = decode(FootState, payload)
        t = m.stamp_ns * 1e-9
        feet = np.array(m.p_body_foot_m)
        self.feet = feet
        if not self.cols.due("world/robot/feet", t):
            return
        self.cols.point_set("world/robot/feet", t, feet, [CONTACT if c else AIR for c in m.contact])
        on = feet[np.array(m.contact)]
        if len(on) >= 3:
            c = on[:, :2].mean(axis=0)
            ring = on[np.argsort(np.arctan2(on[:, 1] - c[1], on[:, 0] - c[0]))]
            self.cols.strip_set("world/robot/support", t, [np.vstack([ring, ring[:1]])])

    def status(self, payload: bytes) -> None:
        m = decode(GaitStatus, payload)
        t = m.stamp_ns * 1e-9
        self.cols.scalar("plots/phase/phase", t, float(PHASES.index(m.phase)))
        self.cols.scalar("plots/phase/leg", t, float(self.legs.index(m.leg)))

    def event(self, payload: bytes) -> None:
        m = decode(GaitEvent, payload)
        self._time(m.stamp_ns)
        vals = " ".join(f"{k}={v:.4g}" for k, v in m.values.items())
        level = (rr.TextLogLevel.ERROR if m.kind == "no_way_forward" else
                 rr.TextLogLevel.WARN if m.kind in ("no_ground", "leveling_failed", "unreachable", "lift_aborted", "slid_off")
                 else rr.TextLogLevel.INFO)
        self.rec.log("events", rr.TextLog(f"{m.kind} {m.leg or ''} {m.detail} {vals}".strip(), level=level))
        if m.kind == "touchdown" and m.leg is not None and self.feet is not None and self.pose is not None:
            p, rot = self.pose
            self.footholds.append((p + rot @ self.feet[self.legs.index(m.leg)]).tolist())
            self.rec.log("world/footholds", rr.Points3D(self.footholds, radii=0.008, colors=[(230, 60, 160)]))

    def safety(self, payload: bytes) -> None:
        """The bridge's safety state: each change a line in the event log (it also comes
        once a second unchanged)."""
        m = decode(BridgeSafety, payload)
        if m.changes == self._safety_changes:
            return
        self._safety_changes = m.changes
        self._time(m.stamp_ns)
        level = rr.TextLogLevel.INFO if m.state == "ok" else rr.TextLogLevel.ERROR
        self.rec.log("events", rr.TextLog(f"bridge {m.state}: {m.detail}", level=level))

    def walk_command(self, payload: bytes) -> None:
        """A person's commands: a line when the mode changes (speeds are in the gait's mode events)."""
        m = decode(WalkCommand, payload)
        if m.mode != self._walk_mode:
            self._walk_mode = m.mode
            self.rec.log("events", rr.TextLog(f"walk command from {m.sender or 'someone'}: {m.mode}",
                                              level=rr.TextLogLevel.INFO))

    def leveling_request(self, payload: bytes) -> None:
        m = decode(LevelingRequest, payload)
        self._time(m.stamp_ns)
        self.rec.log("world/robot/frame_before", rr.Transform3D(translation=[0, 0, 0]))
        self.rec.log("world/robot/frame_before", rr.TransformAxes3D(axis_length=0.08))

    def leveling(self, payload: bytes) -> None:
        m = decode(LevelingResult, payload)
        self._time(m.stamp_ns)
        a, b, c = m.plane
        xs, ys = (-0.25, 0.25), (-0.22, 0.22)
        quad = [[x, y, a * x + b * y + c] for x in xs for y in ys]
        self.rec.log("world/robot/plane", rr.Mesh3D(vertex_positions=quad, triangle_indices=[[0, 1, 3], [0, 3, 2]],
                                                    albedo_factor=(80, 160, 255, 90)))
        rot = np.array(m.rotation).reshape(3, 3)
        # eq. 1: the new body origin in the old body frame is R t, its axes R.
        self.rec.log("world/robot/leveled", rr.Transform3D(translation=rot @ np.array(m.translation_m), mat3x3=rot))
        self.rec.log("world/robot/leveled", rr.TransformAxes3D(axis_length=0.08))
        # the body's height above its feet's plane, before this step's leveling
        self.rec.log("plots/height/estimate", rr.Scalars(-c / math.sqrt(a * a + b * b + 1)))


    def terrain_map(self, payload: bytes) -> None:
        """The gait's tactile map, each cell a tile at its height, as thick as its sigma
        either way; no-ground cells in red at the depth their search reached. The map's
        frame is the gait's odometry: placed where the true body pose (sim) says the body
        is, so a drifted map shows as ground beside the true one; with no truth, about the
        body as it was when the map was sent."""
        m = decode(TerrainMap, payload)
        self._time(m.stamp_ns)
        rot_odo, p_odo = quat_to_matrix(m.q_body), np.array(m.p_body_m)
        rot_w, p_w = (self.pose[1], self.pose[0]) if self.pose is not None else (np.eye(3), np.zeros(3))
        rot = rot_w @ rot_odo.T  # world <- body <- map
        self.rec.log("world/map", rr.Transform3D(translation=p_w - rot @ p_odo, mat3x3=rot))
        if not m.ix:
            self.rec.log("world/map/cells", rr.Clear(recursive=False))
            return
        xy = np.column_stack([m.ix, m.iy]) * m.cell_m
        z = np.array(m.z_m) - self.robot.foot_radius_m  # the foot's centre -> the surface
        ground = np.array(m.ground)
        feet_z = p_odo[2] + self.robot.stance_feet()[0, 2] - self.robot.foot_radius_m  # the ground under the body
        u = np.clip((z - feet_z) / MAP_HEIGHT_SPAN_M + 0.5, 0.0, 1.0)[:, None]
        ramp = (np.array(MAP_LOW) * (1 - u) + np.array(MAP_HIGH) * u).astype(int)
        colours = [tuple(c) + (255,) if g else NO_GROUND for c, g in zip(ramp, ground, strict=True)]
        half = 0.45 * m.cell_m
        self.rec.log("world/map/cells", rr.Boxes3D(
            centers=np.column_stack([xy, z]), colors=colours, fill_mode="solid",
            half_sizes=[(half, half, max(s, 0.001)) for s in m.sigma_m]))

    def touchdown(self, payload: bytes) -> None:
        """The detector's signals while a foot descends (none during its free-air baseline)."""
        m = decode(TouchdownSignals, payload)
        if m.baseline:
            return
        t = m.stamp_ns * 1e-9
        self.cols.scalar("plots/touchdown/rise", t, m.residual_rise_ticks)
        self.cols.scalar("plots/touchdown/rise_threshold", t, m.rise_threshold_ticks)
        self.cols.scalar("plots/touchdown/speed_ratio", t, m.speed_ratio)
        self.cols.scalar("plots/touchdown/speed_ratio_threshold", t, m.speed_ratio_threshold)
        if m.load_rise_n is not None and m.load_threshold_n is not None:  # touchdown by load
            self.cols.scalar("plots/touchdown/load_rise", t, m.load_rise_n)
            self.cols.scalar("plots/touchdown/load_threshold", t, m.load_threshold_n)
        if m.weight_drop_n is not None and m.weight_threshold_n is not None:
            self.cols.scalar("plots/touchdown/weight_drop", t, m.weight_drop_n)
            self.cols.scalar("plots/touchdown/weight_threshold", t, m.weight_threshold_n)

    def attitude(self, payload: bytes) -> None:
        """The legs' own roll and pitch (drawn against the truth), and the body offset."""
        m = decode(AttitudeEstimate, payload)
        self._time(m.stamp_ns)
        self.rec.log("plots/pitch/estimate", rr.Scalars(m.pitch_deg))
        self.rec.log("plots/roll/estimate", rr.Scalars(m.roll_deg))
        self.rec.log("plots/body_offset/x", rr.Scalars(m.offset_body_m[0] * 100))
        self.rec.log("plots/body_offset/y", rr.Scalars(m.offset_body_m[1] * 100))


def recording(application: str = "blindhex", save: str | Path | None = None) -> rr.RecordingStream:
    rec = rr.RecordingStream(application)
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save))
    return rec


def _listening(port: int) -> bool:
    """Whether something already listens on this TCP port (a port in TIME_WAIT is free)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


def serve_web(rec: rr.RecordingStream, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> str:
    """A gRPC server holding the recording, and the web viewer connected to it. A port in
    use is Unreachable (exit 2, a resource that is not there) naming the flag to change: Rerun only logs a gRPC port it
    cannot take, and the viewer would then show whatever recording holds that port."""
    for what, port, flag in (("data server", grpc_port, "--grpc-port"), ("web viewer", web_port, "--web-port")):
        if _listening(port):
            raise Unreachable(f"the Rerun {what}'s port {port} is in use (another viewer, or another "
                                  f"run with --view?): choose another with {flag}")
    url = rec.serve_grpc(grpc_port=grpc_port)
    rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=url)
    return f"http://localhost:{web_port}/?url={url}"
