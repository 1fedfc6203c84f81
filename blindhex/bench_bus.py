"""Bus benchmark: the servo bridge's AX-12A control cycle (one SYNC_WRITE, then READs of
36..43 by the read schedule) through the real dynamixel-sdk, against the emulator in its
own process (`blindhex dxl emulate --wire-timing`, 1 Mbps, return delay 0), beside the
physical limit computed from Protocol 1.0 for the same schedule; and the bridge's CPU."""

from __future__ import annotations

import gc
import subprocess
import sys
import time
from contextlib import contextmanager

import psutil

from robot import ax12a, load_robot
from services.servo_bridge.dynamixel_backend import (HEALTH_ADDR, READ_ADDR, READ_LEN, READS_PER_CYCLE,
                                                     DynamixelServoBus)

SPIN_US = 300.0  # the low-latency setting: a READ's status packet is due within 220 us


def cycle_bytes(n_servos: int, reads: int) -> int:
    """Bytes on the wire per cycle: SYNC_WRITE FF FF FE LEN 83 addr len (id data..)* chk,
    of Goal Position (2 bytes a servo: Moving Speed unchanged); then each READ instruction
    (8 bytes) and its status packet (6 + READ_LEN), one of them the health READ from
    HEALTH_ADDR (12 bytes more)."""
    sync_write = 7 + n_servos * (1 + 2) + 1
    return sync_write + reads * (8 + 6 + READ_LEN) + (READ_ADDR - HEALTH_ADDR)


class Emulator:
    """`blindhex dxl emulate --wire-timing` in its own process, as a user would run it."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "blindhex.cli", "dxl", "emulate", "--wire-timing"],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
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
    GC off. (Not its SCHED_FIFO: with it, this loop against the pty on this 2-core VM
    lost status packets; the cause is not pinned down, so it is left out here.)"""
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def gait_commands(bus: DynamixelServoBus, n: int) -> list:
    """A real command stream (the regular gait walking, its watch_ids included), made
    on the bus before the timed part so that the gait's own compute is not timed."""
    from services.gait import GaitConfig, make_gait
    gait = make_gait("regular", bus.robot, GaitConfig())
    cmds = []
    for _ in range(n):
        cmds.append(gait.tick(bus.read()).command)
        bus.write(cmds[-1])
    return cmds


def measure(emu: Emulator, reads_per_cycle: int, cycles: int, spin_us: float = 0.0,
            latency_ms: float = 2.0) -> dict[str, float]:
    robot = load_robot()
    bus = DynamixelServoBus(robot, emu.path, latency_ms=latency_ms, reads_per_cycle=reads_per_cycle,
                            spin_us=spin_us)
    try:
        bus.start()  # return delay 0 on every servo
        cmds = gait_commands(bus, 400)  # past the stand phase: legs moving, watch_ids set
        cmds = cmds[200:]
        proc = psutil.Process()
        with gc_off():
            c0 = proc.cpu_times()
            t0 = time.perf_counter()
            for k in range(cycles):
                bus.write(cmds[k % len(cmds)])
                bus.read()
            wall = time.perf_counter() - t0
            c1 = proc.cpu_times()
    finally:
        bus.close()
    n = len(robot.servo_ids)
    nbytes = cycle_bytes(n, reads_per_cycle)
    limit_s = nbytes * ax12a.BYTE_TIME_S
    per = wall / cycles
    return {"reads": reads_per_cycle, "spin_us": spin_us, "bytes": nbytes, "limit_hz": 1 / limit_s,
            "hz": 1 / per, "fraction": limit_s / per,
            "cpu_percent": 100 * ((c1.user + c1.system) - (c0.user + c0.system)) / wall}


def busy_poll_measure(emu: Emulator, reads: int, cycles: int) -> dict[str, float]:
    """The same with the SDK's own readPort (its tight polling loop), for comparison."""
    import dynamixel_sdk as dx

    from services.servo_bridge import dynamixel_port
    contained = dynamixel_port.Port.readPort
    dynamixel_port.Port.readPort = dx.PortHandler.readPort
    try:
        return measure(emu, reads, cycles)
    finally:
        dynamixel_port.Port.readPort = contained


def report(quick: bool = False) -> list[str]:
    cycles = 100 if quick else 500
    emu = Emulator()
    try:
        rows = [measure(emu, r, cycles, spin) for r in (READS_PER_CYCLE, 18) for spin in (0.0, SPIN_US)]
        poll = busy_poll_measure(emu, READS_PER_CYCLE, cycles)
    finally:
        emu.close()
    for r in rows:
        print(f"bus: {r['reads']} reads/cycle, spin {r['spin_us']:.0f} us: {r['hz']:.0f} Hz of {r['limit_hz']:.0f} Hz "
              f"physical ({r['fraction']:.0%}), CPU {r['cpu_percent']:.0f} %", flush=True)
    best = {rd: max(r["fraction"] for r in rows if r["reads"] == rd) for rd in (READS_PER_CYCLE, 18)}
    lines = ["", "## AX-12A bus through dynamixel-sdk (emulator in its own process, wire timing at 1 Mbps, "
             "return delay 0)", "",
             "Each cycle: one SYNC_WRITE of Goal Position (Moving Speed unchanged) for 18 servos, then the "
             "READs of 36..43 the schedule picks (the moving leg's femur and tibia, then the others in turn; one "
             "of them the health READ of 24..43), "
             "with the regular gait's commands. The physical limit is the cycle's bytes at 10 us each.", "",
             "| schedule | status wait | bytes per cycle | physical limit | measured | fraction | bridge CPU |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        wait = "select() (default)" if not r["spin_us"] else f"spin {r['spin_us']:.0f} us, then select()"
        lines.append(f"| SYNC_WRITE + {r['reads']} READs | {wait} | {r['bytes']} | {r['limit_hz']:.0f} Hz | "
                     f"{r['hz']:.0f} Hz | {r['fraction']:.0%} | {r['cpu_percent']:.0f} % |")
    lines.append(f"| SYNC_WRITE + {poll['reads']} READs | the SDK's own busy-polling readPort | {poll['bytes']} | "
                 f"{poll['limit_hz']:.0f} Hz | {poll['hz']:.0f} Hz | {poll['fraction']:.0%} | "
                 f"{poll['cpu_percent']:.0f} % |")
    met = all(f >= 0.8 for f in best.values())
    lines += ["", f"Target >= 80 % of the physical limit: **{'met' if met else 'missed'}** (best per schedule: "
              + ", ".join(f"{rd} READs {f:.0%}" for rd, f in best.items()) + "). "
              "The emulator keeps a timeline of the wire and answers when a status packet's last byte would "
              "have arrived, its own work overlapping the wire time; what remains above the limit is the "
              "host's turnaround per READ (the SDK's Python, a pty write, a wake-up). dynamixel-sdk "
              "busy-polls while it waits for a status packet; `Port.readPort` contains it with a select() "
              "wait of at most 1 ms when no byte is pending, optionally after a short spin "
              "(`--spin-us`, for links that answer within microseconds) "
              "(services/servo_bridge/dynamixel_port.py). The CPU column is the bridge's process alone.", ""]
    return lines


if __name__ == "__main__":
    print("\n".join(report("--quick" in sys.argv)))
