"""`blindhex logger record|replay|view|repair`: MCAP recordings and the Rerun dashboard."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from robot import load_robot
from services.logger.mcap_io import check_mcap, metadata, read, repair
from services.logger.recorder import Recorder, WriterFailed
from services.logger.replay import check_speed, replay
from services.runloop import add_common_args, add_view_port_args, check_output, setup_logging, stop_on_signals
from services.transport import Transport, add_zenoh_args, key_matches, options_from_args

log = logging.getLogger("blindhex.logger")


def connected(a: argparse.Namespace, robot: str) -> Transport:
    """The session of a client: pointed at endpoints, it says so when none answers
    rather than recording or showing a quiet network."""
    transport = Transport(options_from_args(a), robot)
    try:
        transport.require_connected()
    except BaseException:
        transport.close()
        raise
    return transport


def cmd_record(a: argparse.Namespace) -> int:
    check_output(a.file, "recording")
    stop = stop_on_signals()
    transport = connected(a, a.robot)
    meta = {k: v for k, v in (("terrain", a.terrain), ("gait", a.gait)) if v}
    try:
        rec = Recorder(transport, a.file, a.keys, meta)
    except WriterFailed as e:
        log.error("%s", e)
        transport.close()
        return 2
    log.info("recording %s into %s", rec.keys, a.file)
    code = 0
    try:
        t_end = time.monotonic() + a.duration if a.duration > 0 else float("inf")
        while not stop.wait(1.0) and time.monotonic() < t_end and rec.error is None:
            pass
    finally:
        try:
            n = rec.close()  # everything that arrived before this is in the file
            log.info("wrote %d messages to %s", n, a.file)
        except WriterFailed as e:
            log.error("%s", e)
            code = 1
        transport.close()
    return code


def cmd_replay(a: argparse.Namespace) -> int:
    check_speed(a.speed)
    check_mcap(a.file)
    stop = stop_on_signals()
    transport = connected(a, a.robot)
    try:
        rep = replay(transport, a.file, a.speed, a.keys, stop, a.loop)
        print(f"replayed {rep.published} messages, {rep.queries} leveling queries "
              f"({rep.replies_matching} replies as recorded, {len(rep.replies_differing)} not)")
        for d in rep.replies_differing[:10]:
            print(f"  {d}")
    finally:
        transport.close()
    return 0


def cmd_repair(a: argparse.Namespace) -> int:
    check_mcap(a.file)
    out = a.output or str(Path(a.file).with_suffix(".repaired.mcap"))
    check_output(out)
    counts = repair(a.file, out)
    print(f"{a.file}: recovered {counts['messages']} messages on {counts['channels']} channels "
          f"from {counts['chunks']} complete chunks into {out}")
    return 0


def cmd_view(a: argparse.Namespace) -> int:
    from services.logger.rerun_view import RerunView, recording, serve_web
    if a.file:
        check_mcap(a.file)
    if a.save:
        check_output(a.save, "--save")
    if a.terrain:
        from services.sim.terrain import parse_terrain
        parse_terrain(a.terrain)
    robot = load_robot(a.robot)
    rec = recording(save=a.save)
    if a.connect:
        rec.connect_grpc(a.connect)
    if a.web:
        print(f"web viewer: {serve_web(rec, a.web_port, a.grpc_port)}", file=sys.stderr, flush=True)
    if a.file:
        meta = metadata(a.file)
        view = RerunView(robot, rec, a.terrain or meta.get("terrain"))
        t0 = time.perf_counter()
        first = last = None
        for m in read(a.file):
            if a.keys is None or key_matches(a.keys, m.key):
                view.on(m.key, m.data)
                first = m.log_time_ns if first is None else first
                last = m.log_time_ns
        view.flush()
        rec.flush()
        wall = time.perf_counter() - t0
        span = (last - first) * 1e-9 if first is not None and last is not None else 0.0
        print(f"viewed {view.count} messages ({span:.1f} s of recording) in {wall:.1f} s"
              + (f"; {view.bad} bad payloads, shown as warnings in the event log" if view.bad else "")
              + (f"; saved {a.save}" if a.save else ""), file=sys.stderr)
        if a.web:
            stop = stop_on_signals()
            while not stop.wait(1.0):
                pass
        return 0
    # Live: LiveView's own thread alone logs to Rerun.
    from services.logger.live import LiveView
    rec.flush()
    stop = stop_on_signals()
    transport = connected(a, robot.name)
    transport.announce("viewer")
    live = LiveView(transport, a.terrain, web_port=None, recording_stream=rec, keys=a.keys)
    try:
        t_end = time.monotonic() + a.duration if a.duration > 0 else float("inf")
        while not stop.wait(0.2) and time.monotonic() < t_end:
            pass
    finally:
        live.close()
        transport.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex logger", description=__doc__)
    sub = p.add_subparsers(dest="what", required=True)

    r = sub.add_parser("record", help="record every key under hexapod/<robot>/** into FILE.mcap")
    r.add_argument("file")
    r.add_argument("--keys", help="zenoh key expression (default hexapod/<robot>/**)")
    r.add_argument("--terrain", help="noted in the file's metadata")
    r.add_argument("--gait", help="noted in the file's metadata")
    r.add_argument("--duration", type=float, default=0.0, help="seconds, then stop (0: until Ctrl-C)")
    r.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="republish a recording onto zenoh with its original timing")
    rp.add_argument("file")
    rp.add_argument("--speed", type=float, default=1.0, help="1 = as recorded, 0 = as fast as possible")
    rp.add_argument("--loop", action="store_true")
    rp.add_argument("--keys", help="zenoh key expression: only these keys")
    rp.set_defaults(func=cmd_replay)

    v = sub.add_parser("view", help="into Rerun: live from zenoh, or offline from FILE.mcap")
    v.add_argument("file", nargs="?")
    v.add_argument("--save", metavar="FILE.rrd", help="also write an .rrd file")
    v.add_argument("--web", action="store_true", help="serve the Rerun web viewer (port --web-port)")
    add_view_port_args(v, "--web")
    v.add_argument("--connect", metavar="URL", help="send to a running Rerun viewer (rerun+http://host:9876/proxy)")
    v.add_argument("--terrain", help="terrain spec to draw (offline: taken from the recording)")
    v.add_argument("--keys", help="zenoh key expression: only these keys")
    v.add_argument("--duration", type=float, default=0.0, help="live: seconds, then stop (0: until Ctrl-C)")
    v.set_defaults(func=cmd_view)

    rep = sub.add_parser("repair", help="recover every complete chunk of a truncated recording")
    rep.add_argument("file")
    rep.add_argument("-o", "--output", help="default FILE.repaired.mcap")
    rep.set_defaults(func=cmd_repair)

    for sp in (r, rp, v):
        add_common_args(sp)
        add_zenoh_args(sp)
    rep.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    setup_logging("logger", a.verbose)
    return a.func(a)
