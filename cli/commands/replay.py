"""`rockwalk replay RUN.mcap [--speed X] [--topics PREFIX ...] [--all] [--restamp]`: republish a
log on zenoh, time-scaled, to re-run the estimator and planner against recorded data."""

from __future__ import annotations

from cli.common import Range, add_json_flag, connect, emit, mcap_arg, number

KEYS = ("messages", "topics", "wall_s", "speed")
SPEED = Range(0.0, 1000.0, hi_in=True)


def register(sub) -> None:
    from cli.commands.ctl import ROUTER_HELP

    p = sub.add_parser("replay", help="republish a run's log on the bus (time-scaled)")
    p.add_argument("log", metavar="RUN.mcap", help="the run's MCAP file")
    number(p, "--speed", SPEED, "time scale: 2 replays twice as fast", default=1.0,
           metavar="FACTOR")
    t = p.add_mutually_exclusive_group()
    t.add_argument("--topics", nargs="+", metavar="PREFIX",
                   help="key prefixes to replay (default: sensors, robot states, sim truth)")
    t.add_argument("--all", action="store_true", help="replay every rw/** message")
    p.add_argument("--restamp", action="store_true",
                   help="shift t_meas to the replay's clock (for staleness checks)")
    p.add_argument("--router", metavar="ENDPOINT", help=ROUTER_HELP)
    add_json_flag(p, KEYS)
    p.set_defaults(func=run)


def run(args) -> int:
    from analysis.replay import INPUTS, replay
    from services.bus import Bus

    path = mcap_arg(args.log)
    bus = Bus(connect(args.router, timeout=3.0), "replay")
    topics = None if args.all else (tuple(args.topics) if args.topics else INPUTS)
    try:
        # reliably (congestion control BLOCK): a replay must not lose what the log holds
        res = replay(path, lambda k, d: bus.put_raw(k, d, block=True), args.speed, topics,
                     args.restamp)
    finally:
        bus.close()
    emit(res if args.json else {k: v for k, v in res.items() if k != "topics"}, args.json,
         title=f"replay {path}")
    return 0
