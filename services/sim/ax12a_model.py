"""The AX-12A as an actuator: firmware position law, DC motor, readout. Pure numpy.

Model (ROBOTIS AX-12A e-Manual; DC-motor physics):
- Moving Speed (reg 32) limits how fast the firmware's set-point travels toward the goal,
  and a speed governor cuts the drive when the joint runs faster than that
  (0 = no limit: then only the motor's 59 rpm no-load speed limits it).
- Compliance: no drive within the margin (reg 26/27) of the set-point; beyond it the
  drive ramps linearly over the slope (reg 28/29, in ticks) to the torque limit
  (reg 34, /1023), with Punch (reg 48) as the minimum drive outside the margin:
  a saturated P law.
- Motor: torque = stall_torque(V) * (duty - omega / no_load_speed(V)), both proportional to
  the supply voltage V (robot.ax12a). The back-EMF term is a viscous damping of stall /
  no-load = 0.243 N m s/rad at any voltage, which the MJCF puts on the joint (implicit
  integration keeps it stable); this module gives the duty part.
- Present Load is the drive duty, 10 bits and a direction bit (the servo infers load from
  its own drive; it has no torque sensor), so it lags nothing and reads motor effort,
  not external force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot import ax12a


@dataclass
class ServoSettings:
    """Per-servo RAM settings, arrays of length n (joint order)."""

    margin_ticks: np.ndarray
    slope_ticks: np.ndarray
    punch: np.ndarray          # 0..1023, fraction of full drive * 1023
    torque_limit: np.ndarray   # 0..1023
    moving_speed: np.ndarray   # 0..1023, 0 = no limit

    @classmethod
    def defaults(cls, n: int) -> "ServoSettings":
        return cls(margin_ticks=np.full(n, float(ax12a.DEFAULT_COMPLIANCE_MARGIN_TICKS)),
                   slope_ticks=np.full(n, float(ax12a.DEFAULT_COMPLIANCE_SLOPE_TICKS)),
                   punch=np.full(n, float(ax12a.DEFAULT_PUNCH)),
                   torque_limit=np.full(n, float(ax12a.DEFAULT_TORQUE_LIMIT)),
                   moving_speed=np.zeros(n))


def speed_limit_rad_s(moving_speed: np.ndarray, voltage_v: float = ax12a.RATED_VOLTAGE_V) -> np.ndarray:
    """Moving Speed register -> set-point speed limit; 0 means the motor's own maximum (its
    no-load speed at the supply voltage)."""
    ms = np.asarray(moving_speed, dtype=float)
    top = ax12a.no_load_speed_rad_s(voltage_v)
    return np.where(ms > 0, np.minimum(ms * ax12a.SPEED_UNIT_RAD_S, top), top)


def _toward(setpoint: np.ndarray, goal: np.ndarray, step: np.ndarray) -> np.ndarray:
    return setpoint + np.minimum(np.maximum(goal - setpoint, -step), step)


def advance_setpoint(setpoint: np.ndarray, goal: np.ndarray, moving_speed: np.ndarray,
                     dt_s: float) -> np.ndarray:
    """The firmware's set-point after dt: toward the goal at most at the speed limit."""
    return _toward(setpoint, goal, speed_limit_rad_s(moving_speed) * dt_s)


# With a Moving Speed set, the firmware regulates speed: drive beyond what the speed
# limit needs is cut back, by this much duty per rad/s of excess speed.
SPEED_GOVERNOR_DUTY_PER_RAD_S = 2.0


def drive_duty(setpoint: np.ndarray, q: np.ndarray, s: ServoSettings,
               qdot: np.ndarray | None = None) -> np.ndarray:
    """Saturated P law with dead band, in [-torque_limit/1023, +torque_limit/1023]; with
    qdot given, a speed governor holds the joint near its Moving Speed limit."""
    return ServoLaw(s).duty(setpoint, q, qdot)


