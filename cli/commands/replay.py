"""`rockwalk replay RUN.mcap [--speed X] [--topics PREFIX ...] [--all] [--restamp]`: republish a
log on zenoh, time-scaled, to re-run the estimator and planner against recorded data."""

from __future__ import annotations

from pathlib import Path

from cli.common import CliError, add_json_flag, emit


def register(sub) -> None:
    p = sub.add_parser("replay", help="republish a run's log on the bus (time-scaled)")
    p.add_argument("log", help="the run's MCAP file")
    p.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", metavar="PREFIX",
                   help="key prefixes to replay (default: sensors, robot states, sim truth)")
    p.add_argument("--all", action="store_true", help="replay every rw/** message")
    p.add_argument("--restamp", action="store_true",
                   help="shift t_meas to the replay's clock (for staleness checks)")
    p.add_argument("--router", help="router endpoint (default $RW_ROUTER or tcp/127.0.0.1:7447)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from analysis.replay import INPUTS, replay
    from services.bus import DEFAULT_ROUTER, Bus, BusConfig, open_session

    path = Path(args.log)
    if not path.is_file():
        raise CliError(f"{path} does not exist")
    if not args.speed > 0:
        raise CliError("--speed must be > 0")
    router = args.router or os.environ.get("RW_ROUTER") or DEFAULT_ROUTER
    try:
        bus = Bus(open_session(BusConfig(mode="client", connect=[router]), timeout=3.0), "replay")
    except ConnectionError as e:
        raise CliError(str(e)) from None
    topics = None if args.all else (tuple(args.topics) if args.topics else INPUTS)
    try:
        res = replay(path, lambda k, d: bus.put_raw(k, d), args.speed, topics, args.restamp)
    finally:
        bus.close()
    emit(res if args.json else {k: v for k, v in res.items() if k != "topics"}, args.json,
         title=f"replay {path}")
    return 0
