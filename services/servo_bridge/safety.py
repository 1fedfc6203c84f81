"""The servo bridge's safety gate: whether a command may reach the bus now. Pure: time
comes in as seconds of the bridge's clock, messages go out as return values.

States (schemas.messages.SafetyState):
- ok: commands that passed validation are applied.
- estop: latched by an EStop(engage=True) from anyone allowed in; only a release
  (EStop(engage=False)) leaves it, and then only a command that arrived after the release
  is applied (never one queued before it).
- deadman: armed by the first command, entered when none has come for the command
  timeout (a gait, laptop or link gone). Left only on a fresh stream: FRESH_COMMANDS in a
  row, each within the timeout of the one before, so one stray packet does not restart
  the robot.
- limp (a bridge started limp, as at boot): every servo's torque off, the robot where it
  lies (sat), commands not applied. Left only on a stand or walk command on cmd/walk (an
  operator's, where the ACL is on): the bridge turns torque on holding the present
  positions, then applies commands sent from then on. An e-stop engaged while limp is
  released back to limp.

The safe state is to hold: an AX-12A holds its last Goal Position by itself, so the bridge
stops writing goals and the servos stay where the last command put them, under torque.
Not sit-and-torque-off: sitting is a motion (in an emergency nothing should move that a
person did not ask for), and torque off drops the body 10 cm onto its belly, or lets it
slide on a slope. A person reaches the robot held still; sitting is a command away.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.messages import SafetyState

FRESH_COMMANDS = 3  # in a row, each within the timeout of the last, to leave deadman
LIMP_DETAIL = "torque off, the robot where it lies: waiting for an operator to stand it (blindhex drive, x)"
STAND_MODES = ("stand", "walk")  # the walk commands that leave limp


@dataclass(frozen=True)
class Change:
    """A state change, for the safety key and the log."""

    state: SafetyState
    detail: str


class SafetyGate:
    def __init__(self, command_timeout_s: float | None, limp: bool = False) -> None:
        """command_timeout_s: the deadman's timeout (None: no deadman, as in lockstep, where
        simulated time waits for the gait). limp: start limp (torque off) until a stand."""
        if command_timeout_s is not None and not command_timeout_s > 0:
            raise ValueError(f"the command timeout must be positive, got {command_timeout_s!r}")
        self.timeout_s = command_timeout_s
        self.limp = limp  # torque off: until the bridge has turned it on (torque_is_on)
        self.state: SafetyState = "limp" if limp else "ok"
        self.detail = LIMP_DETAIL if limp else "no command yet"
        self.changes = 0
        self._last_command_s: float | None = None
        self._streak = 0
        self._arrivals = 0           # commands seen, ever
        self._released_at = -1       # arrivals count at the last release
        self._latest_arrival = 0     # arrival number of the newest command

    def _go(self, state: SafetyState, detail: str) -> Change:
        self.state, self.detail = state, detail
        self.changes += 1
        return Change(state, detail)

    def estop(self, engage: bool, sender: str) -> Change | None:
        who = sender or "an unnamed peer"
        if engage:
            if self.state == "estop":
                return None
            return self._go("estop", f"e-stop from {who}: holding every servo where it is")
        if self.state != "estop":
            return None
        self._released_at = self._arrivals
        self._streak = 0
        if self.limp:
            return self._go("limp", f"e-stop released by {who}; {LIMP_DETAIL}")
        return self._go("ok", f"e-stop released by {who}: applying commands sent from now on")

    def walk(self, mode: str, sender: str) -> Change | None:
        """A walk command: a stand or walk leaves limp (the bridge then turns torque on)."""
        if self.state != "limp" or mode not in STAND_MODES:
            return None
        self._released_at = self._arrivals
        self._last_command_s = None  # the deadman arms on the first command from here
        return self._go("ok", f"{mode} command from {sender or 'an unnamed peer'}: torque on, "
                              "holding where the servos are; applying commands sent from now on")

    def torque_is_on(self) -> None:
        """The bridge has turned torque on: an e-stop is released to ok from now on."""
        self.limp = False

    def command(self, now_s: float) -> Change | None:
        """A valid command arrived at now_s."""
        self._arrivals += 1
        self._latest_arrival = self._arrivals
        gap = None if self._last_command_s is None else now_s - self._last_command_s
        self._last_command_s = now_s
        if self.state != "deadman":
            return None
        assert self.timeout_s is not None
        self._streak = self._streak + 1 if gap is not None and gap <= self.timeout_s else 1
        if self._streak >= FRESH_COMMANDS:
            return self._go("ok", f"a fresh command stream ({FRESH_COMMANDS} in a row): applying commands again")
        return None

    def check(self, now_s: float) -> Change | None:
        """Each control period: the deadman."""
        if self.timeout_s is None or self.state != "ok" or self._last_command_s is None:
            return None
        silent = now_s - self._last_command_s
        if silent > self.timeout_s:
            self._streak = 0
            return self._go("deadman", f"no valid command for {silent * 1e3:.0f} ms "
                                       f"(timeout {self.timeout_s * 1e3:.0f} ms): holding every servo where it is")
        return None

    def may_apply(self) -> bool:
        """Whether the newest command may reach the bus."""
        return self.state == "ok" and not self.limp and self._latest_arrival > self._released_at
