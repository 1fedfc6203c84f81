"""Leg forward/inverse kinematics in the body frame, vectorized over the six legs.

Joint conventions are those of robot/phantomx.toml: q[:, 0] coxa yaw from the mount yaw,
q[:, 1] femur pitch (+ up), q[:, 2] tibia angle from perpendicular-down (+ outward).
"""

from __future__ import annotations

import math

import numpy as np

from robot.description import JOINTS, Robot


class Unreachable(ValueError):
    """A foot target the leg cannot reach; the message says which leg and why."""


def fk(robot: Robot, q: np.ndarray) -> np.ndarray:
    """q (6, 3) rad -> p_body_foot (6, 3) m (the foot sphere centre)."""
    q = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)
    psi = robot.mount_yaws_rad + q[:, 0]
    a, t = q[:, 1], q[:, 2]
    u = robot.coxa_m + robot.femur_m * np.cos(a) + robot.tibia_m * np.sin(a + t)
    z = robot.femur_m * np.sin(a) - robot.tibia_m * np.cos(a + t)
    out = robot.mounts.copy()
    out[:, 0] += u * np.cos(psi)
    out[:, 1] += u * np.sin(psi)
    out[:, 2] += z
    return out


def jacobian(robot: Robot, q: np.ndarray) -> np.ndarray:
    """q (6, 3) rad -> (6, 3, 3): d p_body_foot / d q per leg (fk's derivative)."""
    q = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)
    psi = robot.mount_yaws_rad + q[:, 0]
    a, t = q[:, 1], q[:, 2]
    u = robot.coxa_m + robot.femur_m * np.cos(a) + robot.tibia_m * np.sin(a + t)
    du_da = -robot.femur_m * np.sin(a) + robot.tibia_m * np.cos(a + t)
    dz_da = robot.femur_m * np.cos(a) + robot.tibia_m * np.sin(a + t)
    du_dt, dz_dt = robot.tibia_m * np.cos(a + t), robot.tibia_m * np.sin(a + t)
    c, s = np.cos(psi), np.sin(psi)
    j = np.zeros((len(q), 3, 3))
    j[:, 0, 0], j[:, 1, 0] = -u * s, u * c
    j[:, 0, 1], j[:, 1, 1], j[:, 2, 1] = du_da * c, du_da * s, dz_da
    j[:, 0, 2], j[:, 1, 2], j[:, 2, 2] = du_dt * c, du_dt * s, dz_dt
    return j


