"""`blindhex logger record`: every key under hexapod/<robot>/** into an MCAP file.

Two processes, so that receiving and writing each get a core (in one process they share
the GIL): this one drains a zenoh FIFO in batches (no Python call per message on zenoh's
receive thread), stamps each sample's receive time (its log time), and builds its MCAP
Message record (its stamp read as publish time, its channel id, its key's sequence
number; writer.Framer); the writer process (writer.py), which owns the file, puts each
batch of records into mcap's chunks whole (McapRecorder.write_packed).

Why batches into the writer: mcap's add_message, pure Python, was most of a writer's cost
per message, and this side had time to spare; so the records are built here and the
writer appends a batch's bytes to mcap's own chunk builder, the file byte for byte what
add_message makes (a test compares them). The measurements: docs/performance.md, "The
recorder".

Every FLUSH_PERIOD_S with new messages the writer is told to end its chunk, so a
recorder whose whole process group is killed with SIGKILL leaves completed chunks that
`blindhex logger repair` recovers; if this process alone dies, the writer finishes the
file on its own.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from schemas.topics import ROOT
from services.logger.mcap_io import FLUSH_PERIOD_S
from services.logger.writer import FLUSH, Framer, frame
from services.transport import Closed, Transport

PIPE_BYTES = 1 << 20  # the pipe's buffer: a few batches, so the writer never waits on us
WRITER_START_S = 30.0


def software_revision() -> str:
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class WriterFailed(RuntimeError):
    """The writer process exited before the recording was finished."""


class Recorder:
    def __init__(self, transport: Transport, path: str | Path, keys: str | None = None,
                 metadata: dict[str, str] | None = None) -> None:
        self.robot = transport.robot
        self.path = Path(path)
        self.keys = keys or f"{ROOT}/{self.robot}/**"
        meta = {"robot": self.robot, "keys": self.keys, "software_revision": software_revision(),
                "started_unix_ns": str(time.time_ns())}
        meta.update(metadata or {})
        self._proc = subprocess.Popen([sys.executable, "-m", "services.logger.writer", str(self.path),
                                       "--metadata", json.dumps(meta)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._await_ready()
        assert self._proc.stdin is not None  # stdin=PIPE
        self._fd = self._proc.stdin.fileno()
        try:
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:  # capped by /proc/sys/fs/pipe-max-size: the default works, a little slower
            pass
        self.received = 0
        self._error: str | None = None
        self._framer = Framer()
        self._inbox = transport.raw_inbox(self.keys)
        self._send_lock = threading.Lock()  # the drain and the flusher share the pipe
        self._stop = threading.Event()
        self._drain = threading.Thread(target=self._forward, name="recorder-drain", daemon=True)
        self._flusher = threading.Thread(target=self._flush_periodically, name="recorder-flush", daemon=True)
        self._drain.start()
        self._flusher.start()
        transport.announce("logger")

    def _await_ready(self) -> None:
        line = b""
        timer = threading.Timer(WRITER_START_S, self._proc.kill)
        timer.start()
        try:
            assert self._proc.stdout is not None  # stdout=PIPE
            line = self._proc.stdout.readline()
        finally:
            timer.cancel()
        if line.strip() != b"ready":
            self._proc.kill()
            self._proc.wait()
            why = json.loads(line).get("error") if line.startswith(b"{") else None
            raise WriterFailed(why or f"the MCAP writer for {self.path} did not start "
                                      f"(exit code {self._proc.returncode})")

    def _send(self, *parts: bytes) -> None:
        """parts, in order: one writev where the pipe takes them all (no copy to join them)."""
        views = [memoryview(p) for p in parts if p]
        with self._send_lock:
            while views:
                n = os.writev(self._fd, views)
                while views and n >= len(views[0]):
                    n -= len(views.pop(0))
                if n:
                    views[0] = views[0][n:]

    def _forward(self) -> None:
        framer = self._framer
        try:
            while True:
                try:
                    batch = self._inbox.recv_batch()
                except Closed:
                    return
                self._send(*framer.frames(batch))
                self.received += len(batch)
        except OSError as e:  # EPIPE: the writer is gone
            self._error = f"the MCAP writer process for {self.path} is gone ({e.strerror or e}); recording ended"

    def _flush_periodically(self) -> None:
        """End the chunk in progress every FLUSH_PERIOD_S, so a kill loses at most that."""
        flushed = 0
        while not self._stop.wait(FLUSH_PERIOD_S):
            if self.received != flushed and self._error is None:
                flushed = self.received
                try:
                    self._send(frame(FLUSH))
                except OSError:
                    pass  # the drain thread reports it

    @property
    def error(self) -> str | None:
        """Why the recording stopped early (the writer process died), or None."""
        if self._error is None and self._proc.poll() is not None:
            self._error = (f"the MCAP writer process for {self.path} exited with code {self._proc.returncode} "
                           "during the recording")
        return self._error

    def close(self) -> int:
        """Pass on what has arrived, let the writer finish the file; the number of
        messages in it. Raises WriterFailed if the writer did not finish cleanly."""
        self._inbox.close()
        self._drain.join()
        self._stop.set()
        self._flusher.join()
        out, _ = self._proc.communicate()  # closes our end of the pipe: the writer finishes
        result = {}
        for line in out.decode(errors="replace").splitlines():
            if line.startswith("{"):
                result = json.loads(line)
        if self._proc.returncode != 0 or "messages" not in result:
            raise WriterFailed(f"the MCAP writer for {self.path} exited with code {self._proc.returncode}"
                               + (f": {result['error']}" if "error" in result else "")
                               + (f"; {self._error}" if self._error else ""))
        if result["messages"] != self.received:
            raise WriterFailed(f"{self.path}: {self.received} messages received, {result['messages']} written")
        return int(result["messages"])
