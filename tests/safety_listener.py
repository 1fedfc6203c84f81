"""Run on the robot side of the two-host test: print the first servo command that arrives
(the gait is walking: the deadman is armed), then each change of the servo bridge's safety
state, as JSON lines with the time they arrived (time.monotonic(): the namespaces share one
clock), until stdin closes."""

import json
import sys
import time

from schemas import BridgeSafety, ServoCommand
from schemas.topics import BRIDGE_SAFETY, SERVO_COMMAND
from services_helpers import client_when_up

endpoint = sys.argv[1]
t = client_when_up(endpoint)
seen = [-1]


def on_safety(m: BridgeSafety) -> None:
    if m.changes != seen[0]:
        seen[0] = m.changes
        print(json.dumps({"t": time.monotonic(), "state": m.state, "changes": m.changes, "detail": m.detail}),
              flush=True)


def on_command(m: ServoCommand) -> None:
    if not commanded:
        commanded.append(m.seq)
        print(json.dumps({"t": time.monotonic(), "commanded": True}), flush=True)


commanded: list[int] = []
t.subscribe(SERVO_COMMAND, on_command)
t.subscribe(BRIDGE_SAFETY, on_safety)
sys.stdin.read()
t.close()
