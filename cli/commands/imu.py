"""`rockwalk emulate-imu` (the IMU node emulator on a real CAN transport) and `rockwalk imu-listen`
(the IMU bridge on any python-can interface, printing its health)."""

from __future__ import annotations

import json
import sys
import threading

from cli.common import CliError, add_json_flag, emit


def register(sub) -> None:
    from sim.imu_node_emulator import build_parser

    p = sub.add_parser("emulate-imu", help="run the IMU node emulator: CAN frames over slcan "
                       "(pty) or socketcand (TCP 127.0.0.1) for the IMU bridge")
    build_parser(p)
    p.set_defaults(func=run_emulate)

    q = sub.add_parser("imu-listen", help="read the IMU node through python-can and print the "
                       "bridge's health (socketcan can0 in the field)")
    q.add_argument("--interface", default="socketcan", help="python-can interface: socketcan, "
                   "slcan, socketcand, ...")
    q.add_argument("--channel", default="can0", help="can0, /dev/ttyACM0, a socketcand bus")
    q.add_argument("--host", default=None, help="socketcand host")
    q.add_argument("--port", type=int, default=None, help="socketcand port")
    q.add_argument("--node-id", type=int, default=0)
    q.add_argument("--rate", type=float, default=200.0, help="nominal samples/s of the node")
    q.add_argument("--duration", type=float, default=5.0, help="s to listen")
    q.add_argument("--samples", action="store_true", help="print every sample as a JSON line")
    add_json_flag(q)
    q.set_defaults(func=run_listen)


def run_emulate(args) -> int:
    from sim.imu_node_emulator import run_from_args

    try:
        stats = run_from_args(args, out=sys.stdout)
    except (ValueError, TimeoutError, OSError) as e:
        raise CliError(str(e)) from None
    print(json.dumps({"done": True, **stats}), flush=True)
    return 0


def run_listen(args) -> int:
    from firmware_bridge.imu_can import BridgeConfig, ImuBridge

    opts = {}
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
