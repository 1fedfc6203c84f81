"""Bus benchmark: the servo bridge's AX-12A control cycle (one SYNC_WRITE, then READs of
36..43 by the read schedule) through the real dynamixel-sdk, against the emulator in its
own process (`blindhex dxl emulate --wire-timing`, 1 Mbps, return delay 0), beside the
physical limit computed from Protocol 1.0 for the same schedule; and the bridge's CPU.
Beside them: the pty's own round trip (the floor under every READ over this link), and
the paced 100 Hz loop at normal priority against SCHED_FIFO."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time
import tty
from contextlib import contextmanager

import psutil

from robot import ax12a, load_robot
from services.sim import ax12_emulator
from services.servo_bridge.dynamixel_backend import (HEALTH_ADDR, READ_ADDR, READ_LEN, READS_PER_CYCLE,
                                                     DynamixelServoBus)

SPIN_US = 300.0  # the low-latency setting: a READ's status packet is due within 220 us
# The far end of link_round_trip: poll the pty (as the emulator does), write back what comes.
ECHO = ("import os, sys\n"
        "fd = int(sys.argv[1])\n"
        "os.set_blocking(fd, False)\n"
        "while True:\n"
        "    try:\n"
        "        d = os.read(fd, 256)\n"
        "    except BlockingIOError:\n"
        "        continue\n"
        "    except OSError:\n"
        "        break\n"
        "    os.write(fd, d)\n")


def cycle_bytes(n_servos: int, reads: int) -> int:
    """Bytes on the wire per cycle: SYNC_WRITE FF FF FE LEN 83 addr len (id data..)* chk,
    of Goal Position (2 bytes a servo: Moving Speed unchanged); then each READ instruction
    (8 bytes) and its status packet (6 + READ_LEN), one of them the health READ from
    HEALTH_ADDR (12 bytes more)."""
    sync_write = 7 + n_servos * (1 + 2) + 1
    return sync_write + reads * (8 + 6 + READ_LEN) + (READ_ADDR - HEALTH_ADDR)


class Emulator:
    """`blindhex dxl emulate --wire-timing` in its own process, as a user would run it;
    usb_latency_ms: behind an emulated USB adapter's latency timer."""

    def __init__(self, usb_latency_ms: float = 0.0) -> None:
        self.usb_latency_ms = usb_latency_ms
        self.proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "dxl", "emulate", "--wire-timing",
                                      "--usb-latency-ms", str(usb_latency_ms)],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None  # stdout=PIPE
        line = self.proc.stdout.readline()
        if not line.startswith("port: "):
            self.proc.kill()
            raise RuntimeError(f"the emulator did not start: {line!r}")
        self.path = line.split(": ", 1)[1].strip()

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


@contextmanager
def gc_off():
    """As in the servo bridge's paced loop (services.runloop.realtime_process): automatic
    GC off, at normal priority (the AX-12A backends' default; `paced` compares SCHED_FIFO)."""
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


@contextmanager
def walking_bus(emu: Emulator, **bus_args):
    """A started bus on the emulator (return delay 0 on every servo, latency 2 ms) and a
    real command stream for it: the regular gait walking past its stand phase (legs
    moving, watch_ids set), made before any timed part so that the gait's own compute is
    not timed. The bus is closed afterwards."""
    from services.gait import GaitConfig, make_gait
    # The bridge's --latency-ms as a user sets it: the adapter's latency timer (2 ms over the pty).
    bus = DynamixelServoBus(load_robot(), emu.path, latency_ms=max(2.0, emu.usb_latency_ms), **bus_args)
    try:
        bus.start()
        gait = make_gait("regular", bus.robot, GaitConfig())
        cmds = []
        for _ in range(400):
            cmds.append(gait.tick(bus.read()).command)
            bus.write(cmds[-1])
        yield bus, cmds[200:]
    finally:
        bus.close()


