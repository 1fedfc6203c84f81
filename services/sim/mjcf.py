"""MJCF of the PhantomX Mark II, generated from the robot file (so links match the
kinematics), Menagerie style: one `ax12a` default class applied to every joint and
actuator, a robot model, and a scene that adds terrain and light."""

from __future__ import annotations

from robot import Robot
from robot import ax12a
from robot.kinematics import FOOT_KG, TIBIA_MASS_FROM_KNEE_M
from services.sim.ax12a_model import BACK_EMF_DAMPING_NM_S
from services.sim.terrain import FRICTION, WOOD_RGBA, Terrain

# The rotor's inertia at the output shaft (robot.ax12a): MuJoCo's armature.
ARMATURE_KG_M2 = ax12a.REFLECTED_INERTIA_KG_M2
# Coulomb friction of the plastic-and-metal gear train, N m: an estimate; an unpowered
# AX-12A can be back-driven by hand with a few N cm.
GEAR_FRICTION_NM = 0.03
# AX-12A case: 32 x 50 x 40 mm (ROBOTIS).
SERVO_HALF_M = (0.016, 0.025, 0.020)
PHYSICS_TIMESTEP_S = 0.002  # 500 Hz


def _f(*v: float) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def robot_body_xml(robot: Robot, start_z_m: float, fixed_base: bool = False) -> str:
    m = robot.mass
    bl, bw, bt = robot.body_size_m
    lo = robot.limits_rad
    legs = []
    for leg in robot.legs:
        cj, fj, tj = leg.joint_names()
        mx, my = leg.mount_xy_m
        legs.append(f"""
      <body name="{leg.name}_coxa" pos="{_f(mx, my, 0)}" euler="0 0 {leg.mount_yaw_rad:.6f}">
        <joint name="{cj}" class="ax12a" axis="0 0 1" range="{_f(*lo[0])}"/>
        <geom class="link" type="capsule" fromto="0 0 0 {_f(robot.coxa_m, 0, 0)}" size="0.008" mass="{m['coxa_bracket_kg']}"/>
        <geom class="servo" type="box" pos="{_f(robot.coxa_m, 0, 0)}" size="{_f(*SERVO_HALF_M)}" mass="{m['servo_kg']}"/>
        <body name="{leg.name}_femur" pos="{_f(robot.coxa_m, 0, 0)}">
          <joint name="{fj}" class="ax12a" axis="0 -1 0" range="{_f(*lo[1])}"/>
          <geom class="link" type="capsule" fromto="0 0 0 {_f(robot.femur_m, 0, 0)}" size="0.008" mass="{m['femur_bracket_kg']}"/>
          <geom class="servo" type="box" pos="{_f(robot.femur_m, 0, 0)}" size="{_f(*SERVO_HALF_M)}" mass="{m['servo_kg']}"/>
          <body name="{leg.name}_tibia" pos="{_f(robot.femur_m, 0, 0)}">
            <joint name="{tj}" class="ax12a" axis="0 -1 0" range="{_f(*lo[2])}"/>
            <geom class="link" type="capsule" fromto="0 0 {-TIBIA_MASS_FROM_KNEE_M:.6g} 0 0 {-(robot.tibia_m - robot.foot_radius_m):.6g}" size="0.007" mass="{m['tibia_kg']}"/>
            <geom name="{leg.name}_foot" class="foot" type="sphere" pos="0 0 {-robot.tibia_m:.6g}" size="{robot.foot_radius_m}" mass="{FOOT_KG}"/>
            <site name="{leg.name}_foot" pos="0 0 {-robot.tibia_m:.6g}" size="0.004"/>
          </body>
        </body>
      </body>""")
    coxa_servos = "".join(
        f'\n      <geom class="servo" type="box" pos="{_f(*leg.mount_xy_m, 0)}" '
        f'euler="0 0 {leg.mount_yaw_rad:.6f}" size="{_f(*SERVO_HALF_M)}" mass="{m["servo_kg"]}"/>'
        for leg in robot.legs)
    return f"""
    <body name="body" pos="0 0 {start_z_m:.4f}">{'' if fixed_base else chr(10) + '      <freejoint name="root"/>'}
      <site name="imu" pos="0 0 0" size="0.005"/>
      <geom name="body" class="link" type="box" size="{_f(bl / 2, bw / 2, bt / 2)}" mass="{m['body_without_servos_kg']}"/>{coxa_servos}{''.join(legs)}
    </body>"""


def robot_defaults_xml(friction: float = FRICTION) -> str:
    return f"""
  <default>
    <default class="ax12a">
      <joint damping="{BACK_EMF_DAMPING_NM_S:.6g}" armature="{ARMATURE_KG_M2:.6g}"
             frictionloss="{GEAR_FRICTION_NM}" limited="true"/>
      <!-- force = gain * ctrl + bias0 + bias1 * q: a torque motor (gain 1, bias 0) for the
           firmware law in Python, or the position servo it maps onto (gain kp, bias1 -kp);
           SimWorld sets which. ctrl: torque (N m) or set-point (rad). -->
      <general gaintype="fixed" biastype="affine" gainprm="1" biasprm="0 0 0"
               ctrlrange="-3.2 3.2" ctrllimited="true"
               forcerange="{-ax12a.STALL_TORQUE_NM} {ax12a.STALL_TORQUE_NM}" forcelimited="true"/>
    </default>
    <default class="link">
      <geom contype="1" conaffinity="0" rgba="0.15 0.15 0.17 1" friction="{friction} 0.005 0.0001"/>
    </default>
    <default class="servo">
      <geom contype="0" conaffinity="0" rgba="0.05 0.05 0.05 1"/>
    </default>
    <default class="foot">
      <geom contype="1" conaffinity="0" condim="3" rgba="0.9 0.4 0.1 1" friction="{friction} 0.005 0.0001"/>
    </default>
    <default class="terrain">
      <geom contype="0" conaffinity="1" condim="3" friction="{friction} 0.005 0.0001"/>
    </default>
  </default>"""


def actuators_xml(robot: Robot) -> str:
    # One actuator per servo; SimWorld makes it the AX-12A's position law (native) or a
    # motor taking the drive torque the Python firmware law computes (ax12a_model).
    return "\n".join(f'    <general name="{n}" joint="{n}" class="ax12a"/>' for n in robot.joint_names)


def scene_xml(robot: Robot, terrain: Terrain, fixed_base_z_m: float | None = None,
              friction: float = FRICTION) -> str:
    """The robot on a terrain. With fixed_base_z_m the body is bolted at that height (a
    test stand: legs move, the body does not), otherwise it stands free. `friction` is
    the Coulomb coefficient of every contact (default: plastic on wood, terrain.py)."""
    if not 0.05 <= friction <= 2.0:
        raise ValueError(f"friction must be within 0.05..2.0, got {friction!r}")
    start_z = (terrain.start_height_m + robot.stance_height_m + 0.01
               if fixed_base_z_m is None else fixed_base_z_m)
    return f"""<mujoco model="{robot.name} on {terrain.spec}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{PHYSICS_TIMESTEP_S}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/><global offwidth="1280" offheight="720"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.35 0.4 0.45" rgb2="0.3 0.35 0.4"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="{WOOD_RGBA}"/>
  </asset>{robot_defaults_xml(friction)}
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    {terrain.geoms_xml()}{robot_body_xml(robot, start_z, fixed_base_z_m is not None)}
  </worldbody>
  <actuator>
{actuators_xml(robot)}
  </actuator>
</mujoco>
"""
