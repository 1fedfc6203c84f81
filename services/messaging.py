"""The message seam every service talks through: `MessageBus`, what a service needs
(publish, subscribe with validation, a pull inbox, query and serve, liveliness). Two
implementations: services.transport.Transport over zenoh (the only module that imports
zenoh), and InMemoryTransport here: one process, deterministic and single-threaded, for
testing a service against scripted messages with no process started and no sleep.

Both send every message through the wire codec (schemas.encode, then the validated
decode, right robot, the caller's check), so what is rejected is the same in both."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Callable, Generic, Protocol, TypeVar

import msgspec

from schemas import DecodeError, decode, encode
from schemas.topics import Topic

log = logging.getLogger("blindhex.transport")

M = TypeVar("M", bound=msgspec.Struct)  # a topic's message type
R = TypeVar("R", bound=msgspec.Struct)  # a queryable's reply type
M_co = TypeVar("M_co", bound=msgspec.Struct, covariant=True)
Check = Callable[[M], object]           # raises ValueError for a message it refuses


class Closed(Exception):
    """The inbox was closed (the service is stopping)."""


class Empty(LookupError):
    """An in-memory inbox with nothing queued: in one thread, waiting would never end."""


class BurstLog:
    """Counts rejected inputs; logs the first of a burst at once, then a summary when the
    burst ends (no rejection for `quiet_s`) or every `quiet_s` while it lasts."""

    def __init__(self, what: str, quiet_s: float = 5.0) -> None:
        self.what = what
        self.quiet_s = quiet_s
        self.count = 0
        self._pending = 0
        self._last_log = -1e9
        self._last_reason = ""
        self._lock = threading.Lock()

    def reject(self, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.count += 1
            self._last_reason = reason
            if now - self._last_log >= self.quiet_s:
                if self._pending:
                    log.warning("%s: %d more rejected (last: %s)", self.what, self._pending, reason)
                log.warning("%s: rejected: %s", self.what, reason)
                self._pending = 0
                self._last_log = now
            else:
                self._pending += 1

    def flush(self) -> None:
        with self._lock:
            if self._pending:
                log.warning("%s: %d more rejected (last: %s)", self.what, self._pending, self._last_reason)
                self._pending = 0


def decode_checked(topic: Topic[M], robot: str, payload: bytes, check: Check[M] | None) -> M:
    """Validated decode, right robot, then the caller's own check; ValueError says why."""
    msg = decode(topic.kind, payload)
    sender = getattr(msg, "robot", robot)
    if sender != robot:
        raise ValueError(f"message for robot {sender!r}, this is {robot!r}")
    if check is not None:
        check(msg)
    return msg


class InboxLike(Protocol[M_co]):
    def recv(self) -> M_co:
        """The next valid message."""

    def close(self) -> None:
        """Make a waiting (or the next) recv() raise Closed."""


class MessageBus(Protocol):
    robot: str
    rejected: dict[str, BurstLog]

    def publish(self, topic: Topic[M], msg: M) -> None: ...

    def subscribe(self, topic: Topic[M], on_msg: Callable[[M], None], check: Check[M] | None = None) -> None: ...

    def inbox(self, topic: Topic[M], check: Check[M] | None = None, capacity: int = 2) -> InboxLike[M]: ...

    def serve(self, topic: Topic[M], reply_kind: type[R], handler: Callable[[M], R],
              after_reply: Callable[[M, R], None] | None = None) -> None: ...

    def query(self, topic: Topic[M], request: M, reply_kind: type[R], timeout_s: float) -> R: ...

    def query_async(self, topic: Topic[M], request: M, reply_kind: type[R], timeout_s: float,
                    on_reply: Callable[[R | Exception], None]) -> None:
        """Ask without waiting: on_reply gets the reply, or the TimeoutError or ValueError
        query() would raise, once (from another thread over zenoh)."""

    def announce(self, service: str) -> None: ...

    def close(self) -> None: ...


class MemoryInbox(Generic[M]):
    """A ring of `capacity` decoded messages (the oldest dropped, as zenoh's RingChannel)."""

    def __init__(self, topic: Topic[M], capacity: int) -> None:
        self.topic = topic
        self.queue: deque[M] = deque(maxlen=capacity)
        self.closed = False

    def recv(self) -> M:
        if self.closed:
            raise Closed(self.topic.suffix)
        if not self.queue:
            raise Empty(f"nothing queued on {self.topic.suffix}")
        return self.queue.popleft()

    def close(self) -> None:
        self.closed = True


