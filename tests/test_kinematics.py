"""Leg IK/FK: round trip, reachability reasons, and agreement with MuJoCo's own model."""

import math

import mujoco
import numpy as np
import pytest

from robot.kinematics import Unreachable, extension, fk, ik, ik_unchecked, leg_points, reachability
from services.sim.terrain import parse_terrain
from services.sim.world import SimWorld


def random_q(robot, rng, n):
    lo, hi = robot.limits_rad[:, 0], robot.limits_rad[:, 1]
    return rng.uniform(lo * 0.95, hi * 0.95, (n, 6, 3))


def test_ik_fk_round_trip(robot):
    """FK then IK gives back the angles wherever the IK's knee-up branch applies (tibia
    within +-90 deg of perpendicular, foot outside the coxa axis)."""
    rng = np.random.default_rng(1)
    checked = 0
    for q in random_q(robot, rng, 400):
        q[:, 2] = np.clip(q[:, 2], -1.3, 1.5)
        p = fk(robot, q)
        q2, reasons = ik_unchecked(robot, p)
        for leg in range(6):
            d = p[leg, :2] - robot.mounts[leg, :2]
            outside = np.hypot(*d) > robot.coxa_m + 1e-3
            if reasons[leg] is None and outside:
                checked += 1
                assert np.allclose(q2[leg], q[leg], atol=1e-7), robot.legs[leg].name
        assert np.allclose(fk(robot, q2)[[r is None for r in reasons]],
                           p[[r is None for r in reasons]], atol=1e-9)
    assert checked > 1500  # most of the 2400 sampled legs


def test_stance_is_reachable(robot):
    assert reachability(robot, robot.stance_feet()) == [None] * 6


@pytest.mark.parametrize("offset, reason", [
    ((0.3, 0.0, 0.0), "beyond full extension"),
    ((0.0, 0.0, 0.09), "outside its limits|closer than the folded leg"),
    ((np.nan, 0.0, 0.0), "not finite"),
], ids=["too-far", "too-high", "nan"])
def test_unreachable_says_why(robot, offset, reason):
    p = robot.stance_feet()
    p[0] += offset
    with pytest.raises(Unreachable, match=f"left_front: .*({reason})"):
        ik(robot, p)


def test_fk_matches_mujoco_within_1mm_across_workspace(robot):
    world = SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=0.5)
    m, d = world.model, world.data
    rng = np.random.default_rng(2)
    worst = 0.0
    for q in random_q(robot, rng, 300):
        d.qpos[world._qadr] = q.reshape(-1)
        mujoco.mj_kinematics(m, d)
        p_world_body, _ = world.body_pose()
        rot = world.body_rotation()
        p_body_foot = (world.feet_world() - p_world_body) @ rot
        worst = max(worst, float(np.abs(p_body_foot - fk(robot, q)).max()))
    assert worst < 1e-3, f"FK differs from MuJoCo by {worst * 1000:.3f} mm"


def test_quaternion_matrix_and_tilt_pitch_roll():
    from robot.kinematics import quat_to_matrix, tilt_pitch_roll_deg
    a = np.radians(10.0)
    nose_up = quat_to_matrix([np.cos(a / 2), 0.0, -np.sin(a / 2), 0.0])  # about -y: the nose (+x) goes up
    assert np.allclose(nose_up @ nose_up.T, np.eye(3)) and (nose_up @ [1, 0, 0])[2] > 0
    tilt, pitch, roll = tilt_pitch_roll_deg(nose_up)
    assert tilt == pytest.approx(10.0) and pitch == pytest.approx(10.0) and roll == pytest.approx(0.0, abs=1e-9)
    left_up = quat_to_matrix([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])   # about +x: the left side (+y) goes up
    assert tilt_pitch_roll_deg(left_up)[2] == pytest.approx(10.0)


def test_leg_points_end_at_the_feet(robot):
    from robot.kinematics import leg_points
    q = ik(robot, robot.stance_feet())
    assert np.allclose(leg_points(robot, q)[:, -1], fk(robot, q))


