"""The blindhex services: servo_bridge, sim, gait, leveling, logger."""
