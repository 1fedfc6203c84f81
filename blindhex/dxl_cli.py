"""`blindhex dxl`: bring-up tools for a Protocol 1.0 Dynamixel bus (scan, read, write, set-id,
monitor), and `emulate`: the project's AX-12A bus emulator on a pty, for use without hardware."""

from __future__ import annotations

import argparse
import json
import sys

from robot.ax12a import ADAPTER_ID, ADAPTERS, ARBOTIX_HOST_BAUD, ARBOTIX_MODEL, USB2AX_MODEL
from services.servo_bridge.dynamixel_port import Bus, register_of

MODELS = {12: "AX-12A", 18: "AX-18A", 300: "AX-12W", 29: "MX-28", 310: "MX-64", 320: "MX-106"}


def _bus(a: argparse.Namespace) -> Bus:
    return Bus(a.port, a.baud, a.latency_ms, adapter=a.adapter)


def detect_adapter(bus: Bus) -> tuple[str, str]:
    """Which adapter answers at id 0xFD: (usb2ax | arbotix | plain, what to tell the user).
    A USB2AX answers a PING there (model 0x4201); an ArbotiX's ROS firmware answers no PING,
    only a READ (model 300)."""
    model = bus.ping(ADAPTER_ID)
    if model == USB2AX_MODEL:
        firmware = bus.read(ADAPTER_ID, "Firmware_Version")
        return "usb2ax", (f"a USB2AX (firmware v{firmware:02d}) at id {ADAPTER_ID:#04x}: it sync-reads every servo "
                          "itself; run the bridge with --adapter usb2ax")
    if model is not None:
        return "plain", (f"a device at id {ADAPTER_ID:#04x} answers PING with model {model}: not an adapter this "
                         "project knows; --adapter plain")
    try:
        model = bus.read(ADAPTER_ID, "Model_Number")
    except (ConnectionError, RuntimeError):
        model = None
    if model == ARBOTIX_MODEL:
        return "arbotix", (f"an ArbotiX-M (ROS firmware) at id {ADAPTER_ID:#04x}: it sync-reads every servo itself, "
                           f"but talks to this computer at {ARBOTIX_HOST_BAUD} baud; run the bridge with --adapter arbotix")
    arbotix = ("" if bus.baud == ARBOTIX_HOST_BAUD else
               f"; an ArbotiX-M talks to the host at {ARBOTIX_HOST_BAUD} baud: scan with --baud {ARBOTIX_HOST_BAUD} to find one")
    return "plain", (f"no sync-read adapter at id {ADAPTER_ID:#04x} (a U2D2, a USB2Dynamixel or a native UART): "
                     f"one READ per servo; run the bridge with --adapter plain (the default){arbotix}")


def cmd_scan(a: argparse.Namespace) -> int:
    for flag, v in (("--first", a.first), ("--last", a.last)):
        if not 0 <= v <= 252:
            raise ValueError(f"{flag} must be a servo id within 0..252, got {v}")
    if a.first > a.last:
        raise ValueError(f"--first {a.first} is after --last {a.last}")
    bus = _bus(a)
    found = []
    try:
        adapter, said = detect_adapter(bus)
        if not a.json:
            print(f"adapter: {said}", flush=True)
        bus.adapter = adapter  # through an ArbotiX, servos answer READs, not PINGs
        for sid in range(a.first, a.last + 1):
            model = bus.ping(sid)
            if model is not None:
                found.append({"id": sid, "model": model, "name": MODELS.get(model, "unknown")})
                if not a.json:
                    print(f"id {sid:3d}: model {model} ({MODELS.get(model, 'unknown')})", flush=True)
    finally:
        bus.close()
    if a.json:
        print(json.dumps({"servos": found, "adapter": adapter, "adapter_says": said}))
    else:
        print(f"{len(found)} servo(s) on {a.port} at {bus.baud} baud")
    return 0


def cmd_read(a: argparse.Namespace) -> int:
    register_of(a.register)
    bus = _bus(a)
    try:
        print(bus.read(a.id, a.register))
    finally:
        bus.close()
    return 0


def cmd_write(a: argparse.Namespace) -> int:
    _, size = register_of(a.register)
    if not 0 <= a.value < (1 << (8 * size)):
        raise ValueError(f"{a.register} takes {size} byte(s): {a.value} does not fit (0..{(1 << (8 * size)) - 1})")
    bus = _bus(a)
    try:
        bus.write(a.id, a.register, a.value)
        print(f"id {a.id}: {a.register} = {bus.read(a.id, a.register)}")
    finally:
        bus.close()
    return 0


