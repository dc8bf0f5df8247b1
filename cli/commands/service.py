"""`rockwalk service NAME --config CONFIG`: run one service (the container entry point)."""

from __future__ import annotations

from cli.common import CliError


def register(sub) -> None:
    p = sub.add_parser("service", help="run one service of a deployment in this process")
    p.add_argument("name", help="the service's name in the deployment file ([services.NAME])")
    p.add_argument("--config", required=True, help="deployment TOML file")
    p.add_argument("--check", action="store_true",
                   help="only validate the deployment file and the service's section; exit 0 "
                        "if it would start")
    p.set_defaults(func=run)


def run(args) -> int:
    from services.config import ConfigError
    from services.run import run_service

    try:
        if args.check:
            from services.config import load_deployment
            from services.run import service_class

            svc = load_deployment(args.config).service(args.name)
            service_class(svc.kind)
            print(f"{args.config}: service '{args.name}' ({svc.kind}"
                  f"{', ' + svc.robot_type if svc.robot_type else ''}) is valid")
            return 0
        return run_service(args.config, args.name)
    except (ConfigError, ConnectionError) as e:
        raise CliError(str(e)) from None
