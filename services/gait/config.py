"""Gait and touchdown configuration: defaults with their reasons. Units in the names."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace
from typing import Any

from robot import ax12a


def _require_positive(cfg: object, *names: str) -> None:
    """ValueError naming the first field that is not a positive finite number."""
    for name in names:
        v = getattr(cfg, name)
        if not (v > 0 and v < 1e3):  # also false for NaN
            raise ValueError(f"{type(cfg).__name__}.{name} must be positive and finite, got {v!r}")


@dataclass(frozen=True)
class GaitConfig:
    # 100 Hz: one full AX-12A bus cycle (1 SYNC_WRITE + 18 READs) takes 5.3 ms at return
    # delay 0 (DESIGN.md section 3), so 10 ms leaves room on a real bus.
    control_period_s: float = 0.01
    # Forward swing of a foot in the body frame. The corner legs reach +-60 mm along x
    # around their stance point before the coxa limit (1 rad) bites; 60 mm keeps margin.
    step_length_m: float = 0.06
    # Foot lift above its foothold, the adaptive gait's: clears a 4 cm stair or block with
    # 1 cm to spare. The regular baseline lifts REGULAR_STEP_HEIGHT_M (the paper's "minimal
    # height"); default_config() gives each gait its own.
    step_height_m: float = 0.05
    direction_rad: float = 0.0  # walking direction in the body frame, 0 = +x
    body_height_m: float = 0.10  # the paper's 0.1 m above the feet's plane
    stand_time_s: float = 1.0    # from the start pose to the stance
    lift_time_s: float = 0.15
    swing_time_s: float = 0.30
    # Depression speed: at 0.1 m/s a foot moves 1 mm per control period, so a touchdown
    # detected within 2-3 samples presses at most a few mm past first contact.
    descend_speed_m_s: float = 0.10
    # Depth below the nominal stance plane at which a searching foot gives up (no ground):
    # the tibia can reach about 7 cm further down from the stance before full extension.
    search_depth_m: float = 0.06
    # The body motion of a leveling step is applied over at least this time, its largest
    # foot displacement at level_speed on average (smoothstep: 1.5x that at the peak).
    level_min_time_s: float = 0.10
    level_speed_m_s: float = 0.15
    # On a tilt of at least level_accel_tilt_deg (the legs' own estimate), the leveling
    # motion's peak acceleration is held to level_accel_m_s2 (smoothstep: 6 d / T^2), a
    # tenth of g: there the feet's friction already carries tan(tilt) of their load to
    # hold the robot on the slope, and every 0.1 g of body acceleration asks about 0.1
    # more. Faster, on a 22 deg slope at friction 0.5 every foot slid back about 3 cm a
    # stance, most of it while the body levelled, and the walk stalled (README, "slopes").
    level_accel_m_s2: float = 1.0
    level_accel_tilt_deg: float = 5.0
    # Steep ground (adaptive gait): from a tilt of steep_from_deg (the legs' own estimate)
    # to steep_full_deg, fading in, the stance feet are drawn stance_squeeze_m toward the
    # body's centre and the leveling's peak acceleration (held on a tilt past
    # level_accel_tilt_deg, above) falls to steep_level_accel_m_s2.
    # There the feet's friction is nearly all spent holding the robot on the slope
    # (tan 22 deg is 81 % of a friction of 0.5). Measured on slope:24 at friction 0.5 over
    # 60 s of the climb, summed over the six feet: they slid 104 cm while the body
    # levelled, 54 while a leg lifted and 49 while it swung, and the body gained 3 cm (at
    # 1 m/s2 the leveling asked twice the 0.05 g friction had to spare). Gentler only:
    # 84, 45 and 37 cm; drawn in only: 97, 46 and 33; both: 53, 43 and 29, the body
    # gained 16 cm, and the walk climbs the metre, where either alone reached 0.72-0.82 m
    # in the 280 s (README, "slopes"). Why the squeeze helps is not pinned down: the
    # ground's inward push on each foot (0.07-0.15 of its load, the splayed legs' spring)
    # is the same with it. Below steep_from_deg nothing changes.
    stance_squeeze_m: float = 0.002
    steep_level_accel_m_s2: float = 0.3
    steep_from_deg: float = 17.0
    steep_full_deg: float = 22.0
    # Before a leg lifts, the feet the gait believes down that the ground pushes up with
    # less than press_unloaded_n (adaptive.foot_load_n: Present Load through the leg's
    # Jacobian) are lowered, in turns of probe and settle, until they read more than
    # press_loaded_n, by at most press_depth_m, if the others alone would not hold the
    # robot up (adaptive.PRESS_MARGIN_M). Measured at the levelings of a walk on
    # blocks:4:1 (seed 1) without it: a foot believed down and on the ground read median
    # 2.2 N (5-95 %: -0.4 to 5.7 N), one in the air -0.7 N (-2.0 to 1.4 N); about 3 % of
    # the feet believed down were in the air, and the robot stood on two or three points
    # (README, "support"). The depth, in whole probes of 2 mm, reaches past a 4 cm block:
    # a foot that slid off a block's edge as the weight shifted finds the ground below
    # instead of being put back (at 2 cm the block fields' margin fell below 0 that way).
    # 0 disables it and the lift guard (adaptive.LIFT_GUARD_MARGIN_M), both of which trust
    # Present Load: the paper's gait, where a foot once down is believed down.
    press_depth_m: float = 0.044
    press_unloaded_n: float = 0.3
    press_loaded_n: float = 1.0
    # The body's offset on each leveling (paper section 4), see parse_body_offset():
    # "off" is the paper's eq. 7 exactly, "manual" shifts the body body_offset_m along the
    # walking direction (the paper's "slightly forward"), "auto" shifts it uphill, from the
    # legs' own attitude estimate, until the robot's centre of gravity (legs and all) is
    # over the feet's centre (services/gait/attitude.py, uphill_offset_m).
    body_offset_mode: str = "auto"
    body_offset_m: float = 0.0
    # The automatic offset's clamp: the shift that centres the centre of gravity on 30 deg
    # (7.6 cm; attitude.uphill_offset_m). Before that the rear corner legs' stance points
    # near their coxa limit, and the adaptive gait shrinks the offset until every shifted
    # stance point is reachable.
    body_offset_max_m: float = 0.08
    # The attitude estimate's pull toward the vertical the servos weigh (adaptive._weigh):
    # at each touchdown it turns this part of the way to the last swing's mean. 0 is leg
    # odometry alone (services/gait/attitude.py), which drifts as feet slide off edges.
    gravity_lean: float = 0.2

    def __post_init__(self) -> None:
        _require_positive(self, "control_period_s", "step_height_m", "body_height_m", "stand_time_s",
                          "lift_time_s", "swing_time_s", "descend_speed_m_s", "search_depth_m",
                          "level_min_time_s", "level_speed_m_s", "level_accel_m_s2", "steep_level_accel_m_s2")
        if not 0 <= self.level_accel_tilt_deg <= 90:
            raise ValueError(f"GaitConfig.level_accel_tilt_deg must be within 0..90, got {self.level_accel_tilt_deg!r}")
        if not 0 <= self.steep_from_deg < self.steep_full_deg <= 90:  # also false for NaN
            raise ValueError("GaitConfig needs 0 <= steep_from_deg < steep_full_deg <= 90 (degrees), "
                             f"got {self.steep_from_deg!r} and {self.steep_full_deg!r}")
        if not 0 <= self.stance_squeeze_m <= 0.01:
            raise ValueError(f"GaitConfig.stance_squeeze_m must be within 0..0.01 m, got {self.stance_squeeze_m!r}")
        if not math.isfinite(self.direction_rad):
            raise ValueError(f"GaitConfig.direction_rad must be finite, got {self.direction_rad!r}")
        if self.body_offset_mode not in BODY_OFFSET_MODES:
            raise ValueError(f"GaitConfig.body_offset_mode must be one of {', '.join(BODY_OFFSET_MODES)}, "
                             f"got {self.body_offset_mode!r}")
        if not -BODY_OFFSET_LIMIT_M <= self.body_offset_m <= BODY_OFFSET_LIMIT_M:  # also false for NaN
            raise ValueError(f"GaitConfig.body_offset_m must be within {-BODY_OFFSET_LIMIT_M:g}..{BODY_OFFSET_LIMIT_M:g} m, "
                             f"got {self.body_offset_m!r}")
        if not 0 <= self.press_depth_m <= self.search_depth_m:  # also false for NaN
            raise ValueError(f"GaitConfig.press_depth_m must be within 0..search_depth_m ({self.search_depth_m:g} m), "
                             f"got {self.press_depth_m!r}")
        if not -5.0 <= self.press_unloaded_n < self.press_loaded_n <= 20.0:
            raise ValueError("GaitConfig needs -5 <= press_unloaded_n < press_loaded_n <= 20 (newtons), "
                             f"got {self.press_unloaded_n!r} and {self.press_loaded_n!r}")
        if not 0 <= self.body_offset_max_m <= 0.10:
            raise ValueError(f"GaitConfig.body_offset_max_m must be within 0..0.1 m, got {self.body_offset_max_m!r}")
        if not 0 <= self.gravity_lean <= 1:  # also false for NaN
            raise ValueError(f"GaitConfig.gravity_lean must be within 0..1, got {self.gravity_lean!r}")
        if not 0 <= self.step_length_m <= 0.15:
            raise ValueError(f"GaitConfig.step_length_m must be within 0..0.15 m, got {self.step_length_m!r}")


BODY_OFFSET_MODES = ("off", "manual", "auto")
BODY_OFFSET_LIMIT_M = 0.05  # a manual offset's largest size, either way

# The paper's baseline lifts each leg "at the minimal height" flat ground needs (section 1).
# The simulated flat floor needs less than any real one: the regular gait walks it on a
# 5 mm lift (measured with this model: 0.3 m at 5, 10, 15 and 20 mm). 2 cm is a minimal
# lift for a real floor (tiles, boards and carpet seams of a few mm, and the swing leg's
# femur lagging its goal by its 32-tick compliance slope early in the lift); the value is
# ours, so the sweep reports the baseline at 2 cm and at the adaptive gait's 5 cm.
REGULAR_STEP_HEIGHT_M = 0.02


def default_config(gait: str) -> GaitConfig:
    """Each gait's own defaults: the adaptive gait's best configuration (auto offset), the
    regular baseline as the paper describes it (minimal lift; it never levels)."""
    if gait == "regular":
        return GaitConfig(step_height_m=REGULAR_STEP_HEIGHT_M, body_offset_mode="off")
    return GaitConfig()


def parse_body_offset(text: str) -> tuple[str, float]:
    """--body-offset off | auto | METRES -> (mode, metres); ValueError names a bad value."""
    t = text.strip().lower()
    if t in ("off", "auto"):
        return t, 0.0
    try:
        m = float(t)
    except ValueError:
        raise ValueError(f"--body-offset must be off, auto or metres (e.g. 0.02), got {text!r}") from None
    if not -BODY_OFFSET_LIMIT_M <= m <= BODY_OFFSET_LIMIT_M:
        raise ValueError(f"--body-offset must be within {-BODY_OFFSET_LIMIT_M:g}..{BODY_OFFSET_LIMIT_M:g} m, got {text!r}")
    return "manual", m


def body_offset_label(cfg: GaitConfig) -> str:
    """The offset as --body-offset takes it: off, auto or the metres."""
    return repr(cfg.body_offset_m) if cfg.body_offset_mode == "manual" else cfg.body_offset_mode


def add_step_args(p: argparse.ArgumentParser) -> None:
    """--step-length, --step-height, --direction, --body-offset, --press-depth, --gravity-lean: one definition for the gait
    service and for the commands that start it (experiment, up). Left out, each takes the
    chosen gait's default (default_config)."""
    d = GaitConfig()
    p.add_argument("--step-length", type=float, default=None,
                   help=f"m, forward swing of a foot (default {d.step_length_m:g})")
    p.add_argument("--step-height", type=float, default=None,
                   help=f"m, foot lift above its foothold (default: adaptive {d.step_height_m:g}, "
                        f"regular {REGULAR_STEP_HEIGHT_M:g}, the paper's minimal lift)")
    p.add_argument("--direction", type=float, default=None,
                   help="walking direction in the body frame, degrees, 0 = forward, 90 = left "
                        "(an experiment still scores progress along +x)")
    p.add_argument("--body-offset", default=None, metavar="off|auto|METRES",
                   help="the body's shift on each leveling (adaptive gait): off = the paper's eq. 7, "
                        "METRES forward (the paper's manual offset), auto = uphill from the legs' attitude "
                        "estimate until the centre of gravity is over the feet (default auto)")
    p.add_argument("--press-depth", type=float, default=None, metavar="METRES",
                   help="adaptive gait: before each lift, lower a foot believed down that its servos say "
                        f"carries no weight, by at most this much, and put a lifting leg back down when the "
                        f"robot tips off the others (default {d.press_depth_m:g}; 0 = neither: the paper's "
                        "gait, or a robot whose Present Load cannot be trusted)")
    p.add_argument("--gravity-lean", type=float, default=None, metavar="PART",
                   help="adaptive gait: at each touchdown, turn the attitude estimate this part of the way "
                        "to the vertical its servos' loads weighed in the swing (default "
                        f"{d.gravity_lean:g}; 0 = leg odometry alone, for a robot whose Present Load cannot be trusted)")


