"""MJCF model tests: every scene compiles and steps without warnings; names and lengths
match the schema's joints and the kinematics; plausible masses."""

import mujoco
import numpy as np
import pytest

from services.sim.ax12a_model import BACK_EMF_DAMPING_NM_S
from services.sim.mjcf import ARMATURE_KG_M2
from services.sim.terrain import FRICTION, block_heights, parse_terrain
from services.sim.world import SimWorld

SPECS = ["flat", "gap:20", "gap:4:30", "slope:10", "slope:20", "slope:30", "slope:-20", "stairs:3", "stairs:5",
         "stairs:-3", "stairs:3:30", "blocks:4", "blocks:4:3", "blocks:6:1"]


@pytest.mark.parametrize("spec", SPECS)
def test_scene_compiles_and_steps_without_warnings(robot, spec):
    world = SimWorld(robot, parse_terrain(spec), seed=1)
    rng = np.random.default_rng(0)
    q0 = world.goal_rad.copy()
    lim = robot.joint_limits_rad
    for _ in range(100):  # 1 s of random goals around the stance
        g = np.clip(q0 + rng.normal(0, 0.3, 18), lim[:, 0], lim[:, 1])
        world.goal_rad = g
        world.advance(0.01)
    d = world.data
    warnings = {mujoco.mjtWarning(i).name: int(d.warning[i].number)
                for i in range(len(d.warning)) if d.warning[i].number}
    assert warnings == {}
    assert np.all(np.isfinite(d.qpos))


def test_actuators_are_the_schema_joints(robot):
    m = SimWorld(robot, parse_terrain("flat")).model
    assert [m.actuator(i).name for i in range(m.nu)] == robot.joint_names
    for n in robot.joint_names:
        j = m.joint(n)
        assert j.damping[0] == pytest.approx(BACK_EMF_DAMPING_NM_S, rel=1e-5)
        assert j.armature[0] == pytest.approx(ARMATURE_KG_M2, rel=1e-5)


def test_link_lengths_match_kinematics(robot):
    m = SimWorld(robot, parse_terrain("flat")).model
    for leg in robot.legs:
        assert np.linalg.norm(m.body(f"{leg.name}_femur").pos) == pytest.approx(robot.coxa_m)
        assert np.linalg.norm(m.body(f"{leg.name}_tibia").pos) == pytest.approx(robot.femur_m)
        assert np.linalg.norm(m.site(f"{leg.name}_foot").pos) == pytest.approx(robot.tibia_m)


def test_masses_are_plausible(robot):
    m = SimWorld(robot, parse_terrain("flat")).model
    assert float(m.body_subtreemass[m.body("body").id]) == pytest.approx(robot.total_mass_kg, abs=0.02)
    assert 1.9 < robot.total_mass_kg < 2.2


def test_standing_robot_rests_at_the_stance_height(robot):
    world = SimWorld(robot, parse_terrain("flat"))
    world.advance(1.0)
    p, _ = world.body_pose()
    feet_z = world.feet_world()[:, 2]
    assert world.foot_contacts().all()
    assert p[2] - feet_z.mean() == pytest.approx(robot.stance_height_m, abs=0.005)

    assert world.shin_contacts() == [None] * 6  # standing: only the feet touch
    assert world.truth().p_world_shin_m == [None] * 6
    # The feet's contact forces carry the whole robot, each its part of it.
    forces = world.foot_normal_forces_n()
    weight = float(world.model.body_subtreemass[world._body]) * 9.81
    assert forces.sum() == pytest.approx(weight, rel=0.02)
    assert (forces > 0.05 * weight).all()


def test_a_leg_resting_on_the_ground_with_more_than_its_foot_is_said_where(robot):
    """Truth says where a leg touches the ground with a part other than its foot (a shin on
    an edge carries weight too): each leg of a body held 2 cm above the floor, the legs in
    their stance pose, presses more than its foot into it, at a point nearest its own mount."""
    world = SimWorld(robot, parse_terrain("flat"), fixed_base_z_m=0.02)
    mujoco.mj_forward(world.model, world.data)
    shins = world.shin_contacts()
    assert all(p is not None for p in shins)
    mounts = robot.mounts[:, :2]  # the body is held over the origin
    for j, p in enumerate(shins):
        assert p is not None and abs(p[2]) < 0.05
        assert int(np.argmin(np.linalg.norm(mounts - np.array(p[:2]), axis=1))) == j


