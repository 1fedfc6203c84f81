"""The logger: MCAP written and read back with the real mcap reader, byte for byte; a
recorder killed mid-run recovered; replay timing; a replayed leveling request answered
as recorded by a fresh leveling service; the Rerun recording's entities."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from itertools import pairwise

import msgspec
import numpy as np
import psutil
import pytest
from mcap.reader import make_reader

from schemas import encode, schema_name
from schemas.topics import GAIT_STATUS, SERVO_STATE, TOPICS
from blindhex.launch import free_port
from services.logger.mcap_io import MESSAGE_HEADER, MESSAGE_OPCODE, McapRecorder, metadata, read, repair, stamp_of
from services.logger.recorder import Recorder, software_revision
from services.logger.writer import COUNT, FLUSH, HEADER, KEY, KEY_ID, MESSAGES, frame
from services.logger.replay import replay
from services.transport import Transport, ZenohOptions
from services_helpers import free_endpoint, peer, start, stop, wait_for
from test_schemas import SAMPLES

ENV = dict(os.environ, PYTHONUNBUFFERED="1", RERUN_ANALYTICS="false")
PUBLISHED = [t for t in TOPICS if t.suffix != "leveling"]  # the queryable is not a sample stream


def pair():
    """Two real zenoh sessions on loopback: one listening, one connected to it."""
    ep = free_endpoint()
    return ep, Transport(ZenohOptions(mode="peer", listen=(ep,), scouting=False), "phantomx"), peer(ep)


PROBE_KEY = "hexapod/phantomx/test/probe"


def routed(pub: Transport, rec: Recorder) -> int:
    """Until a message from pub has reached the recorder: probes on a key of their own
    (left out of what the test compares), then a moment for any still in flight; returns
    how many it received (a fixed sleep lost the first messages in some runs)."""
    def probe() -> bool:
        pub.put_raw(PROBE_KEY, b'{"stamp_ns": 0}')
        return rec.received > 0
    wait_for(probe, what="a probe through to the recorder")
    time.sleep(0.3)
    return rec.received


@pytest.mark.slow
def test_every_message_type_recorded_byte_exact(tmp_path):
    ep, pub, sub = pair()
    path = tmp_path / "all.mcap"
    rec = Recorder(sub, path, metadata={"terrain": "flat", "gait": "adaptive"})
    probes = routed(pub, rec)
    sent: dict[str, list[bytes]] = {}
    for topic in PUBLISHED:
        msg = SAMPLES[topic.kind.__name__]
        for _ in range(3):
            pub.publish(topic, msg)
            sent.setdefault(topic.key("phantomx"), []).append(encode(msg))
            # Paced as the services publish: every topic drops under congestion (the robot
            # never blocks on a link), and a burst of dozens of express messages overflows
            # zenoh's few transmit batches (seen: a burst of 42 cut after 4-6, 1 run in 8).
            time.sleep(0.002)
    wait_for(lambda: rec.received >= probes + 3 * len(PUBLISHED), what="every message received")
    sub.close()
    assert rec.close() >= 3 * len(PUBLISHED)
    pub.close()
    with path.open("rb") as f:  # the mcap package's own reader
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["blindhex"]
        assert meta["robot"] == "phantomx" and meta["terrain"] == "flat"
        assert meta["software_revision"] == software_revision()  # this checkout's, as `git describe` says
        got: dict[str, list[bytes]] = {}
        for schema, channel, m in reader.iter_messages():
            if channel.topic == PROBE_KEY:
                continue
            topic = next(t for t in PUBLISHED if t.key("phantomx") == channel.topic)
            assert schema.name == schema_name(topic.kind) and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
            assert channel.message_encoding == "json"
            assert m.publish_time == json.loads(m.data).get("stamp_ns", 0)
            assert m.sequence == len(got.get(channel.topic, []))  # per-channel sequence
            got.setdefault(channel.topic, []).append(m.data)
    assert got == sent


@pytest.mark.slow
@pytest.mark.parametrize("keys", ["hexapod/phantomx/gait/status", "hexapod/phantomx/*/status"])
def test_a_recorder_of_one_key_records_it_and_stops(tmp_path, keys):
    """--keys naming one key (or a one-level wildcard) records that key alone and closes:
    the wake-up that ends the drain must match any key expression."""
    ep, pub, sub = pair()
    path = tmp_path / "one.mcap"
    rec = Recorder(sub, path, keys=keys)
    time.sleep(0.5)
    pub.publish(SERVO_STATE, SAMPLES["ServoState"])  # another key: not recorded
    pub.publish(GAIT_STATUS, SAMPLES["GaitStatus"])
    wait_for(lambda: rec.received >= 1, what="the status received")
    closer = threading.Thread(target=rec.close)
    closer.start()
    closer.join(10)
    assert not closer.is_alive(), "close() hung"
    assert [m.key for m in read(path)] == ["hexapod/phantomx/gait/status"]
    pub.close()
    sub.close()


@pytest.mark.slow
def test_bad_input_is_recorded_as_it_came(tmp_path):
    """Payloads that are not valid messages (not JSON, a stamp out of uint64 range, a
    negative one) are recorded byte-exact, with publish time 0, and do not stop the recorder."""
    ep, pub, sub = pair()
    path = tmp_path / "bad.mcap"
    rec = Recorder(sub, path)
    time.sleep(0.5)
    key = GAIT_STATUS.key("phantomx")
    bad = [b"not json", b'{"stamp_ns": 100000000000000000000000}', b'{"stamp_ns": -5}', b"", b'{"stamp_ns": 7}']
    for b in bad:
        pub.session.put(key, b)
    wait_for(lambda: rec.received >= len(bad), what="every payload received")
    assert rec.close() == len(bad)
    got = list(read(path))
    assert [m.data for m in got] == bad
    assert [m.publish_time_ns for m in got] == [0, 0, 0, 0, 7]
    pub.close()
    sub.close()


def record_then_kill(path, kill) -> int:
    """`blindhex logger record` (its own session: recorder and writer process) fed 500
    GaitStatus/s for 3 s, then kill(proc); the number sent (leg_steps 0..n-1)."""
    ep = free_endpoint()
    proc = subprocess.Popen(
        [sys.executable, "-m", "blindhex.cli", "logger", "record", str(path), "--zenoh-listen", ep, "--no-scouting"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, start_new_session=True)
    pub = peer(ep)
    wait_for(lambda: "logger" in pub.alive(0.3), what="recorder up")
    rate_hz, n = 500, 0
    t_end = time.monotonic() + 3.0
    base = SAMPLES["GaitStatus"]
    while time.monotonic() < t_end:
        pub.publish(GAIT_STATUS, msgspec.structs.replace(base, stamp_ns=n, leg_steps=n))
        n += 1
        time.sleep(1.0 / rate_hz)
    time.sleep(0.05)
    kill(proc)
    proc.wait(5)
    pub.close()
    return n


@pytest.mark.slow
def test_killed_recorder_and_writer_lose_at_most_the_last_second(tmp_path):
    """Both processes killed at once (as by a power cut): every completed chunk recovered."""
    path = tmp_path / "killed.mcap"
    n = record_then_kill(path, lambda proc: os.killpg(proc.pid, signal.SIGKILL))
    with pytest.raises(ValueError, match="repair"):
        list(read(path))
    fixed = tmp_path / "fixed.mcap"
    counts = repair(path, fixed)
    stamps = [json.loads(m.data)["leg_steps"] for m in read(fixed)]
    assert stamps == list(range(len(stamps)))  # a complete prefix, in order, nothing garbled
    sent_per_s = n / 3.0
    assert len(stamps) >= n - sent_per_s, f"recovered {len(stamps)} of {n}"
    assert counts["messages"] == len(stamps) and counts["chunks"] >= 1


@pytest.mark.slow
def test_killed_recorder_leaves_its_writer_to_finish_the_file(tmp_path):
    """The recorder alone killed: the writer process sees the pipe close and finishes the
    file (summary and index), with everything the recorder had passed on."""
    path = tmp_path / "killed.mcap"
    n = record_then_kill(path, lambda proc: proc.send_signal(signal.SIGKILL))
    wait_for(lambda: subprocess.run(["pgrep", "-f", f"services.logger.writer {path}"]).returncode != 0,
             what="the writer process to finish", timeout_s=10)
    stamps = [json.loads(m.data)["leg_steps"] for m in read(path)]  # no repair needed
    assert stamps == list(range(len(stamps)))
    assert len(stamps) >= n - 0.1 * n / 3.0, f"{len(stamps)} of {n}"  # what was in flight at the kill
    with path.open("rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(stamps)


@pytest.mark.slow
def test_recorder_stops_with_a_clear_error_when_its_writer_dies(tmp_path):
    ep = free_endpoint()
    path = tmp_path / "w.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "blindhex.cli", "logger", "record", str(path), "--zenoh-listen", ep, "--no-scouting"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, text=True)
    pub = peer(ep)
    wait_for(lambda: "logger" in pub.alive(0.3), what="recorder up")
    writer = psutil.Process(proc.pid).children()[0]
    assert "services.logger.writer" in " ".join(writer.cmdline())
    writer.kill()
    for _ in range(20):
        pub.publish(GAIT_STATUS, SAMPLES["GaitStatus"])
        time.sleep(0.05)
    _, err = proc.communicate(timeout=10)
    pub.close()
    assert proc.returncode == 1
    assert re.search(r"MCAP writer .*w\.mcap", err), err


@pytest.mark.slow
def test_recorder_names_a_file_it_cannot_write(tmp_path):
    ep, pub, sub = pair()
    (tmp_path / "runs").write_text("a file where the recording's folder should be")
    target = tmp_path / "runs" / "x.mcap"
    with pytest.raises(RuntimeError, match="cannot write .*x.mcap"):
        Recorder(sub, target)
    pub.close()
    sub.close()


@pytest.mark.slow
def test_a_recording_at_full_speed_is_complete_and_exact(tmp_path):
    """The bench's own load, smaller: 20000 GaitStatus from another process as fast as
    zenoh takes them (many batches through the pipe). Every one is in the file, byte for
    byte and in order, with its stamp as publish time and its place as sequence number."""
    from blindhex.bench.logger import payloads, recorder_rate
    n, path = 20_000, tmp_path / "fast.mcap"
    r = recorder_rate(n, path)
    assert r["lost"] == 0 and r["in_order"]
    got = list(read(path))
    assert [m.data for m in got] == payloads(n)
    assert [m.publish_time_ns for m in got] == list(range(n))
    assert [m.sequence for m in got] == list(range(n))
    assert all(a.log_time_ns <= b.log_time_ns for a, b in pairwise(got))
    with path.open("rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == n


def packed(messages: list[tuple[int, int, int, bytes]]) -> bytes:
    """A batch as the recorder frames it for write_packed, from (channel id, sequence,
    log ns, payload) each: the count, the lengths, then the MCAP Message records."""
    records = [MESSAGE_HEADER.pack(MESSAGE_OPCODE, MESSAGE_HEADER.size - 9 + len(p), cid, seq, t, stamp_of(p)) + p
               for cid, seq, t, p in messages]
    return b"".join([COUNT.pack(len(messages)), *(len(p).to_bytes(4, "little") for *_, p in messages), *records])


def test_packed_batches_make_the_file_write_makes(tmp_path):
    """write_packed (the writer process's path) and write (the baseline's: mcap's own
    add_message per message) make the same file, byte for byte: messages on three keys,
    small and large (chunks end inside batches and between them), log times out of
    order, flushes, batches small enough to go one by one and large ones through numpy;
    and a batch that does not add up writes nothing."""
    rng = np.random.default_rng(7)
    keys = [(GAIT_STATUS.key("phantomx"), GAIT_STATUS), (SERVO_STATE.key("phantomx"), SERVO_STATE),
            ("hexapod/phantomx/not/a/topic", None)]
    msgs = []
    for k in range(3000):
        i = int(rng.choice(3, p=[0.6, 0.3, 0.1]))
        p = (encode(msgspec.structs.replace(SAMPLES["GaitStatus"], stamp_ns=k)) if i == 0 else
             encode(SAMPLES["ServoState"]) if i == 1 else bytes(rng.integers(0, 256, int(rng.integers(0, 40_000)))))
        msgs.append((i, p, 10**9 + 1000 * k - int(rng.integers(0, 3000))))
    cuts = [0, 1, 8, 500, 1524, 1525, 2100, 3000]  # batch boundaries
    flush_after = {1524, 2100}
    one = McapRecorder(tmp_path / "one.mcap", {"robot": "phantomx"})
    for key, topic in keys:
        one.channel(key, topic)
    for k, (i, p, t) in enumerate(msgs):
        one.write(keys[i][0], keys[i][1], p, t)
        if k + 1 in flush_after:
            one.flush()
    one.close()
    two = McapRecorder(tmp_path / "two.mcap", {"robot": "phantomx"})
    cids = [two.channel(key, topic) for key, topic in keys]
    seqs = [0, 0, 0]
    batches = []
    for lo, hi in pairwise(cuts):
        batch = []
        for i, p, t in msgs[lo:hi]:
            batch.append((cids[i], seqs[i], t, p))
            seqs[i] += 1
        batches.append(packed(batch))
    bad = []  # each both ways: one by one (small batches) and through numpy
    for n in (1, 40):
        ok = packed([(cids[0], 0, 1, b"{}")] * n)
        bad += [(ok[:-1], n, "add up to"),  # a payload cut short
                (ok + b"x", n, "add up to"),  # a byte too many
                (packed([(cids[0], 0, 1, b"{}")] * (n - 1) + [(9, 0, 1, b"{}")]), n, "channel 9"),  # never registered
                (ok.replace(b"\x05", b"\x06", 1), n, "not MCAP Message"),  # not a Message record
                (ok, 10 * n, "too short")]  # a count beyond the buffer
    for k, batch in enumerate(batches):
        if k == 3:
            for buf, count, why in bad:
                with pytest.raises(ValueError, match=why):
                    two.write_packed(buf, COUNT.size, count)
        two.write_packed(batch, COUNT.size, int.from_bytes(batch[:4], "little"))
        if cuts[k + 1] in flush_after:
            two.flush()
    assert two.count == one.count == len(msgs)
    two.close()
    assert (tmp_path / "two.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()
    got = list(read(tmp_path / "two.mcap"))
    assert [(m.key, m.data, m.log_time_ns) for m in got] == [(keys[i][0], p, t) for i, p, t in msgs]
    with (tmp_path / "two.mcap").open("rb") as f:
        assert make_reader(f).get_summary().statistics.chunk_count > 10


GOOD_KEY = frame(KEY, KEY_ID.pack(1) + GAIT_STATUS.key("phantomx").encode())


def messages_frame(batch: bytes) -> bytes:
    return HEADER.pack(MESSAGES, len(batch)) + batch


@pytest.mark.slow
@pytest.mark.parametrize("bad, why", [
    (messages_frame(packed([(1, 2, 30, b'{"stamp_ns": 3}'), (1, 3, 40, b"{}")])[:-1]), "add up to"),
    (messages_frame(packed([(2, 0, 30, b"{}")])), "channel 2"),
    (frame(KEY, KEY_ID.pack(5) + b"hexapod/phantomx/x"), "sent as channel 5"),
    (frame(9), "unknown frame kind 9"),
    (HEADER.pack(MESSAGES, 100) + b"{}", "input ended inside a frame"),
], ids=["lengths-do-not-add-up", "unregistered-channel", "key-on-the-wrong-channel", "unknown-kind", "cut-short"])
def test_writer_process_finishes_the_file_at_a_bad_frame(tmp_path, bad, why):
    """The real writer process fed frames on stdin as the recorder frames them: at one it
    cannot take, it stops, says why, and still finishes the file with everything before it."""
    path = tmp_path / "w.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "services.logger.writer", str(path), "--metadata",
                             json.dumps({"robot": "phantomx"})], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=ENV)
    assert proc.stdout.readline().strip() == b"ready"
    good = [(1, 0, 10, b'{"stamp_ns": 1}'), (1, 1, 20, b"not json")]
    out, err = proc.communicate(GOOD_KEY + messages_frame(packed(good)) + frame(FLUSH) + bad
                                + messages_frame(packed([(1, 2, 50, b"{}")])), timeout=30)
    assert proc.returncode == 1
    result = json.loads(out.decode().splitlines()[-1])
    assert result["messages"] == 2 and why in result["error"], result
    assert why in err.decode()
    assert [(m.data, m.log_time_ns, m.publish_time_ns, m.sequence) for m in read(path)] == [
        (b'{"stamp_ns": 1}', 10, 1, 0), (b"not json", 20, 0, 1)]
    with path.open("rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 2


def make_recording(path, gaps_s):
    rec = McapRecorder(path, {"robot": "phantomx"})
    t = 1_000_000_000
    base = SAMPLES["GaitStatus"]
    for k, g in enumerate([0.0, *gaps_s]):
        t += int(g * 1e9)
        msg = msgspec.structs.replace(base, stamp_ns=k)
        rec.write(GAIT_STATUS.key("phantomx"), GAIT_STATUS, encode(msg), t)
    rec.close()


def test_repairing_a_complete_file_keeps_it_as_it_was(tmp_path):
    """The summary repeats schemas and channels: each is kept once, every message once."""
    path, fixed = tmp_path / "ok.mcap", tmp_path / "fixed.mcap"
    make_recording(path, [0.01] * 30)
    counts = repair(path, fixed)
    assert counts["messages"] == 31 and counts["channels"] == 1
    assert [(m.key, m.data, m.log_time_ns) for m in read(fixed)] == [(m.key, m.data, m.log_time_ns) for m in read(path)]
    assert metadata(fixed) == metadata(path)


@pytest.mark.slow
def test_viewing_a_truncated_recording_says_to_repair_it(tmp_path):
    path = tmp_path / "cut.mcap"
    make_recording(path, [0.01] * 50)
    path.write_bytes(path.read_bytes()[:-200])  # the summary and footer gone, as after a kill
    with pytest.raises(ValueError, match="logger repair"):
        metadata(path)
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "logger", "view", str(path)], capture_output=True,
                       text=True, timeout=60, env=ENV)
    assert r.returncode == 2 and f"blindhex logger repair {path}" in r.stderr and "Traceback" not in r.stderr



@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_replay_keeps_the_original_timing(tmp_path, speed):
    gaps = [0.05, 0.02, 0.1, 0.03, 0.05] * 4
    path = tmp_path / "timed.mcap"
    make_recording(path, gaps)
    ep, pub, sub = pair()
    arrivals: list[float] = []
    sub.subscribe_raw(GAIT_STATUS.key("phantomx"), lambda r: arrivals.append(time.monotonic()))
    time.sleep(0.5)
    rep = replay(pub, path, speed=speed)
    wait_for(lambda: len(arrivals) == len(gaps) + 1, what="all replayed")
    got = np.diff(arrivals)
    want = np.array(gaps) / speed
    assert rep.published == len(gaps) + 1
    assert np.abs(got - want).max() < 0.008, np.round(got - want, 4)
    pub.close()
    sub.close()


def test_replay_as_fast_as_possible(tmp_path):
    path = tmp_path / "fast.mcap"
    make_recording(path, [0.5] * 10)  # 5 s as recorded
    ep, pub, sub = pair()
    t0 = time.monotonic()
    rep = replay(pub, path, speed=0.0)
    assert time.monotonic() - t0 < 0.5 and rep.published == 11
    pub.close()
    sub.close()


@pytest.fixture(scope="module")
def walk_recording(tmp_path_factory):
    """A short distributed walk recorded through the CLI (the interface that must hold)."""
    path = tmp_path_factory.mktemp("walk") / "walk.mcap"
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "experiment", "--terrain", "stairs:3", "--gait",
                        "adaptive", "--distance", "0.05", "--distributed", "--record", str(path), "--json"],
                       capture_output=True, text=True, timeout=180, env=ENV)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["success"] is True
    return path


def test_distributed_record_holds_every_key(walk_recording):
    """Every key the services publish (a person's commands, cmd/*, come from drive and estop)."""
    keys = {m.key for m in read(walk_recording)}
    assert {f"hexapod/phantomx/{t.suffix}" for t in PUBLISHED if not t.suffix.startswith("cmd/")} <= keys


@pytest.mark.slow
def test_replayed_leveling_requests_get_the_recorded_replies(walk_recording):
    ep = free_endpoint()
    lev = start("leveling", endpoint=ep)  # a fresh leveling service
    t = peer(ep)
    try:
        wait_for(lambda: "leveling" in t.alive(0.3), what="leveling up")
        rep = replay(t, walk_recording, speed=0.0, keys="hexapod/phantomx/leveling/**")
    finally:
        t.close()
        stop(lev)
    assert rep.queries >= 3
    assert rep.replies_matching == rep.queries, rep.replies_differing


def rrd_stats(path) -> dict[str, int]:
    r = subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "stats", str(path)],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 0, r.stderr
    section = r.stdout.split("Num chunks per entity")[1].split("\n\n")[0]
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(/\S+): (\d+)", section, re.M)}


