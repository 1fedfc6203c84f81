"""A randomized robot: how one real PhantomX differs from the nominal one, drawn from a seed.

The sim's room: what is drawn here changes the simulated servos, links, feet and bus, never
what the gait knows (it still plans with the robot file's nominal geometry, offsets and
masses). docs/model.md, "A randomized robot", gives each distribution and its source.

Seed 0 is the nominal robot. Any other seed draws every quantity below from one random
stream, always in the same order (the readout noise and the bus's faults have streams of
their own): the same seed is the same robot in-process, behind the emulated bus, and on
another machine.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from robot import Robot

# Each range: docs/model.md says where it comes from (the datasheet, the issue of a 3S
# pack, or ours, "assumed").
SLOPE_SCALE = (0.8, 1.2)            # effective compliance slope over the register's, per servo
PUNCH_SCALE = (0.5, 1.5)            # effective punch over the register's, per servo
BACKLASH_DEG = (0.0, 1.5)           # per robot: its gear trains' mean play
CALIBRATION_SIGMA_DEG = (0.0, 2.0)  # per robot: the spread of its joints' zero errors
CALIBRATION_CLIP_DEG = 5.0          # a joint further off than this would be seen and re-assembled
LOAD_SCALE = (0.8, 1.2)             # Present Load over the drive duty, per servo
LOAD_BIAS_UNITS = (-20.0, 20.0)     # Present Load's offset, register units (of 1023), per servo
MASS_SCALE = (0.9, 1.1)             # per link
FOOT_FRICTION = (0.45, 0.6)         # per foot
VOLTAGE_V = (10.5, 12.6)            # a 3S lithium pack from flat to full (3.5..4.2 V a cell)
USB_JITTER_MS = (0.0, 2.0)          # per robot: the most a command lands after the state it answers
LOST_ONE_IN = (200.0, 5000.0)       # per robot, log-uniform: one status packet lost in N
RANDOM_STREAM = 0x5EED_0B07         # keeps the robot's draws apart from the readout noise's


@dataclass(frozen=True)
class RobotVariation:
    """What one drawn robot has; arrays in the robot file's joint order (18), link order
    (`links`) and leg order (6). `seed` 0: the nominal robot, every field neutral."""

    seed: int
    n_joints: int
    slope_scale: np.ndarray
    punch_scale: np.ndarray
    backlash_rad: np.ndarray
    calibration_rad: np.ndarray
    load_scale: np.ndarray
    load_bias: np.ndarray            # fraction of full drive
    mass_scale: np.ndarray           # per link, in the order of `links`
    foot_friction: np.ndarray | None  # None: every foot the world's friction
    voltage_v: float | None          # None: the world's supply
    usb_jitter_s: float
    lost_one_in: float | None        # None: no status packet is lost
    links: tuple[str, ...] = field(default=())

    @property
    def nominal(self) -> bool:
        return self.seed == 0

    @property
    def needs_firmware_law(self) -> bool:
        """Punch and gear play are only in the firmware law in Python (MuJoCo's position
        actuator has neither): a robot with them drawn runs that law."""
        return bool(np.any(self.backlash_rad > 0) or np.any(self.punch_scale != 1.0))

    def summary(self) -> dict[str, float]:
        """The figures a suite's curves and tables put a robot at."""
        return {"backlash_deg": float(np.degrees(self.backlash_rad.mean())),
                "calibration_rms_deg": float(np.degrees(np.sqrt(np.mean(self.calibration_rad ** 2)))),
                "voltage_v": float(self.voltage_v or 0.0),
                "friction_min": float(self.foot_friction.min()) if self.foot_friction is not None else 0.0,
                "lost_one_in": float(self.lost_one_in or 0.0),
                "usb_jitter_ms": self.usb_jitter_s * 1e3}


def link_names(leg_names: list[str]) -> tuple[str, ...]:
    """The MJCF's bodies that carry mass: the body, then each leg's coxa, femur and tibia."""
    return ("body", *(f"{leg}_{part}" for leg in leg_names for part in ("coxa", "femur", "tibia")))


def nominal(n_joints: int, leg_names: list[str]) -> RobotVariation:
    links = link_names(leg_names)
    one, zero = np.ones(n_joints), np.zeros(n_joints)
    return RobotVariation(0, n_joints, one, one, zero, zero, one, zero, np.ones(len(links)), None, None, 0.0, None,
                          links)