STEP_FLAGS = ("step_length", "step_height", "direction", "body_offset", "press_depth", "gravity_lean")


def step_flags_given(a: argparse.Namespace) -> list[str]:
    """Which of the step flags were given (a suite walks each gait's defaults)."""
    return ["--" + f.replace("_", "-") for f in STEP_FLAGS if getattr(a, f, None) is not None]


def step_config(a: argparse.Namespace, gait: str | None = None) -> GaitConfig:
    """The GaitConfig those flags give on the gait's defaults (ValueError names a bad one)."""
    cfg = default_config(gait or getattr(a, "gait", None) or "adaptive")
    changes: dict[str, Any] = {}
    if a.step_length is not None:
        changes["step_length_m"] = a.step_length
    if a.step_height is not None:
        changes["step_height_m"] = a.step_height
    if a.direction is not None:
        changes["direction_rad"] = math.radians(a.direction)
    if a.body_offset is not None:
        changes["body_offset_mode"], changes["body_offset_m"] = parse_body_offset(a.body_offset)
    if getattr(a, "press_depth", None) is not None:
        changes["press_depth_m"] = a.press_depth
    if getattr(a, "gravity_lean", None) is not None:
        changes["gravity_lean"] = a.gravity_lean
    return replace(cfg, **changes)


