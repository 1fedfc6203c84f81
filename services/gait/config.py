"""Gait and touchdown configuration: defaults with their reasons. Units in the names."""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass, field, fields, replace
from functools import cache
from typing import Any, Callable

from robot import ax12a


def _require_positive(cfg: object, *names: str) -> None:
    """ValueError naming the first field that is not a positive finite number."""
    for name in names:
        v = getattr(cfg, name)
        if not (v > 0 and v < 1e3):  # also false for NaN
            raise ValueError(f"{type(cfg).__name__}.{name} must be positive and finite, got {v!r}")


@dataclass(frozen=True)
class Flag:
    """How a command line sets a GaitConfig field: `--NAME VALUE`, NAME the field's name
    without its unit. `parse` turns the value (after argparse's `type`) into the fields it
    sets, `show` the config back into the value; help's {default} is the gait's default."""

    help: str
    metavar: str = "METRES"
    type: Callable[[str], Any] = float
    parse: Callable[[Any], dict[str, Any]] | None = None  # None: the value is the field's
    show: Callable[[GaitConfig], str] | None = None        # None: repr of the field
    also: tuple[str, ...] = ()                             # fields parse sets beside its own


LEGS_IN_FLIGHT = ("1", "2", "3", "auto")
SWAY_MODES = ("off", "tip", "rough", "on")


def flag(default: Any, help: str, **kw: Any) -> Any:
    """A GaitConfig field with its command-line flag (the gait service's, and what the
    commands that start it pass on: experiment, up)."""
    return field(default=default, metadata={"flag": Flag(help, **kw)})


