"""Bus benchmark: the servo bridge's AX-12A control cycle (one SYNC_WRITE, then READs of
36..43 by the read schedule) through the real dynamixel-sdk, against the emulator in its
own process (`blindhex dxl emulate --wire-timing`, 1 Mbps, return delay 0), beside the
physical limit computed from Protocol 1.0 for the same schedule; and the bridge's CPU.
Beside them: the pty's own round trip (the floor under every READ over this link), and
the paced 100 Hz loop at normal priority against SCHED_FIFO. Then the links a PhantomX
really has, each beside its own limit: a U2D2 (FTDI latency timer), a USB2AX and an
ArbotiX-M (SYNC_READ in the adapter)."""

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
from services.servo_bridge.dynamixel_backend import (HEALTH_ADDR, HEALTH_LEN, READ_ADDR, READ_LEN, READS_PER_CYCLE,
                                                     SYNC_LEN, DynamixelServoBus)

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


def sync_write_bytes(n_servos: int) -> int:
    """SYNC_WRITE FF FF FE LEN 83 addr len (id data..)* chk, of Goal Position (2 bytes a
    servo: Moving Speed unchanged)."""
    return 7 + n_servos * (1 + 2) + 1


def cycle_bytes(n_servos: int, reads: int) -> int:
    """Bytes on the wire per cycle: the SYNC_WRITE, then each READ instruction (8 bytes)
    and its status packet (6 + READ_LEN), one of them the health READ from HEALTH_ADDR
    (12 bytes more)."""
    return sync_write_bytes(n_servos) + reads * (8 + 6 + READ_LEN) + (READ_ADDR - HEALTH_ADDR)


def link_limit_hz(n_servos: int, adapter: str, reads: int, latency_ms: float) -> float:
    """The physical limit of a cycle on a link: for a plain adapter, the wire's bytes plus
    one USB transaction (latency) per READ; behind a USB2AX, the wire's bytes (the
    SYNC_WRITE, the adapter's READ of each servo, the health READ) plus one USB
    transaction (the health READ rides behind the SYNC_READ); behind an ArbotiX, its host
    link at 115200 baud, which the bus's 4.6 ms hide under: the SYNC_WRITE and SYNC_READ
    in, both replies out, plus the FTDI latency timer."""
    lat = latency_ms * 1e-3
    sync_write = sync_write_bytes(n_servos)
    if adapter == "plain":
        return 1.0 / (cycle_bytes(n_servos, reads) * ax12a.BYTE_TIME_S + reads * lat)
    if adapter == "usb2ax":
        wire = sync_write + n_servos * (8 + 6 + SYNC_LEN) + 8 + 6 + HEALTH_LEN
        return 1.0 / (wire * ax12a.BYTE_TIME_S + lat)
    host_bytes = sync_write + (7 + n_servos + 1) + (6 + n_servos * SYNC_LEN) + (6 + HEALTH_LEN)
    return 1.0 / (host_bytes * 10.0 / ax12a.ARBOTIX_HOST_BAUD + lat)


class Emulator:
    """`blindhex dxl emulate --wire-timing` in its own process, as a user would run it;
    usb_latency_ms: behind an emulated USB adapter's latency timer; adapter: plain,
    usb2ax or arbotix."""

    def __init__(self, usb_latency_ms: float = 0.0, adapter: str = "plain") -> None:
        self.usb_latency_ms = usb_latency_ms
        self.adapter = adapter
        self.proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "dxl", "emulate", "--wire-timing",
                                      "--usb-latency-ms", str(usb_latency_ms), "--adapter", adapter],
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
    bus = DynamixelServoBus(load_robot(), emu.path, latency_ms=max(2.0, emu.usb_latency_ms), adapter=emu.adapter,
                            **bus_args)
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
    """Cycles back to back, against the link's limit (link_limit_hz; the pty with no USB
    latency: the wire's bytes alone). Behind a sync-read adapter, `reads_per_cycle` is its
    18 (one SYNC_READ), not the bus's to choose. `full_hz`: how often the servo refreshed
    least often was refreshed (its read time changed), a second."""
    schedule = {"reads_per_cycle": reads_per_cycle} if emu.adapter == "plain" else {}
    with walking_bus(emu, spin_us=spin_us, **schedule) as (bus, cmds):
        proc = psutil.Process()
        stamps = []
        with gc_off():
            c0 = proc.cpu_times()
            t0 = time.perf_counter()
            for k in range(cycles):
                bus.write(cmds[k % len(cmds)])
                stamps.append(bus.read().read_ns)
            wall = time.perf_counter() - t0
            c1 = proc.cpu_times()
        robot = bus.robot
    n = len(robot.servo_ids)
    refreshed = min(sum(1 for a, b in zip(stamps, stamps[1:], strict=False) if a[j] != b[j]) for j in range(n))
    limit_hz = link_limit_hz(n, emu.adapter, reads_per_cycle, emu.usb_latency_ms)
    per = wall / cycles
    return {"reads": reads_per_cycle, "spin_us": spin_us, "bytes": cycle_bytes(n, reads_per_cycle),
            "limit_hz": limit_hz, "hz": 1 / per, "fraction": 1 / (limit_hz * per), "full_hz": refreshed / wall,
            "cpu_percent": 100 * ((c1.user + c1.system) - (c0.user + c0.system)) / wall}