class InMemoryTransport:
    """One process's message bus: publish delivers at once, in the order of subscription,
    to every subscriber, inbox and log of the key; a query calls the key's server at once,
    and so does query_async, before it returns. `published` keeps every message that went
    out, by topic suffix, for a test to read (keep=False: none, for a long walk; a message
    nobody subscribed to is then not even encoded)."""

    def __init__(self, robot: str, keep: bool = True) -> None:
        self.robot = robot
        self.keep = keep
        self.rejected: dict[str, BurstLog] = {}
        self.announced: list[str] = []
        self.published: dict[str, list[msgspec.Struct]] = {}
        # By topic suffix: one robot's keys (the zenoh one matches whole keys).
        self._subs: dict[str, list[Callable[[bytes], None]]] = {}
        self._servers: dict[str, Callable[[bytes], bytes]] = {}

    def _burst(self, what: str) -> BurstLog:
        b = self.rejected.get(what)
        if b is None:
            b = self.rejected[what] = BurstLog(f"{self.robot}/{what}")
        return b

    def publish(self, topic: Topic[M], msg: M) -> None:
        if not isinstance(msg, topic.kind):
            raise TypeError(f"{topic.suffix} carries {topic.kind.__name__}, not {type(msg).__name__}")
        if self.keep:
            self.published.setdefault(topic.suffix, []).append(msg)
        elif topic.suffix not in self._subs:
            return
        self.put_raw(topic, encode(msg))

    def put_raw(self, topic: Topic, payload: bytes) -> None:
        """Bytes as they would come off the wire (a test's malformed input)."""
        for deliver in list(self._subs.get(topic.suffix, ())):
            deliver(payload)

    def _receiver(self, topic: Topic[M], check: Check[M] | None,
                  take: Callable[[M], None]) -> Callable[[bytes], None]:
        burst = self._burst(topic.suffix)

        def deliver(payload: bytes) -> None:
            try:
                msg = decode_checked(topic, self.robot, payload, check)
            except (DecodeError, ValueError) as e:
                burst.reject(str(e))
                return
            take(msg)
        return deliver

    def subscribe(self, topic: Topic[M], on_msg: Callable[[M], None], check: Check[M] | None = None) -> None:
        self._subs.setdefault(topic.suffix, []).append(self._receiver(topic, check, on_msg))

    def inbox(self, topic: Topic[M], check: Check[M] | None = None, capacity: int = 2) -> MemoryInbox[M]:
        ib: MemoryInbox[M] = MemoryInbox(topic, capacity)
        self._subs.setdefault(topic.suffix, []).append(self._receiver(topic, check, ib.queue.append))
        return ib

    def serve(self, topic: Topic[M], reply_kind: type[R], handler: Callable[[M], R],
              after_reply: Callable[[M, R], None] | None = None) -> None:
        burst = self._burst(topic.suffix)

        def answer(payload: bytes) -> bytes:
            try:
                request = decode_checked(topic, self.robot, payload, None)
                reply = handler(request)
            except (DecodeError, ValueError) as e:
                burst.reject(str(e))
                raise ValueError(f"{topic.key(self.robot)}: {e}") from None
            if after_reply is not None:
                after_reply(request, reply)
            return encode(reply)
        self._servers[topic.suffix] = answer

    def query(self, topic: Topic[M], request: M, reply_kind: type[R], timeout_s: float) -> R:
        server = self._servers.get(topic.suffix)
        if server is None:
            raise TimeoutError(f"{topic.key(self.robot)}: no service answers (no queryable on this key)")
        return decode(reply_kind, server(encode(request)))

    def query_async(self, topic: Topic[M], request: M, reply_kind: type[R], timeout_s: float,
                    on_reply: Callable[[R | Exception], None]) -> None:
        try:
            reply: R | Exception = self.query(topic, request, reply_kind, timeout_s)
        except (TimeoutError, DecodeError, ValueError) as e:
            reply = e
        on_reply(reply)

    def announce(self, service: str) -> None:
        self.announced.append(service)

    def close(self) -> None:
        self._subs.clear()
        self._servers.clear()