def test_jacobian_is_fks_derivative(robot):
    from robot.kinematics import jacobian
    rng = np.random.default_rng(4)
    h = 1e-6
    for q in random_q(robot, rng, 20):
        j = jacobian(robot, q)
        for k in range(3):
            dq = np.zeros((6, 3))
            dq[:, k] = h
            assert np.allclose((fk(robot, q + dq) - fk(robot, q - dq)) / (2 * h), j[:, :, k], atol=1e-8)


def test_foot_forces_from_the_servos_torques_match_mujocos_contacts(robot):
    """The robot standing in MuJoCo: each foot's vertical force from its joints' actuator
    torques (statics, the legs' own weight left out) against MuJoCo's own contact force, in
    the body frame. The estimate falls short by the leg's own weight, about 1 N a leg."""
    from robot.kinematics import foot_forces
    world = SimWorld(robot, parse_terrain("flat"))
    world.advance(1.0)
    m, d = world.model, world.data
    est = foot_forces(robot, world.joint_positions().reshape(6, 3), d.qfrc_actuator[world._dadr].reshape(6, 3))
    rot = world.body_rotation()
    true = np.zeros((6, 3))
    f6 = np.zeros(6)
    for k in range(d.ncon):
        c = d.contact[k]
        leg = world._foot_of_geom[[c.geom1, c.geom2]].max()
        if leg < 0:
            continue
        mujoco.mj_contactForce(m, d, k, f6)
        frame = c.frame.reshape(3, 3)  # rows: the contact normal, then the two tangents
        f_world = frame.T @ f6[:3]
        if world._foot_of_geom[c.geom1] >= 0:  # the force is on geom2: flip it for geom1's foot
            f_world = -f_world
        true[leg] += rot.T @ f_world
    assert true[:, 2].sum() > 15.0  # the whole robot stands on its feet
    legs_own_weight = true[:, 2] - est[:, 2]  # what the servos hold up of the leg itself
    assert np.all((legs_own_weight > 0.3) & (legs_own_weight < 1.5)), (est[:, 2], true[:, 2])
    # Given the vertical, the legs' own weight is accounted for (leg_gravity_torques): what
    # is left, about 0.1 N a foot, is the gears' friction holding part of the load.
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    weighed = foot_forces(robot, world.joint_positions().reshape(6, 3),
                          d.qfrc_actuator[world._dadr].reshape(6, 3), up)
    assert np.abs(weighed - true).max() < 0.2, weighed - true


def test_leg_gravity_torques_are_the_legs_weight_about_each_joint(robot):
    """Against MuJoCo's own gravity force on the legs' joints (qfrc_bias with the robot
    at rest), in a pose away from the stance and with the body tilted."""
    from robot.kinematics import leg_gravity_torques
    world = SimWorld(robot, parse_terrain("flat"))
    m, d = world.model, world.data
    q = ik(robot, robot.stance_feet() + np.array([0.02, -0.01, 0.03]))
    d.qpos[world._qadr] = q.ravel()
    root = m.jnt_qposadr[m.joint("root").id]
    half = 0.5 * math.radians(25.0)
    d.qpos[root + 3:root + 7] = [math.cos(half), math.sin(half) * 0.6, math.sin(half) * 0.8, 0.0]  # tilted 25 deg
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    up = world.body_rotation().T @ np.array([0.0, 0.0, 1.0])
    assert up[2] < math.cos(math.radians(20.0))
    # qfrc_bias is what the joints need against gravity (at rest): minus gravity's torque.
    assert np.allclose(leg_gravity_torques(robot, q, up), -d.qfrc_bias[world._dadr].reshape(6, 3), atol=1e-5)


def test_cog_body_matches_mujocos_centre_of_mass(robot):
    """The robot's own model of where its weight is (the description's masses at their
    parts, legs at q) against MuJoCo's centre of mass of the same robot, in poses across
    the workspace; the robot's whole mass is the model's too."""
    from robot.kinematics import FOOT_KG, cog_body
    world = SimWorld(robot, parse_terrain("flat"))
    m, d = world.model, world.data
    rng = np.random.default_rng(7)
    moved = []
    for _ in range(5):
        q = ik(robot, robot.stance_feet() + rng.normal(0.0, 0.02, (6, 3)))
        d.qpos[world._qadr] = q.ravel()
        mujoco.mj_forward(m, d)
        rot, p = d.xmat[world._body].reshape(3, 3), d.xpos[world._body]
        truth = rot.T @ (d.subtree_com[world._body] - p)
        assert np.allclose(cog_body(robot, q), truth, atol=1e-6)
        moved.append(truth)
    assert np.ptp(np.array(moved), axis=0).max() > 1e-3  # the legs' poses did move it
    assert m.body_subtreemass[world._body] == pytest.approx(robot.total_mass_kg + 6 * FOOT_KG, rel=1e-9)


