"""Gait and touchdown configuration: defaults with their reasons. Units in the names."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace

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
    # Foot lift above its foothold: clears a 4 cm stair or block with 1 cm to spare.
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

    def __post_init__(self) -> None:
        _require_positive(self, "control_period_s", "step_height_m", "body_height_m", "stand_time_s",
                          "lift_time_s", "swing_time_s", "descend_speed_m_s", "search_depth_m",
                          "level_min_time_s", "level_speed_m_s")
        if not math.isfinite(self.direction_rad):
            raise ValueError(f"GaitConfig.direction_rad must be finite, got {self.direction_rad!r}")
        if not 0 <= self.step_length_m <= 0.15:
            raise ValueError(f"GaitConfig.step_length_m must be within 0..0.15 m, got {self.step_length_m!r}")


def add_step_args(p: argparse.ArgumentParser) -> None:
    """--step-length, --step-height, --direction: one definition for the gait service and
    for the commands that start it (experiment, up)."""
    p.add_argument("--step-length", type=float, default=GaitConfig.step_length_m,
                   help=f"m, forward swing of a foot (default {GaitConfig.step_length_m:g})")
    p.add_argument("--step-height", type=float, default=GaitConfig.step_height_m,
                   help=f"m, foot lift above its foothold (default {GaitConfig.step_height_m:g})")
    p.add_argument("--direction", type=float, default=0.0,
                   help="walking direction in the body frame, degrees, 0 = forward, 90 = left "
                        "(an experiment still scores progress along +x)")


def step_config(a: argparse.Namespace, base: GaitConfig | None = None) -> GaitConfig:
    """The GaitConfig those flags give (ValueError names a bad one)."""
    return replace(base or GaitConfig(), step_length_m=a.step_length, step_height_m=a.step_height,
                   direction_rad=math.radians(a.direction))


def step_config_only(cfg: GaitConfig) -> GaitConfig:
    """The default GaitConfig with cfg's step settings: what step_argv can carry."""
    return replace(GaitConfig(), step_length_m=cfg.step_length_m, step_height_m=cfg.step_height_m,
                   direction_rad=cfg.direction_rad)


def step_argv(cfg: GaitConfig) -> list[str]:
    """The gait service's flags for cfg's step settings: what a launcher passes on."""
    return ["--step-length", repr(cfg.step_length_m), "--step-height", repr(cfg.step_height_m),
            "--direction", repr(math.degrees(cfg.direction_rad))]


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
