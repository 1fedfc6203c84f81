"""Helpers for tests that run real service processes over real zenoh on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from typing import Callable

from blindhex.launch import free_endpoint
from services.transport import Transport, ZenohOptions


def start(*args: str, endpoint: str) -> subprocess.Popen:
    """A service listening on endpoint, scouting off."""
    return subprocess.Popen([sys.executable, "-m", "blindhex.cli", *args, "--zenoh-listen", endpoint,
                             "--no-scouting"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def peer(endpoint: str, robot: str = "phantomx") -> Transport:
    return Transport(ZenohOptions(mode="peer", connect=(endpoint,), scouting=False), robot)


def wait_for(pred: Callable[[], object], timeout_s: float = 10.0, what: str = "condition") -> object:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> tuple[int, float, str]:
    """Signal a service; (exit code, seconds it took, its stderr)."""
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        code = proc.wait(5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    took = time.monotonic() - t0
    return code, took, proc.stderr.read() if proc.stderr else ""


__all__ = ["free_endpoint", "peer", "start", "stop", "wait_for"]
