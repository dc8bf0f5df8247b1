"""`rockwalk service NAME --config CONFIG`: run one service (the container entry point)."""

from __future__ import annotations

from cli.common import CliError, add_json_flag, emit

KEYS = ("config", "service", "kind", "backend", "robot_type", "robot_id", "valid")


def register(sub) -> None:
    p = sub.add_parser("service", help="run one service of a deployment in this process")
    p.add_argument("name", metavar="NAME",
                   help="the service's name in the deployment file ([services.NAME])")
    p.add_argument("--config", required=True, metavar="CONFIG", help="deployment TOML file")
    p.add_argument("--check", action="store_true",
                   help="only validate the whole deployment file (every section) and that "
                        "NAME is in it; exit 0 if the service would start")
    add_json_flag(p, KEYS, note="; with --check")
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
            if args.json:
                emit({"config": str(args.config), "service": args.name, "kind": svc.kind,
                      "backend": svc.backend, "robot_type": svc.robot_type,
                      "robot_id": svc.robot_id, "valid": True}, True)
            else:
                print(f"{args.config}: service '{args.name}' ({svc.kind}"
                      f"{', ' + svc.robot_type if svc.robot_type else ''}) is valid")
            return 0
        return run_service(args.config, args.name)
    except (ConfigError, ConnectionError) as e:
        raise CliError(str(e)) from None
