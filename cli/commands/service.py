"""`rockwalk service NAME --config CONFIG`: run one service (the container entry point)."""

from __future__ import annotations

from cli.common import CliError


def register(sub) -> None:
    p = sub.add_parser("service", help="run one service of a deployment in this process")
    p.add_argument("name", help="the service's name in the deployment file ([services.NAME])")
    p.add_argument("--config", required=True, help="deployment TOML file")
    p.set_defaults(func=run)


def run(args) -> int:
    from services.config import ConfigError
    from services.run import run_service

    try:
        return run_service(args.config, args.name)
    except (ConfigError, ConnectionError) as e:
        raise CliError(str(e)) from None