@dataclass(frozen=True)
class GaitConfig:
    """Each value's reason in a line or three; the measurements behind them are in
    docs/tuning.md, under the field's name."""

    # 100 Hz: a full AX-12A bus cycle (1 SYNC_WRITE + 18 READs) takes about 5 ms at return
    # delay 0 (docs/design.md, "Bus timing"), so 10 ms leaves room on a real bus.
    control_period_s: float = 0.01
    # The corner legs reach +-60 mm along x around their stance point before the coxa
    # limit (1 rad) bites.
    step_length_m: float = flag(0.06, "m, forward swing of a foot (default {default})")
    # Clears a 4 cm stair or block with 1 cm to spare; the regular baseline lifts
    # REGULAR_STEP_HEIGHT_M (default_config gives each gait its own).
    step_height_m: float = flag(0.05, "m, foot lift above its foothold (default {default})")
    direction_rad: float = flag(0.0, "walking direction in the body frame, degrees, 0 = forward, 90 = left "
                                     "(an experiment still scores progress along +x)", metavar="DEG",
                                parse=lambda deg: {"direction_rad": math.radians(deg)},
                                show=lambda c: repr(math.degrees(c.direction_rad)))
    body_height_m: float = 0.10  # the paper's 0.1 m above the feet's plane
    stand_time_s: float = 1.0    # from the start pose to the stance
    lift_time_s: float = 0.15
    swing_time_s: float = 0.30
    # 1 mm per control period: a touchdown detected within 2-3 samples presses at most a
    # few mm past first contact.
    descend_speed_m_s: float = 0.10
    # Below the stance plane a searching foot gives up (no ground): the tibia reaches about
    # 7 cm further down before full extension.
    search_depth_m: float = 0.06
    # A leveling's body motion takes at least level_min_time_s, its largest foot
    # displacement at level_speed_m_s on average (smoothstep: 1.5x that at the peak).
    level_min_time_s: float = 0.10
    level_speed_m_s: float = 0.15
    # On a tilt past level_accel_tilt_deg (the legs' own estimate) the leveling's peak
    # acceleration is held to level_accel_m_s2: friction there already holds tan(tilt) of
    # the load, and each 0.1 g of body acceleration asks 0.1 more (docs/tuning.md).
    level_accel_m_s2: float = 1.0
    level_accel_tilt_deg: float = 5.0
    # Steep ground: from steep_from_deg to steep_full_deg of tilt, fading in, the stance
    # feet are drawn stance_squeeze_m inward and the leveling's peak acceleration falls to
    # steep_level_accel_m_s2; together they walk 24 deg at friction 0.5 (docs/tuning.md).
    stance_squeeze_m: float = 0.002
    steep_level_accel_m_s2: float = 0.3
    steep_from_deg: float = 17.0
    steep_full_deg: float = 22.0
    # The press (adaptive.py, phase press): before a lift, feet believed down that read
    # less than press_unloaded_n are lowered, by at most press_depth_m, until they read
    # more than press_loaded_n. 0 disables it and the lift guard, both of which trust
    # Present Load: the paper's gait. 44 mm reaches past a 4 cm block (docs/tuning.md).
    press_depth_m: float = flag(0.044, "adaptive gait: before each lift, lower a foot believed down that its "
                                       "servos say carries no weight, by at most this much, and put a lifting "
                                       "leg back down when the robot tips off the others (default {default}; "
                                       "0 = neither: the paper's gait, or a robot whose Present Load cannot be "
                                       "trusted)")
    press_unloaded_n: float = 0.3
    press_loaded_n: float = 1.0
    # The body's offset on each leveling (paper section 4): "off" is eq. 7 exactly,
    # "manual" shifts the body body_offset_m along the walking direction (the paper's
    # "slightly forward"), "auto" shifts it uphill until the robot's centre of gravity is
    # over the feet's centre (attitude.uphill_offset_m).
    body_offset_mode: str = flag("auto", "the body's shift on each leveling (adaptive gait): off = the paper's "
                                         "eq. 7, METRES forward (the paper's manual offset), auto = uphill from "
                                         "the legs' attitude estimate until the centre of gravity is over the "
                                         "feet (default {default})", metavar="off|auto|METRES", type=str,
                                 parse=lambda text: dict(zip(("body_offset_mode", "body_offset_m"),
                                                             parse_body_offset(text), strict=True)),
                                 show=lambda c: body_offset_label(c), also=("body_offset_m",))
    body_offset_m: float = 0.0
    # The automatic offset's clamp: what centres the centre of gravity on 30 deg (7.6 cm).
    body_offset_max_m: float = 0.08
    # At each touchdown the attitude estimate turns this part of the way to the vertical
    # the servos weighed in the last swing; 0 is leg odometry alone, which drifts.
    gravity_lean: float = flag(0.2, "adaptive gait: at each touchdown, turn the attitude estimate this part of "
                                    "the way to the vertical its servos' loads weighed in the swing (default "
                                    "{default}; 0 = leg odometry alone, for a robot whose Present Load cannot "
                                    "be trusted)", metavar="PART")

    # Pace from the tactile map (adaptive gait; docs/tuning.md, "Pace from the map"): a foot
    # descends at fast_descend_speed_m_s to just above the ground the map expects under it,
    # then feels for it at descend_speed_m_s (map_descent).
    # Each is off by default: on the block fields and stairs they cost stability margin
    # where benign ground meets rough (docs/tuning.md, "Pace from the map").
    fast_descend_speed_m_s: float = 0.30
    map_descent: bool = flag(False, "adaptive gait: descend fast to just above the ground the tactile map expects, "
                                    "then feel for it (default {default})", metavar="on|off",
                             type=lambda text: _on_off(text), show=lambda c: "on" if c.map_descent else "off")
    # On benign ground a swing takes only as long as the servos need (fast_swing); else,
    # and always on rough ground, swing_time_s.
    fast_swing: bool = flag(False, "adaptive gait: on benign ground, swing as fast as the servos allow (default "
                                  "{default}; off: every swing takes its full time)", metavar="on|off",
                            type=lambda text: _on_off(text), show=lambda c: "on" if c.fast_swing else "off")
    # How many legs step at once (adaptive gait): 1, 2 or 3 (the tripods) always, or auto:
    # as many as the tactile map and the stability margin allow, one on rough ground. The
    # paper's one at a time by default, for the same reason as above.
    legs_in_flight: str = flag("1", "adaptive gait: legs in the air at once: 1 (the paper's ripple), 2, 3 (tripods), "
                                       "or auto: as many as the ground the feet felt and the stability margin allow, "
                                       "one at a time on rough or steep ground (default {default})",
                               metavar="1|2|3|auto", type=lambda text: _one_of(text, LEGS_IN_FLIGHT),
                               show=lambda c: c.legs_in_flight)

    # Before a lift the body moves toward the feet that stay down (sway): off; tip, only
    # before a lift tried again after the lift guard stopped one; rough, also wherever the
    # ground is not benign but for the steep band alone and a ripple cycle after an edge; on,
    # before every lift. One leg at a time only, as the level guard (docs/tuning.md, "Sway").
    sway: str = flag("off", "adaptive gait: before a lift, move the body toward the feet that stay down: off, "
                            "tip (only a lift tried again after the robot tipped), rough (also off benign ground) "
                            "or on (default {default})",
                     metavar="off|tip|rough|on", type=lambda text: _one_of(text, SWAY_MODES), show=lambda c: c.sway)
    # While a leveling moves the body, the feet that carry weight must hold it (level guard,
    # with the press; docs/tuning.md, "The level guard").
    level_guard: bool = flag(False, "adaptive gait: while a leveling moves the body, hold it where the feet "
                                    "believed down that carry weight number under three or leave the margin the "
                                    "gait sees below 0, and press the others until they carry (default {default})",
                             metavar="on|off", type=lambda text: _on_off(text),
                             show=lambda c: "on" if c.level_guard else "off")
    # A descending foot's own load felt for too, and the weight the feet that stand carry
    # (TouchdownConfig.load_rise_n, stance_drop_n): a foot that carries weight has touched
    # down, even where its femur turns on at its goal's speed (the body rocking on a
    # diagonal pair of feet; docs/tuning.md, "Touchdown by load").
    touchdown_load: bool = flag(False, "adaptive gait: a descending foot whose servos read it carrying weight, "
                                       "or the standing feet losing it, has touched down, whatever its femur's "
                                       "speed (default {default})",
                                metavar="on|off", type=lambda text: _on_off(text),
                                show=lambda c: "on" if c.touchdown_load else "off")

    def __post_init__(self) -> None:
        _require_positive(self, "control_period_s", "step_height_m", "body_height_m", "stand_time_s",
                          "lift_time_s", "swing_time_s", "descend_speed_m_s", "fast_descend_speed_m_s", "search_depth_m",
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
        if self.sway not in SWAY_MODES:
            raise ValueError(f"GaitConfig.sway must be one of {', '.join(SWAY_MODES)}, got {self.sway!r}")
        if self.legs_in_flight not in LEGS_IN_FLIGHT:
            raise ValueError(f"GaitConfig.legs_in_flight must be one of {', '.join(LEGS_IN_FLIGHT)}, "
                             f"got {self.legs_in_flight!r}")
        if not 0 <= self.step_length_m <= 0.15:
            raise ValueError(f"GaitConfig.step_length_m must be within 0..0.15 m, got {self.step_length_m!r}")


BODY_OFFSET_MODES = ("off", "manual", "auto")
BODY_OFFSET_LIMIT_M = 0.05  # a manual offset's largest size, either way

# The paper's baseline lifts each leg "at the minimal height" flat ground needs (section
# 1): 2 cm, a minimal lift for a real floor. The value is ours, so the sweep reports the
# baseline at 2 cm and at the adaptive gait's 5 cm (docs/tuning.md).
REGULAR_STEP_HEIGHT_M = 0.02


def default_config(gait: str) -> GaitConfig:
    """Each gait's own defaults: the adaptive gait's best configuration (auto offset), the
    regular baseline as the paper describes it (minimal lift; it never levels)."""
    if gait in ("regular", "tripod"):
        return GaitConfig(step_height_m=REGULAR_STEP_HEIGHT_M, body_offset_mode="off")
    return GaitConfig()


def _on_off(text: str) -> bool:
    return _one_of(text, ("on", "off")) == "on"


def _one_of(text: str, options: tuple[str, ...]) -> str:
    """A flag's value among options (argparse reports the ArgumentTypeError's message)."""
    t = text.strip().lower()
    if t not in options:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(options)}, got {text!r}")
    return t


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


