"""The simulated robot: owns MuJoCo (model, data, stepping) and the 18 AX-12A models.

The only module that imports mujoco for the walking robot. It offers what a servo bus
offers (goals in, register readings out) plus ground truth, which only scoring and the
dashboard may read.
"""

from __future__ import annotations

import mujoco
import numpy as np

from robot import Robot, ax12a
from robot.kinematics import ik
from schemas import ServoState, SimTruth
from services.sim.ax12a_model import GearPlay, ReadoutNoise, ServoLaw, ServoSettings, read_registers
from services.sim.mjcf import scene_xml
from services.sim.terrain import FRICTION, SUPPLY_VOLTAGE_V, VOLTAGE_RANGE_V, Terrain
from services.sim.variation import RobotVariation, for_robot

SIM_TEMPERATURE_C = 38


def contiguous(idx: np.ndarray) -> slice | np.ndarray:
    """An index array as the slice it is, when its entries run 0, 1, 2... from a start."""
    idx = np.asarray(idx)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


SERVO_LAWS = ("native", "python")


class SimWorld:
    """The MuJoCo robot on a terrain, its servos the AX-12A's position law.

    law "native" (default): the law as MuJoCo's own actuator, a position servo whose gain
    is the compliance slope's (full drive over the slope, at the torque limit) and whose
    force range is the torque limit, back-EMF the joint damping; MuJoCo steps it at its own
    speed. What does not map is left out: the compliance margin (no drive within 1 tick of
    the set-point) and the punch (at least 32/1023 of full drive outside it), 1/32 of full
    drive either way; the set-point's slew toward the goal is applied once per control
    period. A Moving Speed set on any servo (its speed governor does not map) switches to:
    law "python": the firmware law in Python at every physics step (ax12a_model.ServoLaw),
    the actuator a torque motor. docs/model.md compares the two on the paper suite.
    voltage_v: the servos' supply, which Present Voltage reports and the motor law follows.
    variation: a randomized robot (services.sim.variation), its supply in place of
    voltage_v; one with punch or gear play drawn runs the law in Python, which has both."""

    def __init__(self, robot: Robot, terrain: Terrain, seed: int = 0,
                 noise: ReadoutNoise = ReadoutNoise(), fixed_base_z_m: float | None = None,
                 friction: float = FRICTION, law: str = "native", voltage_v: float = SUPPLY_VOLTAGE_V,
                 variation: RobotVariation | None = None) -> None:
        v = self.variation = variation or for_robot(robot, 0)
        if v.n_joints != len(robot.joint_names):
            raise ValueError(f"the randomized robot has {v.n_joints} joints, {robot.name} {len(robot.joint_names)}")
        voltage_v = v.voltage_v if v.voltage_v is not None else voltage_v
        if law not in SERVO_LAWS:
            raise ValueError(f"servo law must be one of {', '.join(SERVO_LAWS)}, got {law!r}")
        if not VOLTAGE_RANGE_V[0] <= voltage_v <= VOLTAGE_RANGE_V[1]:  # also false for NaN
            raise ValueError(f"the servos' supply voltage must be within {VOLTAGE_RANGE_V[0]:g}..{VOLTAGE_RANGE_V[1]:g} V, "
                             f"got {voltage_v!r}")
        self.voltage_v = float(voltage_v)
        self.stall_nm = float(ax12a.stall_torque_nm(voltage_v))
        self.law_name = law
        self.robot = robot
        self.terrain = terrain
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.xml = scene_xml(robot, terrain, fixed_base_z_m, friction)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._vary_model(v)
        names = robot.joint_names
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
        self._dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in names])
        self._act = np.array([m.actuator(n).id for n in names])
        # As slices where the addresses run in order (they do in our MJCF): views, not copies,
        # at every physics step.
        self._q_at, self._dq_at, self._act_at = (contiguous(a) for a in (self._qadr, self._dadr, self._act))
        self._foot_geoms = np.array([m.geom(f"{leg.name}_foot").id for leg in robot.legs])
        self._foot_of_geom = np.full(m.ngeom, -1)  # geom id -> leg index (-1: not a foot)
        self._foot_of_geom[self._foot_geoms] = np.arange(len(self._foot_geoms))
        self._foot_sites = np.array([m.site(f"{leg.name}_foot").id for leg in robot.legs])
        # geom id -> leg index for a leg's other parts (coxa, femur, tibia; -1: none), and which
        # geoms are the ground's (on the world body, not the robot's): a shin resting on an
        # edge carries weight as a foot does, and truth says where (shin_contacts).
        self._shin_of_geom = np.full(m.ngeom, -1)
        for j, leg in enumerate(robot.legs):
            for part in ("coxa", "femur", "tibia"):
                on = (m.geom_bodyid == m.body(f"{leg.name}_{part}").id) & (self._foot_of_geom < 0)
                self._shin_of_geom[on] = j
        self._ground_geom = m.body_rootid[m.geom_bodyid] == 0
        self._body = m.body("body").id
        self._dirs = robot.directions
        # Where each servo's potentiometer really reads zero: the robot file's offsets, plus
        # a randomized robot's calibration error (the gait knows only the robot file's).
        self._offs = robot.zero_offsets_rad + v.calibration_rad
        self._ids = robot.servo_ids.tolist()
        n = len(names)
        self.settings = ServoSettings.defaults(n)
        self.law = ServoLaw(self.settings, self.voltage_v, v.slope_scale, v.punch_scale)
        self.gear = GearPlay(v.backlash_rad, self.voltage_v) if np.any(v.backlash_rad > 0) else None
        q0 = ik(robot, robot.stance_feet()).reshape(-1)
        self.data.qpos[self._qadr] = q0
        mujoco.mj_forward(m, self.data)
        self.goal_rad = q0.copy()
        self.setpoint_rad = q0.copy()
        self.duty = np.zeros(n)
        self._pending: tuple[np.ndarray, np.ndarray, float] | None = None  # goals landing later in a period
        self._native = False
        self._configure_actuators()

    def _vary_model(self, v: RobotVariation) -> None:
        """A randomized robot's links' masses (and so their inertias) and its feet's friction."""
        if v.nominal:
            return
        m = self.model
        for name, k in zip(v.links, v.mass_scale, strict=True):
            b = m.body(name).id
            m.body_mass[b] *= k
            m.body_inertia[b] *= k
        if v.foot_friction is not None:
            feet = [m.geom(f"{leg.name}_foot").id for leg in self.robot.legs]
            m.geom_friction[feet, 0] = v.foot_friction
            m.geom_priority[feet] = 1  # a foot's own friction in its contacts, not the larger of the two
        mujoco.mj_setConst(m, self.data)

    def _configure_actuators(self) -> None:
        """The actuators as the law and the servos' settings make them (at start, and when
        a register write changed the settings)."""
        m, law, act = self.model, self.law, self._act
        stall = self.stall_nm
        self._native = self.law_name == "native" and not law.any_governed and not self.variation.needs_firmware_law
        if self._native:
            kp = stall * law.limit * law.inv_slope_rad  # full drive (at the limit) over the slope
            m.actuator_gainprm[act, 0] = kp
            m.actuator_biasprm[act, 1] = -kp
            m.actuator_forcerange[act, 0], m.actuator_forcerange[act, 1] = -stall * law.limit, stall * law.limit
        else:
            m.actuator_gainprm[act, 0] = 1.0
            m.actuator_biasprm[act, 1] = 0.0
            m.actuator_forcerange[act, 0], m.actuator_forcerange[act, 1] = -stall, stall

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def stamp_ns(self) -> int:
        return int(round(self.data.time * 1e9))

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def set_goals(self, goal_ticks: np.ndarray, moving_speed: np.ndarray, delay_s: float = 0.0) -> None:
        """Goal Position and Moving Speed registers, joint order (robot.joint_names);
        delay_s > 0: they land that far into the next advance (a bus's latency)."""
        if delay_s > 0:
            self._pending = (np.asarray(goal_ticks), np.asarray(moving_speed), delay_s)
            return
        self._pending = None
        self.goal_rad = ax12a.ticks_to_angle(np.asarray(goal_ticks), self._dirs, self._offs)
        self.settings.moving_speed = np.asarray(moving_speed, dtype=float)

    def advance(self, dt_s: float) -> None:
        """Run the physics for dt_s: the servos' law natively (the set-point moved once), or
        the firmware law in Python at every physics step. Goals set with a delay land at
        the physics step nearest it."""
        h = self.model.opt.timestep
        steps = max(1, int(round(dt_s / h)))
        if self._pending is not None:
            goal, speed, delay_s = self._pending
            first = min(steps, int(round(delay_s / h)))
            if first:
                self._advance_steps(first)
            self.set_goals(goal, speed)
            steps -= first
        if steps:
            self._advance_steps(steps)

    def _advance_steps(self, steps: int) -> None:
        m, d = self.model, self.data
        h = m.opt.timestep
        law = self.law
        if law.check():
            self._configure_actuators()
        sp, goal = self.setpoint_rad, self.goal_rad
        if self._native:
            sp[:] = law.advance_setpoint(sp, goal, steps * h)
            d.ctrl[self._act_at] = sp
            mujoco.mj_step(m, d, nstep=steps)
            self.duty = d.actuator_force[self._act_at] / self.stall_nm  # what Present Load reads
            return
        q, dq = d.qpos[self._q_at], d.qvel[self._dq_at]  # views (slices), read at each step
        duty = self.duty = np.empty(len(sp))
        stall = self.stall_nm  # drive torque = stall * duty (back-EMF: joint damping)
        gear = self.gear
        for _ in range(steps):
            if not isinstance(self._q_at, slice):
                q, dq = d.qpos[self._q_at], d.qvel[self._dq_at]
            law.step(sp, goal, q, dq, h, duty)  # the drive, as Present Load reads it
            d.ctrl[self._act_at] = stall * (duty if gear is None else gear.transmit(duty, dq, h))
            mujoco.mj_step(m, d)

    def read_state(self) -> ServoState:
        """One bus cycle: every servo's registers 36..43 as the AX-12A would report them.
        The sim reads all 18 at the same physics instant (read_ns is that instant)."""
        d = self.data
        v = self.variation
        pos, spd, load = read_registers(d.qpos[self._qadr], d.qvel[self._dadr], self.duty,
                                        self._dirs, self._offs, self.noise, self.rng, v.load_scale, v.load_bias)
        t = self.stamp_ns
        n = len(self._ids)
        return ServoState(robot=self.robot.name, stamp_ns=t, ids=self._ids,
                          position_ticks=pos.tolist(), speed_raw=spd.tolist(),
                          load_raw=load.tolist(), voltage_dv=[int(round(self.voltage_v * 10))] * n,
                          temperature_c=[SIM_TEMPERATURE_C] * n, read_ns=[t] * n)

    # ---- ground truth: scoring and dashboard only ----
    def body_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return d.xpos[self._body].copy(), d.xquat[self._body].copy()

    def body_rotation(self) -> np.ndarray:
        return self.data.xmat[self._body].reshape(3, 3).copy()

    def cog(self) -> np.ndarray:
        """The whole robot's centre of gravity in the world (3,)."""
        return self.data.subtree_com[self._body].copy()

    def feet_world(self) -> np.ndarray:
        return self.data.site_xpos[self._foot_sites].copy()

    def foot_contacts(self) -> np.ndarray:
        """(6,) bool: each foot's geom in some contact now."""
        legs = self._foot_of_geom[self.data.contact.geom.ravel()]
        out = np.zeros(len(self._foot_geoms), dtype=bool)
        out[legs[legs >= 0]] = True
        return out

    def foot_normal_forces_n(self) -> np.ndarray:
        """(6,) the normal force on each foot from its contacts now, N (ground truth: for
        scoring and tests of what the servos' loads say, never for the gait)."""
        out = np.zeros(len(self._foot_geoms))
        f6 = np.zeros(6)
        for k in range(self.data.ncon):
            g = self.data.contact.geom[k]
            leg = max(self._foot_of_geom[g[0]], self._foot_of_geom[g[1]])
            if leg >= 0:
                mujoco.mj_contactForce(self.model, self.data, k, f6)
                out[leg] += abs(f6[0])
        return out

    def shin_contacts(self) -> list[list[float] | None]:
        """Per leg, where a part of it other than its foot touches the ground (world, m; the
        mean of those contacts), None where none does."""
        d = self.data
        out: list[list[float] | None] = [None] * len(self._foot_geoms)
        if d.ncon == 0:
            return out
        g = d.contact.geom
        leg = np.where(self._ground_geom[g[:, 0]], self._shin_of_geom[g[:, 1]],
                       np.where(self._ground_geom[g[:, 1]], self._shin_of_geom[g[:, 0]], -1))
        if leg.max() < 0:
            return out  # the usual tick: feet only
        for j in set(leg[leg >= 0].tolist()):
            out[j] = d.contact.pos[leg == j].mean(axis=0).tolist()
        return out

    def truth(self) -> SimTruth:
        p, q = self.body_pose()
        return SimTruth(robot=self.robot.name, stamp_ns=self.stamp_ns,
                        p_world_body_m=p.tolist(), q_world_body=np.minimum(np.maximum(q, -1), 1).tolist(),
                        p_world_foot_m=self.feet_world().tolist(),
                        foot_contact=self.foot_contacts().tolist(),
                        p_world_shin_m=self.shin_contacts(),
                        terrain_height_m=float(self.terrain.height_m(p[0], p[1])),
                        p_world_cog_m=self.cog().tolist(),
                        servo_load=np.clip(self.duty, -1.0, 1.0).tolist())
