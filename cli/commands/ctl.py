"""`rockwalk ctl start|stop|abort|reset|status|heading DEG|waypoint X,Y|circle R|alive`: operator
commands to the planner's queryables; prints what the planner answered."""

from __future__ import annotations

import math

from cli.common import CliError, Range, add_json_flag, connect, emit, number, parse_xy

COMMANDS = ("start", "stop", "abort", "reset", "status", "heading", "waypoint", "circle",
            "alive")
TIMEOUT = Range(0.0, 600.0, "s", hi_in=True)
ROUTER_HELP = ("the deployment's zenoh router, an endpoint tcp/HOST:PORT (default: $RW_ROUTER, "
               "else tcp/127.0.0.1:7447)")


def register(sub) -> None:
    p = sub.add_parser("ctl", help="operator control: talk to the running planner",
                       description="Send one command to the running planner (its queryables) "
                       "and print its answer; exit 1 if the planner refused it. start: walk; "
                       "stop: stop and raise upright; abort: hold C where it is; reset: back "
                       "to IDLE after an abort; status: the gait's state; heading DEG, "
                       "waypoint X,Y (m), circle R (m): guidance; alive: the services that "
                       "are up.")
    p.add_argument("cmd", choices=COMMANDS, metavar="COMMAND",
                   help=", ".join(COMMANDS))
    p.add_argument("value", nargs="?", metavar="VALUE",
                   help="heading: DEG (from world x); waypoint: X,Y (m); circle: R (m)")
    p.add_argument("--router", default=None, metavar="ENDPOINT", help=ROUTER_HELP)
    number(p, "--timeout", TIMEOUT, "how long to wait for the planner's answer", default=5.0)
    add_json_flag(p, note="the planner's answer as it is: ok, and error or the command's "
                  "fields; alive: the services up")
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
    from services.bus import Bus, call
    from services.messages import Keys

    payload = _args(args.cmd, args.value)
    session = connect(args.router)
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
