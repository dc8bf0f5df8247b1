"""One TOML file per deployment: the object, the setting, the bus, and per service its kind,
backend or robot type and parameters. Validated on load, every section against its schema
(keys, types, limits); an error names the file, the section and the key, with the closest
allowed key when there is one ("did you mean 'amplitude'?").

    [deployment]  name, setting, object, team (options of planner.allocation.team_for_setting)
    [bus]         router = "tcp/127.0.0.1:7447"
    [gait]        planner.gait.GaitConfig's fields (and its validate())
    [services.<name>]  kind = router|sim|estimator|planner|robot|logger|mocap|imu|viz, backend,
                       robot_type,
                       robot_id, restart, [services.<name>.params] (checked per kind; the
                       planner's flight, the estimator's config and the sim's imu and mocap
                       against their dataclasses; a robot's backend table is the backend's)

The router endpoint may be overridden by the environment (RW_ROUTER) and the run directory
(where the logger and sim robots write) by RW_RUN_DIR, so tests and `rockwalk sitl` can run on
a free port without editing the file.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import msgspec

from services.bus import DEFAULT_ROUTER, BusConfig
from services.sched import PriorityError, parse_priority

KINDS = ("router", "sim", "estimator", "planner", "robot", "logger", "mocap", "imu", "viz")


class ConfigError(ValueError):
    """A deployment file that cannot run; the message names the file and the field."""


class _S(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    pass


class DeploymentSection(_S):
    name: str = "rockwalk"
    setting: str = "single-arm-caging"
    object: str = "large-steel"
    team: dict[str, Any] = msgspec.field(default_factory=dict)


class BusSection(_S):
    """router: the router's endpoint; mode: how the services join (client: every message via
    the router; peer: they find each other through the router (gossip) and then talk directly,
    one hop less per arrow, listening on 127.0.0.1 only)."""

    router: str = DEFAULT_ROUTER
    mode: str = "client"
    # access control on the embedded router (services/acl.py): role -> usernames, and the
    # router's user:password dictionary; each service's own identity comes from the
    # environment (RW_ZENOH_USER, RW_ZENOH_PASSWORD) so no secret sits in the file
    acl_users: dict[str, list[str]] = msgspec.field(default_factory=dict)
    users_file: str = ""
    tls: dict[str, Any] = msgspec.field(default_factory=dict)


class RouterParams(_S):
    pass


class SimParams(_S):
    """The SITL world (services/sitl.py adds it from the setting's world file). world: dae (the
    3D DAE at rate_hz in real time). Rolling resistance: c_spin (N m s), or c_spin < 0 to
    calibrate it so a free step loses `loss` of the oscillation energy (as sim/closedloop does).
    The emulated sensors stand in for the deployment's sensor services: its IMU node on CAN
    (`imu`: sim.sensors.ImuSpec) and its mocap system (`mocap`: sim.sensors.MocapSpec of the
    object's rigid body); sensors = ideal makes them noise-free. `emulators`: per emulator
    (robot type), the emulated hardware's physics (px4: sim.px4_emulator.MultirotorParams;
    sim: the emulator-free robot's config for `--robot-type sim`)."""

    world: str = "dae"
    rate_hz: float = 1000.0
    tick_hz: float = 200.0
    max_lag_s: float = 0.2
    truth_hz: float = 100.0
    c_spin: float = -1.0
    loss: float = 0.04
    seed: int = 0
    sensors: str = "models"  # models: sim/sensors.py (noise, bias, latency); ideal: noise-free
    imu: dict[str, Any] = msgspec.field(default_factory=dict)    # sim.sensors.ImuSpec fields
    mocap: dict[str, Any] = msgspec.field(default_factory=dict)  # sim.sensors.MocapSpec fields
    emulators: dict[str, dict[str, Any]] = msgspec.field(default_factory=dict)
    robot_stale_s: float = 0.1
    fall_nutation_deg: float = 80.0
    # robots of type sim on cables: rigid (rods, taut: the model of `rockwalk simulate`) or
    # slack (C anywhere within the cables' reach, nearest to where the object puts it)
    cables: str = "rigid"


class EstimatorParams(_S):
    """backend: truth (pass-through of the sim's ground truth, SITL only) or filter
    (estimator.ObjectEstimator on IMU + mocap)."""

    rate_hz: float = 200.0
    stale_s: float = 0.2
    config: dict[str, Any] = msgspec.field(default_factory=dict)  # estimator EstimatorConfig


class PlannerParams(_S):
    """deadline_s: validity of a setpoint; max_state_age_s: an object state older than this on
    arrival is not acted on; stale_s: no fresh state for this long -> abort to a hold."""

    deadline_s: float = 0.05
    max_state_age_s: float = 0.2
    stale_s: float = 0.5
    status_hz: float = 5.0
    autostart: bool = False
    flight: dict[str, Any] = msgspec.field(default_factory=dict)  # planner.flight.FlightConfig


class RobotParams(_S):
    """The robot service's watchdog and limits, and the backend's own parameters (`backend`
    table, passed to the Robot constructor as its config)."""

    rate_hz: float = 200.0
    hold_after_s: float = 0.3
    finish_after_s: float = 3.0
    fence_min: list[float] = msgspec.field(default_factory=lambda: [-50.0, -50.0, 0.0])
    fence_max: list[float] = msgspec.field(default_factory=lambda: [50.0, 50.0, 10.0])
    max_speed: float = 3.0
    max_accel: float = 0.0  # m/s^2, a setpoint's acceleration beyond it is refused; 0: none
    # a robot measured this far (m) outside its fence is finished (a vehicle lands, an arm
    # stops) and ignores setpoints: whatever drove it out is upstream of the fence's checks
    fence_breach_m: float = 0.5
    backend: dict[str, Any] = msgspec.field(default_factory=dict)


class LoggerParams(_S):
    out: str = "run.mcap"
    chunk_kb: int = 256
    rotate_mb: float = 1024.0
    flush_s: float = 0.5
    viz_hz: float = 20.0


class MocapParams(_S):
    """The real mocap bridge (firmware_bridge/mocap.py): system vicon | optitrack | qualisys |
    vrpn | ... (mock for tests), hostname, bodies to publish, latency_s of the system."""

    system: str = "mock"
    hostname: str = ""
    bodies: list[str] = msgspec.field(default_factory=list)
    latency_s: float = 0.0
    gap_s: float = 0.1
    reconnect_initial_s: float = 0.2
    reconnect_max_s: float = 5.0
    extra: dict[str, str] = msgspec.field(default_factory=dict)


class ImuParams(_S):
    """The object's IMU node on CAN (firmware_bridge/imu_can.py): python-can interface and
    channel (socketcan can0 in the field), node id, nominal rate, options for the interface."""

    sensor_id: str = "object"
    interface: str = "socketcan"
    channel: str = "can0"
    node_id: int = 0
    rate_hz: float = 200.0
    stale_after_s: float = 0.1
    options: dict[str, Any] = msgspec.field(default_factory=dict)


class VizParams(_S):
    """The live server (services/viz.py): Foxglove's WebSocket protocol on host:port (port 0:
    any free one), the scene and the state topics of the log at rate_hz (the latest message of
    each topic per frame; older ones are dropped, never queued), at most `backlog` messages
    buffered per client (the oldest dropped first); the operator's commands as Foxglove
    services, each a query on the planner's queryables answered within command_timeout_s."""

    host: str = "127.0.0.1"
    port: int = 8765
    rate_hz: float = 20.0
    backlog: int = 256
    command_timeout_s: float = 3.0


PARAMS: dict[str, type[_S]] = {
    "router": RouterParams, "sim": SimParams, "estimator": EstimatorParams,
    "planner": PlannerParams, "robot": RobotParams, "logger": LoggerParams,
    "mocap": MocapParams, "imu": ImuParams, "viz": VizParams,
}
BACKENDS: dict[str, tuple[str, ...]] = {
    "router": ("embedded",), "sim": ("dae",), "estimator": ("truth", "filter"),
    "planner": ("gait",), "robot": ("",), "logger": ("mcap",),
    "mocap": ("motioncapture",), "imu": ("can",), "viz": ("foxglove",),
}


class ServiceSection(_S):
    kind: str
    backend: str = ""
    robot_type: str = ""
    robot_id: str = ""
    restart: bool = True
    priority: str = ""  # services/sched.py: realtime[:N] | high[:N] | normal | background[:N]
    params: dict[str, Any] = msgspec.field(default_factory=dict)


class Service:
    """One validated service entry."""

    def __init__(self, name: str, sec: ServiceSection, params: Any) -> None:
        self.name = name
        self.kind = sec.kind
        self.backend = sec.backend
        self.robot_type = sec.robot_type
        self.robot_id = sec.robot_id
        self.restart = sec.restart
        self.priority = parse_priority(sec.priority, sec.kind)
        self.params = params


class Deployment:
    """A validated deployment file."""

    def __init__(self, path: Path, deployment: DeploymentSection, bus: BusSection,
                 gait: dict[str, Any], services: dict[str, Service]) -> None:
        self.path = path
        self.deployment = deployment
        self.bus_section = bus
        self.gait = gait
        self.services = services

    @property
    def router(self) -> str:
        return os.environ.get("RW_ROUTER") or self.bus_section.router

    def bus(self, mode: str | None = None) -> BusConfig:
        mode = mode or self.bus_section.mode
        sec = self.bus_section
        tls = dict(sec.tls) or None
        if mode == "router":
            acl = None
            usrpwd = None
            if sec.acl_users:
                from services.acl import access_control

                acl = access_control(sec.acl_users, cert_common_names=tls is not None)
            if sec.users_file:
                usrpwd = {"dictionary_file": str(self._resolve(sec.users_file))}
            return BusConfig(mode="router", connect=[], listen=[self.router], usrpwd=usrpwd,
                             access_control=acl, tls=tls)
        user = os.environ.get("RW_ZENOH_USER")
        usrpwd = ({"user": user, "password": os.environ.get("RW_ZENOH_PASSWORD", "")}
                  if user else None)
        if mode == "peer":
            return BusConfig(mode="peer", connect=[self.router], listen=["tcp/127.0.0.1:0"],
                             usrpwd=usrpwd, tls=tls)
        return BusConfig(mode=mode, connect=[self.router], usrpwd=usrpwd, tls=tls)

    def _resolve(self, p: str) -> Path:
        """A path in the deployment file, relative to the file's folder."""
        q = Path(p)
        return q if q.is_absolute() else self.path.parent / q

    @property
    def run_dir(self) -> Path:
        return Path(os.environ.get("RW_RUN_DIR") or ".")

    def robots(self) -> list[Service]:
        return [s for s in self.services.values() if s.kind == "robot"]

    def service(self, name: str) -> Service:
        try:
            return self.services[name]
        except KeyError:
            raise ConfigError(
                f"{self.path}: no service '{name}'; services: {', '.join(self.services)}"
            ) from None

    def load_object(self):
        from dynamics.object import ObjectError, load_object

        try:
            return load_object(self.deployment.object)
        except ObjectError as e:
            raise ConfigError(f"{self.path}: deployment.object: {e}") from None

    def gait_config(self):
        """planner.gait.GaitConfig from the [gait] table (ConfigError names a bad field)."""
        from planner.gait import GaitConfig

        try:
            cfg = GaitConfig(**self.gait)
            cfg.validate()
        except TypeError as e:
            raise ConfigError(f"{self.path}: gait: {e}") from None
        except ValueError as e:
            raise ConfigError(f"{self.path}: gait.{e}") from None
        return cfg

    @property
    def nutation(self) -> float:
        """The walking nutation (rad): the gait's target, which shapes a cable formation."""
        return math.radians(self.gait_config().nutation)

    @property
    def upright(self) -> float:
        """The start pose's nutation (rad): the gait starts from the upright object."""
        return math.radians(self.gait_config().upright)


def _close(key: str, allowed: list[str]) -> str:
    """' (did you mean 'x'?)' for the allowed key nearest to a misspelled one, else ''."""
    near = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    return f" (did you mean '{near[0]}'?)" if near else ""


def _check_keys(data: Any, allowed: list[str], where: str) -> None:
    """ConfigError naming the file, the section and the first key the schema does not have.
    `where` is 'FILE: section'."""
    if not isinstance(data, dict):
        return
    for key in data:
        if key not in allowed:
            path, _, section = where.rpartition(": ")
            hint = _close(key, allowed) or f"; its keys: {', '.join(allowed)}"
            raise ConfigError(f"{path}: [{section}] has no key '{key}'{hint}")


def _msgspec_error(e: msgspec.ValidationError, where: str) -> ConfigError:
    """'Expected `float`, got `str` - at `$.rate_hz`' -> 'FILE: section.rate_hz: expected ...'."""
    msg, _, at = str(e).partition(" - at `$")
    sub = at.rstrip("`")
    return ConfigError(f"{where}{sub}: {msg[:1].lower()}{msg[1:]}")


def _convert(data: Any, t: type, where: str) -> Any:
    if isinstance(data, dict) and isinstance(t, type) and issubclass(t, msgspec.Struct):
        _check_keys(data, [f.encode_name for f in msgspec.structs.fields(t)], where)
    try:
        return msgspec.convert(data, t)
    except msgspec.ValidationError as e:
        raise _msgspec_error(e, where) from None


def _check_dataclass(data: Any, cls: type, where: str) -> Any:
    """Validate a table against a dataclass of the code (GaitConfig, FlightConfig, ...): its
    keys, their types, and the class's own validate(); returns the instance."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    _check_keys(data, names, where)
    try:
        obj = msgspec.convert(data, cls)
        if hasattr(obj, "validate"):
            obj.validate()
    except msgspec.ValidationError as e:
        raise _msgspec_error(e, where) from None
    except (ValueError, TypeError) as e:  # validate(): "amplitude must be in ..."
        first = str(e).split(" ", 1)[0]
        raise ConfigError(f"{where}.{e}" if first in names else f"{where}: {e}") from None
    return obj


class TeamSection(_S):
    """[deployment].team: the options of planner.allocation.team_for_setting (TEAM_OPTIONS)."""

    angle_deg: float | None = None
    lengths: list[float] | None = None
    n_robots: int | None = None
    kinds: list[str] | None = None
    ids: list[str] | None = None
    offset: list[float] | None = None
    tilt_deg: float | None = None
    t_min: float | None = None
    t_max: float | None = None


def _check_nested(path: Path, dep: DeploymentSection, gait: dict[str, Any],
                  services: dict[str, Service]) -> None:
    """The tables inside sections that the code reads into its own dataclasses: [gait]
    (planner.gait.GaitConfig), deployment.team, the planner's flight, the estimator's config,
    the sim's imu and mocap sensor models."""
    from planner.gait import GaitConfig

    _check_dataclass(gait, GaitConfig, f"{path}: gait")
    _convert(dep.team, TeamSection, f"{path}: deployment.team")
    for s in services.values():
        where = f"{path}: services.{s.name}.params"
        if s.kind == "planner" and s.params.flight:
            from planner.flight import FlightConfig

            _check_dataclass(s.params.flight, FlightConfig, f"{where}.flight")
        elif s.kind == "estimator" and s.params.config:
            from estimator.filter import EstimatorConfig

            _check_dataclass(s.params.config, EstimatorConfig, f"{where}.config")
        elif s.kind == "sim":
            from sim.sensors import ImuSpec, MocapSpec

            if s.params.imu:
                _check_dataclass(s.params.imu, ImuSpec, f"{where}.imu")
            if s.params.mocap:
                _check_dataclass(s.params.mocap, MocapSpec, f"{where}.mocap")
            for kind, table in s.params.emulators.items():  # the emulated hardware's physics
                if kind == "px4":
                    from sim.px4_emulator import MultirotorParams

                    _check_dataclass(table, MultirotorParams, f"{where}.emulators.px4")
                elif kind == "sim":
                    from firmware_bridge.robot import COMMON_KEYS, robot_class

                    _check_keys(table, sorted(robot_class("sim").config_keys | COMMON_KEYS),
                                f"{where}.emulators.sim")
                else:
                    raise ConfigError(f"{where}.emulators: no emulated physics for '{kind}' "
                                      "(px4 or sim)")
        elif s.kind == "robot":  # the backend table: the keys its robot type reads
            from firmware_bridge.robot import COMMON_KEYS, robot_class

            cls = robot_class(s.robot_type)
            _check_keys(dict(s.params.backend), sorted(cls.config_keys | COMMON_KEYS),
                        f"{where}.backend")
        elif s.kind == "imu":  # the bridge's own checks (a python-can interface, node id)
            from firmware_bridge.imu_can import BridgeConfig

            p = s.params
            try:
                BridgeConfig(interface=p.interface, channel=p.channel, node_id=p.node_id,
                             rate_hz=p.rate_hz, stale_after_s=p.stale_after_s)
            except ValueError as e:
                raise ConfigError(f"{where}: {e}") from None


def _check_viz(p: VizParams, where: str) -> None:
    """The live server's limits: a host, a TCP port, a frame rate the tick loop can keep."""
    if not p.host.strip():
        raise ConfigError(f"{where}.host: empty; give an address to listen on (127.0.0.1)")
    if not 0 <= p.port <= 65535:
        raise ConfigError(f"{where}.port: {p.port} is not a TCP port (0-65535; 0: any free one)")
    if not (math.isfinite(p.rate_hz) and 0.0 < p.rate_hz <= 100.0):
        raise ConfigError(f"{where}.rate_hz: {p.rate_hz} must be in (0, 100] Hz")
    if not 1 <= p.backlog <= 100_000:
        raise ConfigError(f"{where}.backlog: {p.backlog} must be in 1..100000 messages")
    if not (math.isfinite(p.command_timeout_s) and 0.0 < p.command_timeout_s <= 60.0):
        raise ConfigError(f"{where}.command_timeout_s: {p.command_timeout_s} must be in "
                          "(0, 60] s")


def load_deployment(path: str | Path) -> Deployment:
    """Read and validate a deployment TOML file."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"deployment file {path} is a directory; give a .toml file")
    if not path.is_file():
        raise ConfigError(f"deployment file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot be read: {getattr(e, 'strerror', None) or e}") from None
    tables = ["deployment", "bus", "gait", "services"]
    for key in raw:
        if key not in tables:
            raise ConfigError(f"{path}: unknown top-level table [{key}]{_close(key, tables)}; "
                              "expected deployment, bus, gait, services")
    dep = _convert(raw.get("deployment", {}), DeploymentSection, f"{path}: deployment")
    bus = _convert(raw.get("bus", {}), BusSection, f"{path}: bus")
    if bus.mode not in ("client", "peer"):
        raise ConfigError(f"{path}: bus.mode must be client or peer, got '{bus.mode}'")
    if not bus.router.startswith(("tcp/", "tls/")):
        raise ConfigError(f"{path}: bus.router must be an explicit tcp/HOST:PORT (or tls/) "
                          f"endpoint, got '{bus.router}'")
    if bus.acl_users:
        from services.acl import PUBLISH

        bad = sorted(set(bus.acl_users) - set(PUBLISH))
        if bad:
            raise ConfigError(f"{path}: bus.acl_users: unknown role(s) {', '.join(bad)}; "
                              f"roles: {', '.join(PUBLISH)}")
    services: dict[str, Service] = {}
    for name, sraw in (raw.get("services") or {}).items():
        where = f"{path}: services.{name}"
        sec = _convert(sraw, ServiceSection, where)
        if sec.kind not in KINDS:
            raise ConfigError(f"{where}.kind: '{sec.kind}' is not one of {', '.join(KINDS)}"
                              f"{_close(sec.kind, list(KINDS))}")
        if sec.kind != "robot":
            sec.backend = sec.backend or BACKENDS[sec.kind][0]
            if sec.backend not in BACKENDS[sec.kind]:
                raise ConfigError(f"{where}.backend: '{sec.backend}' is not one of "
                                  f"{', '.join(BACKENDS[sec.kind])}"
                                  f"{_close(sec.backend, list(BACKENDS[sec.kind]))}")
        else:
            if not sec.robot_type:
                raise ConfigError(f"{where}.robot_type: required for a robot service")
            if not sec.robot_id:
                raise ConfigError(f"{where}.robot_id: required for a robot service")
            from firmware_bridge.robot import robot_types

            if sec.robot_type not in robot_types():
                raise ConfigError(f"{where}.robot_type: '{sec.robot_type}' is not one of "
                                  f"{', '.join(robot_types())}"
                                  f"{_close(sec.robot_type, robot_types())}")
        params = _convert(sec.params, PARAMS[sec.kind], f"{where}.params")
        if sec.kind == "sim" and params.cables not in ("rigid", "slack"):
            raise ConfigError(f"{where}.params.cables: '{params.cables}' is not rigid or slack")
        if sec.kind == "viz":
            _check_viz(params, f"{where}.params")
        try:
            parse_priority(sec.priority, sec.kind)
        except PriorityError as e:
            raise ConfigError(f"{where}.priority: {e}") from None
        services[name] = Service(name, sec, params)
    if not services:
        raise ConfigError(f"{path}: no [services.*] tables")
    ids = [s.robot_id for s in services.values() if s.kind == "robot"]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{path}: two robot services share a robot_id: {ids}")
    gait = raw.get("gait") or {}
    _check_nested(path, dep, gait, services)
    return Deployment(path, dep, bus, dict(gait), services)
