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
    jt = jacobian(robot, q).transpose(0, 2, 1)
    tau = np.asarray(torque_nm, dtype=float).reshape(len(robot.legs), 3)
    if up_body is not None:
        tau = tau + leg_gravity_torques(robot, q, up_body)
    return -_lstsq3(jt, tau)


def _lstsq3(a: np.ndarray, b: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """x (n, 3) minimising |a[i] x[i] - b[i]| for each of n 3x3 systems at once, as
    np.linalg.lstsq(a[i], b[i], rcond) solves one: singular values below rcond times the
    largest count as zero, so a leg stretched straight gets the least-squares answer.
    Where |det| > 1e-4 |a|_F^3 the smallest singular value is above 1e-4 of the largest
    (|det| = s1 s2 s3 <= s_max^2 s_min, s_max <= |a|_F): the system is solved as it is."""
    det = np.linalg.det(a)
    plain = np.abs(det) > 1e-4 * np.einsum("nij,nij->n", a, a) ** 1.5
    if plain.all():
        return np.linalg.solve(a, b[..., None])[..., 0]
    x = np.empty_like(b)
    if plain.any():
        x[plain] = np.linalg.solve(a[plain], b[plain][..., None])[..., 0]
    u, s, vt = np.linalg.svd(a[~plain])
    inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > rcond * s[:, :1])
    x[~plain] = np.einsum("nji,nj->ni", vt, inv * np.einsum("nji,nj->ni", u, b[~plain]))
    return x


def _leg_constants(robot: Robot) -> tuple[list[list[float]], list[float], list[list[float]]]:
    """Mounts, mount yaws and joint limits as plain floats, once per robot (ik_unchecked
    runs a few times a tick, and on six legs Python's math beats numpy's calls)."""
    hit = _CONSTANTS.get(id(robot))
    if hit is None or hit[0] is not robot:
        hit = _CONSTANTS[id(robot)] = (robot, (robot.mounts.tolist(), robot.mount_yaws_rad.tolist(),
                                               robot.limits_rad.tolist()))
    return hit[1]


_CONSTANTS: dict[int, tuple[Robot, tuple[list[list[float]], list[float], list[list[float]]]]] = {}


def ik_unchecked(robot: Robot, p_body_foot: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
    """p_body_foot (6, 3) -> (q (6, 3), reasons): reasons[i] is None when leg i can reach
    its target within its joint limits, else a sentence saying why not (q[i] is then the
    nearest-extension solution and must not be sent to a servo)."""
    p = np.asarray(p_body_foot, dtype=float).reshape(len(robot.legs), 3)
    mounts, yaws, lim = _leg_constants(robot)
    (c_lo, c_hi), (f_lo, f_hi), (t_lo, t_hi) = lim
    lf, lt, lc = robot.femur_m, robot.tibia_m, robot.coxa_m
    shortest, longest = abs(lt - lf), lf + lt
    pi, two_pi = math.pi, 2 * math.pi
    q: list[tuple[float, float, float]] = []
    reasons: list[str | None] = []
    for i, (x, y, z) in enumerate(p.tolist()):
        mx, my, mz = mounts[i]
        dx, dy, dz = x - mx, y - my, z - mz
        qc = (math.atan2(dy, dx) - yaws[i] + pi) % two_pi - pi
        u = math.hypot(dx, dy) - lc
        dist = math.hypot(u, dz)
        dc = min(max(dist, shortest + 1e-9), longest - 1e-9)
        gamma = math.acos(min(max((lf * lf + lt * lt - dc * dc) / (2 * lf * lt), -1.0), 1.0))
        beta = math.acos(min(max((lf * lf + dc * dc - lt * lt) / (2 * lf * dc), -1.0), 1.0))
        qf, qt = math.atan2(dz, u) + beta, gamma - pi / 2
        qi = (qc, qf, qt)
        q.append(qi)
        ok = (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and shortest <= dist <= longest
              and c_lo <= qc <= c_hi and f_lo <= qf <= f_hi and t_lo <= qt <= t_hi)
        reasons.append(None if ok else _why(robot, i, p[i], dist, np.array(qi)))
    return np.array(q).reshape(len(robot.legs), 3), reasons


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


def extension(robot: Robot, q: np.ndarray) -> np.ndarray:
    """(6,) each leg's femur-joint-to-foot distance over its full extension (femur + tibia),
    from its knee angle (q (6, 3)): 1 is the leg stretched straight, where its Jacobian is
    singular and a force at the foot is no longer told from the joints' torques."""
    lf, lt = robot.femur_m, robot.tibia_m
    knee = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)[:, 2] + math.pi / 2  # interior angle
    return np.sqrt(np.maximum(lf * lf + lt * lt - 2 * lf * lt * np.cos(knee), 0.0)) / (lf + lt)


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


