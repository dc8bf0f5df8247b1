"""`rockwalk launch CONFIG`: start the services of a deployment as supervised processes."""

from __future__ import annotations

from cli.common import CliError


def register(sub) -> None:
    p = sub.add_parser("launch", help="run a deployment's services, supervised, one log stream")
    p.add_argument("config", help="deployment TOML file (docker/config/field-*.toml; a SITL one "
                                  "from `rockwalk sitl --print-config`)")
    p.add_argument("--router", help="override the router endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--run-dir", help="directory for the log and sim robot state (default .)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="start only these services")
    p.set_defaults(func=run)


def run(args) -> int:
    from services.config import ConfigError, load_deployment
    from services.launcher import Launcher

    env = {}
    if args.router:
        env["RW_ROUTER"] = args.router
    if args.run_dir:
        from pathlib import Path

        Path(args.run_dir).mkdir(parents=True, exist_ok=True)
        env["RW_RUN_DIR"] = str(Path(args.run_dir).resolve())
    import os

    os.environ.update(env)
    try:
        dep = load_deployment(args.config)
    except ConfigError as e:
        raise CliError(str(e)) from None
    if args.only:
        for n in args.only:
            if n not in dep.services:
                raise CliError(f"no service '{n}' in {args.config}")
    return Launcher(args.config, dep, env=env, only=args.only).run_forever()
