"""The gait's view of the servos: raw AX-12A registers <-> joint angles <-> feet."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot import Robot, ax12a
from robot.kinematics import fk, ik_unchecked
from schemas import ServoCommand, ServoState


@dataclass(frozen=True)
class Feedback:
    """One servo state in the gait's units, joint order, legs x joints."""

    stamp_ns: int
    q_rad: np.ndarray        # (6, 3) present joint angles
    speed_rad_s: np.ndarray  # (6, 3) Present Speed in the joint convention
    load: np.ndarray         # (6, 3) signed drive fraction in the joint convention
    p_body_foot_m: np.ndarray  # (6, 3) feet from the present angles
    read_ns: np.ndarray      # (6, 3) when each servo's values were read (a lost READ keeps the old time)
    # (6, 3) Present Voltage: the drive a Present Load stands for follows it (default: rated)
    voltage_v: np.ndarray = field(default_factory=lambda: np.full((6, 3), ax12a.RATED_VOLTAGE_V))


class ServoMap:
    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.ids = robot.servo_ids
        self.dirs = robot.directions
        self.offs = robot.zero_offsets_rad

    def order(self, ids: list[int]) -> np.ndarray:
        """Index taking a servo state's order to joint order; ValueError naming missing
        or unknown servos."""
        return self.robot.joint_order(ids, "servo state")

    def feedback(self, state: ServoState) -> Feedback:
        if state.robot != self.robot.name:
            raise ValueError(f"servo state from robot {state.robot!r}, expected {self.robot.name!r}")
        idx = self.order(state.ids)
        # The four registers' lists as one array, put in joint order at once.
        ticks, load_raw, speed_raw, read_ns, volt_dv = np.array(
            [state.position_ticks, state.load_raw, state.speed_raw, state.read_ns, state.voltage_dv],
            dtype=np.int64)[:, idx]
        q = ax12a.ticks_to_angle(ticks, self.dirs, self.offs).reshape(-1, 3)
        load = (ax12a.decode_load(load_raw) * self.dirs).reshape(-1, 3)
        speed = (ax12a.decode_speed(speed_raw) * self.dirs).reshape(-1, 3)
        return Feedback(stamp_ns=state.stamp_ns, q_rad=q, speed_rad_s=speed, load=load,
                        p_body_foot_m=fk(self.robot, q), read_ns=read_ns.reshape(-1, 3),
                        voltage_v=volt_dv.reshape(-1, 3) * 0.1)

    def goal_ticks(self, q_rad: np.ndarray) -> np.ndarray:
        return ax12a.angle_to_ticks(np.asarray(q_rad).reshape(-1), self.dirs, self.offs)

    def command(self, stamp_ns: int, seq: int, q_rad: np.ndarray, watch_legs: tuple[int, ...] | list[int] = ()) -> ServoCommand:
        """watch_legs: the legs whose femur and tibia the bus should read every cycle."""
        g = np.minimum(np.maximum(self.goal_ticks(q_rad), 0), 1023)
        watch = self.ids.reshape(-1, 3)[list(watch_legs), 1:].reshape(-1).tolist()
        return ServoCommand(robot=self.robot.name, stamp_ns=stamp_ns, seq=seq,
                            ids=self.ids.tolist(), goal_ticks=g.tolist(),
                            moving_speed=[0] * len(self.ids), watch_ids=watch)

    def solve(self, p_body_foot: np.ndarray, fallback_q: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
        """IK per leg; an unreachable leg keeps fallback_q (its last goal) and says why."""
        q, reasons = ik_unchecked(self.robot, p_body_foot)
        for i, r in enumerate(reasons):
            if r is not None:
                q[i] = fallback_q[i]
        return q, reasons