@pytest.mark.parametrize("spec, message", [
    ("", "empty"), ("hills", "unknown kind"), ("slope", "slope:DEG"), ("slope:abc", "DEG must be a number"),
    ("slope:60", "within -45..45"), ("slope:0", "non-zero"), ("stairs:0", "RISE_CM"),
    ("stairs:3:2", "TREAD_CM"), ("blocks:-1", "MAX_CM"), ("blocks:4:x", "SEED"), ("flat:1", "no arguments"),
    ("slope:nan", "finite"), ("gap", "gap:WIDTH_CM"), ("gap:0.5", "WIDTH_CM must be within"),
    ("gap:20:80", "DEPTH_CM must be within"),
])
def test_bad_terrain_spec(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_terrain(spec)


@pytest.mark.parametrize("spec, x, z", [
    ("flat", 1.0, 0.0), ("slope:20", 1.3, np.tan(np.radians(20))), ("slope:-20", 1.3, 2.5 * np.sin(np.radians(20)) - np.tan(np.radians(20))),
    ("stairs:3", 0.31, 0.03), ("stairs:3", 0.51, 0.06), ("stairs:-3", 0.31, 0.33),
    ("gap:20", 0.29, 0.0), ("gap:20", 0.31, -0.10), ("gap:20:30", 0.49, -0.30), ("gap:20", 0.51, 0.0),
])
def test_terrain_height_matches_the_geometry(robot, spec, x, z):
    """Ground truth height agrees with where MuJoCo finds the surface (a ray cast)."""
    t = parse_terrain(spec)
    world = SimWorld(robot, t)
    geomid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(world.model, world.data, np.array([x, 0.5, 5.0]), np.array([0, 0, -1.0]),
                         None, 1, -1, geomid)
    assert 5.0 - dist == pytest.approx(float(t.height_m(x, 0.5)), abs=1e-4)
    assert float(t.height_m(x, 0.5)) == pytest.approx(z, abs=1e-3)


@pytest.mark.parametrize("top", [0.04, 0.06, 0.10])
@pytest.mark.parametrize("seed", range(5))
def test_block_neighbours_within_rule(top, seed):
    h = block_heights(top, seed)
    assert h.min() >= 0 and h.max() <= top + 1e-9
    assert np.abs(np.diff(h, axis=0)).max() <= 0.04 + 1e-9
    assert np.abs(np.diff(h, axis=1)).max() <= 0.04 + 1e-9
    assert h[:, 0].max() <= 0.04 + 1e-9
    assert np.array_equal(h, block_heights(top, seed))  # deterministic


def test_block_neighbour_rule_follows_from_the_legs_reach(robot):
    """The rule comes from the robot, not from a gait's lift: over the whole step (home
    +- half a step length, body at its 0.1 m height) every PhantomX foot can rise at least
    the adaptive gait's lift, and a neighbour up to the rule's height is cleared by it with
    BLOCK_CLEARANCE_M to spare. The baseline's 2 cm lift does not enter."""
    from robot.kinematics import reachability
    from services.gait.config import default_config
    from services.sim.terrain import BLOCK_CLEARANCE_M, BLOCK_MAX_NEIGHBOUR_STEP_M

    cfg = default_config("adaptive")
    home = robot.stance_feet(cfg.body_height_m)
    reach = []
    for leg in range(6):
        for dx in np.linspace(-cfg.step_length_m / 2, cfg.step_length_m / 2, 5):
            z = 0.0
            while True:
                test = home.copy()
                test[leg] += [dx, 0.0, z + 0.001]
                if reachability(robot, test)[leg] is not None:
                    break
                z += 0.001
            reach.append(z)
    assert min(reach) >= cfg.step_height_m, min(reach)
    assert BLOCK_MAX_NEIGHBOUR_STEP_M == pytest.approx(cfg.step_height_m - BLOCK_CLEARANCE_M)
    assert default_config("regular").step_height_m < BLOCK_MAX_NEIGHBOUR_STEP_M


def test_friction_is_plastic_on_wood(robot):
    m = SimWorld(robot, parse_terrain("slope:10")).model
    assert m.geom("left_front_foot").friction[0] == FRICTION == 0.5
    assert m.geom("terrain_0").friction[0] == FRICTION
