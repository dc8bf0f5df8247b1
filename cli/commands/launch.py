"""`rockwalk launch CONFIG`: start the services of a deployment as supervised processes."""

from __future__ import annotations

from pathlib import Path

from cli.common import ENDPOINT, CliError


def register(sub) -> None:
    p = sub.add_parser("launch", help="run a deployment's services, supervised, one log stream",
                       description="Start every service of a deployment file as its own "
                       "process (the router first), restart any that exits, print their "
                       "output with the service's name; Ctrl-C (or SIGTERM) stops them in "
                       "order.")
    p.add_argument("config", metavar="CONFIG",
                   help="deployment TOML file (docker/config/field-*.toml; a SITL one "
                        "from `rockwalk sitl --print-config`)")
    p.add_argument("--router", metavar="ENDPOINT",
                   help="the router's endpoint tcp/HOST:PORT instead of the file's [bus] router")
    p.add_argument("--run-dir", default=".", metavar="DIR",
                   help="directory for the log and the sim robots' state (made if missing)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="start only these services")
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from services.config import ConfigError, load_deployment
    from services.launcher import Launcher

    env = {}
    if args.router:
        m = ENDPOINT.match(args.router)
        if not m or m.group(1) not in ("tcp", "tls") or not 1 <= int(m.group(3)) <= 65535:
            raise CliError(f"--router '{args.router}' is not an endpoint like "
                           "tcp/127.0.0.1:7447")
        env["RW_ROUTER"] = args.router
    run_dir = Path(args.run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise CliError(f"--run-dir {run_dir}: a file of that name exists; give a directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    env["RW_RUN_DIR"] = str(run_dir.resolve())
    os.environ.update(env)
    try:
        dep = load_deployment(args.config)
    except ConfigError as e:
        raise CliError(str(e)) from None
    if args.only:
        for n in args.only:
            if n not in dep.services:
                raise CliError(f"no service '{n}' in {args.config}; services: "
                               f"{', '.join(dep.services)}")
    launcher = Launcher(Path(args.config).resolve(), dep, env=env, only=args.only)
    try:
        return launcher.run_forever()
    except RuntimeError as e:  # the router did not open: its own lines above say why
        launcher.stop()
        raise CliError(f"{e}; see the router's lines above (is the port taken?)") from None
