"""Run one service of a deployment in this process (the container entry point)."""

from __future__ import annotations

from services.base import ServiceBase, setup_logging
from services.config import ConfigError, load_deployment


def service_class(kind: str) -> type[ServiceBase]:
    if kind == "router":
        from services.router import RouterService as C
    elif kind == "sim":
        from services.sim import SimService as C
    elif kind == "estimator":
        from services.estimator import EstimatorService as C
    elif kind == "planner":
        from services.planner import PlannerService as C
    elif kind == "robot":
        from services.robot import RobotService as C
    elif kind == "logger":
        from services.logger import LoggerService as C
    elif kind == "mocap":
        from services.mocap import MocapService as C
    elif kind == "imu":
        from services.imu_bridge import ImuBridgeService as C
    elif kind == "viz":
        from services.viz import VizService as C
    else:
        raise ConfigError(f"no service of kind '{kind}'")
    return C


def run_service(config: str, name: str) -> int:
    dep = load_deployment(config)
    svc = dep.service(name)
    setup_logging(name)
    return service_class(svc.kind)(dep, svc).run()