def cmd_set_id(a: argparse.Namespace) -> int:
    if not 0 <= a.new <= 252:
        raise ValueError(f"new id must be within 0..252, got {a.new}")
    bus = _bus(a)
    try:
        if bus.ping(a.old) is None:
            raise ConnectionError(f"set-id: no servo answers at id {a.old}")
        if bus.ping(a.new) is not None:
            raise ValueError(f"set-id: id {a.new} is already taken on {a.port}")
        bus.write(a.old, "ID", a.new)
        if bus.ping(a.new) is None:
            raise ConnectionError(f"set-id: the servo did not answer at its new id {a.new}")
        print(f"id {a.old} -> {a.new}")
    finally:
        bus.close()
    return 0


def cmd_monitor(a: argparse.Namespace) -> int:
    """A live table of every servo's position, load, voltage and temperature."""
    import time

    from robot import ax12a, load_robot
    from services.servo_bridge.dynamixel_backend import READ_ADDR, READ_LEN
    robot = load_robot(a.robot)
    names = dict(zip(robot.servo_ids.tolist(), robot.joint_names, strict=True))
    bus = _bus(a)
    tty = sys.stdout.isatty()
    n = 0
    try:
        while a.count == 0 or n < a.count:
            rows = [f"{'id':>3} {'joint':22s} {'position':>8} {'load':>6} {'volts':>6} {'temp':>5}  status"]
            for sid, name in names.items():
                try:
                    d = bus.read_block(sid, READ_ADDR, READ_LEN)
                    load = float(ax12a.decode_load(d[4] | d[5] << 8))
                    rows.append(f"{sid:3d} {name:22s} {d[0] | d[1] << 8:8d} {load:+6.2f} {d[6] / 10:6.1f} {d[7]:4d}C  ok")
                except (ConnectionError, RuntimeError) as e:
                    rows.append(f"{sid:3d} {name:22s} {'':8s} {'':6s} {'':6s} {'':5s}  {str(e).split(': ', 1)[-1]}")
            print(("\x1b[H\x1b[2J" if tty else "") + "\n".join(rows), flush=True)
            n += 1
            if a.count == 0 or n < a.count:
                time.sleep(a.period)
    except KeyboardInterrupt:
        pass
    finally:
        bus.close()
    return 0


