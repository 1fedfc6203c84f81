"""Terrains from a spec string: flat, slope:DEG, stairs:RISE_CM[:TREAD_CM], blocks:MAX_CM[:SEED],
gap:WIDTH_CM[:DEPTH_CM].

Every terrain is static boxes and planes, with a flat run-up: the feature starts at
x = RUNUP_M, ahead of the robot's front feet (x ~ 0.21 m) at the start pose.
`height_m(x, y)` is the ground truth surface height, for scoring only.

Friction: the PhantomX feet are bare hard plastic; plastic on dry planed wood has a
Coulomb coefficient of roughly 0.3-0.5 (engineering tables give 0.2-0.5 for plastics on
wood). We use 0.5, the upper end: a 20 deg slope needs 0.36 to hold a static foot, and
the paper reports its wooden incline "a bit slippery" above 20 deg, so the slip limit
sits near 26 deg (tan 26.6 deg = 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from robot import ax12a

RUNUP_M = 0.30
FRICTION = 0.5
# The PhantomX runs on a 3S LiPo: 11.1 V nominal (12.6 full, about 10 where its firmwares
# stop). The simulated servos' stall torque and no-load speed follow it (robot.ax12a).
SUPPLY_VOLTAGE_V = ax12a.RECOMMENDED_VOLTAGE_V
# The AX-12A's operating range is 9-12 V (11.1 recommended): a little either side is allowed.
VOLTAGE_RANGE_V = (7.0, 14.0)
SLOPE_LENGTH_M = 2.5
STAIR_COUNT = 12
DEFAULT_TREAD_CM = 20.0
BLOCK_CELL_M = 0.10
BLOCK_ROWS = 10            # y from -0.5 to 0.5 m: the robot with legs spread is ~0.45 m wide
BLOCK_COLUMNS = 24         # x from RUNUP_M to RUNUP_M + 2.4 m
BLOCK_QUANTUM_M = 0.005    # heights in 5 mm steps, like stacked boards
# Neighbour rule: 4-neighbours differ by at most this, from what the robot's legs reach.
# With the body 0.1 m above its feet, a PhantomX foot rises 6.0 cm above the stance plane
# at the worst point of a 6 cm step (a front foot at its rearmost, a rear foot at its
# foremost) and 7.8 cm at home; the adaptive gait lifts 5 cm, within that everywhere. A neighbour
# up to 4 cm higher is cleared with BLOCK_CLEARANCE_M to spare, wherever in the step the
# foot meets it (tests/test_sim_model.py checks this against the kinematics). The
# baseline's 2 cm lift plays no part. The paper notes the tallest blocks cannot sit next
# to the lowest.
BLOCK_CLEARANCE_M = 0.01
BLOCK_MAX_NEIGHBOUR_STEP_M = 0.04
WOOD_RGBA = "0.72 0.55 0.36 1"
# A gap deeper than the adaptive gait's search (6 cm below the stance plane) is no ground.
DEFAULT_GAP_DEPTH_CM = 10.0
KINDS = "flat, slope:DEG, stairs:RISE_CM[:TREAD_CM], blocks:MAX_CM[:SEED], gap:WIDTH_CM[:DEPTH_CM]"


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    pitch_rad: float = 0.0  # rotation about +y (negative pitch: +x end up)


@dataclass
class Terrain:
    spec: str
    kind: str
    boxes: list[Box] = field(default_factory=list)
    floor_z_m: float = 0.0
    start_height_m: float = 0.0
    _height: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None  # (x, y) -> z, vectorized

    def height_m(self, x: float | np.ndarray, y: float | np.ndarray) -> np.ndarray:
        assert self._height is not None, "a Terrain is made by parse_terrain()"
        return self._height(np.asarray(x, dtype=float), np.asarray(y, dtype=float))

    def geoms_xml(self) -> str:
        out = [f'<geom name="floor" type="plane" size="0 0 0.05" pos="0 0 {self.floor_z_m:.4f}" '
               f'material="floor" class="terrain"/>']
        for i, b in enumerate(self.boxes):
            c, h = b.center, b.half
            # The scene's compiler sets angle="radian".
            out.append(f'<geom name="terrain_{i}" type="box" pos="{c[0]:.5f} {c[1]:.5f} {c[2]:.5f}" '
                       f'size="{h[0]:.5f} {h[1]:.5f} {h[2]:.5f}" euler="0 {b.pitch_rad:.6f} 0" '
                       f'material="wood" class="terrain"/>')
        return "\n    ".join(out)


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"terrain spec {spec!r}: {what} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"terrain spec {spec!r}: {what} must be finite, got {text!r}")
    return v


def parse_terrain(spec: str) -> Terrain:
    """Build a terrain from its spec. ValueError says what is wrong with a bad spec."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("terrain spec is empty (try flat, slope:20, stairs:3, blocks:4)")
    parts = spec.strip().split(":")
    kind, args = parts[0].lower(), parts[1:]
    if kind == "flat":
        if args:
            raise ValueError(f"terrain spec {spec!r}: flat takes no arguments")
        return _flat(spec)
    if kind == "slope":
        if len(args) != 1:
            raise ValueError(f"terrain spec {spec!r}: expected slope:DEG, e.g. slope:20")
        deg = _number(args[0], "DEG", spec)
        if not -45.0 <= deg <= 45.0 or deg == 0.0:
            raise ValueError(f"terrain spec {spec!r}: DEG must be non-zero within -45..45, got {deg:g}")
        return _slope(spec, math.radians(deg))
    if kind == "stairs":
        if len(args) not in (1, 2):
            raise ValueError(f"terrain spec {spec!r}: expected stairs:RISE_CM[:TREAD_CM], e.g. stairs:3")
        rise = _number(args[0], "RISE_CM", spec)
        tread = _number(args[1], "TREAD_CM", spec) if len(args) == 2 else DEFAULT_TREAD_CM
        if not 0 < abs(rise) <= 15.0:
            raise ValueError(f"terrain spec {spec!r}: RISE_CM must be non-zero within -15..15, got {rise:g}")
        if not 5.0 <= tread <= 100.0:
            raise ValueError(f"terrain spec {spec!r}: TREAD_CM must be within 5..100, got {tread:g}")
        return _stairs(spec, rise / 100.0, tread / 100.0)
    if kind == "blocks":
        if len(args) not in (1, 2):
            raise ValueError(f"terrain spec {spec!r}: expected blocks:MAX_CM[:SEED], e.g. blocks:4")
        top = _number(args[0], "MAX_CM", spec)
        if not 0 < top <= 15.0:
            raise ValueError(f"terrain spec {spec!r}: MAX_CM must be within 0..15 (exclusive of 0), got {top:g}")
        seed = 0
        if len(args) == 2:
            try:
                seed = int(args[1])
            except ValueError:
                raise ValueError(f"terrain spec {spec!r}: SEED must be an integer, got {args[1]!r}") from None
            if seed < 0:
                raise ValueError(f"terrain spec {spec!r}: SEED must be >= 0, got {seed}")
        return _blocks(spec, top / 100.0, seed)
    if kind == "gap":
        if len(args) not in (1, 2):
            raise ValueError(f"terrain spec {spec!r}: expected gap:WIDTH_CM[:DEPTH_CM], e.g. gap:20")
        width = _number(args[0], "WIDTH_CM", spec)
        depth = _number(args[1], "DEPTH_CM", spec) if len(args) == 2 else DEFAULT_GAP_DEPTH_CM
        if not 1.0 <= width <= 200.0:
            raise ValueError(f"terrain spec {spec!r}: WIDTH_CM must be within 1..200, got {width:g}")
        if not 1.0 <= depth <= 50.0:
            raise ValueError(f"terrain spec {spec!r}: DEPTH_CM must be within 1..50, got {depth:g}")
        return _gap(spec, width / 100.0, depth / 100.0)
    raise ValueError(f"terrain spec {spec!r}: unknown kind {kind!r} (known: {KINDS})")