def test_leg_gravity_torques_are_the_derivative_of_the_legs_potential(robot):
    """The closed form against a central difference of leg_mass_moments' potential energy
    (what the torques are by definition), over random poses and verticals."""
    from robot.kinematics import GRAVITY_M_S2, leg_gravity_torques, leg_mass_moments
    rng = np.random.default_rng(3)
    h = 1e-6
    for q in random_q(robot, rng, 50):
        up = rng.normal(size=3)
        g = -GRAVITY_M_S2 * up / np.linalg.norm(up)
        fd = np.empty((6, 3))
        for j in range(3):
            dq = np.zeros((6, 3))
            dq[:, j] = h
            fd[:, j] = (leg_mass_moments(robot, q + dq) @ g - leg_mass_moments(robot, q - dq) @ g) / (2 * h)
        assert np.allclose(leg_gravity_torques(robot, q, up), fd, atol=1e-8), (q, up)


def test_the_batched_solve_is_lstsq_leg_by_leg():
    """foot_forces solves six 3x3 systems at once; each answer is np.linalg.lstsq's, also for a
    leg stretched straight (rank 2: the least-squares answer), nearly so (below rcond) and
    ill-conditioned but above it."""
    from robot.kinematics import _lstsq3
    rng = np.random.default_rng(4)
    for k in range(300):
        a = rng.normal(size=(6, 3, 3)) * rng.uniform(0.01, 1.0)
        b = rng.normal(size=(6, 3))
        if k % 3:
            a[0, :, 2] = 2 * a[0, :, 0] + a[0, :, 1]      # singular
            a[1, :, 1] = a[1, :, 0] * (1 + 1e-9)           # singular below rcond 1e-6
            a[2, :, 1] = a[2, :, 0] * (1 + 1e-4)           # ill-conditioned, above it
        want = np.stack([np.linalg.lstsq(ai, bi, rcond=1e-6)[0] for ai, bi in zip(a, b, strict=True)])
        assert np.allclose(_lstsq3(a, b), want, rtol=1e-9, atol=1e-9 * np.abs(want).max()), k


def test_ik_is_the_same_leg_by_leg_and_names_each_bad_leg(robot):
    """ik_unchecked works leg by leg in plain floats: each leg's answer does not depend on
    the others, and every bad leg gets its own reason."""
    rng = np.random.default_rng(5)
    p = robot.stance_feet() + rng.normal(0, 0.01, (6, 3))
    q, reasons = ik_unchecked(robot, p)
    assert q.shape == (6, 3) and reasons == [None] * 6
    bad = p.copy()
    yaw = robot.mount_yaws_rad[1]
    bad[1] += 0.3 * np.array([np.cos(yaw), np.sin(yaw), 0.0])  # straight out, beyond reach
    bad[4, 2] = np.inf
    q2, reasons2 = ik_unchecked(robot, bad)
    assert "beyond full extension" in reasons2[1] and "not finite" in reasons2[4]
    assert [r is None for r in reasons2] == [True, False, True, True, False, True]
    keep = [0, 2, 3, 5]
    assert np.array_equal(q2[keep], q[keep])


def test_extension_is_the_femur_joint_to_foot_distance_over_the_leg_stretched(robot):
    feet = robot.stance_feet()
    feet[:, 2] -= np.linspace(0.0, 0.06, 6)  # from the stance down to a deep search
    q = ik(robot, feet)
    pts = leg_points(robot, q)
    want = np.linalg.norm(pts[:, 3] - pts[:, 1], axis=1) / (robot.femur_m + robot.tibia_m)
    assert extension(robot, q) == pytest.approx(want, abs=1e-9)
    assert extension(robot, q).max() < 1.0
    straight = q.copy()
    straight[:, 2] = math.pi / 2  # the knee's interior angle a straight line
    assert extension(robot, straight) == pytest.approx(np.ones(6))
