"""`rockwalk emulate <device>`: run a device emulator that speaks the device's real protocol.

Each device is a sub-subcommand registered in DEVICES (`px4` here; other emulators add their
own `_register_<device>` function to the table)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

from cli.common import CliError, Range, add_json_flag, emit, number, parse_xy

KEYS = ("device", "seconds", "sysid", "client_port", "local_port", "mode", "armed", "position",
        "thrust_pct", "battery")
PORT = Range(1, 65535, lo_in=True, hi_in=True, integer=True)
BIND_PORT = Range(0, 65535, lo_in=True, hi_in=True, integer=True)
SYSID = Range(1, 254, lo_in=True, hi_in=True, integer=True)
COUNT = Range(1, 16, lo_in=True, hi_in=True, integer=True)
SPACING = Range(0.0, None, "m")
MASS = Range(0.0, None, "kg")
TWR = Range(1.0, None)
SECONDS = Range(0.0, None, "s", lo_in=True)


def _register_px4(dev: Any) -> None:
    p = dev.add_parser(
        "px4",
        help="a PX4 multirotor over MAVLink/UDP for MAVSDK or a ground station",
        description="Emulated PX4 vehicle on the ground (no object). Like PX4 SITL it sends from "
        "its own UDP port to the client's port on 127.0.0.1: connect MAVSDK with "
        "udpin://0.0.0.0:PORT (or udpin://127.0.0.1:PORT).",
    )
    number(p, "--port", PORT, "the client's UDP port on 127.0.0.1 (MAVSDK listens there)",
           default=14540, metavar="PORT")
    number(p, "--sysid", SYSID, "MAVLink system id", default=1)
    number(p, "--bind-port", BIND_PORT, "the emulator's own UDP port, 0: any free port",
           default=0, metavar="PORT")
    number(p, "--count", COUNT, "run N vehicles like PX4 SITL multi-instance: vehicle i sends "
           "to PORT+i with system id SYSID+i, parked SPACING m apart along x", default=1)
    number(p, "--spacing", SPACING, "distance between vehicles", default=2.0)
    p.add_argument("--position", default="0,0", metavar="X,Y",
                   help="start position on the ground in the world frame (m)")
    p.add_argument("--no-gps", action="store_true",
                   help="indoor vehicle: the position estimate needs vision input "
                   "(VISION_POSITION_ESTIMATE/ODOMETRY) once EKF2_EV_CTRL/EKF2_HGT_REF ask for it")
    number(p, "--mass", MASS, "vehicle mass", default=1.5)
    number(p, "--thrust-to-weight", TWR, "maximum thrust / weight (5: hovers at 20 %%)",
           default=5.0, metavar="RATIO")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a PX4 parameter at boot, e.g. --param COM_OF_LOSS_T=0.5 (repeatable)")
    number(p, "--duration", SECONDS, "stop after this many seconds, 0: run until Ctrl-C",
           default=0.0)
    number(p, "--status-every", SECONDS, "print a status line on stderr every S seconds, "
           "0: never", default=0.0)
    add_json_flag(p, KEYS, note="; with --count > 1 the vehicles' keys are in a list, "
                  "vehicles")
    p.set_defaults(func=run_px4)


DEVICES: dict[str, Callable[[Any], None]] = {"px4": _register_px4}


def register(sub: Any) -> None:
    p = sub.add_parser("emulate", help="run a device emulator (px4, ...) speaking its protocol")
    dev = p.add_subparsers(dest="device", metavar="DEVICE")
    for reg in DEVICES.values():
        reg(dev)

    def _usage(_args: Any) -> int:
        raise CliError(f"which device? one of {', '.join(dev.choices)} (see rockwalk "
                       "emulate --help)")

    p.set_defaults(func=_usage)


def _parse_params(items: list[str]) -> dict[str, float | int]:
    from sim.px4_emulator.params import DEFAULTS, INT32

    types = {n: t for n, t, _ in DEFAULTS}
    out: dict[str, float | int] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().upper()
        if not sep or name not in types:
            known = ", ".join(sorted(types))
            raise CliError(f"--param expects NAME=VALUE with a known PX4 parameter, got "
                           f"'{item}' (known: {known})")
        try:
            out[name] = int(value) if types[name] == INT32 else float(value)
        except ValueError:
            kind = "an integer" if types[name] == INT32 else "a number"
            raise CliError(f"--param {name} needs {kind}, got '{value}'") from None
    return out


def run_px4(args: Any) -> int:
    from sim.px4_emulator import MultirotorParams, Px4Fleet
    from sim.px4_emulator.multirotor import G

    if args.bind_port == args.port:
        raise CliError("--bind-port must differ from --port")
    x, y = parse_xy(args.position)
    if args.sysid + args.count - 1 > 254 or args.port + args.count - 1 > 65535:
        raise CliError("--count: SYSID+COUNT-1 must be <= 254 and PORT+COUNT-1 <= 65535")
    if args.count > 1 and args.bind_port:
        raise CliError("--bind-port works with a single vehicle only")
    params = MultirotorParams(mass=args.mass, max_thrust_n=args.thrust_to_weight * args.mass * G)
    px4_params = _parse_params(args.param)
    try:
        fleet = Px4Fleet(args.count, args.port, args.sysid, bind_port=args.bind_port,
                         params=params, origin=(x, y), spacing=args.spacing,
                         gps=not args.no_gps, px4_params=px4_params,
                         log=lambda s: print(s, file=sys.stderr))
    except OSError as e:
        raise CliError(f"cannot bind UDP port {args.bind_port} on 127.0.0.1: {e}") from None
    emus = fleet.vehicles
    for emu in emus:
        emu.start()
        print(f"PX4 emulator sysid {emu.sysid}: 127.0.0.1:{emu.local_port} -> "
              f"127.0.0.1:{emu.client[1]} (MAVSDK: udpin://0.0.0.0:{emu.client[1]})",
              file=sys.stderr)
    print("Ctrl-C to stop", file=sys.stderr)
    t0 = time.monotonic()
    next_status = t0 + args.status_every if args.status_every > 0 else float("inf")
    interrupted = False
    try:
        while args.duration <= 0 or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            if time.monotonic() >= next_status:
                for emu in emus:
                    st = emu.snapshot()
                    p = st["position"]
                    print(f"[px4 {emu.sysid}] {st['mode']} armed={st['armed']} "
                          f"pos=({p[0]:.2f},{p[1]:.2f},{p[2]:.2f}) "
                          f"thrust={st['thrust_pct']:.1f}% rx={st['counters']['rx_messages']}",
                          file=sys.stderr)
                next_status += args.status_every
    except KeyboardInterrupt:
        interrupted = True
    finally:
        snaps = [emu.snapshot() for emu in emus]
        for emu in emus:
            emu.stop()
    vehicles = [{
        "sysid": emu.sysid, "client_port": emu.client[1], "local_port": emu.local_port,
        "mode": sn["mode"], "armed": sn["armed"], "position": sn["position"],
        "thrust_pct": sn["thrust_pct"], "battery": sn["battery"], **sn["counters"],
    } for emu, sn in zip(emus, snaps, strict=True)]
    result: dict[str, Any] = {"device": "px4", "seconds": round(time.monotonic() - t0, 3)}
    if len(vehicles) == 1:
        result.update(vehicles[0])
    else:
        result["vehicles"] = vehicles
    if args.json or len(vehicles) == 1:
        emit(result, args.json, title="PX4 emulator")
    else:
        for v in vehicles:
            emit(v, False, title=f"PX4 emulator sysid {v['sysid']}")
    return 130 if interrupted else 0
