"""Load and validate a robot file (robot/<name>.toml) into a frozen Robot value."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

import numpy as np

JOINTS: tuple[str, str, str] = ("coxa", "femur", "tibia")


@lru_cache(maxsize=64)
def _joint_order(robot_ids: tuple[int, ...], ids: tuple[int, ...]) -> np.ndarray | None:
    """Index taking `ids` order to `robot_ids` order; None unless ids is a permutation."""
    if sorted(ids) != sorted(robot_ids):
        return None
    pos = {sid: i for i, sid in enumerate(ids)}
    idx = np.array([pos[s] for s in robot_ids])
    idx.setflags(write=False)  # cached: shared by every caller
    return idx
ROBOT_DIR = Path(__file__).resolve().parent


def _frozen(a: np.ndarray) -> np.ndarray:
    """A derived array computed once per Robot (kinematics reads them every tick), read-only
    as it is shared by every caller."""
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Leg:
    name: str
    mount_xy_m: tuple[float, float]
    mount_yaw_rad: float
    ids: tuple[int, int, int]
    directions: tuple[int, int, int]
    zero_offsets_rad: tuple[float, float, float]

    def joint_names(self) -> tuple[str, str, str]:
        coxa, femur, tibia = (f"{self.name}_{j}" for j in JOINTS)
        return coxa, femur, tibia


@dataclass(frozen=True, eq=False)  # identity: hashable for caches despite array fields
class Robot:
    """Per-robot facts. Legs are in the gait order (LF, RR, LM, RF, LR, RM). The derived
    arrays (servo_ids, mounts, ...) are computed once and read-only."""

    name: str
    coxa_m: float
    femur_m: float
    tibia_m: float
    foot_radius_m: float
    body_size_m: tuple[float, float, float]
    mass: dict[str, float]
    limits_rad: np.ndarray  # (3, 2): coxa, femur, tibia [lo, hi]
    stance_reach_m: float
    stance_height_m: float
    sit_femur_rad: float  # the sit-down pose ([sit]): every leg's femur and tibia angle
    sit_tibia_rad: float
    legs: tuple[Leg, ...]

    @property
    def joint_names(self) -> list[str]:
        """The 18 joint names, leg-major in gait order: one naming used everywhere."""
        return [n for leg in self.legs for n in leg.joint_names()]

    @cached_property
    def servo_ids(self) -> np.ndarray:
        """(18,) servo ids in joint_names order."""
        return _frozen(np.array([i for leg in self.legs for i in leg.ids], dtype=np.int64))

    @cached_property
    def _servo_id_tuple(self) -> tuple[int, ...]:
        return tuple(int(i) for i in self.servo_ids)

    def joint_order(self, ids: list[int] | tuple[int, ...], what: str = "message") -> np.ndarray:
        """Index taking a message's servo order (`ids`) to joint order (cached per order);
        ValueError, naming `what`, unless ids name each of this robot's servos once."""
        idx = _joint_order(self._servo_id_tuple, tuple(ids))
        if idx is None:
            mine = set(self.servo_ids.tolist())
            missing = sorted(mine - set(ids))
            unknown = sorted(set(ids) - mine)
            repeated = ", repeated ids" if len(ids) != len(set(ids)) else ""
            raise ValueError(f"{what} ids must name each of the {len(mine)} servos once "
                             f"(missing {missing}, unknown {unknown}{repeated})")
        return idx

    @cached_property
    def directions(self) -> np.ndarray:
        return _frozen(np.array([d for leg in self.legs for d in leg.directions], dtype=np.int64))

    @cached_property
    def zero_offsets_rad(self) -> np.ndarray:
        return _frozen(np.array([o for leg in self.legs for o in leg.zero_offsets_rad], dtype=float))

    @cached_property
    def mounts(self) -> np.ndarray:
        """(6, 3) coxa joint positions in the body frame, m."""
        return _frozen(np.array([[*leg.mount_xy_m, 0.0] for leg in self.legs]))

    @cached_property
    def mount_yaws_rad(self) -> np.ndarray:
        return _frozen(np.array([leg.mount_yaw_rad for leg in self.legs]))

    @cached_property
    def joint_limits_rad(self) -> np.ndarray:
        """(18, 2) limits in joint_names order."""
        return _frozen(np.tile(self.limits_rad, (len(self.legs), 1)))

    def stance_feet(self, height_m: float | None = None) -> np.ndarray:
        """(6, 3) default standing foot positions in the body frame."""
        h = self.stance_height_m if height_m is None else height_m
        yaw = self.mount_yaws_rad
        p = self.mounts + self.stance_reach_m * np.stack([np.cos(yaw), np.sin(yaw), 0 * yaw], 1)
        p[:, 2] = -h
        return p

    @property
    def total_mass_kg(self) -> float:
        m = self.mass
        return (m["body_without_servos_kg"] + 18 * m["servo_kg"]
                + 6 * (m["coxa_bracket_kg"] + m["femur_bracket_kg"] + m["tibia_kg"]))


def _get(d: dict[str, Any], key: str, where: str) -> Any:
    if key not in d:
        raise ValueError(f"robot file: missing field {where}{key}")
    return d[key]


def _positive(d: dict[str, Any], key: str, where: str) -> float:
    v = _get(d, key, where)
    if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"robot file: {where}{key} must be a positive number, got {v!r}")
    return float(v)


