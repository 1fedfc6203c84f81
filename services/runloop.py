"""Process plumbing shared by the services: stop on SIGINT and SIGTERM, logging, the common flags."""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Callable


# After a stop signal a service has this long to finish (the AX-12A bridge's sit-down takes
# about 1.5 s); past it the process dumps every thread's stack to its log and exits 1. A
# zenoh session closing while its router vanishes can block for good in a callback's
# teardown (seen once with `up` SIGKILLed under load: the leveling service stuck in a
# futex); a service must not outlive a stop.
STOP_GRACE_S = 10.0


def stop_on_signals(grace_s: float | None = None) -> threading.Event:
    """An event set by SIGINT, SIGTERM or SIGHUP (the terminal or ssh session closed): the
    run loop checks it and reaches its finally (the servo bridge sits the robot down).
    With grace_s (the services: STOP_GRACE_S), the first signal also arms a watchdog that
    needs no Python thread to run (faulthandler's own): grace_s later the process ends,
    whatever it is stuck in. Not for the recorder, whose finish must not be cut short."""
    import faulthandler
    ev = threading.Event()

    def handler(signum, frame):  # noqa: ARG001
        if grace_s is not None and not ev.is_set():
            faulthandler.dump_traceback_later(grace_s, exit=True)
        ev.set()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)
    return ev


def realtime_process(log: logging.Logger, fifo: bool = True) -> None:
    """For a paced control loop: ask for SCHED_FIFO (the loop sleeps every period, so it
    cannot starve the machine) unless `fifo` is False, move everything allocated so far
    out of the garbage collector's way (gc.freeze) and turn automatic collection off (the
    loop calls collect_young() between cycles instead). Without the privilege the loop
    runs at normal priority, and says so."""
    import gc
    import os
    gc.freeze()
    gc.disable()  # the loop's messages are acyclic (freed by refcount); see collect_young()
    if not fifo:
        log.info("normal scheduling (SCHED_FIFO not asked for)")
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        log.info("real-time scheduling (SCHED_FIFO 10)")
    except (AttributeError, PermissionError, OSError) as e:
        log.info("normal scheduling (no SCHED_FIFO: %s)", e)


def collect_young() -> None:
    """With the cyclic GC off in a paced loop, a cheap youngest-generation pass (call it
    about once a second) still reclaims any reference cycles."""
    import gc
    gc.collect(0)


def setup_logging(service: str, verbose: bool = False) -> logging.Logger:
    logging.basicConfig(stream=sys.stderr, level=logging.DEBUG if verbose else logging.INFO,
                        format=f"%(asctime)s {service} %(levelname)s %(message)s", datefmt="%H:%M:%S")
    return logging.getLogger(f"blindhex.{service}")


def _number(ok: Callable[[float], bool], want: str) -> Callable[[str], float]:
    """An argparse type: a number for which ok() holds; the error says what was wanted,
    and argparse names the flag."""
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text}")
        return x
    return parse


def within(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """A number within lo..hi (NaN and inf refused: the comparison is false for both)."""
    return _number(lambda x: lo <= x <= hi, f"within {lo:g}..{hi:g}{' ' + unit if unit else ''}")


def positive(unit: str) -> Callable[[str], float]:
    """A positive finite number of `unit` (seconds, metres)."""
    return _number(lambda x: x > 0 and math.isfinite(x), f"a positive number of {unit}")


# A servo bridge's control rate (its own flag, and up's, which passes it on).
RATE_HZ = within(1.0, 500.0, "Hz")


def add_common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="phantomx",
                   help="robot name (robot/<name>.toml, also the key prefix), or a robot file's path")
    p.add_argument("-v", "--verbose", action="store_true")


WEB_PORT, GRPC_PORT = 9090, 9876  # the Rerun web viewer's page and its data server, by default


def add_view_port_args(p: argparse.ArgumentParser, with_flag: str) -> None:
    """--web-port and --grpc-port: where the Rerun web viewer is served (`logger view
    --web`, and `up` / `experiment --distributed` with --view)."""
    p.add_argument("--web-port", type=int, default=WEB_PORT,
                   help=f"with {with_flag}: the web viewer's port (default {WEB_PORT})")
    p.add_argument("--grpc-port", type=int, default=GRPC_PORT,
                   help=f"with {with_flag}: its data server's port (default {GRPC_PORT})")


def check_output(path: str | Path, what: str = "output") -> None:
    """ValueError unless a file can be created at path: its folder exists, it is no folder.
    For a command that writes at the end of its work, checked before it starts."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {path}: is a folder; give a file name")
    if not p.parent.is_dir():
        raise ValueError(f"{what} {path}: the folder {p.parent} does not exist")


# A supervisor (blindhex up) puts its pid here for each child: the child asks the kernel for
# a SIGTERM when that parent dies (prctl PR_SET_PDEATHSIG), so a SIGKILLed `up` leaves no
# service behind; each then stops as on any SIGTERM (the AX-12A bridge sits the robot down).
DIE_WITH_ENV = "BLINDHEX_DIE_WITH"
PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Called first thing by every command: when started by a supervisor, die with it."""
    parent = os.environ.pop(DIE_WITH_ENV, None)  # not for our own children: they have their own parent
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        logging.getLogger("blindhex").warning("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
        return
    if os.getppid() != int(parent):  # the supervisor died before we asked
        os.kill(os.getpid(), signal.SIGTERM)
