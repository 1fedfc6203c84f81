"""Bus benchmark: the AX-12A control cycle (1 SYNC_WRITE + 18 READs of 36..43) through the
real dynamixel-sdk against the emulator with wire timing at 1 Mbps, beside the physical
limit computed from Protocol 1.0 for the same schedule; and the CPU the SDK side uses."""

from __future__ import annotations

import time

import psutil

from robot import load_robot
from services.servo_bridge.ax12_emulator import Ax12Bus
from services.servo_bridge.dynamixel_backend import READ_LEN, DynamixelServoBus

BYTE_S = 10e-6  # 1 Mbps, 8N1


def cycle_bytes(n_servos: int, reads: int) -> int:
    sync_write = 7 + n_servos * (1 + 4) + 1          # FF FF FE LEN 83 addr len (id data..)* chk
    read = 8 + (6 + READ_LEN)                         # instruction + status packet
    return sync_write + reads * read


def measure(reads_per_cycle: int, cycles: int, latency_ms: float = 4.0) -> dict[str, float]:
    robot = load_robot()
    emu = Ax12Bus([int(i) for i in robot.servo_ids], wire_timing=True)
    bus = DynamixelServoBus(robot, emu.path, latency_ms=latency_ms, reads_per_cycle=reads_per_cycle)
    try:
        bus.start()  # return delay 0 on every servo
        from blindhex.experiment import make_gait  # a real command to write each cycle
        from services.gait import GaitConfig
        gait = make_gait("regular", robot, GaitConfig())
        proc = psutil.Process()
        c0 = proc.cpu_times()
        t0 = time.perf_counter()
        for _ in range(cycles):
            bus.write(gait.tick(bus.read()).command)
        wall = time.perf_counter() - t0
        c1 = proc.cpu_times()
    finally:
        bus.close()
        emu.close()
    n = len(robot.servo_ids)
    limit_s = cycle_bytes(n, reads_per_cycle) * BYTE_S
    per = wall / cycles
    # This process runs the SDK, the gait and the emulator's thread: its CPU is an upper
    # bound on the bridge's.
    return {"reads": reads_per_cycle, "bytes": cycle_bytes(n, reads_per_cycle), "limit_hz": 1 / limit_s,
            "hz": 1 / per, "fraction": limit_s / per,
            "cpu_percent": 100 * ((c1.user + c1.system) - (c0.user + c0.system)) / wall}


def busy_poll_measure(reads: int, cycles: int) -> dict[str, float]:
    """The same with the SDK's own readPort (its tight polling loop), for comparison."""
    import dynamixel_sdk as dx

    from services.servo_bridge import dynamixel_port
    contained = dynamixel_port.Port.readPort
    dynamixel_port.Port.readPort = dx.PortHandler.readPort
    try:
        # The spinning SDK starves the emulator's thread (one process, one GIL): give its
        # replies the SDK's default 16 ms latency allowance.
        return measure(reads, cycles, latency_ms=16.0)
    finally:
        dynamixel_port.Port.readPort = contained


def report(quick: bool = False) -> list[str]:
    cycles = 100 if quick else 400
    rows = [measure(r, cycles) for r in (18, 6)]
    poll = busy_poll_measure(18, cycles)
    for r in rows:
        print(f"bus: {r['reads']} reads/cycle {r['hz']:.0f} Hz of {r['limit_hz']:.0f} Hz physical "
              f"({r['fraction']:.0%}), CPU {r['cpu_percent']:.0f} %", flush=True)
    lines = ["", "## AX-12A bus through dynamixel-sdk (emulator with wire timing at 1 Mbps, return delay 0)", "",
             "| schedule | bytes per cycle | physical limit | measured | fraction | CPU of this process |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| SYNC_WRITE + {r['reads']} READs of 36..43 | {r['bytes']} | {r['limit_hz']:.0f} Hz | "
                     f"{r['hz']:.0f} Hz | {r['fraction']:.0%} | {r['cpu_percent']:.0f} % |")
    lines.append(f"| the same 18 READs, the SDK's own busy-polling readPort | {poll['bytes']} | "
                 f"{poll['limit_hz']:.0f} Hz | {poll['hz']:.0f} Hz | {poll['fraction']:.0%} | "
                 f"{poll['cpu_percent']:.0f} % |")
    lines += ["", "Target >= 80 % of the physical limit: "
              + ("**met**" if min(r["fraction"] for r in rows) >= 0.8 else "**missed**")
              + ". The emulator is the limit here: it is Python, handling each packet and pacing the "
              "wire with sleeps, so these rates say more about it than about the bridge; on a real "
              "bus the SDK side is what remains. The CPU column is the whole process: the SDK side, "
              "the gait's tick and the emulator's thread. dynamixel-sdk busy-polls while it waits for a status packet; `Port.readPort` "
              "contains it with a select() wait of at most 1 ms when no byte is pending "
              "(services/servo_bridge/dynamixel_port.py).", ""]
    return lines


if __name__ == "__main__":
    import sys
    print("\n".join(report("--quick" in sys.argv)))
