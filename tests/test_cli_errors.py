"""The CLI's error contract, held for every command: bad input or a missing resource gives
exit code 2, one message that names what was wrong, and never a traceback.

The commands are listed from the parsers themselves (blindhex.cli.command_paths), so a
command added without cases here fails test_every_command_has_cases."""

import socket
import subprocess
import sys

import pytest

from blindhex.cli import command_paths

DEAD = "tcp/127.0.0.1:9"          # the discard port: nothing listens there
NO_PORT = "/dev/ttyUSB9"           # an adapter that is not plugged in
CLIENT_DEAD = ("--zenoh-mode", "client", "--zenoh-connect", DEAD)

# command path -> [(arguments, text the message must contain)]; {missing}, {corrupt} and
# {nodir} are a file that does not exist, a file that is not an MCAP file, and a path in a
# folder that does not exist.
CASES: dict[tuple[str, ...], list[tuple[tuple[str, ...], str]]] = {
    ("experiment",): [(("--terrain", "stairs:x"), "RISE_CM must be a number, got 'x'"),
                      (("--terrain", "flat", "--friction", "abc"), "invalid float value: 'abc'"),
                      (("--terrain", "flat", "--distance", "-1"), "positive number of metres, got -1"),
                      (("--suite", "nope"), "unknown suite 'nope'"),
                      (("--terrain", "flat", "--gait", "crawl"), "invalid choice: 'crawl'"),
                      (("--terrain", "flat", "--randomize", "-1"), "seed is a whole number >= 0 (0: the nominal "
                                                                   "robot), got '-1'"),
                      (("--suite", "paper", "--randomize", "2"), "drop --randomize"),
                      (("--terrain", "flat", "--randomize", "2", "--friction", "0.8"), "drop --friction"),
                      (("--terrain", "flat", "--randomize", "2", "--servo-law", "native"), "drop --servo-law native")],
    ("bench",): [(("--out", "{nodir}"), "does not exist"), (("--bogus",), "unrecognized arguments: --bogus"),
                 (("--rounds", "2"), "--rounds, --terrain and --distance go with --against"),
                 (("--against", "no-such-ref-xyz"), "not a commit of the git checkout"),
                 (("--against", "HEAD", "--rounds", "0"), "rounds must be at least 1")],
    ("up",): [(("--view", "--web-port", "{busyport}", "--duration", "1"), "is in use"),
              (("--backend", "dynamixel", "--port", NO_PORT, "--randomize", "3"), "--randomize draws a simulated robot"),
              (("--terrain", "nope"), "unknown kind 'nope'"), (("--record", "{nodir}"), "does not exist"),
              (("--robot", "nope"), "nope"), (("--step-length", "1"), "step_length_m must be within"),
              (("--rate-hz", "0"), "argument --rate-hz: must be within 1..500 Hz, got 0"),
              (("--adapter", "usb2ax"), "--adapter is for an AX-12A bus: it needs --backend dynamixel or emulated"),
              (("--boot",), "--boot is for an AX-12A bus"),
              (("--backend", "dynamixel"), "--backend dynamixel needs --port"),
              (("--backend", "dynamixel", "--port", NO_PORT, "--distance", "1"), "--distance is measured by the simulator"),
              (("--backend", "emulated", "--port", NO_PORT), "the emulated bus makes its own port")],
    ("status",): [(("--zenoh-connect", DEAD), f"could not reach zenoh at {DEAD}"),
                  (CLIENT_DEAD, f"connect {DEAD}"), (("--duration", "abc"), "invalid float value: 'abc'")],
    ("auth", "init"): [(("{tmp}/x", "--port", "0"), "--port must be within 1..65535"),
                       (("{tmp}/x", "--robot-address", "a b"), "not a valid address or name")],
    ("drive",): [(("--turn-deg-s", "500", "--for", "1"), "must be within -90..90 deg/s, got 500"),
                 (("--speed-m-s", "0.01"), "give --for S"), (("--for", "-1"), "positive number of seconds"),
                 (("--for", "1", "--zenoh-connect", DEAD), f"could not reach zenoh at {DEAD}")],
    ("estop",): [(("--zenoh-connect", DEAD), f"could not reach zenoh at {DEAD}"), (CLIENT_DEAD, f"connect {DEAD}"),
                 (("--wait", "0"), "positive number of seconds")],
    ("demo",): [(("--terrain", "nope"), "unknown kind 'nope'"), (("--distance", "0"), "argument --distance: must be a positive number of metres, got 0")],
    ("servo-bridge",): [(("--backend", "dynamixel"), "--backend dynamixel needs --port"),
                        (("--backend", "dynamixel", "--port", NO_PORT), f"serial port {NO_PORT}"),
                        (("--terrain", "nope"), "unknown kind 'nope'"), (CLIENT_DEAD, f"connect {DEAD}"),
                        (("--randomize", "two"), "got 'two'"),
                        (("--randomize", "2", "--friction", "0.9"), "drop --friction"),
                        (("--backend", "dynamixel", "--port", NO_PORT, "--randomize", "2"),
                         "--randomize draws a simulated robot: --backend sim or emulated"),
                        (("--rate-hz", "0"), "argument --rate-hz: must be within 1..500 Hz"),
                        (("--command-timeout-ms", "5"), "argument --command-timeout-ms: must be within 20..10000 ms"),
                        (("--adapter", "arbotix"), "--adapter arbotix is for an AX-12A bus"),
                        (("--start-limp",), "--start-limp is for an AX-12A bus"),
                        (("--adapter", "usb2ax", "--backend", "dynamixel", "--port", NO_PORT, "--reads-per-cycle", "6"),
                         "reads per cycle are for a plain adapter")],
    ("gait",): [(("--leveling-timeout", "-1"), "argument --leveling-timeout: must be a positive number of seconds"),
                (("--body-offset", "forward"), "must be off, auto or metres"), (CLIENT_DEAD, f"connect {DEAD}")],
    ("leveling",): [(CLIENT_DEAD, f"connect {DEAD}"), (("--robot", "nope"), "nope")],
    ("logger", "record"): [(("{nodir}",), "does not exist"), (("x.mcap", *CLIENT_DEAD), f"connect {DEAD}"),
                           (("x.mcap", "--zenoh-connect", DEAD), f"could not reach zenoh at {DEAD}")],
    ("logger", "replay"): [(("{missing}",), "No such file"), (("{corrupt}",), "not an MCAP file"),
                           (("{corrupt}", "--speed", "-1"), "--speed")],
    ("logger", "view"): [(("{missing}", "--save", "x.rrd"), "No such file"), (("{corrupt}",), "not an MCAP file"),
                         (("--terrain", "nope", "--duration", "1"), "unknown kind 'nope'"),
                         (("--zenoh-connect", DEAD, "--duration", "1"), f"could not reach zenoh at {DEAD}"),
                         (("--web", "--web-port", "{busyport}", "--duration", "1"), "is in use")],
    ("logger", "repair"): [(("{missing}",), "No such file"), (("{corrupt}",), "not an MCAP file")],
    ("dxl", "scan"): [(("--port", NO_PORT, "--json"), f"serial port {NO_PORT}"),
                      (("--port", NO_PORT, "--first", "300"), "--first")],
    ("dxl", "read"): [(("--port", NO_PORT, "1", "Present_Position"), f"serial port {NO_PORT}"),
                      (("--port", NO_PORT, "1", "Presnt_Position"), "Presnt_Position")],
    ("dxl", "write"): [(("--port", NO_PORT, "1", "Goal_Position", "70000"), "70000 does not fit"),
                       (("--port", NO_PORT, "1", "Goal_Position", "abc"), "invalid int value: 'abc'")],
    ("dxl", "set-id"): [(("--port", NO_PORT, "1", "300"), "300"), (("--port", NO_PORT, "1", "2"), f"serial port {NO_PORT}")],
    ("dxl", "monitor"): [(("--port", NO_PORT), f"serial port {NO_PORT}"), (("--port", NO_PORT, "--robot", "nope"), "nope")],
    ("dxl", "emulate"): [(("--ids", "abc"), "abc"), (("--sim", "--terrain", "nope"), "unknown kind 'nope'"),
                         (("--randomize", "4"), "it goes with --sim"),
                         (("--adapter", "usb2ax", "--ids", "250-253"), "id 253 is the usb2ax's own"),
                         (("--host-baud", "9600"), "host_baud is the ArbotiX's host link"),
                         (("--adapter", "nope"), "invalid choice: 'nope'")],
    ("calibrate",): [(("--port", NO_PORT, "--yes"), f"serial port {NO_PORT}"), (("--port", NO_PORT, "--robot", "nope"), "nope")],
}