def draw(seed: int, n_joints: int, leg_names: list[str]) -> RobotVariation:
    """The robot of `seed` (0: the nominal one). ValueError for a negative seed."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"a randomized robot's seed is a whole number >= 0 (0: the nominal robot), got {seed!r}")
    if seed == 0:
        return nominal(n_joints, leg_names)
    rng = np.random.default_rng([RANDOM_STREAM, int(seed)])
    links = link_names(leg_names)
    n = n_joints
    slope = rng.uniform(*SLOPE_SCALE, n)
    punch = rng.uniform(*PUNCH_SCALE, n)
    backlash = math.radians(rng.uniform(*BACKLASH_DEG)) * rng.uniform(0.5, 1.5, n)
    sigma = math.radians(rng.uniform(*CALIBRATION_SIGMA_DEG))
    clip = math.radians(CALIBRATION_CLIP_DEG)
    calibration = np.clip(rng.normal(0.0, 1.0, n) * sigma, -clip, clip)
    load_scale = rng.uniform(*LOAD_SCALE, n)
    load_bias = rng.uniform(*LOAD_BIAS_UNITS, n) / 1023.0
    mass = rng.uniform(*MASS_SCALE, len(links))
    friction = rng.uniform(*FOOT_FRICTION, len(leg_names))
    voltage = float(rng.uniform(*VOLTAGE_V))
    jitter = float(rng.uniform(*USB_JITTER_MS)) * 1e-3
    lost = float(math.exp(rng.uniform(*np.log(LOST_ONE_IN))))
    return RobotVariation(int(seed), n, slope, punch, backlash, calibration, load_scale, load_bias, mass, friction,
                          voltage, jitter, lost, links)


def for_robot(robot: Robot, seed: int) -> RobotVariation:
    """draw() for this robot's joints and legs."""
    return draw(seed, len(robot.joint_names), [leg.name for leg in robot.legs])


def seed_arg(text: str) -> int:
    """argparse type of --randomize: a whole number >= 0."""
    try:
        seed = int(text)
    except ValueError:
        seed = -1
    if seed < 0:
        raise argparse.ArgumentTypeError(f"a randomized robot's seed is a whole number >= 0 (0: the nominal "
                                         f"robot), got {text!r}")
    return seed


def add_randomize_arg(p: argparse.ArgumentParser, what: str = "") -> None:
    p.add_argument("--randomize", type=seed_arg, default=0, metavar="SEED",
                   help=f"{what}a randomized robot drawn from SEED (servo spread, gear play, calibration, Present "
                        "Load error, masses, foot friction, battery, bus losses and USB jitter; docs/model.md); "
                        "0: the nominal robot (default)")


class BusFaults:
    """A bus that is not perfect, as the drawn robot's: each status packet lost with
    probability 1/N (the reading kept is the last one that came, as the bridge keeps it),
    and each command landing up to the jitter after the state it answers. Its own random
    stream, seeded by the robot's. `armed` False: no faults yet (the emulated bus arms
    them at the bridge's first goals, so that its start-up checks, which tolerate no
    loss, see a clean bus; the in-process bus is armed from the start)."""

    def __init__(self, v: RobotVariation, armed: bool = True) -> None:
        self.one_in = v.lost_one_in
        self.jitter_s = v.usb_jitter_s
        self.rng = np.random.default_rng([RANDOM_STREAM, v.seed, 1])
        self.lost = 0
        self.armed = armed

    def lose(self, n: int) -> np.ndarray:
        """(n,) bool: which of this cycle's n status packets are lost."""
        if self.one_in is None or not self.armed:
            return np.zeros(n, dtype=bool)
        out = self.rng.random(n) < 1.0 / self.one_in
        self.lost += int(out.sum())
        return out

    def delay_s(self, step_s: float = 0.0) -> float:
        """A delay up to the jitter; with step_s, a whole number of steps, rounded up or
        down at random in proportion (a physics step is 2 ms: a fixed rounding would
        drop every delay under 1 ms)."""
        if self.jitter_s <= 0 or not self.armed:
            return 0.0
        d = float(self.rng.uniform(0.0, self.jitter_s))
        if step_s > 0:
            whole = math.floor(d / step_s)
            d = (whole + (self.rng.random() < d / step_s - whole)) * step_s
        return d