def _flat(spec: str) -> Terrain:
    return Terrain(spec=spec, kind="flat", _height=lambda x, y: np.zeros(np.broadcast(x, y).shape))


def _slope(spec: str, theta: float) -> Terrain:
    L, th = SLOPE_LENGTH_M, 0.05
    tan = math.tan(abs(theta))
    c, s = math.cos(abs(theta)), math.sin(abs(theta))
    if theta > 0:
        # Top edge of the incline starts at (RUNUP_M, 0) and rises along +x.
        cx = RUNUP_M + (L / 2) * c + th * s
        cz = (L / 2) * s - th * c
        boxes = [Box((cx, 0.0, cz), (L / 2, 1.0, th), -abs(theta))]
        top = L * s

        def h(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            return np.clip((x - RUNUP_M) * tan, 0.0, top) + 0 * y
        return Terrain(spec, "slope", boxes, 0.0, 0.0, h)
    # Downhill: a platform as high as the incline, then down to the floor.
    top = L * s
    cx = RUNUP_M + (L / 2) * c - th * s
    cz = top - (L / 2) * s - th * c
    platform = Box((RUNUP_M - 1.0, 0.0, top / 2), (1.0, 1.0, top / 2))
    boxes = [platform, Box((cx, 0.0, cz), (L / 2, 1.0, th), abs(theta))]

    def hd(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.clip(top - np.clip(x - RUNUP_M, 0.0, None) * tan, 0.0, top) + 0 * y
    return Terrain(spec, "slope", boxes, 0.0, top, hd)


def _stairs(spec: str, rise: float, tread: float) -> Terrain:
    n = STAIR_COUNT
    boxes = []
    up = rise > 0
    r = abs(rise)
    top = n * r
    if not up:
        boxes.append(Box((RUNUP_M - 1.0, 0.0, top / 2), (1.0, 1.0, top / 2)))
    for k in range(n):
        z_top = (k + 1) * r if up else top - (k + 1) * r
        if z_top <= 1e-9:
            continue
        x0 = RUNUP_M + k * tread
        length = tread if k < n - 1 else tread + 1.0  # a landing after the last step
        boxes.append(Box((x0 + length / 2, 0.0, z_top / 2), (length / 2, 1.0, z_top / 2)))

    def h(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        k = np.floor((x - RUNUP_M) / tread)
        steps = np.clip(k + 1, 0, n)
        z = steps * r if up else top - steps * r
        return z + 0 * y
    return Terrain(spec, "stairs", boxes, 0.0, 0.0 if up else top, h)


def block_heights(top: float, seed: int, rows: int = BLOCK_ROWS, cols: int = BLOCK_COLUMNS,
                  max_step: float = BLOCK_MAX_NEIGHBOUR_STEP_M) -> np.ndarray:
    """(rows, cols) heights in [0, top], quantized, 4-neighbours within max_step, and
    the first column within max_step of the floor. Deterministic for a seed."""
    rng = np.random.default_rng(seed)
    q = BLOCK_QUANTUM_M
    hgt = np.zeros((rows, cols))
    for j in range(cols):
        for i in range(rows):
            lo, hi = 0.0, top
            nbrs = [0.0] if j == 0 else [hgt[i, j - 1]]
            if i > 0:
                nbrs.append(hgt[i - 1, j])
            for v in nbrs:
                lo, hi = max(lo, v - max_step), min(hi, v + max_step)
            # Quantize inside [lo, hi]: the interval is never empty (see the docstring of
            # the module: two placed neighbours are diagonal, at most 2 max_step apart).
            k_lo, k_hi = math.ceil(lo / q - 1e-9), math.floor(hi / q + 1e-9)
            hgt[i, j] = q * rng.integers(k_lo, k_hi + 1)
    return hgt


def _blocks(spec: str, top: float, seed: int) -> Terrain:
    hgt = block_heights(top, seed)
    cell = BLOCK_CELL_M
    y0 = -BLOCK_ROWS * cell / 2
    boxes = []
    for i in range(hgt.shape[0]):
        for j in range(hgt.shape[1]):
            if hgt[i, j] > 0:
                boxes.append(Box((RUNUP_M + (j + 0.5) * cell, y0 + (i + 0.5) * cell, hgt[i, j] / 2),
                                 (cell / 2, cell / 2, hgt[i, j] / 2)))

    def h(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        j = np.floor((x - RUNUP_M) / cell).astype(int)
        i = np.floor((y - y0) / cell).astype(int)
        inside = (j >= 0) & (j < hgt.shape[1]) & (i >= 0) & (i < hgt.shape[0])
        return np.where(inside, hgt[np.clip(i, 0, hgt.shape[0] - 1), np.clip(j, 0, hgt.shape[1] - 1)], 0.0)
    return Terrain(spec, "blocks", boxes, 0.0, 0.0, h)


def _gap(spec: str, width: float, depth: float) -> Terrain:
    """A trench across the whole path: the run-up ends at RUNUP_M, the far side begins
    `width` later; the floor of the trench is `depth` down. Wider than a step: an edge."""
    far = RUNUP_M + width
    boxes = [Box((RUNUP_M - 1.5, 0.0, -depth / 2), (1.5, 1.0, depth / 2)),
             Box((far + 2.0, 0.0, -depth / 2), (2.0, 1.0, depth / 2))]

    def h(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where((x >= RUNUP_M) & (x < far), -depth, 0.0) + 0 * y
    return Terrain(spec, "gap", boxes, -depth, 0.0, h)


def add_world_args(p, with_what: str) -> None:
    """--terrain, --seed, --friction, --voltage: the simulated world's flags (the servo bridge's sim
    and emulated backends, `dxl emulate --sim`); services.servo_bridge.service.sim_world
    builds the world from them."""
    from services.runloop import within
    from services.sim.variation import add_randomize_arg
    p.add_argument("--terrain", default="flat",
                   help=f"{with_what}: terrain spec ({KINDS})")
    p.add_argument("--seed", type=int, default=0, help=f"{with_what}: readout-noise seed")
    p.add_argument("--friction", type=float, default=None, help=f"{with_what}: contact friction (default {FRICTION:g})")
    p.add_argument("--voltage", type=within(*VOLTAGE_RANGE_V, "V"), default=SUPPLY_VOLTAGE_V,
                   help=f"{with_what}: the servos' supply voltage, which their speed and torque follow (default "
                        f"{SUPPLY_VOLTAGE_V:g}, a 3S pack)")
    add_randomize_arg(p, f"{with_what}: ")