def foot_forces(robot: Robot, q: np.ndarray, torque_nm: np.ndarray, up_body: np.ndarray | None = None) -> np.ndarray:
    """The force the ground puts on each foot (6, 3), N, body frame, from the joints'
    motor torques (6, 3), N m, in statics: torque + gravity's torque on the leg + J^T F = 0.
    Without `up_body` (the vertical in the body frame) the legs' own weight is left out (a
    foot in the air then reads about -1 N). A leg at a singular pose (stretched straight)
    gets the least-squares force."""
    j = jacobian(robot, q)
    tau = np.asarray(torque_nm, dtype=float).reshape(len(robot.legs), 3)
    if up_body is not None:
        tau = tau + leg_gravity_torques(robot, q, up_body)
    return -np.stack([np.linalg.lstsq(ji.T, ti, rcond=1e-6)[0] for ji, ti in zip(j, tau, strict=True)])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def ik_unchecked(robot: Robot, p_body_foot: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
    """p_body_foot (6, 3) -> (q (6, 3), reasons): reasons[i] is None when leg i can reach
    its target within its joint limits, else a sentence saying why not (q[i] is then the
    nearest-extension solution and must not be sent to a servo)."""
    p = np.asarray(p_body_foot, dtype=float).reshape(len(robot.legs), 3)
    d = p - robot.mounts
    psi = np.arctan2(d[:, 1], d[:, 0])
    qc = _wrap(psi - robot.mount_yaws_rad)
    u = np.hypot(d[:, 0], d[:, 1]) - robot.coxa_m
    z = d[:, 2]
    lf, lt = robot.femur_m, robot.tibia_m
    dist = np.hypot(u, z)
    # np.minimum(np.maximum()) is np.clip without its wrapper: this runs several times a tick.
    dc = np.minimum(np.maximum(dist, abs(lt - lf) + 1e-9), lf + lt - 1e-9)
    gamma = np.arccos(np.minimum(np.maximum((lf**2 + lt**2 - dc**2) / (2 * lf * lt), -1.0), 1.0))
    beta = np.arccos(np.minimum(np.maximum((lf**2 + dc**2 - lt**2) / (2 * lf * dc), -1.0), 1.0))
    q = np.empty((len(p), 3))
    q[:, 0], q[:, 1], q[:, 2] = qc, np.arctan2(z, u) + beta, gamma - np.pi / 2
    lim = robot.limits_rad
    finite = np.isfinite(p).all(axis=1)
    in_reach = (dist <= lf + lt) & (dist >= abs(lt - lf))
    in_limits = ((q >= lim[:, 0]) & (q <= lim[:, 1])).all(axis=1)
    reasons: list[str | None] = [None] * len(robot.legs)
    for i in np.nonzero(~(finite & in_reach & in_limits))[0]:
        reasons[i] = _why(robot, int(i), p[i], float(dist[i]), q[i])
    return q, reasons


def _why(robot: Robot, i: int, p: np.ndarray, dist: float, q: np.ndarray) -> str:
    lf, lt = robot.femur_m, robot.tibia_m
    name = robot.legs[i].name
    if not np.all(np.isfinite(p)):
        return f"{name}: target {p.tolist()} is not finite"
    if dist > lf + lt:
        return (f"{name}: target is {dist*1000:.1f} mm from the femur joint, beyond full "
                f"extension {(lf+lt)*1000:.1f} mm")
    if dist < abs(lt - lf):
        return (f"{name}: target is {dist*1000:.1f} mm from the femur joint, closer than the "
                f"folded leg allows {abs(lt-lf)*1000:.1f} mm")
    lim = robot.limits_rad
    for j, jn in enumerate(JOINTS):
        if not lim[j, 0] <= q[j] <= lim[j, 1]:
            return (f"{name}: {jn} angle {q[j]:+.3f} rad is outside its limits "
                    f"[{lim[j, 0]:+.3f}, {lim[j, 1]:+.3f}]")
    raise AssertionError("unreachable leg with no reason")


def ik(robot: Robot, p_body_foot: np.ndarray) -> np.ndarray:
    """p_body_foot (6, 3) -> q (6, 3); raises Unreachable naming the first bad leg."""
    q, reasons = ik_unchecked(robot, p_body_foot)
    bad = [r for r in reasons if r is not None]
    if bad:
        raise Unreachable("; ".join(bad))
    return q


def reachability(robot: Robot, p_body_foot: np.ndarray) -> list[str | None]:
    """Per leg: None when reachable, else why not."""
    return ik_unchecked(robot, p_body_foot)[1]


def leg_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """(6, 4, 3): coxa joint, femur joint, knee, foot of every leg in the body frame (for
    drawing the legs; the last point equals fk)."""
    q = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)
    psi = robot.mount_yaws_rad + q[:, 0]
    a, t = q[:, 1], q[:, 2]
    radial = np.stack([np.cos(psi), np.sin(psi), np.zeros(len(psi))], 1)
    up = np.array([0.0, 0.0, 1.0])
    m = robot.mounts
    hip = m + robot.coxa_m * radial
    knee = hip + robot.femur_m * (np.cos(a)[:, None] * radial + np.sin(a)[:, None] * up)
    foot = knee + robot.tibia_m * (np.sin(a + t)[:, None] * radial - np.cos(a + t)[:, None] * up)
    return np.stack([m, hip, knee, foot], 1)


