"""Run on the 'laptop' side of the two-host test: count servo states per 0.25 s bucket."""

import json
import sys
import time

from services.transport import Transport, ZenohOptions

endpoint, duration = sys.argv[1], float(sys.argv[2])
t = Transport(ZenohOptions(mode="client", connect=(endpoint,), scouting=False), "phantomx")
t0 = time.monotonic()
arrivals: list[float] = []
t.subscribe_raw("hexapod/phantomx/servo/state", lambda r: arrivals.append(r.t_wall - t0))
print(json.dumps({"ready": True}), flush=True)
time.sleep(duration)
buckets = [0] * int(duration / 0.25 + 1)
for a in arrivals:
    buckets[min(int(a / 0.25), len(buckets) - 1)] += 1
print(json.dumps({"buckets": buckets}), flush=True)
t.close()