@pytest.mark.slow
def test_rerun_recording_holds_the_dashboard(walk_recording, tmp_path):
    rrd = tmp_path / "walk.rrd"
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "logger", "view", str(walk_recording), "--save", str(rrd)],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert r.returncode == 0, r.stderr
    v = subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify", str(rrd)],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert v.returncode == 0, v.stdout + v.stderr
    entities = rrd_stats(rrd)
    for e in ("/world/terrain", "/world/floor", "/world/robot", "/world/robot/body", "/world/robot/legs",
              "/world/robot/feet", "/world/robot/support", "/world/robot/plane", "/world/robot/leveled",
              "/world/footholds", "/world/shins", "/world/map", "/world/map/cells", "/plots/pitch/truth", "/plots/pitch/estimate", "/plots/height/truth",
              "/plots/femur_error/left_front", "/plots/touchdown/rise", "/plots/touchdown/rise_threshold",
              "/plots/touchdown/speed_ratio", "/plots/touchdown/speed_ratio_threshold", "/plots/femur_load/right_middle",
              "/plots/phase/phase", "/events"):
        assert e in entities, f"{e} missing from {sorted(entities)}"
    assert sum(1 for m in read(walk_recording) if m.key.endswith("servo/state")) > 300


@pytest.mark.slow
def test_bad_payloads_in_a_recording_become_warnings_not_the_end_of_the_view(tmp_path):
    """Recordings keep bad input as it came; viewing one warns about each bad payload in
    the event log and draws everything else."""
    path, rrd = tmp_path / "bad.mcap", tmp_path / "bad.rrd"
    rec = McapRecorder(path, {"robot": "phantomx"})
    rec.write(GAIT_STATUS.key("phantomx"), GAIT_STATUS, encode(SAMPLES["GaitStatus"]), 1)
    rec.write(SERVO_STATE.key("phantomx"), SERVO_STATE, b"not json", 2)
    rec.write(SERVO_STATE.key("phantomx"), SERVO_STATE,
              encode(msgspec.structs.replace(SAMPLES["ServoState"], ids=[1, 99])), 3)  # no such servo
    rec.write(GAIT_STATUS.key("phantomx"), GAIT_STATUS, encode(SAMPLES["GaitStatus"]), 4)
    rec.close()
    r = subprocess.run([sys.executable, "-m", "blindhex.cli", "logger", "view", str(path), "--save", str(rrd)],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 0, r.stderr
    assert "viewed 2 messages" in r.stderr and "2 bad payloads" in r.stderr
    assert "/events" in rrd_stats(rrd)


@pytest.mark.slow
@pytest.mark.skipif(__import__("browser").chromium() is None, reason="needs chromium (apt-get install chromium)")
def test_web_viewer_renders_in_headless_chromium(walk_recording, tmp_path):
    from browser import screenshot
    web, grpc = str(free_port()), str(free_port())
    proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "logger", "view", str(walk_recording), "--web",
                             "--web-port", web, "--grpc-port", grpc], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    try:
        line = ""
        t_end = time.monotonic() + 30
        while "web viewer:" not in line and time.monotonic() < t_end:
            line = proc.stderr.readline()
        url = line.split("web viewer:", 1)[1].strip()
        png = screenshot(url, wait_s=20.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    (tmp_path / "viewer.png").write_bytes(png)
    from PIL import Image
    img = np.asarray(Image.open(tmp_path / "viewer.png").convert("RGB")).astype(float)
    assert img.shape[0] >= 900 and img.shape[1] >= 1500
    # Not blank, and past the loading screen: the viewer's panels fill the page with
    # many colours (the loading screen is two).
    assert img.std() > 20
    assert len(np.unique((img // 16).reshape(-1, 3), axis=0)) > 50


@pytest.mark.slow
def test_live_view_from_zenoh_saves_a_valid_rrd(tmp_path):
    """A live view of running services, into an .rrd: entities that only messages make
    (servo states' femur loads, ground truth's height) are there; with --keys naming the
    truth alone, the servo states' are not."""
    ep = free_endpoint()
    up = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "up", "--terrain", "flat", "--zenoh-listen", ep,
                           "--no-scouting"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    views = {"all": (), "truth": ("--keys", "hexapod/phantomx/sim/truth")}
    runs = {}
    try:
        t = peer(ep)
        wait_for(lambda: "servo_bridge" in t.alive(0.3), 20, "services up")
        t.close()
        for name, extra in views.items():
            runs[name] = subprocess.run([sys.executable, "-m", "blindhex.cli", "logger", "view", "--save",
                                         str(tmp_path / f"{name}.rrd"), "--terrain", "flat", "--zenoh-mode", "client",
                                         "--zenoh-connect", ep, "--no-scouting", "--duration", "3", *extra],
                                        capture_output=True, text=True, timeout=60, env=ENV)
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(15)
    for r in runs.values():
        assert r.returncode == 0, r.stderr
    entities = set(rrd_stats(tmp_path / "all.rrd"))
    assert {"/world/robot/legs", "/world/robot", "/plots/pitch/truth", "/world/floor",
            "/plots/femur_load/left_front", "/plots/height/truth"} <= entities
    truth_only = set(rrd_stats(tmp_path / "truth.rrd"))
    assert "/plots/height/truth" in truth_only and "/plots/femur_load/left_front" not in truth_only


@pytest.mark.slow
@pytest.mark.parametrize("busy", ["grpc", "web"])
def test_a_viewer_port_in_use_is_named_before_anything_starts(busy):
    """Rerun only logs a data-server port it cannot take (the viewer would then show
    whoever holds it): both ports are checked first, and `up --view` says which flag to
    change and starts no service."""
    import socket
    with socket.socket() as holder:
        holder.bind(("0.0.0.0", 0))
        holder.listen()
        taken = holder.getsockname()[1]
        web, grpc = (free_port(), taken) if busy == "grpc" else (taken, free_port())
        r = subprocess.run([sys.executable, "-m", "blindhex.cli", "up", "--view", "--web-port", str(web),
                            "--grpc-port", str(grpc), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
                            "--no-scouting", "--duration", "5"],
                           capture_output=True, text=True, timeout=60, env=dict(os.environ, RERUN_ANALYTICS="false"))
    assert r.returncode == 2, r.stderr  # a resource that is not there: the CLI's error contract
    assert f"port {taken} is in use" in r.stderr and f"--{busy}-port" in r.stderr
    assert "up: router on" not in r.stderr  # no service was started


def test_safety_changes_and_walk_modes_are_lines_in_the_event_log():
    """The bridge's safety state comes once a second: each change is one line in the
    dashboard's event log, the repeats none; a person's walk command, a line per mode."""
    from unittest import mock

    import rerun as rr

    from robot import load_robot
    from schemas import BridgeSafety, WalkCommand
    from schemas.topics import BRIDGE_SAFETY, WALK_COMMAND
    from services.logger.rerun_view import RerunView
    rec = rr.RecordingStream("blindhex-test")
    rec.memory_recording()
    view = RerunView(load_robot(), rec)
    spy = mock.patch.object(rec, "log", wraps=rec.log)
    logged = spy.start()
    for k, (state, changes) in enumerate([("ok", 0), ("ok", 0), ("estop", 1), ("estop", 1), ("ok", 2)]):
        view.on(BRIDGE_SAFETY.key("phantomx"), encode(BridgeSafety(robot="phantomx", stamp_ns=k * 10**9, state=state,
                                                                    detail=f"d{k}", changes=changes)))
    for k, mode in enumerate(["walk", "walk", "stop"]):
        view.on(WALK_COMMAND.key("phantomx"), encode(WalkCommand(robot="phantomx", stamp_ns=k, seq=k, mode=mode,
                                                                  sender="laptop")))
    spy.stop()
    lines = [str(c.args[1].text.as_arrow_array()[0]) for c in logged.call_args_list if c.args[0] == "events"]
    assert view.count == 8 and view.bad == 0
    assert lines == ["bridge estop: d2", "bridge ok: d4", "walk command from laptop: walk",
                     "walk command from laptop: stop"]


def test_the_touchdown_plot_draws_the_foot_load_where_the_detector_compared_one():
    """gait/touchdown: the femur's rise and speed ratio always; the foot load over its
    baseline, the standing feet's under theirs, and their thresholds only in samples that
    had them (touchdown by load on)."""
    from unittest import mock

    import rerun as rr

    from robot import load_robot
    from schemas.topics import GAIT_TOUCHDOWN
    from services.logger.rerun_view import RerunView
    rec = rr.RecordingStream("blindhex-test")
    rec.memory_recording()
    view = RerunView(load_robot(), rec)
    with mock.patch.object(view.cols, "scalar", wraps=view.cols.scalar) as scalar:
        plain = msgspec.structs.replace(SAMPLES["TouchdownSignals"], load_rise_n=None, load_threshold_n=None,
                                        weight_drop_n=None, weight_threshold_n=None)
        view.on(GAIT_TOUCHDOWN.key("phantomx"), encode(plain))
        first = {c.args[0] for c in scalar.call_args_list}
        view.on(GAIT_TOUCHDOWN.key("phantomx"), encode(SAMPLES["TouchdownSignals"]))
        loads = [c.args for c in scalar.call_args_list if "load" in c.args[0] or "weight" in c.args[0]]
    assert "plots/touchdown/rise" in first and not any("load" in e or "weight" in e for e in first)
    assert loads == [("plots/touchdown/load_rise", 1e-9, 3.4), ("plots/touchdown/load_threshold", 1e-9, 3.0),
                     ("plots/touchdown/weight_drop", 1e-9, 1.2), ("plots/touchdown/weight_threshold", 1e-9, 4.0)]
    assert view.bad == 0


def test_a_channels_sequence_wraps_at_2_to_the_32(tmp_path):
    """An MCAP sequence number is a uint32: past 4294967295 messages on one key (16 months
    of a key at 100 Hz) it wraps to 0, and the recording goes on."""
    rec = McapRecorder(tmp_path / "wrap.mcap", {"robot": "phantomx"})
    key = GAIT_STATUS.key("phantomx")
    cid = rec.channel(key, GAIT_STATUS)
    rec._seq[cid] = (1 << 32) - 2  # as if after that many messages
    payloads = [encode(msgspec.structs.replace(SAMPLES["GaitStatus"], stamp_ns=k)) for k in range(4)]
    for k, p in enumerate(payloads):
        rec.write(key, GAIT_STATUS, p, 10**9 + k)
    rec.close()
    with (tmp_path / "wrap.mcap").open("rb") as f:
        seqs = [m.sequence for _, _, m in make_reader(f).iter_messages()]
    assert seqs == [(1 << 32) - 2, (1 << 32) - 1, 0, 1]
    assert [m.data for m in read(tmp_path / "wrap.mcap")] == payloads