def measure(emu: Emulator, reads_per_cycle: int, cycles: int, spin_us: float = 0.0) -> dict[str, float]:
    with walking_bus(emu, reads_per_cycle=reads_per_cycle, spin_us=spin_us) as (bus, cmds):
        proc = psutil.Process()
        with gc_off():
            c0 = proc.cpu_times()
            t0 = time.perf_counter()
            for k in range(cycles):
                bus.write(cmds[k % len(cmds)])
                bus.read()
            wall = time.perf_counter() - t0
            c1 = proc.cpu_times()
        robot = bus.robot
    n = len(robot.servo_ids)
    nbytes = cycle_bytes(n, reads_per_cycle)
    limit_s = nbytes * ax12a.BYTE_TIME_S
    per = wall / cycles
    return {"reads": reads_per_cycle, "spin_us": spin_us, "bytes": nbytes, "limit_hz": 1 / limit_s,
            "hz": 1 / per, "fraction": limit_s / per,
            "cpu_percent": 100 * ((c1.user + c1.system) - (c0.user + c0.system)) / wall}


def usb_rows(cycles: int, latencies_ms: tuple[float, ...] = (1.0, 16.0)) -> list[dict[str, float]]:
    """The same cycle behind a USB adapter's latency timer, against that link's physical
    limit: the wire's bytes plus one USB transaction (a latency timer) per request."""
    rows = []
    for lat in latencies_ms:
        emu = Emulator(usb_latency_ms=lat)
        try:
            for reads in (READS_PER_CYCLE, 18):
                r = measure(emu, reads, max(20, cycles // int(max(1.0, lat))))
                r["usb_latency_ms"] = lat
                r["link_limit_hz"] = 1.0 / (1.0 / r["limit_hz"] + reads * lat * 1e-3)
                rows.append(r)
        finally:
            emu.close()
    return rows


def link_round_trip(n: int) -> dict[str, float]:
    """The pty's own round trip, with no SDK and no emulator: a READ instruction's 8 bytes
    to a process polling the other end, which writes them back; the host spins for them.
    Every READ pays this once above its wire time, whatever the host code does."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    proc = subprocess.Popen([sys.executable, "-c", ECHO, str(master)], pass_fds=[master])
    os.close(master)
    os.set_blocking(slave, False)
    packet = ax12_emulator.packet(1, ax12_emulator.READ, bytes([READ_ADDR, READ_LEN]))  # READ 36..43 of id 1
    times = []
    try:
        for i in range(n + 200):  # the first 200: warm-up
            t = time.perf_counter()
            os.write(slave, packet)
            got = 0
            while got < len(packet):
                try:
                    got += len(os.read(slave, 64))
                except BlockingIOError:
                    pass
            if i >= 200:
                times.append(time.perf_counter() - t)
    finally:
        os.close(slave)  # the echo's read fails: it exits
        proc.wait(5)
    times.sort()
    return {"p50_us": times[len(times) // 2] * 1e6, "mean_us": sum(times) / len(times) * 1e6}


def paced(emu: Emulator, fifo: bool, seconds: float, rate_hz: float = 100.0) -> dict[str, float]:
    """The servo bridge's paced loop (one write and read a period, automatic GC off), at
    normal priority or SCHED_FIFO 10 as `--sched fifo` asks: the bus cycle's duration,
    status packets lost, and stops (3 READs of one servo unanswered in a row)."""
    durations, stops = [], 0
    with walking_bus(emu) as (bus, cmds):
        lost0 = bus.missed_reads
        if fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
            except (PermissionError, OSError):
                return {"fifo": fifo, "refused": 1.0}
        try:
            with gc_off():
                period, k = 1.0 / rate_hz, 0
                next_t = time.monotonic()
                end = next_t + seconds
                while next_t < end:
                    t = time.perf_counter()
                    try:
                        bus.write(cmds[k % len(cmds)])
                        bus.read()
                    except ConnectionError:  # the bridge would have stopped here
                        stops += 1
                    durations.append(time.perf_counter() - t)
                    k += 1
                    next_t += period
                    time.sleep(max(0.0, next_t - time.monotonic()))
        finally:
            if fifo:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    durations.sort()
    n = len(durations)
    return {"fifo": fifo, "cycles": n, "p50_ms": durations[n // 2] * 1e3, "p99_ms": durations[int(n * 0.99)] * 1e3,
            "max_ms": durations[-1] * 1e3, "lost": bus.missed_reads - lost0, "stops": stops}


def busy_poll_measure(emu: Emulator, reads: int, cycles: int) -> dict[str, float]:
    """The same with the SDK's own readPort (its tight polling loop), for comparison."""
    import dynamixel_sdk as dx

    from services.servo_bridge import dynamixel_port
    contained = dynamixel_port.Port.readPort
    setattr(dynamixel_port.Port, "readPort", dx.PortHandler.readPort)  # noqa: B010 (a method, swapped for the bench)
    try:
        return measure(emu, reads, cycles)
    finally:
        setattr(dynamixel_port.Port, "readPort", contained)  # noqa: B010


def report(quick: bool = False) -> list[str]:
    cycles = 100 if quick else 500
    paced_s = 5.0 if quick else 30.0
    link = link_round_trip(500 if quick else 3000)
    print(f"bus: pty round trip p50 {link['p50_us']:.0f} us, mean {link['mean_us']:.0f} us", flush=True)
    emu = Emulator()
    try:
        rows = [measure(emu, r, cycles, spin) for r in (READS_PER_CYCLE, 18) for spin in (0.0, SPIN_US)]
        poll = busy_poll_measure(emu, READS_PER_CYCLE, cycles)
        sched = [paced(emu, fifo, paced_s) for fifo in (False, True)]
    finally:
        emu.close()
    usb = usb_rows(cycles)
    for r in rows:
        print(f"bus: {r['reads']} reads/cycle, spin {r['spin_us']:.0f} us: {r['hz']:.0f} Hz of {r['limit_hz']:.0f} Hz "
              f"physical ({r['fraction']:.0%}), CPU {r['cpu_percent']:.0f} %", flush=True)
    best = {rd: max(r["fraction"] for r in rows if r["reads"] == rd) for rd in (READS_PER_CYCLE, 18)}
    lines = ["", "## AX-12A bus through dynamixel-sdk (emulator in its own process, wire timing at 1 Mbps, "
             "return delay 0)", "",
             "Each cycle: one SYNC_WRITE of Goal Position (Moving Speed unchanged) for 18 servos, then the "
             "READs of 36..43 the schedule picks (the moving leg's femur and tibia, then the others in turn; one "
             "of them the health READ of 24..43), "
             "with the regular gait's commands. The physical limit is the cycle's bytes at 10 us each. "
             "The wire + pty bound adds the pty's own round trip (measured below) once per READ and half of it "
             "for the SYNC_WRITE: what a host that took no time at all would reach over this link.", "",
             "| schedule | status wait | bytes per cycle | physical limit | wire + pty bound | measured | "
             "fraction of the physical limit | fraction of the wire + pty bound | bridge CPU |",
             "|---|---|---|---|---|---|---|---|---|"]

    def bound_hz(r: dict) -> float:
        return 1.0 / (1.0 / r["limit_hz"] + (r["reads"] + 0.5) * link["mean_us"] * 1e-6)

    for r in rows + [poll]:
        wait = ("the SDK's own busy-polling readPort" if r is poll else
                "select() (default)" if not r["spin_us"] else f"spin {r['spin_us']:.0f} us, then select()")
        lines.append(f"| SYNC_WRITE + {r['reads']} READs | {wait} | {r['bytes']} | {r['limit_hz']:.0f} Hz | "
                     f"{bound_hz(r):.0f} Hz | {r['hz']:.0f} Hz | {r['fraction']:.0%} | {r['hz'] / bound_hz(r):.0%} | "
                     f"{r['cpu_percent']:.0f} % |")
    lines += ["", "### Behind a USB adapter (the link a PhantomX has: a U2D2 or USB2Dynamixel, FTDI)", "",
              "The emulator holds each status packet for the adapter's latency timer after its last byte left the "
              "wire (`dxl emulate --usb-latency-ms`): one USB transaction per request. The link's limit is the "
              "wire's bytes plus one latency timer per READ.", "",
              "| latency timer | schedule | link limit | measured | fraction of the link limit | full state of every "
              "servo |", "|---|---|---|---|---|---|"]
    for r in usb:
        full = r["hz"] * r["reads"] / 18
        lines.append(f"| {r['usb_latency_ms']:g} ms | SYNC_WRITE + {r['reads']} READs | {r['link_limit_hz']:.0f} Hz | "
                     f"{r['hz']:.0f} Hz | {r['hz'] / r['link_limit_hz']:.0%} | {full:.0f} Hz |")
    met = all(f >= 0.8 for f in best.values())
    ceiling = {rd: bound_hz(next(r for r in rows if r["reads"] == rd)) / next(
        r["limit_hz"] for r in rows if r["reads"] == rd) for rd in (READS_PER_CYCLE, 18)}
    lines += ["", f"The pty's own round trip (8 bytes to a process polling the other end and back, no SDK, no "
              f"emulator; {500 if quick else 3000} times): p50 {link['p50_us']:.0f} us, mean {link['mean_us']:.0f} us. "
              "It is the kernel's tty layer (each write is handed to the reader by a kernel worker), and every "
              "READ pays it once above its wire time: over this link even a host that took no time would reach "
              + ", ".join(f"{c:.0%} of the physical limit with {rd} READs" for rd, c in ceiling.items()) + ".", "",
              f"Target >= 80 % of the physical limit: **{'met' if met else 'missed'}** (best per schedule: "
              + ", ".join(f"{rd} READs {f:.0%}" for rd, f in best.items()) + "). "
              "The emulator keeps a timeline of the wire and answers when a status packet's last byte would "
              "have arrived, its own work overlapping the wire time; what remains above the wire + pty bound is "
              "the host's own turnaround (the SDK's Python, building the next packet). dynamixel-sdk "
              "busy-polls while it waits for a status packet; `Port.readPort` contains it with a select() "
              "wait of at most 1 ms when no byte is pending, optionally after a short spin "
              "(`--spin-us`, for links that answer within microseconds) "
              "(services/servo_bridge/dynamixel_port.py). The CPU column is the bridge's process alone.", "",
              f"### The paced loop at 100 Hz: normal priority against SCHED_FIFO ({paced_s:.0f} s each, "
              f"{READS_PER_CYCLE} READs a cycle, select() wait)", "",
              "| scheduling | cycles | bus cycle p50 | p99 | max | status packets lost | would have stopped |",
              "|---|---|---|---|---|---|---|"]
    for r in sched:
        name = "SCHED_FIFO 10 (`--sched fifo`)" if r["fifo"] else "normal (the AX-12A default)"
        if "refused" in r:
            lines.append(f"| {name} | not permitted here | | | | | |")
            continue
        lines.append(f"| {name} | {r['cycles']} | {r['p50_ms']:.2f} ms | {r['p99_ms']:.2f} ms | {r['max_ms']:.1f} ms | "
                     f"{r['lost']} | {r['stops']} |")
    if all("refused" not in r for r in sched):
        normal, fifo = sched
        lines += ["", f"SCHED_FIFO / normal, bus cycle p50: **{fifo['p50_ms'] / normal['p50_ms']:.2f}x**. The likely "
                  "cause (not traced): a FIFO loop holds the kernel's tty workers off its own CPU while it runs, "
                  "and its own bytes wait for them. So the AX-12A backends run at normal priority unless "
                  "`--sched fifo` is given. "
                  "Worth measuring again on the robot's computer (more cores, maybe a PREEMPT_RT kernel).", ""]
    return lines


if __name__ == "__main__":
    print("\n".join(report("--quick" in sys.argv)))