class ServoLaw:
    """drive_duty with the settings' derived arrays computed once (it runs at every
    physics step: at 500 Hz, numpy call overhead is most of its cost). voltage_v: the
    supply's, which sets how fast the set-point may travel with no Moving Speed set."""

    def __init__(self, s: ServoSettings, voltage_v: float = ax12a.RATED_VOLTAGE_V,
                 slope_scale: np.ndarray | float = 1.0, punch_scale: np.ndarray | float = 1.0) -> None:
        """slope_scale, punch_scale: each servo's effective compliance slope and punch over
        what its registers say (a randomized robot's spread; 1: the datasheet's servo)."""
        self.settings = s
        self.voltage_v = voltage_v
        self.slope_scale, self.punch_scale = slope_scale, punch_scale
        self.refresh()

    def _settings_key(self) -> tuple[bytes, ...]:
        s = self.settings
        return (s.margin_ticks.tobytes(), s.slope_ticks.tobytes(), s.punch.tobytes(),
                s.torque_limit.tobytes(), np.asarray(s.moving_speed, float).tobytes())

    def refresh(self) -> None:
        s = self.settings
        self._key = self._settings_key()
        self._buffers: tuple | None = None  # step()'s work arrays, for one dt
        self.margin_rad = s.margin_ticks * ax12a.RAD_PER_TICK
        self.inv_slope_rad = 1.0 / (np.maximum(s.slope_ticks, 1.0) * ax12a.RAD_PER_TICK * self.slope_scale)
        self.limit = s.torque_limit / 1023.0
        self.punch = np.minimum(s.punch * self.punch_scale / 1023.0, 1.0)
        self.w_lim = speed_limit_rad_s(s.moving_speed, self.voltage_v)
        self.governed = np.asarray(s.moving_speed) > 0
        self.any_governed = bool(self.governed.any())

    def check(self) -> bool:
        """Re-derive if the settings changed (cheap enough to call each control period);
        True when they had."""
        if self._settings_key() != self._key:
            self.refresh()
            return True
        return False

    def advance_setpoint(self, setpoint: np.ndarray, goal: np.ndarray, dt_s: float) -> np.ndarray:
        return _toward(setpoint, goal, self.w_lim * dt_s)

    def step(self, setpoint: np.ndarray, goal: np.ndarray, q: np.ndarray, qdot: np.ndarray, dt_s: float,
             duty_out: np.ndarray) -> None:
        """One physics step of the firmware, in place and allocating nothing (it runs at
        every physics step): `setpoint` moves as advance_setpoint moves it, then duty_out
        gets what duty() gives, the same numbers."""
        if self.any_governed:  # a Moving Speed set: the governor's path, as it is
            setpoint[:] = self.advance_setpoint(setpoint, goal, dt_s)
            duty_out[:] = self.duty(setpoint, q, qdot)
            return
        b = self._buffers
        if b is None or b[0] != dt_s or len(b[1]) != len(setpoint):
            n = len(setpoint)
            step = self.w_lim * dt_s
            b = self._buffers = (dt_s, step, -step, np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=bool))
        _, step, neg_step, move, err, mag, outside = b
        np.subtract(goal, setpoint, out=move)           # _toward
        np.maximum(move, neg_step, out=move)
        np.minimum(move, step, out=move)
        setpoint += move
        np.subtract(setpoint, q, out=err)               # duty
        np.abs(err, out=mag)
        mag -= self.margin_rad
        np.multiply(mag, self.inv_slope_rad, out=move)  # the ramp
        np.maximum(move, self.punch, out=move)
        np.minimum(move, 1.0, out=move)
        move *= self.limit
        np.copysign(move, err, out=move)
        np.greater(mag, 0.0, out=outside)
        duty_out.fill(0.0)
        np.copyto(duty_out, move, where=outside)

    def duty(self, setpoint: np.ndarray, q: np.ndarray, qdot: np.ndarray | None = None) -> np.ndarray:
        err = setpoint - q
        mag = np.abs(err) - self.margin_rad
        ramp = np.minimum(np.maximum(mag * self.inv_slope_rad, self.punch), 1.0) * self.limit
        duty = np.where(mag > 0.0, np.copysign(ramp, err), 0.0)
        if qdot is not None and self.any_governed:
            excess = np.where(self.governed, qdot - np.minimum(np.maximum(qdot, -self.w_lim), self.w_lim), 0.0)
            duty = np.minimum(np.maximum(duty - SPEED_GOVERNOR_DUTY_PER_RAD_S * excess, -self.limit), self.limit)
        return duty


