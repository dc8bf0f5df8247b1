"""`rockwalk emulate ur`: a UR controller emulator for any ur_rtde, RTDE or dashboard client.

It adds the `ur` device to the `rockwalk emulate` command of cli/commands/emulate.py (which runs
first: modules register in name order); if that command is absent, it creates it."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from cli.common import CliError, Range, add_json_flag, emit, number

SECONDS = Range(0.0, None, "s", lo_in=True)


def _device_parsers(sub: Any) -> Any:
    emulate = sub.choices.get("emulate")
    if emulate is None:
        emulate = sub.add_parser("emulate", help="run a device emulator speaking its protocol")
        dev = emulate.add_subparsers(dest="device", metavar="DEVICE")

        def _usage(_args: Any) -> int:
            raise CliError(f"which device? one of {', '.join(dev.choices)} (see rockwalk "
                           "emulate --help)")

        emulate.set_defaults(func=_usage)
        return dev
    for action in emulate._actions:  # noqa: SLF001 - argparse has no public accessor
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            return action
    return emulate.add_subparsers(dest="device", metavar="DEVICE")


def register(sub: Any) -> None:
    dev = _device_parsers(sub)
    if "ur" in dev.choices:
        return
    p = dev.add_parser(
        "ur",
        help="a UR10/UR10e controller: RTDE 30004, dashboard 29999, script 30003 (ur_rtde)",
        description="Emulated Universal Robots controller with an arm and no object, on the "
        "standard ports of --host (ur_rtde cannot choose ports: run a second arm on another "
        "loopback address, e.g. 127.0.0.2). RTDEReceiveInterface, RTDEControlInterface "
        "(script upload + register mailbox: moveJ, moveL, servoJ, servoL, speedJ, speedL, "
        "stops, setTcp, watchdog, stopScript) and dashboard clients work against it.",
    )
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (loopback only in tests)")
    p.add_argument("--model", default="ur10", choices=["ur10", "ur10e"],
                   help="arm kinematics and limits")
    p.add_argument("--controller-version", default="5.11.1.108318", metavar="M.m.b.build",
                   help="what the RTDE 'v' request answers; 5.x: ur_rtde runs at 500 Hz, "
                   "3.x: 125 Hz")
    number(p, "--unlock-delay", SECONDS, "seconds after a protective stop before the "
           "dashboard may unlock it (a real UR: 5)", default=5.0)
    number(p, "--duration", SECONDS, "stop after this many seconds, 0: run until Ctrl-C",
           default=0.0)
    number(p, "--status-every", SECONDS, "print a status line on stderr every S seconds, "
           "0: never", default=0.0)
    add_json_flag(p, what="two JSON objects, one per line,",
                  note="event 'started' with the ports, then event 'stopped' with the "
                  "scripts and commands it ran")
    p.set_defaults(func=run_ur)


def _version(text: str) -> tuple[int, int, int, int]:
    try:
        parts = [int(v) for v in text.split(".")]
    except ValueError:
        parts = []
    if len(parts) != 4 or min(parts) < 0:
        raise CliError(f"--controller-version expects four numbers M.m.b.build, got '{text}'")
    return parts[0], parts[1], parts[2], parts[3]


def run_ur(args: Any) -> int:
    from sim.ur_emulator import URControllerEmulator

    version = _version(args.controller_version)
    emu = URControllerEmulator(host=args.host, model=args.model, controller_version=version,
                               unlock_delay_s=args.unlock_delay)
    try:
        emu.start()
    except OSError as e:
        raise CliError(f"cannot listen on {args.host} (ports 30004, 29999, 30003): "
                       f"{e.strerror or e}; is another controller or emulator running there?"
                       ) from None
    info = {"device": "ur", "host": args.host, "model": args.model,
            "controller_version": ".".join(map(str, version)),
            "ports": {"rtde": 30004, "dashboard": 29999, "script": 30003},
            "rate_hz": 500.0 if version[0] >= 5 else 125.0}
    if args.json:
        sys.stdout.write(json.dumps({"event": "started", **info}) + "\n")
        sys.stdout.flush()
    else:
        emit(info, False, title="UR controller emulator running (Ctrl-C to stop)")
    t0 = time.monotonic()
    last_status = t0
    try:
        while args.duration <= 0 or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            if args.status_every > 0 and time.monotonic() - last_status >= args.status_every:
                last_status = time.monotonic()
                s = emu.snapshot()
                print(f"t={s.t:7.2f} s  program={'running' if s.program_running else 'stopped'}"
                      f"  safety={s.safety_mode}  motion={s.motion}  "
                      f"tcp={[round(v, 4) for v in s.tcp_pose[:3]]}", file=sys.stderr)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    summary = {"event": "stopped", "controller_time_s": round(emu.t, 3),
               "scripts": len(emu.scripts), "protective_stops": emu.protective_stops,
               "commands": [n for _, _, n in emu.command_log][-20:],
               "unknown_commands": emu.unknown_commands}
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        emit(summary, False, title="UR controller emulator stopped")
    return 0