def parse_ids(text: str) -> list[int]:
    """"1-18" or "1,2,5-7" -> ids; ValueError naming the bad part."""
    ids: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            ids += list(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise ValueError(f"--ids: {part!r} is not an id or a range like 1-18") from None
    if not ids or len(set(ids)) != len(ids) or not all(0 <= i <= 253 for i in ids):
        raise ValueError(f"--ids {text!r}: distinct ids within 0..253, please")
    return ids


def cmd_emulate(a: argparse.Namespace) -> int:
    """Serve the emulated bus until Ctrl-C; print its port first (and to --port-file)."""
    import signal

    from services.sim.ax12_emulator import Ax12Bus
    world = transport = on_step = faults = None
    if a.randomize and not a.sim:
        raise ValueError("--randomize draws a simulated robot: it goes with --sim")
    if a.sim:  # the servos are the MuJoCo robot's joints; its ground truth goes out on zenoh
        from robot import load_robot
        from schemas.topics import SIM_TRUTH
        from services.servo_bridge.service import bus_faults, sim_world
        from services.transport import Transport, options_from_args
        robot = load_robot(a.robot)
        ids = [int(i) for i in robot.servo_ids]
        world = sim_world(robot, a)
        faults = bus_faults(world, armed=False)
        transport = Transport(options_from_args(a), robot.name)
        transport.announce("sim")
        on_step = lambda: transport.publish(SIM_TRUTH, world.truth())  # noqa: E731
    else:
        ids = parse_ids(a.ids)
    try:
        emu = Ax12Bus(ids, wire_timing=a.wire_timing, baud=a.baud, hot_poll_s=a.hot_poll_us * 1e-6,
                      keep_packets=False, world=world, on_step=on_step, usb_latency_s=a.usb_latency_ms * 1e-3,
                      adapter=a.adapter, host_baud=a.host_baud, faults=faults)
    except BaseException:
        if transport is not None:
            transport.close()
        raise
    try:
        if a.port_file:
            with open(a.port_file, "w") as f:
                f.write(emu.path + "\n")
        print(f"port: {emu.path}", flush=True)
        print(f"emulating {len(ids)} AX-12A ({'the MuJoCo robot on ' + a.terrain if a.sim else a.ids}) on {emu.path}"
              f"{', wire timing at %d baud' % a.baud if a.wire_timing else ''}"
              f"{', USB latency timer %g ms' % a.usb_latency_ms if a.usb_latency_ms else ''}"
              f"{', behind a ' + a.adapter if a.adapter != 'plain' else ''}; Ctrl-C to stop",
              file=sys.stderr)
        stops = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
        signal.pthread_sigmask(signal.SIG_BLOCK, stops)
        while emu.error is None and signal.sigtimedwait(stops, 0.5) is None:
            pass
    finally:
        emu.close()
        if transport is not None:
            transport.close()
    if emu.error is not None:  # the servos went quiet: say why, do not look like a loose cable
        print(f"blindhex dxl emulate: the bus stopped: {emu.error!r}", file=sys.stderr)
        return 1
    print(f"served {emu.instructions} instructions, {emu.wire_bytes} bytes on the wire", file=sys.stderr)
    if emu.slipped_s:
        print(f"the physics fell {emu.slipped_s:.2f} s behind wall time: this computer was too busy to run "
              "it in real time (the servos answered all the same)", file=sys.stderr)
    return 0


def add_port_args(p: argparse.ArgumentParser) -> None:
    """--port, --baud, --latency-ms, --adapter: the serial bus of every dxl command and of calibrate."""
    p.add_argument("--port", required=True, help="serial port, e.g. /dev/ttyUSB0")
    p.add_argument("--baud", type=int, default=None, help="the host link (default 1000000; 115200 for an ArbotiX)")
    p.add_argument("--adapter", choices=ADAPTERS, default="plain",
                   help="between this computer and the servos (`scan` detects it): through an ArbotiX, servos "
                        "are found by READ, not PING")
    p.add_argument("--latency-ms", type=float, default=16.0,
                   help="the USB adapter's latency timer (FTDI default 16; set it to 1 for speed)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="blindhex dxl", description=__doc__)
    sub = p.add_subparsers(dest="what", required=True)

    s = sub.add_parser("scan", help="ping every id, list what answers")
    add_port_args(s)
    s.add_argument("--json", action="store_true", help='last line: {"servos": [{"id": ..., "model": ...}]}')
    s.add_argument("--first", type=int, default=0)
    s.add_argument("--last", type=int, default=252)
    s.set_defaults(func=cmd_scan)
    r = sub.add_parser("read", help="read a register by control-table name")
    add_port_args(r)
    r.add_argument("id", type=int)
    r.add_argument("register")
    r.set_defaults(func=cmd_read)
    w = sub.add_parser("write", help="write a register by control-table name")
    add_port_args(w)
    w.add_argument("id", type=int)
    w.add_argument("register")
    w.add_argument("value", type=int)
    w.set_defaults(func=cmd_write)
    i = sub.add_parser("set-id", help="give a servo a new id (EEPROM)")
    add_port_args(i)
    i.add_argument("old", type=int)
    i.add_argument("new", type=int)
    i.set_defaults(func=cmd_set_id)
    m = sub.add_parser("monitor", help="a live table: position, load, voltage, temperature of every servo")
    add_port_args(m)
    m.add_argument("--robot", default="phantomx", help="robot file: which ids, and their joint names")
    m.add_argument("--period", type=float, default=0.5, help="seconds between refreshes")
    m.add_argument("--count", type=int, default=0, help="refreshes, then stop (0: until Ctrl-C)")
    m.set_defaults(func=cmd_monitor)
    e = sub.add_parser("emulate", help="serve an emulated AX-12A bus on a pty (prints `port: PATH`)")
    e.add_argument("--ids", default="1-18", help="servo ids, e.g. 1-18 or 1,2,5-7")
    e.add_argument("--wire-timing", action="store_true",
                   help="answer no sooner than the bytes would take on a real wire (and return delay)")
    e.add_argument("--baud", type=int, default=1_000_000, help="with --wire-timing: the wire's speed")
    e.add_argument("--hot-poll-us", type=float, default=2000.0,
                   help="poll the pty this long after each packet instead of sleeping (0: always sleep)")
    e.add_argument("--usb-latency-ms", type=float, default=0.0,
                   help="the host link: a USB serial adapter's latency timer, each status packet held that long "
                        "(FTDI: 16 by default, 1 at best; 0: a native UART, or the pty as it is)")
    e.add_argument("--adapter", choices=ADAPTERS, default="plain",
                   help="the adapter emulated between host and servos: plain passes bytes through (U2D2, "
                        "USB2Dynamixel); usb2ax and arbotix also answer SYNC_READ (0x84) as their firmwares do")
    e.add_argument("--host-baud", type=int, default=None,
                   help="with --adapter arbotix and --wire-timing: its serial link to the host (default 115200)")
    e.add_argument("--port-file", help="also write the port's path into this file")
    e.add_argument("--sim", action="store_true",
                   help="the servos are the MuJoCo robot's (ids from --robot), in real time; its ground "
                        "truth is published on zenoh (what `up --backend emulated` runs)")
    e.add_argument("--robot", default="phantomx", help="with --sim: the robot file")
    from services.sim.terrain import add_world_args
    add_world_args(e, "with --sim")
    from services.transport import add_zenoh_args
    add_zenoh_args(e)
    e.set_defaults(func=cmd_emulate)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