@cache
def gait_flags() -> tuple[tuple[str, tuple[str, ...], Flag], ...]:
    """(flag, the GaitConfig fields it sets, how) for every field with a Flag."""
    out = []
    for f in fields(GaitConfig):
        spec = f.metadata.get("flag")
        if spec is not None:
            name = "--" + re.sub(r"_(m|rad|mode)$", "", f.name).replace("_", "-")
            out.append((name, (f.name, *spec.also), spec))
    return tuple(out)


def _show(spec: Flag, sets: tuple[str, ...], cfg: GaitConfig) -> str:
    return spec.show(cfg) if spec.show is not None else repr(getattr(cfg, sets[0]))


def add_step_args(p: argparse.ArgumentParser) -> None:
    """The gait flags, one definition for the gait service and for the commands that start
    it (experiment, up). Left out, each takes the chosen gait's default (default_config)."""
    from services.gait import GAIT_NAMES
    for name, sets, spec in gait_flags():
        shown = {g: _show(spec, sets, default_config(g)) for g in GAIT_NAMES}
        default = shown["adaptive"] if len(set(shown.values())) == 1 else ", ".join(f"{g} {v}" for g, v in shown.items())
        p.add_argument(name, type=spec.type, default=None, metavar=spec.metavar, help=spec.help.format(default=default))


