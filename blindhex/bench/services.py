"""Benchmarks of the distributed services: servo state -> gait -> servo command latency
across processes beside a raw zenoh ping-pong over the same router, in the same run; the
real-time mode's 100 Hz for 60 s; CPU use of each service.

Also `python -m blindhex.bench.services echo ENDPOINT`: the ping-pong's echo process."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np
import psutil

from blindhex.launch import ServiceSet, free_endpoint
from robot import ax12a, load_robot
from robot.kinematics import ik
from schemas import GaitStatus, ServoState
from schemas.topics import GAIT_EVENTS, GAIT_STATUS, SERVO_COMMAND, SERVO_STATE
from schemas import decode, encode
from services.gait import RegularGait
from services.transport import Transport, ZenohOptions

PING, PONG = "bench/ping", "bench/pong"
PING_WORKER = "bench/ping_worker"
PACE_S = 0.005


def echo(endpoint: str) -> None:
    """Answer PING from zenoh's receive thread (the fastest a Python process can), and
    PING_WORKER from a worker thread draining a FIFO (the gait service's structure)."""
    import zenoh
    t = Transport(ZenohOptions(mode="client", connect=(endpoint,), scouting=False), "phantomx")
    pub = t.session.declare_publisher(PONG)
    t.subscribe_raw(PING, lambda r: pub.put(r.payload))
    fifo = t.session.declare_subscriber(PING_WORKER, zenoh.handlers.FifoChannel(64))

    def worker() -> None:
        while True:
            pub.put(fifo.recv().payload.to_bytes())
    threading.Thread(target=worker, daemon=True).start()
    t.announce("bench_echo")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        t.close()


def _states(robot, n: int) -> list[ServoState]:
    ticks = ax12a.angle_to_ticks(ik(robot, robot.stance_feet()).reshape(-1), robot.directions,
                                 robot.zero_offsets_rad).tolist()
    return [ServoState(robot=robot.name, stamp_ns=k * 10_000_000, ids=robot.servo_ids.tolist(),
                       position_ticks=ticks, speed_raw=[0] * 18, load_raw=[0] * 18, voltage_dv=[111] * 18,
                       temperature_c=[38] * 18, read_ns=[k * 10_000_000] * 18) for k in range(n)]


def latency(n: int = 2000) -> dict[str, float]:
    robot = load_robot()
    ep = free_endpoint()
    router = Transport(ZenohOptions(mode="router", listen=(ep,), scouting=False), robot.name)
    client = ZenohOptions(mode="client", connect=(ep,), scouting=False).as_args()
    py = [sys.executable, "-m"]
    gait = subprocess.Popen([*py, "blindhex.cli", "gait", "--gait", "regular", *client],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    echo_p = subprocess.Popen([*py, "blindhex.bench.services", "echo", ep],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while not {"gait", "bench_echo"} <= set(router.alive(0.3)):
            if time.monotonic() > deadline:
                raise RuntimeError("gait or echo process did not come up")
        got = threading.Event()
        # Both paths raw on the bench's side (pre-encoded out, undecoded in): the
        # difference between them is the gait service alone.
        router.subscribe_raw(SERVO_COMMAND.key(robot.name), lambda r: got.set())
        router.subscribe_raw(PONG, lambda r: got.set())
        ping = router.session.declare_publisher(PING)
        ping_worker = router.session.declare_publisher(PING_WORKER)
        time.sleep(0.5)
        states = _states(robot, n + 100)

        def measure(send) -> np.ndarray:
            """Round trips paced at PACE_S: at 100 Hz a state comes every 10 ms, so a
            tick's trailing publishes (status, feet) never delay the next state."""
            out = []
            for k in range(n + 100):  # the first 100: warm-up
                time.sleep(PACE_S)
                got.clear()
                t0 = time.perf_counter()
                send(k)
                if not got.wait(2.0):
                    raise RuntimeError(f"no answer to message {k}")
                if k >= 100:
                    out.append(time.perf_counter() - t0)
            return np.array(out)

        payloads = [encode(st) for st in states]
        state_pub = router.session.declare_publisher(SERVO_STATE.key(robot.name))
        rtt = measure(lambda k: ping.put(payloads[0]))  # a servo-state-sized payload
        rtt_worker = measure(lambda k: ping_worker.put(payloads[0]))
        loop = measure(lambda k: state_pub.put(payloads[k]))
    finally:
        for p in (gait, echo_p):
            p.terminate()
            p.wait(5)
        router.close()
    # The gait service's own compute per tick, in-process, on the same states: decode the
    # state, tick, encode what it publishes (the same regular gait as above), paced like
    # the round trips (after 5 ms idle a tick runs on cold caches, as in the service).
    def compute_ms(pace_s: float) -> float:
        g = RegularGait(robot)
        ticks = []
        for s in states[:n]:
            data = encode(s)
            if pace_s:
                time.sleep(pace_s)
            t0 = time.perf_counter()
            out = g.tick(decode(ServoState, data))
            for m in (out.command, out.status, out.feet, *out.events):
                encode(m)
            ticks.append(time.perf_counter() - t0)
        return float(np.median(ticks))
    hot = compute_ms(0.0)
    compute = compute_ms(PACE_S)
    p50_rtt, p50_loop = float(np.median(rtt)), float(np.median(loop))
    return {"rtt_p50_ms": p50_rtt * 1e3, "rtt_p99_ms": float(np.percentile(rtt, 99)) * 1e3,
            "rttw_p50_ms": float(np.median(rtt_worker)) * 1e3, "rttw_p99_ms": float(np.percentile(rtt_worker, 99)) * 1e3,
            "loop_p50_ms": p50_loop * 1e3, "loop_p99_ms": float(np.percentile(loop, 99)) * 1e3,
            "gait_compute_ms": compute * 1e3, "gait_compute_hot_ms": hot * 1e3,
            "target_ms": (1.5 * p50_rtt + compute) * 1e3, "n": n}


# The pace flags of the adaptive gait (docs/tuning.md, "Legs in flight").
PACE_ON = ("--legs-in-flight", "auto", "--map-descent", "on", "--fast-swing", "on")
AT_PACE_S = 30.0
AT_PACE = [(adapter, gait, args, label) for adapter in ("usb2ax", "plain")
           for gait, args, label in (("tripod", (), "tripod"), ("adaptive", PACE_ON, "adaptive, pace on"))]


def _wait_until_walking(services: ServiceSet, router: Transport, states: list[int], status: list[GaitStatus],
                        timeout_s: float = 30.0) -> None:
    """Until the bridge publishes states and the gait answers them: liveliness alone comes
    before the bridge has set its servos up, which on a loaded machine can take seconds.
    RuntimeError with the children's last lines if one dies or the time runs out."""
    deadline = time.monotonic() + timeout_s
    while not (states and status and {"servo_bridge", "gait"} <= set(router.alive(0.3))):
        dead = services.dead()
        if dead is not None or time.monotonic() > deadline:
            why = f"{dead.name} exited" if dead is not None else f"no state and gait status within {timeout_s:g} s"
            tails = "".join(f"--- {c.name}\n{c.tail()}" for c in services.children)
            raise RuntimeError(f"the services did not come up: {why} ({len(states)} states, "
                               f"{len(status)} gait status)\n{tails}")
        time.sleep(0.1)


def realtime(seconds: float = 60.0, backend: str = "sim", adapter: str = "plain", gait: str = "adaptive",
             gait_args: tuple[str, ...] = (), usb_latency_ms: float = 0.0) -> dict[str, Any]:
    """`up --realtime` for `seconds` at 100 Hz: the rates of states and commands, the
    bridge's missed cycles and largest overrun (from its log), each service's CPU, what the
    gait did meanwhile (leg steps, the most legs it had in flight), and how old the oldest
    servo's reading in each state was (how often the state is whole)."""
    services = ServiceSet(terrain="flat", gait=gait, realtime=True, endpoints=(free_endpoint(),),
                          backend=backend, adapter=adapter, gait_args=gait_args, usb_latency_ms=usb_latency_ms)
    router = services.open_router()
    states: list[int] = []
    commands: list[int] = []
    status: list[GaitStatus] = []
    oldest_ms: list[float] = []
    router.subscribe(SERVO_STATE, lambda s: oldest_ms.append((s.stamp_ns - min(s.read_ns)) * 1e-6))
    answers_ms: list[float] = []  # a leveling's answer, asked to taken (the gait's clock)
    router.subscribe(GAIT_EVENTS, lambda e: answers_ms.append(e.values["answer_s"] * 1e3)
                     if e.kind == "leveled" and "answer_s" in e.values else None)
    router.subscribe_raw(SERVO_STATE.key("phantomx"), lambda r: states.append(1))
    router.subscribe_raw(SERVO_COMMAND.key("phantomx"), lambda r: commands.append(1))
    router.subscribe(GAIT_STATUS, status.append)
    services.start()
    procs = {c.name: psutil.Process(c.proc.pid) for c in services.children if c.proc is not None}
    try:
        _wait_until_walking(services, router, states, status)
        time.sleep(2.0)  # settle
        cpu0 = {k: p.cpu_times() for k, p in procs.items()}
        n_s0, n_c0, n_g0, n_o0, t0 = len(states), len(commands), len(status), len(oldest_ms), time.monotonic()
        time.sleep(seconds)
        if (dead := services.dead()) is not None:
            raise RuntimeError(f"{dead.name} exited during the run:\n{dead.tail()}")
        cpu1 = {k: p.cpu_times() for k, p in procs.items()}
        n_s1, n_c1, t1 = len(states), len(commands), time.monotonic()
        walked, ages = status[n_g0:], np.array(oldest_ms[n_o0:] or [np.nan])
    finally:
        services.stop()
    assert services.log_dir is not None  # made by start()
    log = (services.log_dir / "servo_bridge.log").read_text()
    m = re.search(r"(\d+) missed cycles, max overrun ([\d.]+) ms", log)
    wall = t1 - t0
    cpu = {k: 100.0 * ((cpu1[k].user + cpu1[k].system) - (cpu0[k].user + cpu0[k].system)) / wall for k in procs}
    return {"seconds": wall, "state_hz": (n_s1 - n_s0) / wall, "command_hz": (n_c1 - n_c0) / wall,
            "missed_cycles": int(m.group(1)) if m else None, "max_overrun_ms": float(m.group(2)) if m else None,
            "cpu_percent": cpu, "leg_steps": walked[-1].leg_steps - walked[0].leg_steps if walked else 0,
            "most_in_flight": max((len(g.in_flight) for g in walked), default=0),
            "oldest_p50_ms": float(np.median(ages)), "oldest_max_ms": float(ages.max()),
            "whole_fraction": float(np.mean(ages < 10.0)),
            "answer_p50_ms": float(np.median(answers_ms)) if answers_ms else None,
            "answer_max_ms": max(answers_ms, default=None), "levelings": len(answers_ms)}


def report(quick: bool = False) -> list[str]:
    lat = latency(500 if quick else 2000)
    print(f"latency: loop p50 {lat['loop_p50_ms']:.2f} ms p99 {lat['loop_p99_ms']:.2f} ms; "
          f"raw ping-pong p50 {lat['rtt_p50_ms']:.2f} ms", flush=True)
    rt = realtime(10.0 if quick else 60.0)
    print(f"real time: {rt['state_hz']:.1f} Hz states, {rt['missed_cycles']} missed cycles", flush=True)
    ok = "meets" if lat["loop_p50_ms"] <= lat["target_ms"] else "misses"
    lines = ["", "## Distributed services over zenoh (router in the bench process, services as clients)", "",
             f"State -> gait -> command round trip across processes, {lat['n']} samples one every "
             f"{PACE_S * 1e3:g} ms, beside a raw zenoh ping-pong of a servo-state-sized payload through the "
             "same router, same run:", "",
             "| path | p50 | p99 |", "|---|---|---|",
             f"| raw zenoh ping-pong (echo from zenoh's receive thread) | {lat['rtt_p50_ms']:.3f} ms | {lat['rtt_p99_ms']:.3f} ms |",
             f"| raw zenoh ping-pong, echo from a worker thread draining a FIFO (the gait's structure) | {lat['rttw_p50_ms']:.3f} ms | {lat['rttw_p99_ms']:.3f} ms |",
             f"| servo state -> gait service -> servo command | {lat['loop_p50_ms']:.3f} ms | {lat['loop_p99_ms']:.3f} ms |",
             f"| the gait service's own compute per tick (decode, tick, encode; in-process, paced the same) | {lat['gait_compute_ms']:.3f} ms | |",
             f"| the same compute back to back (hot caches) | {lat['gait_compute_hot_ms']:.3f} ms | |", "",
             f"Target p50 <= 1.5 x raw round trip + compute = {lat['target_ms']:.3f} ms: **{ok}**.", "",
             f"Real-time mode (`blindhex up --realtime`), {rt['seconds']:.0f} s at 100 Hz:", "",
             f"- servo states received {rt['state_hz']:.1f} Hz, commands {rt['command_hz']:.1f} Hz;",
             f"- missed cycles: **{rt['missed_cycles']}** (a cycle is missed when the bridge falls a whole "
             f"period behind); largest overrun {rt['max_overrun_ms']} ms;", "",
             "| service | CPU (% of one core) at 100 Hz |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} % |" for k, v in rt["cpu_percent"].items()]
    lines += ["", f"At pace on the emulated robot (`up --realtime --backend emulated`, the AX-12As behind the "
              f"emulated bus with its wire timing and a 1 ms USB latency timer), {AT_PACE_S:g} s each at 100 Hz "
              "on flat ground. *Oldest reading*: in each servo state, the age of its oldest servo's reading "
              "(a USB2AX reads all 18 each cycle; behind a U2D2 the bridge reads 6 servos a cycle and the "
              "flying legs' femur and tibia every cycle, the rest in turn).", "",
              "*Leveling answer*: from the gait's request to the tick it took the answer, on its clock "
              "(a period is 10 ms: the gait asks in one tick and takes it in the next at best).", "",
              "| adapter | gait | states | missed cycles | largest overrun | leg steps | most in flight "
              "| oldest reading p50 / max | states whole | leveling answer p50 / max |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for adapter, gait, args, label in AT_PACE:
        r = realtime(10.0 if quick else AT_PACE_S, backend="emulated", adapter=adapter, gait=gait, gait_args=args,
                     usb_latency_ms=1.0)
        print(f"at pace, {adapter} {label}: {r['missed_cycles']} missed cycles, oldest reading "
              f"{r['oldest_max_ms']:.0f} ms", flush=True)
        lines.append(f"| {adapter} | {label} | {r['state_hz']:.1f} Hz | **{r['missed_cycles']}** | "
                     f"{r['max_overrun_ms']} ms | {r['leg_steps']} | {r['most_in_flight']} | "
                     f"{r['oldest_p50_ms']:.1f} / {r['oldest_max_ms']:.1f} ms | {r['whole_fraction']:.0%} | "
                     + ("-" if r["answer_p50_ms"] is None else
                        f"{r['answer_p50_ms']:.0f} / {r['answer_max_ms']:.0f} ms ({r['levelings']})") + " |")
    return lines


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "echo":
        echo(sys.argv[2])
    else:
        print("\n".join(report("--quick" in sys.argv)))
