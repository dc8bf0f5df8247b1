"""`rockwalk emulate <device>`: run a device emulator that speaks the device's real protocol.

Each device is a sub-subcommand registered in DEVICES (`px4` here; other emulators add their
own `_register_<device>` function to the table)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

from cli.common import CliError, add_json_flag, emit, parse_xy


def _register_px4(dev: Any) -> None:
    p = dev.add_parser(
        "px4",
        help="a PX4 multirotor over MAVLink/UDP for MAVSDK or a ground station",
        description="Emulated PX4 vehicle on the ground (no object). Like PX4 SITL it sends from "
        "its own UDP port to the client's port on 127.0.0.1: connect MAVSDK with "
        "udpin://0.0.0.0:PORT (or udpin://127.0.0.1:PORT).",
    )
    p.add_argument("--port", type=int, default=14540,
                   help="the client's UDP port on 127.0.0.1 (MAVSDK listens there; default 14540)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id 1..254 (default 1)")
    p.add_argument("--bind-port", type=int, default=0,
                   help="the emulator's own UDP port (default: any free port)")
    p.add_argument("--position", default="0,0", metavar="X,Y",
                   help="start position on the ground in the world frame, m (default 0,0)")
    p.add_argument("--no-gps", action="store_true",
                   help="indoor vehicle: the position estimate needs vision input "
                   "(VISION_POSITION_ESTIMATE/ODOMETRY) once EKF2_EV_CTRL/EKF2_HGT_REF ask for it")
    p.add_argument("--mass", type=float, default=1.5, help="vehicle mass, kg (default 1.5)")
    p.add_argument("--thrust-to-weight", type=float, default=5.0,
                   help="maximum thrust / weight (default 5: hovers at 20 %%)")
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.add_argument("--status-every", type=float, default=0.0,
                   help="print a status line on stderr every N seconds (default off)")
    add_json_flag(p)
    p.set_defaults(func=run_px4)


DEVICES: dict[str, Callable[[Any], None]] = {"px4": _register_px4}


def register(sub: Any) -> None:
    p = sub.add_parser("emulate", help="run a device emulator (px4, ...) speaking its protocol")
    dev = p.add_subparsers(dest="device", metavar="DEVICE")
    for reg in DEVICES.values():
        reg(dev)

    def _usage(_args: Any) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_usage)


def run_px4(args: Any) -> int:
    from sim.px4_emulator import MultirotorParams, Px4Emulator
    from sim.px4_emulator.multirotor import G

    if not 1 <= args.port <= 65535:
        raise CliError(f"--port must be 1..65535, got {args.port}")
    if not 0 <= args.bind_port <= 65535 or args.bind_port == args.port:
        raise CliError("--bind-port must be 0..65535 and differ from --port")
    if not 1 <= args.sysid <= 254:
        raise CliError(f"--sysid must be 1..254, got {args.sysid}")
    if not args.mass > 0 or not args.thrust_to_weight > 1.0:
        raise CliError("--mass must be > 0 and --thrust-to-weight > 1")
    x, y = parse_xy(args.position)
    params = MultirotorParams(mass=args.mass, max_thrust_n=args.thrust_to_weight * args.mass * G)
    try:
        emu = Px4Emulator(args.port, args.sysid, bind_port=args.bind_port, params=params,
                          position=(x, y, 0.0), gps=not args.no_gps,
                          log=lambda s: print(f"[px4 {args.sysid}] {s}", file=sys.stderr))
    except OSError as e:
        raise CliError(f"cannot bind UDP port {args.bind_port} on 127.0.0.1: {e}") from None
    emu.start()
    print(f"PX4 emulator sysid {args.sysid}: 127.0.0.1:{emu.local_port} -> 127.0.0.1:{args.port} "
          f"(MAVSDK: udpin://0.0.0.0:{args.port}); Ctrl-C to stop", file=sys.stderr)
    t0 = time.monotonic()
    next_status = t0 + args.status_every if args.status_every > 0 else float("inf")
    interrupted = False
    try:
        while args.duration <= 0 or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            if time.monotonic() >= next_status:
                s = emu.snapshot()
                p = s["position"]
                print(f"[px4 {args.sysid}] {s['mode']} armed={s['armed']} "
                      f"pos=({p[0]:.2f},{p[1]:.2f},{p[2]:.2f}) thrust={s['thrust_pct']:.1f}% "
                      f"rx={s['counters']['rx_messages']}", file=sys.stderr)
                next_status += args.status_every
    except KeyboardInterrupt:
        interrupted = True
    finally:
        snap = emu.snapshot()
        emu.stop()
    result = {
        "device": "px4", "sysid": args.sysid, "client_port": args.port,
        "local_port": emu.local_port, "seconds": round(time.monotonic() - t0, 3),
        "mode": snap["mode"], "armed": snap["armed"], "position": snap["position"],
        "thrust_pct": snap["thrust_pct"], "battery": snap["battery"], **snap["counters"],
    }
    emit(result, args.json, title="PX4 emulator")
    return 130 if interrupted else 0