def _dest(name: str) -> str:
    return name[2:].replace("-", "_")


def step_flags_given(a: argparse.Namespace) -> list[str]:
    """Which of the gait flags were given (a suite walks each gait's defaults)."""
    return [name for name, _, _ in gait_flags() if getattr(a, _dest(name), None) is not None]


def step_config(a: argparse.Namespace, gait: str | None = None) -> GaitConfig:
    """The GaitConfig those flags give on the gait's defaults (ValueError names a bad one)."""
    cfg = default_config(gait or getattr(a, "gait", None) or "adaptive")
    changes: dict[str, Any] = {}
    for name, sets, spec in gait_flags():
        v = getattr(a, _dest(name), None)
        if v is not None:
            changes.update(spec.parse(v) if spec.parse is not None else {sets[0]: v})
    return replace(cfg, **changes)


def step_config_only(cfg: GaitConfig, gait: str) -> GaitConfig:
    """The gait's default GaitConfig with cfg's flag settings: what step_argv can carry."""
    return replace(default_config(gait), **{f: getattr(cfg, f) for _, sets, _ in gait_flags() for f in sets})


def step_argv(cfg: GaitConfig) -> list[str]:
    """The gait service's flags for cfg's flag settings: what a launcher passes on."""
    return [arg for name, sets, spec in gait_flags() for arg in (name, _show(spec, sets, cfg))]


@dataclass(frozen=True)
class TouchdownConfig:
    """Touchdown from the femur servo's own feedback (see touchdown.py for the signals).
    Each threshold sits well outside the signal's free-air spread and inside its rise at
    contact, both measured with detection off (docs/tuning.md, "TouchdownConfig")."""

    # The servo's compliance slope (reg 28/29), used to predict the free-air lag.
    slope_ticks: float = float(ax12a.DEFAULT_COMPLIANCE_SLOPE_TICKS)
    # 4 ticks = 1.2 deg of femur: twice the free-air spread of the residual.
    error_rise_ticks: float = 4.0
    # Femur slower than 75 % of its goal's speed: well past the 5 % free-air deviation.
    speed_ratio: float = 0.75
    # Below this goal speed the ratio means nothing (the goal hardly moves).
    min_goal_speed_rad_s: float = 0.3
    # Samples skipped at the start of a descent (the servo accelerating to the goal's
    # speed), then averaged for the residual's baseline. A servo still short of
    # speed_ratio of its goal's speed after them (a slow one: a low battery, a soft
    # compliance, gear play to cross) is waited for, up to baseline_skip_max_samples: a
    # baseline taken while it accelerates sees the residual still rising (docs/tuning.md).
    baseline_skip_samples: int = 3
    baseline_skip_max_samples: int = 10
    baseline_samples: int = 3
    # Consecutive samples over a threshold: one noisy sample is not a touchdown.
    confirm_samples: int = 2
    # Where the gait passes the leg's own foot load (GaitConfig.touchdown_load): a rise this
    # far over its free-air baseline, N. In free air a descending foot's reading spreads
    # 0.7 N (SD) about its baseline; on contact it rises 4-6 N (docs/tuning.md).
    load_rise_n: float = 3.0
    # And the weight the feet that stand carry (the sum of their foot loads): this far under
    # its baseline is weight the descending foot has taken, however straight its own leg
    # (where its own load is not to be trusted). Nothing moves but the descending leg, so
    # the stance legs' biases stay as they were: in free air the sum spreads 0.6 N (SD)
    # about its baseline, 3.5 N at the most (docs/tuning.md).
    stance_drop_n: float = 4.0

    def __post_init__(self) -> None:
        _require_positive(self, "slope_ticks", "error_rise_ticks", "min_goal_speed_rad_s", "baseline_samples",
                          "confirm_samples", "load_rise_n", "stance_drop_n")
        if not 0 < self.speed_ratio < 1:
            raise ValueError(f"TouchdownConfig.speed_ratio must be within 0..1, got {self.speed_ratio!r}")
        if not 0 <= self.baseline_skip_samples < 1e3:
            raise ValueError(f"TouchdownConfig.baseline_skip_samples must be >= 0, got {self.baseline_skip_samples!r}")
        if not self.baseline_skip_samples <= self.baseline_skip_max_samples < 1e3:
            raise ValueError("TouchdownConfig.baseline_skip_max_samples must be within baseline_skip_samples..999, "
                             f"got {self.baseline_skip_max_samples!r}")
