"""Watch a robot's keys: message rates per key, the latest gait status and truth."""

from __future__ import annotations

import threading
import time
from collections import defaultdict, deque

from schemas import BridgeSafety, DecodeError, GaitStatus, SimTruth, decode
from schemas.topics import BRIDGE_SAFETY, GAIT_STATUS, ROOT, SIM_TRUTH
from services.transport import Received, Transport


class Monitor:
    """Counts every message on zenoh's receive thread (a deque append); the gait status,
    the bridge's safety state and the truth are kept raw there and decoded only when
    `line()` or `walked()` asks."""

    def __init__(self, transport: Transport, window_s: float = 2.0) -> None:
        self.transport = transport
        self.window_s = window_s
        self._times: dict[str, deque[float]] = defaultdict(deque)
        self.encodings: dict[str, str] = {}
        self._raw: dict[str, bytes] = {}   # the latest payload of the status and truth keys
        self._first_truth: bytes | None = None
        self._lock = threading.Lock()
        robot = transport.robot
        self._status_key, self._truth_key = GAIT_STATUS.key(robot), SIM_TRUTH.key(robot)
        self._safety_key = BRIDGE_SAFETY.key(robot)
        self._kept = (self._status_key, self._truth_key, self._safety_key)
        transport.subscribe_raw(f"{ROOT}/{robot}/**", self._on)

    def _on(self, r: Received) -> None:
        with self._lock:
            q = self._times[r.key]
            q.append(r.t_wall)
            while q and q[0] < r.t_wall - self.window_s:
                q.popleft()
            if r.key not in self.encodings:
                self.encodings[r.key] = r.encoding
            if r.key in self._kept:
                self._raw[r.key] = r.payload
                if r.key == self._truth_key and self._first_truth is None:
                    self._first_truth = r.payload

    def _latest(self, key: str, kind: type):
        with self._lock:
            raw = self._raw.get(key)
        try:
            return None if raw is None else decode(kind, raw)
        except DecodeError:
            return None  # the services count bad input on their own keys; a monitor just shows

    @property
    def status(self) -> GaitStatus | None:
        return self._latest(self._status_key, GaitStatus)

    @property
    def safety(self) -> BridgeSafety | None:
        return self._latest(self._safety_key, BridgeSafety)

    @property
    def truth(self) -> SimTruth | None:
        return self._latest(self._truth_key, SimTruth)

    def walked(self) -> tuple[float, float] | None:
        """(sim time s, metres along +x since the first truth seen), from ground truth."""
        truth = self.truth
        try:
            first = decode(SimTruth, self._first_truth) if self._first_truth is not None else None
        except DecodeError:
            first = None
        if truth is None or first is None:
            return None
        return truth.stamp_ns * 1e-9, truth.p_world_body_m[0] - first.p_world_body_m[0]

    def rates(self) -> dict[str, float]:
        now = time.monotonic()
        with self._lock:
            return {k: sum(1 for t in q if t >= now - self.window_s) / self.window_s
                    for k, q in sorted(self._times.items())}

    def line(self) -> str:
        parts = []
        walked = self.walked()
        if walked is not None:
            parts.append(f"t={walked[0]:7.1f}s walked {walked[1]:+.3f} m")
        s = self.status
        if s is not None:
            parts.append(f"{s.gait} {s.leg}:{s.phase} steps={s.leg_steps} touchdowns={s.touchdowns}")
            if s.refused is not None:
                parts.append(f"STOPPED, no way forward: {s.refused}")
        safety = self.safety
        if safety is not None and safety.state != "ok":  # the servos held, or limp
            parts.append(f"bridge {safety.state}")
        rates = self.rates()
        prefix = f"{ROOT}/{self.transport.robot}/"
        short = {"servo/state": "state", "servo/command": "cmd", "sim/truth": "truth", "gait/status": "status"}
        parts.append(" ".join(f"{short.get(k.removeprefix(prefix), k.removeprefix(prefix))} {v:.0f}Hz"
                              for k, v in rates.items() if k.removeprefix(prefix) in short))
        return " | ".join(parts) if parts else "waiting for messages..."
