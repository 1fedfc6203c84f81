"""Helpers for tests that run real service processes over real zenoh on loopback."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from blindhex.launch import free_endpoint
from services.transport import Transport, ZenohOptions


def start(*args: str, endpoint: str) -> subprocess.Popen:
    """A service listening on endpoint, scouting off."""
    return subprocess.Popen([sys.executable, "-m", "blindhex.cli", *args, "--zenoh-listen", endpoint,
                             "--no-scouting"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


@contextmanager
def running(service: str, *args: str, alive: str) -> Iterator[tuple[subprocess.Popen, Transport]]:
    """`service` started on a fresh endpoint, a peer connected to it, once its liveliness
    token `alive` is up; both torn down however the test ends (setup failures included)."""
    ep = free_endpoint()
    proc = start(service, *args, endpoint=ep)
    # Connect once the service listens: a peer that dialled too early waits out zenoh's
    # reconnect back-off, which can exceed the liveliness wait below.
    wait_for(lambda: proc.poll() is not None or accepts(ep), what=f"{service} listening on {ep}")
    t = peer(ep)
    try:
        wait_for(lambda: alive in t.alive(0.3), what=f"the {alive} liveliness token")
        yield proc, t
    finally:
        t.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def accepts(endpoint: str) -> bool:
    """Does something accept TCP connections at a tcp/HOST:PORT endpoint?"""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=0.2).close()
        return True
    except OSError:
        return False


def client_when_up(endpoint: str, timeout_s: float = 60.0, robot: str = "phantomx") -> Transport:
    """A zenoh client of the router at endpoint, retrying until it listens (for a script in
    another network namespace, which cannot see when the router is up: no fixed sleep)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return Transport(ZenohOptions(mode="client", connect=(endpoint,), scouting=False), robot)
        except ConnectionError:  # the router is not listening yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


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
        _, err = proc.communicate(timeout=5.0)  # reads the pipes while waiting: a chatty service cannot block
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    took = time.monotonic() - t0
    return proc.returncode, took, err or ""


__all__ = ["free_endpoint", "peer", "running", "start", "stop", "wait_for"]
