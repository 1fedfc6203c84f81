"""A live Rerun view of a running robot, on a thread of its own (the only one that logs)."""

from __future__ import annotations

import queue
import threading
import time

from robot import load_robot
from schemas.topics import ROOT
from services.logger.rerun_view import RerunView, recording, serve_web
from services.runloop import GRPC_PORT, WEB_PORT
from services.transport import Received, Transport


class LiveView:
    def __init__(self, transport: Transport, terrain: str | None = None, web_port: int | None = WEB_PORT,
                 recording_stream=None, grpc_port: int = GRPC_PORT, keys: str | None = None) -> None:
        """`recording_stream`: an already set-up Rerun recording (sinks chosen by the
        caller); otherwise one is made here, served on the web at web_port (its data
        server on grpc_port). `keys`: a zenoh key expression, default every key of the robot."""
        self.rec = recording_stream if recording_stream is not None else recording()
        self.url = serve_web(self.rec, web_port, grpc_port) if web_port else None
        self.view = RerunView(load_robot(transport.robot), self.rec, terrain)
        self._q: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._stop = threading.Event()
        transport.subscribe_raw(keys or f"{ROOT}/{transport.robot}/**", self._q.put)
        self._thread = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_flush = time.monotonic()
        while not self._stop.is_set() or not self._q.empty():
            try:
                r = self._q.get(timeout=0.05)
                self.view.on(r.key, r.payload)
            except queue.Empty:
                pass
            if time.monotonic() >= next_flush:
                self.view.flush()
                next_flush = time.monotonic() + 0.1
        self.view.flush()
        self.rec.flush()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)
