"""MCAP files of blindhex runs: the only module that imports mcap.

One channel per zenoh key, named by the key; its schema is the message type's JSON Schema
(schema encoding `jsonschema`), messages are the bytes exactly as received (message
encoding `json`). Log time = receive time, publish time = the message's own stamp_ns,
sequence numbers per channel. Small zstd chunks, so a recorder killed mid-run loses at
most the chunk it was filling (`repair` recovers every completed chunk).
Messages go in one at a time (`McapRecorder.write`, mcap's own add_message), or as a
batch of Message records built elsewhere (`write_packed`, the recorder's writer process):
the same bytes in the file, a large batch without a call of add_message per message.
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
import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap._chunk_builder import ChunkBuilder
from mcap.opcode import Opcode
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata, Schema, Statistics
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
U32_MAX = (1 << 32) - 1  # an MCAP sequence number is a uint32

# A Message record as MCAP lays it out before its payload: opcode, record length (22 +
# payload), channel id, sequence, log time ns, publish time ns (the MCAP spec, "Message
# (op=0x05)"). The recorder builds these; write_packed takes them as they are.
MESSAGE_HEADER = struct.Struct("<BQHIQQ")
MESSAGE_OPCODE = int(Opcode.MESSAGE)
MESSAGE_FIELDS = MESSAGE_HEADER.size - 9  # a record's length counts what follows opcode and length
# Below this many messages a batch goes through add_message one by one: numpy's fixed
# cost (~50 us a batch, measured) is more than add_message's ~4 us a message there. At
# the services' real rate (~550 messages/s) nearly every batch is this small.
SMALL_BATCH = 16


def _not_adding_up(records: int, held: int) -> ValueError:
    return ValueError(f"the lengths add up to {records} bytes of records, the batch holds {held}")


def _not_messages() -> ValueError:
    return ValueError("the records are not MCAP Message records of the lengths given")


def _unregistered(cid: int) -> ValueError:
    return ValueError(f"a message on channel {cid}, which this file has not registered")


def _gather(records: np.ndarray, at: np.ndarray, size: int, dtype: str) -> np.ndarray:
    """The size-byte little-endian field at each offset in records, as one array."""
    return records[at[:, None] + np.arange(size)].view(dtype).ravel()


def stamp_of(payload: bytes) -> int:
    """The message's stamp_ns (0 when it has none, is not JSON, or is no uint64: bad input
    is recorded as it came, with no publish time)."""
    try:
        stamp = _stamp_decoder.decode(payload).stamp_ns
    except (msgspec.DecodeError, msgspec.ValidationError):
        return 0
    return stamp if 0 <= stamp <= U64_MAX else 0


class McapRecorder:
    """Writes messages to an MCAP file, from one thread (the writer process's).

    write_packed appends to mcap's own chunk builder and statistics, which mcap 1.6's
    Writer keeps private (pyproject pins mcap below 1.7), so that the file is the one
    add_message would have made, byte for byte (tests/test_logger.py compares the two)."""

    def __init__(self, path: str | Path, metadata: dict[str, str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = self.path.open("wb")
        self._w = Writer(self._f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        inner = vars(self._w)
        chunk, stats = inner.get("_Writer__chunk_builder"), inner.get("_Writer__statistics")
        if not isinstance(chunk, ChunkBuilder) or not isinstance(stats, Statistics):
            self._f.close()
            raise RuntimeError("this mcap package's Writer keeps its chunk builder elsewhere: "
                               "McapRecorder.write_packed needs mcap 1.6")
        self._chunk: ChunkBuilder = chunk
        self._stats: Statistics = stats
        self._w.start(profile="", library="blindhex")
        self._w.add_metadata(METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.count = 0

    def channel(self, key: str, topic: Topic | None) -> int:
        """The MCAP channel id of key, registered (with its type's schema) the first time."""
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
        cid = self.channel(key, topic)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = (seq + 1) & U32_MAX  # a uint32 in MCAP: it wraps, as the writer process's do
        self._w.add_message(cid, log_time=log_time_ns, data=payload, sequence=seq,
                            publish_time=stamp_of(payload) if publish_time_ns is None else publish_time_ns)
        self.count += 1

    def write_packed(self, buf: bytes, start: int, count: int) -> None:
        """A batch of count messages in buf from start: count uint32 payload lengths, then
        the count Message records (MESSAGE_HEADER, then the payload) back to back, to the
        end of buf, on channels this recorder has given out (channel()). Into the file
        exactly as add_message would put them one by one (the same chunks, message
        indexes and statistics); from SMALL_BATCH messages on, a chunk's worth of records
        at a time, their index and statistics worked out with numpy. The batch is checked
        whole first: a ValueError writes none of it."""
        rstart = start + 4 * count
        if count < 0 or rstart > len(buf):
            raise ValueError(f"a batch of {count} messages, {len(buf) - start} bytes: too short for its lengths")
        if count == 0:
            if rstart != len(buf):
                raise ValueError(f"a batch of no messages with {len(buf) - rstart} bytes of records")
            return
        if count < SMALL_BATCH:
            self._write_each(buf, start, count)
            return
        lengths = np.frombuffer(buf, "<u4", count, start).astype(np.int64)
        sizes = lengths + MESSAGE_HEADER.size
        ends = np.cumsum(sizes)
        if int(ends[-1]) != len(buf) - rstart:
            raise _not_adding_up(int(ends[-1]), len(buf) - rstart)
        starts = ends - sizes
        records = np.frombuffer(buf, np.uint8, len(buf) - rstart, rstart)
        if not ((records[starts] == MESSAGE_OPCODE).all()
                and (_gather(records, starts + 1, 8, "<u8") == lengths + MESSAGE_FIELDS).all()):
            raise _not_messages()
        cids = _gather(records, starts + 9, 2, "<u2")
        unknown = np.setdiff1d(cids, np.fromiter(self._channels.values(), np.int64))
        if unknown.size:
            raise _unregistered(int(unknown[0]))
        logs = _gather(records, starts + 15, 8, "<u8")
        view, cb = memoryview(buf)[rstart:], self._chunk
        pos = base = 0  # the first message, and its first byte, not yet in a chunk
        while pos < count:
            c0 = cb.count
            # add_message ends a chunk after the message that takes it past CHUNK_BYTES
            last = max(pos, int(np.searchsorted(ends, CHUNK_BYTES - c0 + base, side="right")))
            stop = min(last + 1, count)
            top = int(ends[stop - 1])
            cb.record_writer.write(view[base:top])
            self._index(cids[pos:stop], logs[pos:stop], starts[pos:stop] + (c0 - base))
            if last < count:
                self._w.flush()  # the same chunk end as add_message's, then to the OS
            pos, base = stop, top
        self.count += count

    def _write_each(self, buf: bytes, start: int, count: int) -> None:
        """write_packed's small batches: each record checked, then add_message for each."""
        known, head = set(self._channels.values()), MESSAGE_HEADER.size
        messages = []
        off = rstart = start + 4 * count
        for length in struct.unpack_from(f"<{count}I", buf, start):
            if off + head + length > len(buf):
                raise _not_adding_up(off + head + length - rstart, len(buf) - rstart)
            op, size, cid, seq, log_ns, publish_ns = MESSAGE_HEADER.unpack_from(buf, off)
            if op != MESSAGE_OPCODE or size != MESSAGE_FIELDS + length:
                raise _not_messages()
            if cid not in known:
                raise _unregistered(cid)
            messages.append((cid, log_ns, buf[off + head:off + head + length], publish_ns, seq))
            off += head + length
        if off != len(buf):
            raise _not_adding_up(off - rstart, len(buf) - rstart)
        add = self._w.add_message
        for m in messages:
            add(*m)
        self.count += count

    def _index(self, cids: np.ndarray, logs: np.ndarray, offsets: np.ndarray) -> None:
        """What add_message records for these messages, just written into the chunk at
        offsets: the chunk's message index and times, the file's statistics (channels in
        the order of their first message, as add_message inserts them)."""
        cb, stats, n = self._chunk, self._stats, len(cids)
        channels, first = np.unique(cids, return_index=True)
        for cid in (int(c) for c in channels[np.argsort(first)]):
            if len(channels) == 1:
                mine_logs, mine_offsets = logs, offsets
            else:
                mine = cids == cid
                mine_logs, mine_offsets = logs[mine], offsets[mine]
            index = cb.message_indices.get(cid)
            if index is None:
                index = cb.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
            index.records.extend(zip(mine_logs.tolist(), mine_offsets.tolist(), strict=True))
            stats.channel_message_counts[cid] += len(mine_logs)
        lo, hi = int(logs.min()), int(logs.max())
        cb.message_start_time = lo if cb.num_messages == 0 else min(cb.message_start_time, lo)
        cb.message_end_time = max(cb.message_end_time, hi)
        cb.num_messages += n
        stats.message_start_time = lo if stats.message_count == 0 else min(stats.message_start_time, lo)
        stats.message_end_time = max(stats.message_end_time, hi)
        stats.message_count += n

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
