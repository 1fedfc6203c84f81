"""The recorder's writer process: framed batches on stdin into an MCAP file.

The recorder (recorder.py) takes samples off zenoh in its own process and hands them here
through a pipe, so receiving and writing run on two cores instead of sharing one GIL.
This process owns the file (through McapRecorder) and nothing else: no zenoh.

Frames on stdin, each a `<BI` header (kind, body length) then the body:
  KEY       <H id> + the key, UTF-8            (once per key, before its first message)
  MESSAGES  repeated <HIQQ id, length, log time ns, publish time ns> + the payload,
            exactly as received (the recorder reads the stamp: the two halves of the
            work per message, one on each side of the pipe)
  FLUSH     (empty)                            end the chunk in progress, hand it to the OS
End of stdin (the recorder closed the pipe, or died) finishes the file: summary, index.
So a recorder killed with SIGKILL still leaves a complete file of everything it had
passed on. Stdout: `ready` once the file is open (or `{"error": ...}` if it cannot be),
then `{"messages": N}` at the end.
Ctrl-C and SIGTERM are the recorder's to handle (they reach the whole process group):
this process ignores them and ends at end of input, with the file finished.
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
from typing import BinaryIO

from schemas.topics import Topic, topic_for_key
from services.logger.mcap_io import McapRecorder

HEADER = struct.Struct("<BI")
KEY_ID = struct.Struct("<H")
ENTRY = struct.Struct("<HIQQ")
KEY, MESSAGES, FLUSH = 1, 2, 3


def frame(kind: int, body: bytes = b"") -> bytes:
    return HEADER.pack(kind, len(body)) + body


class FrameError(ValueError):
    pass


def run(src: BinaryIO, rec: McapRecorder, robot: str) -> int:
    """Write every frame from src until its end; the number of messages written."""
    keys: dict[int, tuple[str, Topic | None]] = {}  # id -> (key, its Topic or None)
    read, write, entry = src.read, rec.write, ENTRY.unpack_from
    while True:
        head = read(HEADER.size)
        if not head:
            return rec.count
        if len(head) < HEADER.size:
            raise FrameError(f"input ended inside a frame header ({len(head)} of {HEADER.size} bytes)")
        kind, n = HEADER.unpack(head)
        body = read(n)
        if len(body) < n:
            raise FrameError(f"input ended inside a frame of kind {kind} ({len(body)} of {n} bytes)")
        if kind == MESSAGES:
            off = 0
            try:
                while off < n:
                    kid, size, log_ns, publish_ns = entry(body, off)
                    off += ENTRY.size
                    key, topic = keys[kid]
                    write(key, topic, body[off:off + size], log_ns, publish_ns)
                    off += size
            except KeyError:
                raise FrameError(f"message on key id {kid}, never defined") from None
        elif kind == KEY:
            (kid,) = KEY_ID.unpack_from(body)
            key = body[KEY_ID.size:].decode()
            keys[kid] = (key, topic_for_key(key, robot))
        elif kind == FLUSH:
            rec.flush()
        else:
            raise FrameError(f"unknown frame kind {kind}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.logger.writer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file")
    p.add_argument("--metadata", default="{}", help="JSON object: the file's metadata record")
    a = p.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    meta = json.loads(a.metadata)
    try:
        rec = McapRecorder(a.file, meta)
    except OSError as e:
        print(json.dumps({"error": f"cannot write {a.file}: {e.strerror or e}"}), flush=True)
        return 2
    print("ready", flush=True)
    src = open(sys.stdin.fileno(), "rb", buffering=1 << 20, closefd=False)
    error = None
    try:
        run(src, rec, meta.get("robot", ""))
    except FrameError as e:
        error = str(e)
    finally:
        rec.close()  # whatever happened upstream, the file is finished
    try:
        print(json.dumps({"messages": rec.count, **({"error": error} if error else {})}), flush=True)
    except BrokenPipeError:  # the recorder is gone (killed): the finished file is what counts
        pass
    if error:
        print(f"blindhex logger: {a.file}: {error}; the file holds the {rec.count} messages before it",
              file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
