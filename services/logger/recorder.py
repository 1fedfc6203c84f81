"""`blindhex logger record`: every key under hexapod/<robot>/** into an MCAP file.

One writer thread drains a zenoh FIFO in batches (no Python call per message on zenoh's
receive thread) and owns the file; the log time is when it takes each sample. On SIGINT/SIGTERM
the file is finished (summary, index). A recorder killed with SIGKILL leaves completed
chunks (at most FLUSH_PERIOD_S apart) that `blindhex logger repair` recovers.
"""

from __future__ import annotations

import logging
import subprocess
import threading
import time
from pathlib import Path

from schemas.topics import ROOT, Topic, topic_for_key
from services.logger.mcap_io import FLUSH_PERIOD_S, McapRecorder
from services.transport import Closed, Transport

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
        self.received = 0
        self._topics: dict[str, Topic | None] = {}
        self._inbox = transport.raw_inbox(self.keys)
        self._lock = threading.Lock()  # the writer and the flusher share the file
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write, name="mcap-writer", daemon=True)
        self._flusher = threading.Thread(target=self._flush_periodically, name="mcap-flush", daemon=True)
        self._writer.start()
        self._flusher.start()
        transport.announce("logger")

    def _write(self) -> None:
        topics, write = self._topics, self.mcap.write
        while True:
            try:
                batch = self._inbox.recv_batch()
            except Closed:
                return
            with self._lock:
                for key, payload, t_ns in batch:
                    topic = topics.get(key, False)
                    if topic is False:
                        topic = topics[key] = topic_for_key(key, self.robot)
                    write(key, topic, payload, t_ns)
            self.received += len(batch)

    def _flush_periodically(self) -> None:
        """End the chunk in progress every FLUSH_PERIOD_S, so a kill loses at most that."""
        written = 0
        while not self._stop.wait(FLUSH_PERIOD_S):
            if self.received != written:
                with self._lock:
                    self.mcap.flush()
                written = self.received

    def close(self) -> int:
        """Write what has arrived, finish the file; the number of messages written."""
        self._inbox.close()
        self._writer.join()
        self._stop.set()
        self._flusher.join()
        self.mcap.close()
        return self.mcap.count