def link_rows(cycles: int, usb2ax_ms: tuple[float, ...] = (0.25, 0.5, 1.0)) -> list[dict]:
    """The cycle on each link a PhantomX has, beside that link's limit (link_limit_hz): a
    U2D2 (FTDI) at latency timer 1 and 16 ms with 6 and 18 READs; a USB2AX, whose USB
    round trip (a CDC device: no latency timer; at most a full-speed frame, 1 ms) is a
    value we chose, so over 0.25..1 ms; an ArbotiX-M behind an FTDI cable at 1 ms."""
    links = [("U2D2 (FTDI)", "plain", lat, reads) for lat in (1.0, 16.0) for reads in (READS_PER_CYCLE, 18)]
    links += [("USB2AX", "usb2ax", lat, 18) for lat in usb2ax_ms] + [("ArbotiX-M (115200 baud)", "arbotix", 1.0, 18)]
    rows: list[dict] = []
    emu: Emulator | None = None
    for name, adapter, lat, reads in links:
        if emu is None or (emu.adapter, emu.usb_latency_ms) != (adapter, lat):
            if emu is not None:
                emu.close()
            emu = Emulator(usb_latency_ms=lat, adapter=adapter)
        r: dict = dict(measure(emu, reads, max(20, int(cycles / max(1.0, lat * reads / 6)))))
        r.update(link=name, adapter=adapter, usb_latency_ms=lat, link_limit_hz=r["limit_hz"])
        print(f"bus: {name} {lat:g} ms, {reads} servos a cycle: {r['hz']:.0f} Hz of {r['link_limit_hz']:.0f} Hz "
              f"({r['hz'] / r['link_limit_hz']:.0%}), full state {r['full_hz']:.0f} Hz", flush=True)
        rows.append(r)
    if emu is not None:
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
    usb = link_rows(cycles)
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
    lines += ["", "### The links a PhantomX has: full state of every servo", "",
              "The same cycle behind an emulated adapter (`dxl emulate --adapter ... --usb-latency-ms ...`). A U2D2 "
              "or USB2Dynamixel (FTDI, `--adapter plain`) holds each status packet for its latency timer: one USB "
              "transaction per READ. A USB2AX and an ArbotiX-M answer SYNC_READ themselves (`--adapter usb2ax|"
              "arbotix`): one SYNC_READ of 36..41 of all 18, the health READ right behind it, one USB transaction a "
              "cycle; the ArbotiX talks to the host at 115200 baud. Each row beside its link's limit: the wire's "
              "bytes plus one USB transaction per request (the ArbotiX: its host link's bytes). A native UART is "
              f"the first table (no USB transaction; this pty's own round trip, {link['p50_us']:.0f}-{link['mean_us']:.0f} us "
              "p50-mean, is above a UART's).", "",
              "| link | round trip a transaction | servos read a cycle | link limit | measured | fraction of the link "
              "limit | full state of every servo | bridge CPU |", "|---|---|---|---|---|---|---|---|"]
    for r in usb:
        what = "18 (SYNC_READ)" if r["adapter"] != "plain" else f"{r['reads']} (READs)"
        lines.append(f"| {r['link']} | {r['usb_latency_ms']:g} ms | {what} | {r['link_limit_hz']:.0f} Hz | "
                     f"{r['hz']:.0f} Hz | {r['hz'] / r['link_limit_hz']:.0%} | {r['full_hz']:.0f} Hz | "
                     f"{r['cpu_percent']:.0f} % |")
    usb_met = all(r["hz"] >= 0.8 * r["link_limit_hz"] for r in usb)
    usb2ax = [r for r in usb if r["adapter"] == "usb2ax"]
    lines += ["", f"Target >= 80 % of the link's limit on every USB link: **{'met' if usb_met else 'missed'}** "
              f"(lowest {min(r['hz'] / r['link_limit_hz'] for r in usb):.0%}). Target >= 150 Hz of full 18-servo "
              f"state through a USB2AX: **{'met' if all(r['full_hz'] >= 150 for r in usb2ax) else 'missed'}** ("
              + ", ".join(f"{r['full_hz']:.0f} Hz at {r['usb_latency_ms']:g} ms" for r in usb2ax) + ")."]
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
        ratio = fifo["p50_ms"] / normal["p50_ms"]
        why = ("The likely cause (not traced): a FIFO loop holds the kernel's tty workers off its own CPU while "
               "it runs, and its own bytes wait for them." if ratio > 1.1 else
               "No slowdown in this run, and no gain either: the default stays.")
        lines += ["", f"SCHED_FIFO / normal, bus cycle p50: **{ratio:.2f}x**. {why} The AX-12A backends run at "
                  "normal priority unless `--sched fifo` is given. "
                  "Worth measuring again on the robot's computer (more cores, maybe a PREEMPT_RT kernel).", ""]
    return lines


if __name__ == "__main__":
    print("\n".join(report("--quick" in sys.argv)))
