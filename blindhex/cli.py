"""The `blindhex` command: experiment, bench, demo."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from services.errors import MissingExtra, Unreachable, missing_extra, require

if TYPE_CHECKING:
    from blindhex.experiment import Result


def _progress_printer(label: str):
    state = {"next": 0.0}

    def show(t_s: float, x_m: float) -> None:
        if t_s >= state["next"]:
            state["next"] += 10.0
            print(f"[{label}] t={t_s:6.1f} s  progress {x_m:+.3f} m", file=sys.stderr, flush=True)
    return show


def cmd_experiment(a: argparse.Namespace) -> int:
    # Said before minutes of walking, not after them: a suite ends on its figure.
    require("mujoco", *(("matplotlib",) if a.suite else ()), *(("distributed",) if a.cluster else ()),
            *(("rerun",) if a.view else ()))
    from services.gait.config import step_config, step_flags_given
    from blindhex.experiment import run_walk
    from blindhex.suite import SUITES, cm, run_suite, verdict, write_outputs
    from services.sim.terrain import FRICTION
    law_given, a.servo_law = a.servo_law, a.servo_law or "native"
    if a.suite:
        given = step_flags_given(a)
        if given:
            print(f"blindhex experiment: a suite walks each gait's defaults; drop {' '.join(given)}",
                  file=sys.stderr)
            return 2
        from blindhex import sweep
        if a.suite not in SUITES and a.suite not in sweep.PARTS:
            print(f"blindhex experiment: unknown suite {a.suite!r} (known: {'|'.join([*SUITES, *sweep.PARTS])})",
                  file=sys.stderr)
            return 2
        if a.randomize:
            print("blindhex experiment: a suite walks the nominal robot, or its own randomized ones (--suite "
                  "randomized); drop --randomize", file=sys.stderr)
            return 2
        if a.suite in sweep.PARTS and a.friction:
            mus = sorted({sc.friction for sc in sweep.scenarios(a.suite)})
            print(f"blindhex experiment: the {a.suite} suite walks its own frictions "
                  f"({', '.join(f'{mu:g}' for mu in mus)}); drop --friction", file=sys.stderr)
            return 2
        out = a.out or ("docs/results" if a.suite == "paper" else f"docs/results/{a.suite}")
        cmd = (f"blindhex experiment --suite {a.suite}" + (f" --distance {a.distance:g}" if a.distance != 1.0 else "")
               + "".join(f" --friction {mu:g}" for mu in (a.friction or []))
               + (f" --servo-law {a.servo_law}" if a.servo_law != "native" else "") + f" --out {out}")
        def say(line: str) -> None:
            print(line, file=sys.stderr, flush=True)
        try:
            if a.suite in sweep.PARTS:
                results, wall_s, workers = sweep.run_sweep(a.suite, a.distance, a.jobs, say, a.cluster, a.servo_law)
                table = sweep.write_outputs(results, Path(out), cmd, wall_s, workers, a.cluster, a.suite)
            else:
                frictions = tuple(a.friction) if a.friction else (FRICTION,)
                runs = run_suite(a.suite, a.distance, a.jobs, progress=say, frictions=frictions,
                                 cluster=a.cluster, servo_law=a.servo_law)
                table = write_outputs(runs, Path(out), cmd)
        except ValueError as e:
            print(f"blindhex experiment: {e}", file=sys.stderr)
            return 2
        print(table)
        print(f"\nwrote {out}/table.md, {out}/figure.png, {out}/results.json", file=sys.stderr)
        return 0
    if a.cluster:
        print("blindhex experiment: --cluster runs a suite's walks; give --suite too", file=sys.stderr)
        return 2
    if not a.terrain:
        from blindhex.sweep import PARTS
        print("blindhex experiment: give --terrain SPEC (or --suite "
              f"{'|'.join([*SUITES, *PARTS])})", file=sys.stderr)
        return 2
    if a.randomize and (a.friction or law_given == "native"):
        print(f"blindhex experiment: a randomized robot draws each foot's friction and runs the firmware law in "
              f"Python (its punch and gear play); drop {'--friction' if a.friction else '--servo-law native'}",
              file=sys.stderr)
        return 2
    if a.friction and len(a.friction) > 1:
        print("blindhex experiment: one --friction for a single walk", file=sys.stderr)
        return 2
    if a.distributed and a.servo_law != "native":
        print("blindhex experiment: --servo-law is for walks in one process (the servo bridge's sim is native)",
              file=sys.stderr)
        return 2
    cfg = step_config(a)
    progress = None if a.quiet else _progress_printer(f"{a.terrain} {a.gait}")
    friction = a.friction[0] if a.friction else FRICTION
    if (a.record or a.view) and not a.distributed:
        print("blindhex experiment: --record and --view need --distributed (the services over zenoh)",
              file=sys.stderr)
        return 2
    if a.distributed:
        from blindhex.distributed import run_distributed
        res, _ = run_distributed(a.terrain, a.gait, a.distance, a.seed, robot_name=a.robot, cfg=cfg,
                                 friction=friction, progress=progress, record=a.record, view=a.view,
                                 view_ports=(a.web_port, a.grpc_port), voltage_v=a.voltage, randomize=a.randomize)
    else:
        res, _ = run_walk(a.terrain, a.gait, a.distance, a.seed, robot_name=a.robot, cfg=cfg,
                          friction=friction, progress=progress, servo_law=a.servo_law, voltage_v=a.voltage,
                          randomize=a.randomize)
    if a.json:
        print(json.dumps(res.to_json()))
    else:
        print(f"{res.terrain} / {res.gait}: {verdict(res)}: {res.distance_m:.3f} m in {res.sim_time_s:.1f} s sim "
              f"({res.wall_time_s:.1f} s wall, {res.real_time_factor:.0f}x real time); "
              f"{res.touchdowns} touchdowns, max tilt {res.max_tilt_deg} deg, "
              f"min support {res.min_support_legs} legs, min stability margin "
              f"{cm(res.min_stability_margin_m)}, max foot slip {cm(res.max_foot_slip_m)}"
              + ("" if res.attitude_error_deg is None else f", attitude estimate off by {res.attitude_error_deg} deg")
              + busiest_servo(res, a.robot) + worst_moment(res))
    return 0


def worst_moment(res: Result) -> str:
    """Where the margin went below 0 worst, and what the gait was doing then."""
    w = res.dip
    if w is None:
        return ""
    return (f"; the margin at its worst at {w['t_s']:.2f} s, {w['x_m']:.2f} m in, in phase {w['phase'] or '?'} "
            f"({w['legs'] or '-'}), {w['feet_down']} feet in the support polygon{shins_down(w)}, below 0 for {float(w['below_zero_for_s']) * 1000:.0f} ms "
            f"({float(res.below_zero_s or 0.0):.2f} s in all)")


def shins_down(w: dict) -> str:
    """' and 1 shin on the ground': the legs resting on the ground with another part then."""
    n = int(w.get("shins_down", 0))
    return f" and {n} shin{'s' if n > 1 else ''} on the ground" if n else ""


def busiest_servo(res: Result, robot_name: str) -> str:
    """The servo with the highest time-averaged drive, for the heat it takes."""
    if not res.servo_load_mean:
        return ""
    from robot import load_robot
    names = load_robot(robot_name).joint_names
    i = max(range(len(res.servo_load_mean)), key=res.servo_load_mean.__getitem__)
    return f"; busiest servo {names[i]} at {res.servo_load_mean[i]:.0%} of stall on average"


def cmd_bench(a: argparse.Namespace) -> int:
    require("mujoco", "matplotlib", "psutil")
    from blindhex.bench import main as bench_main
    if a.out:  # minutes of benchmarks must not end on a file that cannot be written
        from services.runloop import check_output
        check_output(a.out, "--out")
    if a.against is not None:
        from blindhex.bench.against import compare, report
        text = "\n".join(report(compare(a.against, terrain=a.terrain, sim_s=10.0 if a.quick else 60.0,
                                         rounds=(1 if a.quick else 3) if a.rounds is None else a.rounds,
                                         distance_m=a.distance)))
        print(text)
        if a.out:
            Path(a.out).write_text(text)
        return 0
    if a.rounds is not None or a.distance is not None or a.terrain != "flat":
        raise ValueError("--rounds, --terrain and --distance go with --against")
    return bench_main(a.out, a.quick)


def cmd_demo(a: argparse.Namespace) -> int:
    """The services (servo bridge on the sim, gait, leveling) walk the robot over stairs
    through zenoh, recorded to MCAP; then the recording becomes an .rrd and a figure."""
    require("mujoco", "rerun", "matplotlib")
    from blindhex.distributed import run_distributed
    from blindhex.suite import write_outputs
    from services.logger.service import main as logger_main
    from services.sim.terrain import parse_terrain
    parse_terrain(a.terrain)  # before any service starts
    out = Path(a.out)
    mcap, rrd = out / "run.mcap", out / "run.rrd"
    terrain = a.terrain
    print(f"demo: servo-bridge (MuJoCo, {terrain}), gait (adaptive) and leveling as processes over zenoh, "
          f"lockstep; recording every key", file=sys.stderr, flush=True)
    res, trace = run_distributed(terrain, "adaptive", a.distance, 0, record=mcap,
                                 progress=_progress_printer(f"{terrain} adaptive"))
    print("demo: converting the recording for Rerun...", file=sys.stderr, flush=True)
    logger_main(["view", str(mcap), "--save", str(rrd)])
    table = write_outputs([(res, trace)], out, f"blindhex demo --out {a.out}")
    print(table)
    print(f"""
{res.touchdowns} touchdowns, {res.distance_m:.2f} m in {res.sim_time_s:.0f} s sim ({res.wall_time_s:.0f} s wall).
Files:
  {mcap}    every zenoh message (open in Foxglove, or: blindhex logger replay {mcap})
  {rrd}     the Rerun recording: rerun {rrd}
            (headless: blindhex logger view {mcap} --web, then open http://localhost:9090)
  {out / 'figure.png'}  progress, height and pitch against time""")
    return 0


def build_parser() -> argparse.ArgumentParser:
    # Here, not at the top: `blindhex <service>` (every child of `up`) is dispatched before
    # this, and should not pay for importing the gait package.
    from services.gait import GAIT_NAMES
    from services.gait.config import add_step_args
    from services.runloop import RATE_HZ, add_view_port_args, positive, within
    from services.servo_bridge.service import add_bus_args
    from services.sim.terrain import KINDS, SUPPLY_VOLTAGE_V, VOLTAGE_RANGE_V
    from services.sim.variation import add_randomize_arg
    p = argparse.ArgumentParser(prog="blindhex", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("experiment", help="one walk in simulation (in-process, lockstep), scored by ground truth")
    e.add_argument("--terrain", help=KINDS)
    e.add_argument("--gait", choices=GAIT_NAMES, default="adaptive")
    e.add_argument("--distance", type=positive("metres"), default=1.0, help="metres forward for success (default 1.0)")
    e.add_argument("--seed", type=int, default=0, help="readout-noise seed (default 0)")
    add_randomize_arg(e)
    e.add_argument("--robot", default="phantomx")
    add_step_args(e)
    e.add_argument("--friction", type=float, action="append",
                   help="contact friction coefficient (default 0.5, plastic on wood); a suite takes several")
    e.add_argument("--voltage", type=within(*VOLTAGE_RANGE_V, "V"), default=SUPPLY_VOLTAGE_V,
                   help=f"the simulated servos' supply voltage: their speed and torque follow it (default "
                        f"{SUPPLY_VOLTAGE_V:g}, a 3S pack; a suite walks the default)")
    e.add_argument("--servo-law", choices=("native", "python"), default=None,
                   help="the simulated AX-12As' law: native (MuJoCo's position actuator, default) or python (the "
                        "firmware law with its dead band and punch at every physics step); not with --distributed")
    e.add_argument("--json", action="store_true", help="print the result as one JSON line (last line of stdout)")
    e.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    e.add_argument("--distributed", action="store_true",
                   help="run the walk through separate service processes over zenoh (lockstep)")
    e.add_argument("--record", metavar="FILE.mcap", help="with --distributed: record every key into an MCAP file")
    e.add_argument("--view", action="store_true", help="with --distributed: a live Rerun web viewer")
    add_view_port_args(e, "--view")
    e.add_argument("--suite", help="run a scenario table instead: paper | quick | friction, or the limits "
                   "as curves: slopes (slopes x friction) | sweep (slopes x friction, stairs, blocks) | seeds "
                   "(blocks and stairs over many seeds, the adaptive gait with and without its press and its lean) | hazards "
                   "(trenches, step-downs and a platform's edge: crossed or refused with a safe stop) | randomized (20 "
                   "randomized robots over the paper's terrains) | randomized-sway (the same robots, the gait with "
                   "--sway rough) | randomized-guard (and --level-guard on --touchdown-load on)")
    e.add_argument("--out", default=None, help="suite output folder (default docs/results, or docs/results/SUITE)")
    e.add_argument("--jobs", type=int, default=None, help="suite worker processes (default: cores)")
    e.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="run a suite's walks on a Dask cluster, its scheduler's address (tcp://HOST:8786); "
                        "needs the cluster extra")
    e.set_defaults(func=cmd_experiment)

    b = sub.add_parser("bench", help="real-time factor, cost beside bare mj_step, leveling beside lstsq")
    b.add_argument("--out", default=None, help="also write the Markdown results here")
    b.add_argument("--quick", action="store_true", help="shorter runs (for CI)")
    b.add_argument("--against", metavar="REF", default=None,
                   help="only the in-process walk, this working tree against git revision REF (a temporary "
                        "worktree), the two alternating; CPU time and whether the walk changed")
    b.add_argument("--rounds", type=int, default=None, help="with --against: rounds of the two (default 3)")
    b.add_argument("--terrain", default="flat", help="with --against: the terrain walked (default flat)")
    b.add_argument("--distance", type=float, default=None, metavar="M",
                   help="with --against: walk each side M metres and compare CPU per metre walked "
                        "(default: a fixed 60 s of sim time)")
    b.set_defaults(func=cmd_bench)

    from services.transport import add_zenoh_args

    for name, (_, help_) in SERVICES.items():  # dispatched by main() to the service's own parser
        sub.add_parser(name, help=help_, add_help=False)

    u = sub.add_parser("up", help="start all services here around a zenoh router; live status",
                       description="Start servo-bridge (sim), gait and leveling as child processes, "
                                   "connected to a zenoh router in this process. If a child dies, "
                                   "everything stops (no restart: a restarted gait or bridge would "
                                   "not know where the robot is mid-step). Ctrl-C or SIGTERM stops all.")
    u.add_argument("--robot", default="phantomx")
    u.add_argument("--terrain", default="flat")
    u.add_argument("--gait", choices=GAIT_NAMES, default="adaptive")
    u.add_argument("--seed", type=int, default=0)
    add_randomize_arg(u, "sim and emulated backends: ")
    add_step_args(u)
    u.add_argument("--backend", choices=("sim", "emulated", "dynamixel"), default="sim",
                   help="sim: MuJoCo (default); dynamixel: the real AX-12As on --port; emulated: the sim behind an "
                        "emulated AX-12A bus (`dxl emulate --sim`, its own process), driven by a servo bridge "
                        "through dynamixel-sdk as real hardware")
    add_bus_args(u, passed_on=True)
    u.add_argument("--rate-hz", type=RATE_HZ, default=100.0, help="dynamixel, emulated: control rate over the bus")
    u.add_argument("--boot", action="store_true",
                   help="dynamixel, emulated: as at boot, the robot stays where it lies, every servo's torque off, "
                        "until an operator stands it (blindhex drive: x, or --mode stand); the gait then "
                        "stands up from there and holds")
    clock = u.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="realtime", action="store_false", default=False)
    clock.add_argument("--realtime", dest="realtime", action="store_true")
    u.add_argument("--duration", type=within(0.0, 1e9, "s"), default=0.0, help="wall seconds, then stop (0: until Ctrl-C)")
    u.add_argument("--distance", type=within(0.0, 1e3, "m"), default=0.0,
                   help="stop once the body has walked this far (m, sim only)")
    u.add_argument("--record", metavar="FILE.mcap", help="record every key into an MCAP file")
    u.add_argument("--view", action="store_true", help="serve a live Rerun web viewer")
    add_view_port_args(u, "--view")
    u.add_argument("--log-dir", help="children's logs (default: a new temp folder; -: into this command's stderr, "
                                     "as under systemd, whose journal keeps them)")
    add_zenoh_args(u, router=True)
    u.set_defaults(func=lambda a: __import__("blindhex.services_cli", fromlist=["cmd_up"]).cmd_up(a))

    st = sub.add_parser("status", help="live services and every key with its message rate")
    st.add_argument("--robot", default="phantomx")
    st.add_argument("--duration", type=float, default=2.0, help="seconds to measure rates over")
    add_zenoh_args(st)
    st.set_defaults(func=lambda a: __import__("blindhex.services_cli", fromlist=["cmd_status"]).cmd_status(a))

    from blindhex.operate import add_drive_args, add_estop_args
    dr = sub.add_parser("drive", help="drive the robot: keyboard teleop, or --speed-m-s/--turn-deg-s --for S")
    add_drive_args(dr)
    dr.set_defaults(func=lambda a: __import__("blindhex.operate", fromlist=["cmd_drive"]).cmd_drive(a))
    es = sub.add_parser("estop", help="engage the servo bridge's latched e-stop (--release: release it)")
    add_estop_args(es)
    es.set_defaults(func=lambda a: __import__("blindhex.operate", fromlist=["cmd_estop"]).cmd_estop(a))

    from blindhex.auth import add_auth_args
    au = sub.add_parser("auth", help="only authorised peers in command: a PKI and a zenoh config per role")
    add_auth_args(au)
    au.set_defaults(func=lambda a: __import__("blindhex.auth", fromlist=["cmd_auth"]).cmd_auth(a))

    d = sub.add_parser("demo", help="the services walk the robot over stairs; MCAP, .rrd and a figure")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--terrain", default="stairs:3")
    d.add_argument("--distance", type=positive("metres"), default=1.0)
    d.set_defaults(func=cmd_demo)
    return p


SERVICES = {
    "servo-bridge": ("services.servo_bridge.service", "the servo bridge service (sim backend: MuJoCo)"),
    "gait": ("services.gait.service", "the gait service"),
    "leveling": ("services.leveling.service", "the leveling service (zenoh queryable)"),
    "logger": ("services.logger.service", "record, replay, repair MCAP; view in Rerun"),
    "dxl": ("blindhex.dxl_cli", "bring-up tools for the Dynamixel bus: scan, read, write, set-id, monitor"),
    "calibrate": ("blindhex.calibrate", "measure the joints' zero offsets and write them into the robot file"),
}


def _guarded(name: str, run, verbose: bool = False) -> int:
    """The error contract of every command: bad input or a missing resource (a file, a
    serial port, a zenoh endpoint) is one line naming it, exit 2; the wire or the device
    failing mid-run is one line, exit 1; a package an extra installs, missing, is one line
    naming the extra, exit 2; anything else is a bug: one line, exit 1, and the traceback
    with BLINDHEX_TRACEBACK=1 or --verbose."""
    try:
        return run()
    except (ValueError, Unreachable, MissingExtra) as e:  # Unreachable before ConnectionError, its base
        print(f"blindhex {name}: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        what = e.filename if e.filename is not None else ""
        print(f"blindhex {name}: error: {what}{': ' if what else ''}{e.strerror or e}", file=sys.stderr)
        return 2
    except (ConnectionError, RuntimeError) as e:
        print(f"blindhex {name}: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        extra = missing_extra(e) if isinstance(e, ModuleNotFoundError) else None
        if extra is not None:
            print(f"blindhex {name}: error: {extra}", file=sys.stderr)
            return 2
        if verbose or os.environ.get("BLINDHEX_TRACEBACK"):
            raise
        print(f"blindhex {name}: internal error (a bug, please report it): {type(e).__name__}: {e} "
              "(BLINDHEX_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return 1


def command_paths() -> list[tuple[str, ...]]:
    """Every runnable command, as the words that name it (("dxl", "scan"), ("up",), ...),
    from the parsers themselves: the top level's and each service module's."""
    import importlib

    def walk(p: argparse.ArgumentParser, prefix: tuple[str, ...]) -> list[tuple[str, ...]]:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            return [prefix]
        return [path for name, sp in subs[0].choices.items() for path in walk(sp, prefix + (name,))]

    out = []
    for path in walk(build_parser(), ()):
        if path[0] in SERVICES:
            out += walk(importlib.import_module(SERVICES[path[0]][0]).build_parser(), path)
        else:
            out.append(path)
    return out


def main(argv: list[str] | None = None) -> int:
    from services.runloop import die_with_parent
    die_with_parent()
    argv = sys.argv[1:] if argv is None else argv
    verbose = "--verbose" in argv
    if argv and argv[0] in SERVICES:
        import importlib
        return _guarded(argv[0], lambda: importlib.import_module(SERVICES[argv[0]][0]).main(argv[1:]), verbose)
    a = build_parser().parse_args(argv)
    return _guarded(a.command, lambda: a.func(a), verbose)


if __name__ == "__main__":
    sys.exit(main())
