"""`rockwalk ctl start|stop|abort|reset|status|heading DEG|waypoint X,Y|circle R|alive`: operator
commands to the planner's queryables; prints what the planner answered."""

from __future__ import annotations

import math

from cli.common import CliError, add_json_flag, emit, parse_xy


def register(sub) -> None:
    p = sub.add_parser("ctl", help="operator control: talk to the running planner")
    p.add_argument("cmd", choices=["start", "stop", "abort", "reset", "status", "heading",
                                   "waypoint", "circle", "alive"])
    p.add_argument("value", nargs="?", help="heading: DEG; waypoint: X,Y (m); circle: R (m)")
    p.add_argument("--router", default=None,
                   help="router endpoint (default $RW_ROUTER or tcp/127.0.0.1:7447)")
    p.add_argument("--timeout", type=float, default=5.0)
    add_json_flag(p)
    p.set_defaults(func=run)


def _args(cmd: str, value: str | None) -> dict:
    if cmd in ("heading", "waypoint", "circle") and value is None:
        raise CliError(f"ctl {cmd} needs a value (heading DEG, waypoint X,Y, circle R)")
    if cmd == "heading":
        try:
            deg = float(value)
        except ValueError:
            raise CliError(f"heading must be a number of degrees, got '{value}'") from None
        if not math.isfinite(deg):
            raise CliError("heading must be finite")
        return {"deg": deg}
    if cmd == "waypoint":
        x, y = parse_xy(value)
        return {"x": x, "y": y}
    if cmd == "circle":
        try:
            r = float(value)
        except ValueError:
            raise CliError(f"circle radius must be a number (m), got '{value}'") from None
        if not r > 0:
            raise CliError("circle radius must be > 0")
        return {"radius": r}
    if value is not None:
        raise CliError(f"ctl {cmd} takes no value")
    return {}


def run(args) -> int:
    import os

    from services.bus import DEFAULT_ROUTER, Bus, BusConfig, call, open_session
    from services.messages import Keys

    router = args.router or os.environ.get("RW_ROUTER") or DEFAULT_ROUTER
    payload = _args(args.cmd, args.value)
    try:
        session = open_session(BusConfig(mode="client", connect=[router]), timeout=2.0)
    except ConnectionError as e:
        raise CliError(f"{e}; is `rockwalk launch` running?") from None
    try:
        if args.cmd == "alive":
            answer = {"alive": Bus(session).alive(timeout=args.timeout)}
        else:
            try:
                answer = call(session, Keys.ctl("planner", args.cmd), payload, args.timeout)
            except (TimeoutError, RuntimeError) as e:
                raise CliError(str(e)) from None
    finally:
        session.close()
    emit(answer, args.json, title=f"planner: {args.cmd}")
    return 0 if answer.get("ok", True) is not False else 1