def test_every_command_has_cases():
    paths = set(command_paths())
    assert paths == set(CASES), (f"commands without cases: {sorted(paths - set(CASES))}; "
                                 f"cases for no command: {sorted(set(CASES) - paths)}")


@pytest.mark.slow
@pytest.mark.parametrize("path, args, says", [(p, a, s) for p, cases in CASES.items() for a, s in cases],
                         ids=lambda v: " ".join(v) if isinstance(v, tuple) else None)
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path, path, args, says):
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(b"this is not an mcap file\n" * 10)
    busy = socket.socket()  # a port something listens on
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    subst = {"{missing}": str(tmp_path / "missing.mcap"), "{corrupt}": str(corrupt),
             "{nodir}": str(tmp_path / "no" / "such" / "folder" / "x.mcap"), "{busyport}": str(busy.getsockname()[1]),
             "{tmp}": str(tmp_path)}
    argv = [next((a.replace(k, v) for k, v in subst.items() if k in a), a) for a in args]
    try:
        r = subprocess.run([sys.executable, "-m", "blindhex.cli", *path, *argv], capture_output=True, text=True,
                           timeout=60, cwd=tmp_path)
    finally:
        busy.close()
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out
    assert r.returncode == 2, f"exit {r.returncode}: {out}"
    assert says in r.stderr, r.stderr