def _interval(d: dict[str, Any], key: str, where: str) -> tuple[float, float]:
    v = _get(d, key, where)
    if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, (int, float)) for x in v)
            or not v[0] < v[1]):
        raise ValueError(f"robot file: {where}{key} must be [lo, hi] with lo < hi, got {v!r}")
    return float(v[0]), float(v[1])


def _within(d: dict[str, Any], key: str, where: str, lo_hi: np.ndarray) -> float:
    v = _get(d, key, where)
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and lo_hi[0] <= v <= lo_hi[1]):
        raise ValueError(f"robot file: {where}{key} must be a number within the joint's limits "
                         f"[{lo_hi[0]:g}, {lo_hi[1]:g}] rad, got {v!r}")
    return float(v)


def parse_robot(doc: dict[str, Any]) -> Robot:
    """Validate a parsed robot file; errors name the field."""
    geo = _get(doc, "geometry", "")
    mass = _get(doc, "mass", "")
    lim = _get(doc, "limits", "")
    stance = _get(doc, "stance", "")
    sit = _get(doc, "sit", "")
    legs_doc = _get(doc, "leg", "")
    if not isinstance(legs_doc, list) or len(legs_doc) != 6:
        raise ValueError(f"robot file: expected 6 [[leg]] tables, got {len(legs_doc)}")
    legs = []
    seen_ids: set[int] = set()
    for i, ld in enumerate(legs_doc):
        w = f"leg[{i}]."
        ids = _get(ld, "ids", w)
        if not (isinstance(ids, list) and len(ids) == 3
                and all(isinstance(x, int) and 0 <= x <= 252 for x in ids)):
            raise ValueError(f"robot file: {w}ids must be 3 servo ids in 0..252, got {ids!r}")
        dup = seen_ids.intersection(ids)
        if dup:
            raise ValueError(f"robot file: {w}ids repeats servo id {sorted(dup)}")
        seen_ids.update(ids)
        dirs = _get(ld, "directions", w)
        if not (isinstance(dirs, list) and len(dirs) == 3 and all(x in (1, -1) for x in dirs)):
            raise ValueError(f"robot file: {w}directions must be 3 values of 1 or -1, got {dirs!r}")
        offs = _get(ld, "zero_offsets_rad", w)
        if not (isinstance(offs, list) and len(offs) == 3
                and all(isinstance(x, (int, float)) and abs(x) < 1.0 for x in offs)):
            raise ValueError(f"robot file: {w}zero_offsets_rad must be 3 numbers below 1 rad, got {offs!r}")
        xy = _get(ld, "mount_xy_m", w)
        if not (isinstance(xy, list) and len(xy) == 2 and all(isinstance(x, (int, float)) for x in xy)):
            raise ValueError(f"robot file: {w}mount_xy_m must be [x, y], got {xy!r}")
        name = _get(ld, "name", w)
        legs.append(Leg(name=str(name), mount_xy_m=(float(xy[0]), float(xy[1])),
                        mount_yaw_rad=math.radians(float(_get(ld, "mount_yaw_deg", w))),
                        ids=tuple(ids), directions=tuple(dirs),
                        zero_offsets_rad=(float(offs[0]), float(offs[1]), float(offs[2]))))
    limits = np.array([_interval(lim, f"{j}_rad", "limits.") for j in JOINTS])
    return Robot(
        name=str(_get(doc, "name", "")),
        coxa_m=_positive(geo, "coxa_m", "geometry."),
        femur_m=_positive(geo, "femur_m", "geometry."),
        tibia_m=_positive(geo, "tibia_m", "geometry."),
        foot_radius_m=_positive(geo, "foot_radius_m", "geometry."),
        body_size_m=(_positive(geo, "body_length_m", "geometry."),
                     _positive(geo, "body_width_m", "geometry."),
                     _positive(geo, "body_thickness_m", "geometry.")),
        mass={k: _positive(mass, k, "mass.") for k in
              ("servo_kg", "body_without_servos_kg", "coxa_bracket_kg", "femur_bracket_kg", "tibia_kg")},
        limits_rad=limits,
        stance_reach_m=_positive(stance, "foot_reach_m", "stance."),
        stance_height_m=_positive(stance, "height_m", "stance."),
        sit_femur_rad=_within(sit, "femur_rad", "sit.", limits[1]),
        sit_tibia_rad=_within(sit, "tibia_rad", "sit.", limits[2]),
        legs=tuple(legs),
    )


def robot_file(name_or_path: str = "phantomx") -> Path:
    """robot/<name>.toml, or the .toml path given."""
    p = Path(name_or_path)
    return p if p.suffix == ".toml" else ROBOT_DIR / f"{name_or_path}.toml"


def load_robot(name_or_path: str = "phantomx") -> Robot:
    """Load robot/<name>.toml (or a path to a .toml file)."""
    p = robot_file(name_or_path)
    if not p.is_file():
        known = sorted(x.stem for x in ROBOT_DIR.glob("*.toml"))
        raise ValueError(f"unknown robot {name_or_path!r}: no file {p} (known: {', '.join(known)})")
    with p.open("rb") as f:
        try:
            doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"robot file {p}: {e}") from e
    return parse_robot(doc)
