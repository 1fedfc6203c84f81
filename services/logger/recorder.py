"""`blindhex logger record`: every key under hexapod/<robot>/** into an MCAP file.

The zenoh callback only queues (bytes, receive time); one writer thread owns the file.
On SIGINT/SIGTERM the queue is drained and the file finished (summary, index): nothing
received is dropped. A recorder killed with SIGKILL leaves completed chunks that
`blindhex logger repair` recovers.
"""

from __future__ import annotations

import logging
import queue
import subprocess
import threading
import time
from pathlib import Path

from schemas.topics import ROOT, topic_for_key
from services.logger.mcap_io import FLUSH_PERIOD_S, McapRecorder
from services.transport import Received, Transport

log = logging.getLogger("blindhex.logger")


def software_revision() -> str:
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class Recorder:
    def __init__(self, transport: Transport, path: str | Path, keys: str | None = None,
                 metadata: dict[str, str] | None = None) -> None:
        self.transport = transport
        self.robot = transport.robot
        self.keys = keys or f"{ROOT}/{self.robot}/**"
        meta = {"robot": self.robot, "keys": self.keys, "software_revision": software_revision(),
                "started_unix_ns": str(time.time_ns())}
        meta.update(metadata or {})
        self.mcap = McapRecorder(path, meta)
        self._q: queue.SimpleQueue[Received | None] = queue.SimpleQueue()
        self.received = 0
        self._writer = threading.Thread(target=self._write, name="mcap-writer", daemon=True)
        self._writer.start()
        transport.subscribe_raw(self.keys, self._on)
        transport.announce("logger")

    def _on(self, r: Received) -> None:
        r.t_wall = time.time_ns()  # log time: when it was received, on the wall clock
        self.received += 1
        self._q.put(r)

    def _write(self) -> None:
        next_flush = time.monotonic() + FLUSH_PERIOD_S
        pending = 0
        while True:
            try:
                r = self._q.get(timeout=FLUSH_PERIOD_S)
            except queue.Empty:
                r = False
            if r is None:
                return
            if r:
                self.mcap.write(r.key, topic_for_key(r.key, self.robot), r.payload, int(r.t_wall))
                pending += 1
            if pending and time.monotonic() >= next_flush:
                self.mcap.flush()
                pending = 0
                next_flush = time.monotonic() + FLUSH_PERIOD_S

    def close(self) -> int:
        """Drain, finish the file; the number of messages written."""
        self._q.put(None)
        self._writer.join()
        self.mcap.close()
        return self.mcap.count