def leg_gravity_torques(robot: Robot, q: np.ndarray, up_body: np.ndarray) -> np.ndarray:
    """(6, 3) N m: the torque gravity puts on each joint through its leg's own parts, the
    vertical being `up_body` (body frame): the derivative of the parts' potential energy
    with respect to each joint angle, negated. A motor holds its leg still against it
    with the opposite torque.

    In closed form: leg_mass_moments is a constant plus rho * radial + zeta * up, radial the
    leg's horizontal direction (psi), rho and zeta the mass-weighted reach and height
    along the femur (angle a) and the tibia (a + t); each torque is gravity dotted with
    that sum's derivative by one joint angle (tests/test_kinematics checks it against a
    central difference of leg_mass_moments)."""
    q = np.asarray(q, dtype=float).reshape(len(robot.legs), 3)
    g = -GRAVITY_M_S2 * np.asarray(up_body, dtype=float) / np.linalg.norm(up_body)
    # leg_mass_moments regrouped: hip_kg * hip + knee_kg * knee + tibia_kg_m * (the tibia's
    # unit direction), plus what does not move (the mount).
    m = robot.mass
    s = m["servo_kg"]
    hip_kg = s + 0.5 * (m["coxa_bracket_kg"] + m["femur_bracket_kg"])
    knee_kg = s + 0.5 * m["femur_bracket_kg"] + m["tibia_kg"] + FOOT_KG
    tibia_kg_m = (m["tibia_kg"] * 0.5 * (TIBIA_MASS_FROM_KNEE_M + robot.tibia_m - robot.foot_radius_m)
                  + FOOT_KG * robot.tibia_m)
    psi = robot.mount_yaws_rad + q[:, 0]
    a, at = q[:, 1], q[:, 1] + q[:, 2]
    cp, sp, ca, sa, cat, sat = np.cos(psi), np.sin(psi), np.cos(a), np.sin(a), np.cos(at), np.sin(at)
    kf = knee_kg * robot.femur_m
    rho = (hip_kg + knee_kg) * robot.coxa_m + kf * ca + tibia_kg_m * sat
    g_radial, g_across = g[0] * cp + g[1] * sp, g[1] * cp - g[0] * sp  # gravity along radial, d radial/d psi
    out = np.empty_like(q)
    out[:, 0] = rho * g_across
    out[:, 1] = (tibia_kg_m * cat - kf * sa) * g_radial + (kf * ca + tibia_kg_m * sat) * g[2]
    out[:, 2] = tibia_kg_m * (cat * g_radial + sat * g[2])
    return out


def stance_torques_nm(robot: Robot, q: np.ndarray, foot_force_n: np.ndarray, up_body: np.ndarray) -> np.ndarray:
    """(6, 3) N m: the motor torques that hold each leg at q with the ground pushing its
    foot with foot_force_n (3,) or (6, 3), body frame, the vertical up_body: the statics of
    foot_forces solved the other way (torque = -(gravity's torque + J^T F))."""
    f = np.broadcast_to(np.asarray(foot_force_n, dtype=float), (len(robot.legs), 3))
    return -(np.einsum("lji,lj->li", jacobian(robot, q), f) + leg_gravity_torques(robot, q, up_body))


def quat_to_matrix(q: list[float] | np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation matrix."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(rot: np.ndarray) -> list[float]:
    """3x3 rotation matrix -> unit quaternion (w, x, y, z), w >= 0 (quat_to_matrix's inverse)."""
    m = np.asarray(rot, dtype=float)
    # Shepperd: from the largest of the four squared components, for precision.
    sq = np.array([1 + m[0, 0] + m[1, 1] + m[2, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2],
                   1 - m[0, 0] + m[1, 1] - m[2, 2], 1 - m[0, 0] - m[1, 1] + m[2, 2]])
    k = int(np.argmax(sq))
    s = 2.0 * math.sqrt(max(sq[k], 1e-300))
    if k == 0:
        q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        q = [(m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s]
    else:
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4]
    v = np.array(q) / np.linalg.norm(q)
    return (v if v[0] >= 0 else -v).tolist()


def tilt_pitch_roll_deg(rot: np.ndarray) -> tuple[float, float, float]:
    """A body's tilt from vertical, pitch (nose up +) and roll (left side up +), degrees,
    from its world rotation matrix."""
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, rot[2, 2]))))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, rot[2, 0]))))
    roll = math.degrees(math.atan2(rot[2, 1], rot[2, 2]))
    return tilt, pitch, roll
