"""MCAP files of blindhex runs: the only module that imports mcap.

One channel per zenoh key, named by the key; its schema is the message type's JSON Schema
(schema encoding `jsonschema`), messages are the bytes exactly as received (message
encoding `json`). Log time = receive time, publish time = the message's own stamp_ns,
sequence numbers per channel. Small zstd chunks, so a recorder killed mid-run loses at
most the chunk it was filling (`repair` recovers every completed chunk).
"""

from __future__ import annotations

import logging
import os
import struct
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterator

import msgspec
import zstandard
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from schemas import json_schema_bytes, schema_name
from schemas.topics import Topic

# A chunk ends at this size, or after FLUSH_PERIOD_S, whichever comes first, and goes to
# the OS at once: a recorder killed with SIGKILL loses at most the chunk in progress.
CHUNK_BYTES = 128 * 1024
FLUSH_PERIOD_S = 0.25
METADATA_NAME = "blindhex"


class _Stamp(msgspec.Struct):
    stamp_ns: int = 0


_stamp_decoder = msgspec.json.Decoder(_Stamp)


U64_MAX = (1 << 64) - 1


def stamp_of(payload: bytes) -> int:
    """The message's stamp_ns (0 when it has none, is not JSON, or is no uint64: bad input
    is recorded as it came, with no publish time)."""
    try:
        stamp = _stamp_decoder.decode(payload).stamp_ns
    except (msgspec.DecodeError, msgspec.ValidationError):
        return 0
    return stamp if 0 <= stamp <= U64_MAX else 0


class McapRecorder:
    """Writes messages to an MCAP file, from one thread (the writer process's)."""

    def __init__(self, path: str | Path, metadata: dict[str, str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = self.path.open("wb")
        self._w = Writer(self._f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="blindhex")
        self._w.add_metadata(METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.count = 0

    def _channel(self, key: str, topic: Topic | None) -> int:
        cid = self._channels.get(key)
        if cid is None:
            sid = 0  # a key with no blindhex type: no schema
            if topic is not None:
                name = schema_name(topic.kind)
                sid = self._schemas.get(name) or self._w.register_schema(name, "jsonschema",
                                                                          json_schema_bytes(topic.kind))
                self._schemas[name] = sid
            cid = self._channels[key] = self._w.register_channel(key, "json", sid)
        return cid

    def flush(self) -> None:
        """End the chunk in progress and hand it to the OS (survives a killed process)."""
        self._w.flush()

    def write(self, key: str, topic: Topic | None, payload: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """publish_time_ns: the payload's stamp_of, when the caller has it already."""
        cid = self._channel(key, topic)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=log_time_ns, data=payload, sequence=seq,
                            publish_time=stamp_of(payload) if publish_time_ns is None else publish_time_ns)
        self.count += 1

    def close(self) -> None:
        self._w.finish()
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


@dataclass(frozen=True)
class Recorded:
    key: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str | Path) -> None:
    """FileNotFoundError (or another OSError) when path cannot be read, ValueError when it
    is not an MCAP file at all: before a command starts work on it."""
    with Path(path).open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ValueError(f"{path}: not an MCAP file (it does not begin with MCAP's magic bytes"
                         + (", it is empty" if not head else "") + ")")


@contextmanager
def _reader(path: str | Path) -> Iterator[McapReader]:
    """The mcap reader on path; a truncated file (a recorder that was killed) raises
    ValueError naming `blindhex logger repair`, wherever in the file it shows."""
    with Path(path).open("rb") as f:
        try:
            yield make_reader(f)
        except (McapError, EOFError, ValueError, OSError) as e:
            raise ValueError(f"{path}: not a complete MCAP file ({e}); "
                             f"recover it with `blindhex logger repair {path}`") from None


def read(path: str | Path) -> Iterator[Recorded]:
    """Every message, in file order: the writer writes in receive order, so that is
    log-time order already."""
    with _reader(path) as reader:
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            yield Recorded(channel.topic, schema.name if schema else "", msg.log_time, msg.publish_time,
                           msg.sequence, msg.data)


def metadata(path: str | Path) -> dict[str, str]:
    with _reader(path) as reader:
        for m in reader.iter_metadata():
            if m.name == METADATA_NAME:
                return dict(m.metadata)
    return {}


# What the mcap reader raises on a file cut short or damaged, measured on 500 cuts and
# corruptions of a zstd-chunked file: its own errors, zstd's, a short struct read, bytes
# that are no UTF-8 (a ValueError) and a length that overflows.
TRUNCATED = (McapError, zstandard.ZstdError, struct.error, ValueError, OverflowError)


def repair(src: str | Path, dst: str | Path) -> dict[str, int]:
    """Recover every complete record of a truncated MCAP file (a linear scan, chunk by
    chunk) into a new, valid file, written as it is read (a long recording is never held
    in memory). Returns counts of what was kept."""
    sid_map: dict[int, int] = {}  # source schema / channel id -> id in the new file
    cid_map: dict[int, int] = {}
    chunks = kept = 0
    with Path(src).open("rb") as f, Path(dst).open("wb") as out:
        w = Writer(out, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        w.start(profile="", library="blindhex repair")
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec)  # raises on a damaged chunk: stop there
                    chunks += 1
                else:
                    inner = [rec]
                for r in inner:  # schemas and channels come before their messages
                    if isinstance(r, Schema) and r.id not in sid_map:
                        sid_map[r.id] = w.register_schema(r.name, r.encoding, r.data)
                    elif isinstance(r, Channel) and r.id not in cid_map:
                        cid_map[r.id] = w.register_channel(r.topic, r.message_encoding, sid_map.get(r.schema_id, 0),
                                                           dict(r.metadata))
                    elif isinstance(r, Message) and r.channel_id in cid_map:
                        w.add_message(cid_map[r.channel_id], log_time=r.log_time, data=r.data,
                                      publish_time=r.publish_time, sequence=r.sequence)
                        kept += 1
                    elif isinstance(r, Metadata):
                        w.add_metadata(r.name, dict(r.metadata))
        except TRUNCATED as e:  # the truncated (or damaged) tail: stop there
            logging.getLogger("blindhex.logger").info("repair of %s stopped at a damaged record (%s: %s)",
                                                      src, type(e).__name__, e)
        w.finish()
    return {"messages": kept, "channels": len(cid_map), "chunks": chunks}