def step_config_only(cfg: GaitConfig, gait: str) -> GaitConfig:
    """The gait's default GaitConfig with cfg's step settings: what step_argv can carry."""
    return replace(default_config(gait), step_length_m=cfg.step_length_m, step_height_m=cfg.step_height_m,
                   direction_rad=cfg.direction_rad, body_offset_mode=cfg.body_offset_mode,
                   body_offset_m=cfg.body_offset_m, press_depth_m=cfg.press_depth_m,
                   gravity_lean=cfg.gravity_lean)


def step_argv(cfg: GaitConfig) -> list[str]:
    """The gait service's flags for cfg's step settings: what a launcher passes on."""
    return ["--step-length", repr(cfg.step_length_m), "--step-height", repr(cfg.step_height_m),
            "--direction", repr(math.degrees(cfg.direction_rad)), "--body-offset", body_offset_label(cfg),
            "--press-depth", repr(cfg.press_depth_m), "--gravity-lean", repr(cfg.gravity_lean)]


@dataclass(frozen=True)
class TouchdownConfig:
    """Touchdown from the femur servo's own feedback (see touchdown.py for the signals).

    Values measured on the simulated robot with detection disabled (feet pushed on down
    past contact, 47 descents on flat, stairs:3 and slope:20): the lag-compensated
    residual stays within +-2 ticks of its baseline in free air and rises ~1 tick per
    control period after contact; the femur's speed stays within 5 % of the commanded
    speed in free air and drops by 30-50 % within two periods of contact.
    """

    # The servo's compliance slope (reg 28/29), used to predict the free-air lag.
    slope_ticks: float = float(ax12a.DEFAULT_COMPLIANCE_SLOPE_TICKS)
    # 4 ticks = 1.2 deg of femur: twice the free-air spread of the residual.
    error_rise_ticks: float = 4.0
    # Femur slower than 75 % of its goal's speed: well past the 5 % free-air deviation.
    speed_ratio: float = 0.75
    # Below this goal speed the ratio means nothing (the goal hardly moves).
    min_goal_speed_rad_s: float = 0.3
    # Samples skipped at the start of a descent (the servo accelerating to the goal's
    # speed), then averaged for the residual's baseline.
    baseline_skip_samples: int = 3
    baseline_samples: int = 3
    # Consecutive samples over a threshold: one noisy sample is not a touchdown.
    confirm_samples: int = 2

    def __post_init__(self) -> None:
        _require_positive(self, "slope_ticks", "error_rise_ticks", "min_goal_speed_rad_s", "baseline_samples",
                          "confirm_samples")
        if not 0 < self.speed_ratio < 1:
            raise ValueError(f"TouchdownConfig.speed_ratio must be within 0..1, got {self.speed_ratio!r}")
        if not 0 <= self.baseline_skip_samples < 1e3:
            raise ValueError(f"TouchdownConfig.baseline_skip_samples must be >= 0, got {self.baseline_skip_samples!r}")
