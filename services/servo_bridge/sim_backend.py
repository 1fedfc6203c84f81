"""MuJoCo backend of the servo bus: the same contract as the real AX-12A bus."""

from __future__ import annotations

import numpy as np

from schemas import ServoCommand, ServoState
from services.servo_bridge.bus import checked_command
from services.sim.variation import BusFaults
from services.sim.world import SimWorld


class SimServoBus:
    """faults: a randomized robot's bus (services.sim.variation.BusFaults): a lost status
    packet leaves that servo's last reading in the state, with its older read_ns, as the
    AX-12A backend does; a command lands up to the USB jitter into the next period."""

    def __init__(self, world: SimWorld, faults: BusFaults | None = None) -> None:
        self.world = world
        self.faults = faults
        self._last: ServoState | None = None

    def write(self, cmd: ServoCommand) -> None:
        goal, speed = checked_command(self.world.robot, cmd)
        delay = self.faults.delay_s(self.world.model.opt.timestep) if self.faults is not None else 0.0
        self.world.set_goals(goal, speed, delay)

    def read(self) -> ServoState:
        state = self.world.read_state()
        if self.faults is not None and self._last is not None:
            lost = self.faults.lose(len(state.ids))
            if lost.any():
                state = _keep(state, self._last, lost)
        self._last = state
        return state

    def close(self) -> None:
        pass


def _keep(state: ServoState, last: ServoState, lost: np.ndarray) -> ServoState:
    """`state` with the lost servos' readings (position, speed, load, read time) from `last`."""
    def mix(new: list[int], old: list[int]) -> list[int]:
        return np.where(lost, old, new).tolist()
    return ServoState(robot=state.robot, stamp_ns=state.stamp_ns, ids=state.ids,
                      position_ticks=mix(state.position_ticks, last.position_ticks),
                      speed_raw=mix(state.speed_raw, last.speed_raw), load_raw=mix(state.load_raw, last.load_raw),
                      voltage_dv=state.voltage_dv, temperature_c=state.temperature_c,
                      read_ns=mix(state.read_ns, last.read_ns))