# Where each part's mass sits, as services/sim/mjcf.py builds the robot from the same
# description: the body (without servos) at the origin, each coxa servo at its mount, each
# femur and tibia servo at the joint it drives (hip, knee), a bracket at its link's middle,
# the tibia's mass from 2 cm below the knee to the foot sphere's centre less its radius
# (the centre of that span), the foot sphere (FOOT_KG, not in the description's mass table).
FOOT_KG = 0.002
TIBIA_MASS_FROM_KNEE_M = 0.02


def leg_mass_moments(robot: Robot, q: np.ndarray) -> np.ndarray:
    """(6, 3) kg m: each leg's parts' masses times their places in the body frame (its coxa
    servo at the mount included), legs at q (6, 3) rad (see above)."""
    m = robot.mass
    pts = leg_points(robot, q)                        # (6, 4, 3): mount, hip, knee, foot
    mount, hip, knee, foot = pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]
    down = (foot - knee) / robot.tibia_m
    tibia_mid = knee + down * 0.5 * (TIBIA_MASS_FROM_KNEE_M + robot.tibia_m - robot.foot_radius_m)
    s, kg = m["servo_kg"], (m["coxa_bracket_kg"], m["femur_bracket_kg"], m["tibia_kg"])
    return (s * (mount + hip + knee) + kg[0] * 0.5 * (mount + hip) + kg[1] * 0.5 * (hip + knee)
            + kg[2] * tibia_mid + FOOT_KG * foot)


def leg_mass_kg(robot: Robot) -> float:
    """One leg's mass, its coxa servo and foot sphere included."""
    m = robot.mass
    return 3 * m["servo_kg"] + m["coxa_bracket_kg"] + m["femur_bracket_kg"] + m["tibia_kg"] + FOOT_KG


def total_mass_kg(robot: Robot) -> float:
    """The whole robot's mass as cog_body weighs it (the description's, and the feet)."""
    return robot.mass["body_without_servos_kg"] + len(robot.legs) * leg_mass_kg(robot)


def cog_body(robot: Robot, q: np.ndarray) -> np.ndarray:
    """The whole robot's centre of gravity in the body frame (3,), m, with its legs at q
    (6, 3) rad: the parts' masses (robot.mass) at their places (see above). What the robot
    knows of its own weight's position from its servos alone."""
    return leg_mass_moments(robot, q).sum(axis=0) / total_mass_kg(robot)


GRAVITY_M_S2 = 9.81
_DQ_RAD = 1e-6  # the step of leg_gravity_torques' derivative


def leg_gravity_torques(robot: Robot, q: np.ndarray, up_body: np.ndarray) -> np.ndarray:
    """(6, 3) N m: the torque gravity puts on each joint through its leg's own parts, the
    vertical being `up_body` (body frame): the derivative of the parts' potential energy
    with respect to each joint angle, negated. A motor holds its leg still against it
    with the opposite torque."""
    q = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)
    g = -GRAVITY_M_S2 * np.asarray(up_body, dtype=float) / np.linalg.norm(up_body)
    base = leg_mass_moments(robot, q) @ g
    out = np.empty_like(q)
    for j in range(3):
        dq = q.copy()
        dq[:, j] += _DQ_RAD
        out[:, j] = (leg_mass_moments(robot, dq) @ g - base) / _DQ_RAD
    return out


def quat_to_matrix(q: list[float] | np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation matrix."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def tilt_pitch_roll_deg(rot: np.ndarray) -> tuple[float, float, float]:
    """A body's tilt from vertical, pitch (nose up +) and roll (left side up +), degrees,
    from its world rotation matrix."""
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, rot[2, 2]))))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, rot[2, 0]))))
    roll = math.degrees(math.atan2(rot[2, 1], rot[2, 2]))
    return tilt, pitch, roll
