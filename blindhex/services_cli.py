"""`blindhex up` and `blindhex status`: run the services here, and see what is running."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from blindhex.launch import ServiceSet
from blindhex.monitor import Monitor
from services.gait.config import step_argv, step_config
from services.runloop import check_output, stop_on_signals
from services.transport import DEFAULT_ENDPOINT, Transport, options_from_args
from schemas.topics import ROOT, TOPICS


def config_listen(path: str) -> tuple[str, ...]:
    """The listen endpoints a zenoh JSON5 config file sets (children connect to the first)."""
    import json

    from services.transport import ZenohOptions
    cfg = ZenohOptions(mode="router", config_file=path).config()
    eps = json.loads(cfg.get_json("listen/endpoints") or "[]")
    if isinstance(eps, dict):  # per-mode form: {router: [...], peer: [...]}
        eps = eps.get("router", [])
    return tuple(eps)


def check_up_args(a: argparse.Namespace) -> None:
    """Everything `up` hands its children, checked before any of them starts: ValueError
    (or FileNotFoundError) naming what is wrong, as the child would have said it later."""
    from robot import load_robot
    from services.errors import require
    from services.sim.terrain import parse_terrain
    if a.backend in ("sim", "emulated"):  # on the robot computer: --backend dynamixel
        require("mujoco", hint=f"--backend {a.backend}{' (the default)' if a.backend == 'sim' else ''}")
    if a.view:
        require("rerun", hint="--view")
    load_robot(a.robot)
    parse_terrain(a.terrain)
    step_config(a)
    if a.backend == "sim":
        for flag, given in (("--adapter", a.adapter != "plain"), ("--boot", a.boot), ("--port", a.port),
                            ("--latency-ms", a.latency_ms is not None)):
            if given:
                raise ValueError(f"{flag} is for an AX-12A bus: it needs --backend dynamixel or emulated")
    elif a.backend == "dynamixel":
        if not a.port:
            raise ValueError("--backend dynamixel needs --port (e.g. /dev/serial/by-id/usb-FTDI_...-if00-port0)")
        if a.distance:
            raise ValueError("--distance is measured by the simulator's ground truth: not on the real robot")
        if a.randomize:
            raise ValueError("--randomize draws a simulated robot: not with --backend dynamixel (the real one "
                             "is random enough)")
    elif a.port or a.latency_ms is not None:
        raise ValueError("--port and --latency-ms are the real bus's: the emulated bus makes its own port")
    if a.record:
        check_output(a.record, "--record")
    if a.log_dir and a.log_dir != "-" and Path(a.log_dir).exists() and not Path(a.log_dir).is_dir():
        raise ValueError(f"--log-dir {a.log_dir}: is a file, not a folder")


def cmd_up(a: argparse.Namespace) -> int:
    check_up_args(a)
    stop = stop_on_signals()
    endpoints = tuple(a.zenoh_listen) or (config_listen(a.zenoh_config) if a.zenoh_config else ()) \
        or (DEFAULT_ENDPOINT,)
    realtime = a.realtime or a.backend != "sim"
    if realtime and not a.realtime:
        print(f"up: --backend {a.backend} runs in real time (a serial bus has no lockstep): --realtime implied",
              file=sys.stderr)
    bridge_args = ("--rate-hz", str(a.rate_hz), *(("--start-limp",) if a.boot else ()),
                   *(("--latency-ms", str(a.latency_ms)) if a.latency_ms is not None else ()))
    services = ServiceSet(robot=a.robot, terrain=a.terrain, gait=a.gait, realtime=realtime,
                          seed=a.seed, randomize=a.randomize, backend=a.backend, adapter=a.adapter, port=a.port,
                          bridge_args=bridge_args if a.backend != "sim" else (),
                          gait_args=tuple(step_argv(step_config(a))),
                          endpoints=endpoints, scouting=not a.no_scouting, config_file=a.zenoh_config,
                          log_dir=Path(a.log_dir) if a.log_dir and a.log_dir != "-" else None,
                          logs_to_stderr=a.log_dir == "-",
                          record=a.record, view=a.view, view_ports=(a.web_port, a.grpc_port))
    router = services.open_router()
    recorder = services.recorder
    tty = sys.stdout.isatty()
    t_end = time.monotonic() + a.duration if a.duration > 0 else float("inf")
    code = 0
    try:
        monitor = Monitor(router)
        if services.live is not None:
            print(f"up: rerun web viewer at {services.live.url}", file=sys.stderr, flush=True)
        services.start(stop)
        where = a.port if a.backend == "dynamixel" else a.terrain
        logs = "here" if services.logs_to_stderr else f"in {services.log_dir}"
        print(f"up: router on {', '.join(endpoints)}; servo_bridge ({a.backend}, {where}, "
              f"{'real time' if realtime else 'lockstep'}), gait ({a.gait}), leveling; logs {logs}"
              + ("; torque off until an operator stands the robot" if a.boot else ""),
              file=sys.stderr, flush=True)
        while not stop.wait(0.5 if tty else 1.0):
            dead = services.dead()
            if dead is not None:
                print(f"\nup: {dead.name} exited with code {dead.returncode}; stopping everything "
                      f"(no restart: see `blindhex up --help`). Its last lines:\n{dead.tail()}",
                      file=sys.stderr, flush=True)
                code = 1
                break
            if recorder is not None and recorder.error:
                print(f"\nup: {recorder.error}; stopping everything", file=sys.stderr, flush=True)
                code = 1
                break
            line = monitor.line()
            print(("\r" + line.ljust(110)) if tty else line, end="" if tty else "\n", flush=True)
            if time.monotonic() >= t_end:
                break
            walked = monitor.walked()
            if a.distance and walked is not None and walked[1] >= a.distance:
                print(f"{chr(10) if tty else ''}up: walked {a.distance:g} m", file=sys.stderr)
                break
    finally:
        codes, recorded, record_error = services.finish()
        unclean = {k: v for k, v in codes.items() if v != 0}
        if unclean and code == 0:  # a bridge killed while stopping may not have sat down
            print(f"up: not every service stopped cleanly: "
                  f"{', '.join(f'{k} exited {v}' for k, v in unclean.items())} (their logs: {services.log_dir})",
                  file=sys.stderr)
            code = 1
        if record_error is not None:  # the file holds what was written
            print(f"up: {record_error}", file=sys.stderr)
            code = 1
        elif recorded is not None:
            print(f"up: recorded {recorded} messages into {a.record}", file=sys.stderr)
        if tty:
            print()
        print(f"up: stopped ({', '.join(f'{k} {v}' for k, v in codes.items())})", file=sys.stderr)
    return code


def cmd_status(a: argparse.Namespace) -> int:
    opts = options_from_args(a)
    transport = Transport(opts, a.robot)
    try:
        transport.require_connected()
        monitor = Monitor(transport, window_s=a.duration)
        alive = transport.alive(timeout_s=1.0)
        time.sleep(a.duration)
        rates = monitor.rates()
        print(f"robot {a.robot}: {len(alive)} live service(s)")
        for s in alive:
            print(f"  {s}")
        known = {t.key(a.robot): t for t in TOPICS}
        print(f"\n{'key':40s} {'rate':>9s}  type")
        for key, hz in rates.items():
            t = known.get(key)
            enc = monitor.encodings.get(key, "")
            print(f"{key:40s} {hz:7.1f}Hz  {enc.split(';')[-1] if ';' in enc else (t.kind.__name__ if t else '?')}")
        if not rates:
            print(f"(no messages under {ROOT}/{a.robot}/** in {a.duration:g} s)")
    finally:
        transport.close()
    return 0
