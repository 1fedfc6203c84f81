"""Watch a robot's keys: message rates per key, the latest gait status and truth."""

from __future__ import annotations

import threading
import time
from collections import defaultdict, deque

from schemas import DecodeError, GaitStatus, SimTruth, decode
from schemas.topics import GAIT_STATUS, ROOT, SIM_TRUTH
from services.transport import Received, Transport


class Monitor:
    def __init__(self, transport: Transport, window_s: float = 2.0) -> None:
        self.transport = transport
        self.window_s = window_s
        self._times: dict[str, deque[float]] = defaultdict(deque)
        self.encodings: dict[str, str] = {}
        self.status: GaitStatus | None = None
        self.truth: SimTruth | None = None
        self.x0: float | None = None
        self._lock = threading.Lock()
        robot = transport.robot
        self._status_key, self._truth_key = GAIT_STATUS.key(robot), SIM_TRUTH.key(robot)
        transport.subscribe_raw(f"{ROOT}/{robot}/**", self._on)

    def _on(self, r: Received) -> None:
        with self._lock:
            q = self._times[r.key]
            q.append(r.t_wall)
            while q and q[0] < r.t_wall - self.window_s:
                q.popleft()
            self.encodings[r.key] = r.encoding
        try:
            if r.key == self._status_key:
                self.status = decode(GaitStatus, r.payload)
            elif r.key == self._truth_key:
                self.truth = decode(SimTruth, r.payload)
                if self.x0 is None:
                    self.x0 = self.truth.p_world_body_m[0]
        except DecodeError:
            pass  # the services count bad input on their own keys; a monitor just shows

    def rates(self) -> dict[str, float]:
        now = time.monotonic()
        with self._lock:
            return {k: sum(1 for t in q if t >= now - self.window_s) / self.window_s
                    for k, q in sorted(self._times.items())}

    def line(self) -> str:
        parts = []
        if self.truth is not None and self.x0 is not None:
            parts.append(f"t={self.truth.stamp_ns * 1e-9:7.1f}s walked {self.truth.p_world_body_m[0] - self.x0:+.3f} m")
        if self.status is not None:
            s = self.status
            parts.append(f"{s.gait} {s.leg}:{s.phase} steps={s.leg_steps} touchdowns={s.touchdowns}")
        rates = self.rates()
        prefix = f"{ROOT}/{self.transport.robot}/"
        short = {"servo/state": "state", "servo/command": "cmd", "sim/truth": "truth", "gait/status": "status"}
        parts.append(" ".join(f"{short.get(k.removeprefix(prefix), k.removeprefix(prefix))} {v:.0f}Hz"
                              for k, v in rates.items() if k.removeprefix(prefix) in short))
        return " | ".join(parts) if parts else "waiting for messages..."
