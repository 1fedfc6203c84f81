"""MuJoCo backend of the servo bus: the same contract as the real AX-12A bus."""

from __future__ import annotations

from schemas import ServoCommand, ServoState
from services.servo_bridge.bus import checked_command
from services.sim.world import SimWorld


class SimServoBus:
    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._last: ServoState | None = None

    def write(self, cmd: ServoCommand) -> None:
        goal, speed = checked_command(self.world.robot, cmd)
        self.world.set_goals(goal, speed)

    def read(self) -> ServoState:
        self._last = self.world.read_state()
        return self._last

    def close(self) -> None:
        pass
