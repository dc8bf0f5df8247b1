"""`rockwalk emulate-imu` (the IMU node emulator on a real CAN transport) and `rockwalk imu-listen`
(the IMU bridge on any python-can interface, printing its health)."""

from __future__ import annotations

import json
import math
import sys
import threading

from cli.common import CliError, Range, add_json_flag, emit, number

LISTEN_KEYS = ("state", "ok", "interface", "channel", "node_id", "samples", "gaps", "crc",
               "samples_per_s")
PORT = Range(1, 65535, lo_in=True, hi_in=True, integer=True)
NODE_ID = Range(0, 15, lo_in=True, hi_in=True, integer=True)
RATE = Range(0.0, 1000.0, "Hz", hi_in=True)
DURATION = Range(0.0, 86400.0, "s", hi_in=True)


def register(sub) -> None:
    from sim.imu_node_emulator import build_parser

    p = sub.add_parser("emulate-imu", help="run the IMU node emulator: CAN frames over slcan "
                       "(pty) or socketcand (TCP 127.0.0.1) for the IMU bridge")
    build_parser(p)
    p.set_defaults(func=run_emulate)

    q = sub.add_parser("imu-listen", help="read the IMU node through python-can and print the "
                       "bridge's health (socketcan can0 in the field)",
                       description="Open the IMU node's CAN bus as the IMU bridge service does "
                       "and listen for DURATION; exit 1 if no sample arrived. A bus that "
                       "cannot be opened yet (no socketcand, interface down) is retried.")
    q.add_argument("--interface", default="socketcan", metavar="INTERFACE",
                   help="python-can interface: socketcan, slcan, socketcand, ... (python-can's "
                        "list; a wrong name is an error at once)")
    q.add_argument("--channel", default="can0",
                   help="can0 (socketcan), /dev/ttyACM0 (slcan), the socketcand bus name")
    q.add_argument("--host", default=None, help="socketcand host (default: 127.0.0.1)")
    number(q, "--port", PORT, "socketcand TCP port", default_text="29536", metavar="PORT")
    number(q, "--node-id", NODE_ID, "the IMU node's id on the bus", default=0)
    number(q, "--rate", RATE, "nominal sample rate of the node", default=200.0)
    number(q, "--duration", DURATION, "how long to listen", default=5.0)
    q.add_argument("--samples", action="store_true", help="print every sample as a JSON line")
    add_json_flag(q, LISTEN_KEYS)
    q.set_defaults(func=run_listen)


def run_emulate(args) -> int:
    from sim.imu_node_emulator import run_from_args

    if not 0 <= args.port <= 65535:
        raise CliError(f"--port must be in 0..65535 (0: any free port), got {args.port}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError(f"--duration must be > 0 s, got {args.duration:g}")
    if not (math.isfinite(args.wait_reader) and args.wait_reader >= 0):
        raise CliError(f"--wait-reader must be >= 0 s, got {args.wait_reader:g}")
    try:
        stats = run_from_args(args, out=sys.stdout)
    except (ValueError, TimeoutError) as e:
        raise CliError(str(e)) from None
    except OSError as e:  # a path the user gave (--record, --link: LINK -> the pty)
        what = f"{e.filename2} -> {e.filename}" if e.filename2 else e.filename
        raise CliError(f"{str(what) + ': ' if what else ''}{e.strerror or e}") from None
    print(json.dumps({"done": True, **stats}), flush=True)
    return 0


def run_listen(args) -> int:
    from firmware_bridge.imu_can import BridgeConfig, ImuBridge

    opts = {}
    if args.interface != "socketcand" and (args.host or args.port):
        raise CliError("--host and --port are for --interface socketcand")
    if args.interface == "socketcand":
        opts = {"host": args.host or "127.0.0.1", "port": args.port or 29536}
    elif args.interface == "slcan":
        opts = {"sleep_after_open": 0.0}
    try:
        cfg = BridgeConfig(interface=args.interface, channel=args.channel, node_id=args.node_id,
                           rate_hz=args.rate, options=opts)
    except ValueError as e:
        raise CliError(str(e)) from None
    n = [0]

    def on_sample(s) -> None:
        n[0] += 1
        if args.samples:
            sys.stdout.write(json.dumps(s.to_dict()) + "\n")

    health = ImuBridge(cfg, on_sample).run(threading.Event(), duration=args.duration)
    health["samples_per_s"] = n[0] / args.duration
    emit(health, args.json, title=f"IMU bridge on {args.interface} {args.channel}")
    return 0 if n[0] else 1
