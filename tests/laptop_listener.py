"""Run on the 'laptop' side of the two-host test: wait for the robot's router and its
first servo state (up to 60 s: no fixed start-up sleep to outguess), say ready, then
count servo states per 0.25 s bucket for `duration` seconds."""

import json
import sys
import threading
import time

from services_helpers import client_when_up

endpoint, duration = sys.argv[1], float(sys.argv[2])
deadline = time.monotonic() + 60.0  # for the router and the first state together
t = client_when_up(endpoint, timeout_s=60.0)
arrivals: list[float] = []
flowing = threading.Event()


def on_state(r) -> None:
    arrivals.append(r.t_wall)
    flowing.set()


t.subscribe_raw("hexapod/phantomx/servo/state", on_state)
if not flowing.wait(max(1.0, deadline - time.monotonic())):
    print(json.dumps({"ready": False}), flush=True)
    sys.exit(1)
t0 = time.monotonic()
print(json.dumps({"ready": True}), flush=True)
time.sleep(duration)
buckets = [0] * int(duration / 0.25 + 1)
for a in arrivals:
    if a >= t0:
        buckets[min(int((a - t0) / 0.25), len(buckets) - 1)] += 1
print(json.dumps({"buckets": buckets}), flush=True)
t.close()
