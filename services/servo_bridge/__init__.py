"""Servo bridge: owns the servo bus (real AX-12As or MuJoCo) behind one seam."""

from services.servo_bridge.bus import ServoBus, checked_command, tick_limits

__all__ = ["ServoBus", "checked_command", "tick_limits"]
