"""Touchdown detector: is the descending foot on the ground? Servo feedback only.

Two signals of the femur servo, both from what an AX-12A reports, checked against what
the gait itself commanded:
- lag-compensated position error: a servo moving at speed w lags its goal by about
  margin + slope * w / w_noload ticks (the P law must supply the back-EMF); subtracting
  that leaves a residual that is flat in free air and grows once the ground holds the foot;
- speed deficit: in free air the femur turns at the commanded speed; on contact it slows.
Where the gait passes them, two more: the leg's own foot load (its servos' Present Load
through its Jacobian) risen over its free-air baseline, and the weight the feet that stand
carry fallen under theirs. A foot can carry weight with its femur turning on at speed: when
the body rocks on two feet, the push tilts it instead.
"""

from __future__ import annotations

import numpy as np

from robot import ax12a
from services.gait.config import TouchdownConfig


def femur_signals(q_rad: np.ndarray, speed_rad_s: np.ndarray, leg: int, goal_q: np.ndarray,
                  prev_goal_q: np.ndarray, dt_s: float) -> tuple[float, float, float]:
    """The detector's inputs for one leg: (present - goal error in ticks, the goal's speed
    over the last period, Present Speed), femur joint, from (6, 3) arrays."""
    err_ticks = (q_rad[leg, 1] - goal_q[leg, 1]) / ax12a.RAD_PER_TICK
    goal_speed = (goal_q[leg, 1] - prev_goal_q[leg, 1]) / dt_s
    return float(err_ticks), float(goal_speed), float(speed_rad_s[leg, 1])


# How far below its best speed ratio a femur still getting up to speed must fall to count
# as held: well outside Present Speed's noise (about 0.07 of a ratio at the descent's speed).
WAIT_FALLBACK = 0.2


class TouchdownDetector:
    """Feed one sample per control period while a foot descends; `update` says when the
    foot has touched down. All in the femur's joint convention (+ = up):
    `error_ticks` = present - goal, `goal_speed_rad_s` = speed of the commanded goal the
    servo was tracking, `speed_rad_s` = Present Speed."""

    def __init__(self, cfg: TouchdownConfig = TouchdownConfig()) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self._n_base = 0  # samples in the baseline so far
        self._peak = -np.inf  # while waiting for the femur to get up to speed: its best ratio
        self._sum = 0.0
        self.base: float | None = None
        self._load_sum, self._load_n = 0.0, 0
        self.load_base: float | None = None  # the foot load's free-air baseline, N
        self._stance_sum, self._stance_n = 0.0, 0
        self.stance_base: float | None = None  # the stance feet's load while this foot was in the air, N
        self._over = 0
        self.last: tuple[float, float] = (0.0, 1.0)  # (residual rise ticks, speed ratio)
        self.last_load: float | None = None  # the foot load over its baseline, N (None: not compared)
        self.last_drop: float | None = None  # the standing feet's load under theirs, N (None: not compared)
        self.reason = ""

    def residual(self, error_ticks: float, goal_speed_rad_s: float) -> float:
        return error_ticks + self.cfg.slope_ticks * goal_speed_rad_s / ax12a.NO_LOAD_SPEED_RAD_S

    def update(self, error_ticks: float, goal_speed_rad_s: float, speed_rad_s: float,
               load_n: float | None = None, stance_n: float | None = None) -> bool:
        """One sample; load_n, the leg's foot load (N up), where the gait trusts it, and
        stance_n, what the feet that stand carry together (None: not this sample; each
        baseline is taken from the samples that had one)."""
        c = self.cfg
        self.n += 1
        r = self.residual(error_ticks, goal_speed_rad_s)
        ratio = speed_rad_s / goal_speed_rad_s if abs(goal_speed_rad_s) >= c.min_goal_speed_rad_s else 1.0
        if self._n_base == 0 and (self.n <= c.baseline_skip_samples
                                  or (ratio < c.speed_ratio and self.n <= c.baseline_skip_max_samples)):
            # Still getting up to speed: in free air the femur only gains on its goal. One
            # that falls back (WAIT_FALLBACK below the best it reached, confirm_samples in
            # a row) is held by the ground before it got there.
            if self.n <= c.baseline_skip_samples:  # the swing's own motion still in it
                return False
            if ratio < self._peak - WAIT_FALLBACK:
                self._over += 1
                self.last, self.reason = (0.0, ratio), "speed"
                return self._over >= c.confirm_samples
            self._over = 0
            self._peak = max(self._peak, ratio)
            return False
        if self.base is None:
            self._sum += r
            self._n_base += 1
            if load_n is not None:
                self._load_sum += load_n
                self._load_n += 1
            if stance_n is not None:
                self._stance_sum += stance_n
                self._stance_n += 1
            if self._n_base == c.baseline_samples:
                self.base = self._sum / c.baseline_samples
                self.load_base = self._load_sum / self._load_n if self._load_n else None
                self.stance_base = self._stance_sum / self._stance_n if self._stance_n else None
            return False
        rise = r - self.base
        self.last = (rise, ratio)
        self.last_load = load_n - self.load_base if load_n is not None and self.load_base is not None else None
        hit_e, hit_s = rise >= c.error_rise_ticks, ratio <= c.speed_ratio
        hit_l = self.last_load is not None and self.last_load >= c.load_rise_n
        self.last_drop = self.stance_base - stance_n if stance_n is not None and self.stance_base is not None else None
        hit_w = self.last_drop is not None and self.last_drop >= c.stance_drop_n
        if hit_e or hit_s or hit_l or hit_w:
            self._over += 1
            self.reason = (("load" if hit_l else "weight") if not (hit_e or hit_s) else "error" if hit_e and not hit_s
                           else "speed" if hit_s and not hit_e else "both")
        else:
            self._over = 0
        return self._over >= c.confirm_samples