class GearPlay:
    """Backlash in each servo's gear train. The potentiometer is on the output shaft, so
    the firmware closes its loop around the output; what the play takes away is the drive:
    after the drive reverses, the motor turns freely through the play (at the speed its
    duty gives with no load, less the output's own motion) before any torque reaches the
    joint. `gap` is the motor side's lead over the output, within +-play/2; torque passes
    only with the gap closed on the side the drive pushes. Damping and the rotor's inertia
    stay on the joint throughout (a simplification: inside the play the output is free of
    them too)."""

    def __init__(self, backlash_rad: np.ndarray, voltage_v: float = ax12a.RATED_VOLTAGE_V) -> None:
        self.half = np.asarray(backlash_rad, dtype=float) / 2.0
        self.gap = np.zeros(len(self.half))  # each starts in the middle of its play
        self.w_nl = float(ax12a.no_load_speed_rad_s(voltage_v))
        self.out = np.zeros(len(self.half))

    def transmit(self, duty: np.ndarray, qdot: np.ndarray, dt_s: float) -> np.ndarray:
        """The part of the drive duty that reaches the joint this physics step."""
        gap = self.gap
        gap += (duty * self.w_nl - qdot) * dt_s
        np.clip(gap, -self.half, self.half, out=gap)
        engaged = ((duty > 0.0) & (gap >= self.half)) | ((duty < 0.0) & (gap <= -self.half))
        np.multiply(duty, engaged, out=self.out)
        return self.out


def motor_torque_nm(duty: np.ndarray, voltage_v: float = ax12a.RATED_VOLTAGE_V) -> np.ndarray:
    """Drive part of the motor torque (the back-EMF part is the joint damping): together
    robot.ax12a.shaft_torque_nm."""
    return ax12a.stall_torque_nm(voltage_v) * duty


BACK_EMF_DAMPING_NM_S = ax12a.STALL_TORQUE_NM / ax12a.NO_LOAD_SPEED_RAD_S


@dataclass(frozen=True)
class ReadoutNoise:
    """Noise of what the servo reports. Defaults: the potentiometer reading of a real
    AX-12A flickers by about one tick at rest; Present Load by a few units."""

    position_ticks_sigma: float = 0.5
    load_sigma: float = 4.0   # register units (of 1023)
    speed_sigma: float = 3.0  # register units (0.111 rpm): the firmware differentiates position


def read_registers(q: np.ndarray, qdot: np.ndarray, duty: np.ndarray, directions: np.ndarray,
                   zero_offsets_rad: np.ndarray, noise: ReadoutNoise, rng: np.random.Generator,
                   load_scale: np.ndarray | float = 1.0,
                   load_bias: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint state -> (Present Position, Present Speed, Present Load) register values.
    load_scale, load_bias: Present Load's error as one servo estimates its load (its own
    frame, a fraction of full drive; 1 and 0: the duty as it is)."""
    n = len(q)
    # One draw for the three readings' noise: the same numbers, in the same order, as
    # rng.normal(0, sigma, n) for each reading whose sigma is above 0.
    sigmas = [s for s in (noise.position_ticks_sigma, noise.speed_sigma * ax12a.SPEED_UNIT_RAD_S,
                          noise.load_sigma / 1023.0) if s > 0]
    z = iter(rng.standard_normal((len(sigmas), n)) * np.array(sigmas).reshape(-1, 1))
    pos = ax12a.angle_to_ticks(q, directions, zero_offsets_rad).astype(float)
    if noise.position_ticks_sigma > 0:
        pos = pos + np.rint(next(z))
    pos = np.minimum(np.maximum(pos, 0), 1023).astype(np.int64)
    servo_w = qdot * directions
    if noise.speed_sigma > 0:
        servo_w = servo_w + next(z)
    spd = np.minimum(np.rint(np.abs(servo_w) / ax12a.SPEED_UNIT_RAD_S), 1023).astype(np.int64)
    spd = np.where(servo_w < 0, spd | ax12a.LOAD_DIRECTION_BIT, spd)
    servo_duty = duty * directions * load_scale + load_bias
    if noise.load_sigma > 0:
        servo_duty = servo_duty + next(z)
    return pos, spd, ax12a.encode_load(servo_duty)
