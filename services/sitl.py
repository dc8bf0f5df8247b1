"""A deployment in SITL: the field file as it is, its hardware endpoints swapped for the world.

One deployment file per setting is the truth (docker/config/field-<setting>.toml): gait, flight
plan, estimator, priorities, robot ids, limits. `sitl_deployment` turns it into the file a SITL
run launches by replacing each hardware endpoint with its emulator on loopback, and nothing
else:

- the site's router (`[bus].router`): an embedded router on a free loopback port (a `router`
  service is added);
- each robot's endpoint, as its robot type says (`Robot.sitl_endpoint`: a PX4 vehicle's MAVLink
  connection, a UR arm's controller host): its device emulator in the world;
- a mocap service's system: the world's mocap system (`system = "sitl"`, on a loopback port);
- an IMU service's CAN interface: the world's IMU node on a socketcand link on loopback;
- and the world itself (a `sim` service) from the setting's world file (sim/worlds/<setting>.toml:
  the DAE, the sensor models, the emulated vehicles' physics), which holds only the world's keys;
- the live server (a `viz` service, Foxglove's WebSocket protocol): the deployment's own, if it
  has one, listens on loopback; `rockwalk sitl --live` adds one (or sets the port of its own).

Every change is a `Substitution`, printed by `rockwalk sitl` and written to its report; a test
checks, for every field file, that undoing them gives the field file back. `robot_type = "sim"`
(`rockwalk sitl --robot-type sim`) is one more, explicit substitution: every robot becomes the
emulator-free robot model of the world file.
"""

from __future__ import annotations

import copy
import os
import socket
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner.settings import SETTINGS  # noqa: F401 - re-exported: the settings SITL runs
from services.sched import PriorityError, parse_priority

ROOT = Path(__file__).resolve().parent.parent
WORLD_DIR = ROOT / "sim" / "worlds"
ADDED = ("router", "sim")  # the services SITL adds: the site router and the world


def field_dir() -> Path:
    """Where the field deployment files are: $RW_CONFIG_DIR, else the repository's
    docker/config (the image copies them to /etc/rockwalk and sets RW_CONFIG_DIR)."""
    return Path(os.environ.get("RW_CONFIG_DIR") or ROOT / "docker" / "config")


def field_file(setting: str) -> Path:
    return field_dir() / f"field-{setting}.toml"


def world_file(setting: str) -> Path:
    return WORLD_DIR / f"{setting}.toml"


class SitlError(ValueError):
    """A deployment SITL cannot run; the message says what to fix."""


@dataclass(frozen=True)
class Substitution:
    """One change SITL made to the deployment: the dotted key, what it was (None: added), what
    it is now, and why."""

    key: str
    was: Any
    now: Any
    why: str

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "was": self.was, "now": self.now, "why": self.why}

    def line(self) -> str:
        was = "(added)" if self.was is None else _short(self.was)
        return f"{self.key}: {was} -> {_short(self.now)} ({self.why})"


def _short(v: Any) -> str:
    s = str(v)
    return s if len(s) <= 60 else s[:57] + "..."


class FreePorts:
    """Free loopback ports, each handed out once per run."""

    def __init__(self) -> None:
        self._given: set[tuple[str, int]] = set()
        self._held: list[socket.socket] = []

    def __call__(self, kind: str) -> int:
        st = socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM
        for _ in range(50):
            s = socket.socket(socket.AF_INET, st)
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
            s.close()
            if (kind, port) not in self._given:
                self._given.add((kind, port))
                return port
        raise SitlError(f"no free {kind} port on 127.0.0.1")


def load_toml(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise SitlError(f"{what} {path} does not exist")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SitlError(f"{path}: not valid TOML: {e}") from None


def _set(raw: dict[str, Any], key: str, value: Any, subs: list[Substitution], why: str) -> None:
    """Set the dotted key in raw (tables made as needed) and record it."""
    parts = key.split(".")
    d = raw
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    was = d.get(parts[-1])
    d[parts[-1]] = value
    subs.append(Substitution(key, copy.deepcopy(was), copy.deepcopy(value), why))


def _below_chain(prio: str, services: dict[str, Any]) -> str:
    """The world's `priority` from its world file, refused unless the whole realtime chain
    preempts it (a world at the chain's level would delay it)."""
    try:
        p = parse_priority(prio, "sim")
    except PriorityError as e:
        raise SitlError(f"world.priority: {e}") from None
    if p.policy == "realtime":
        chain = [parse_priority(str(s.get("priority", "")), str(s.get("kind", ""))).level
                 for s in services.values()
                 if str(s.get("priority", "")).startswith("realtime")]
        if chain and p.level >= min(chain):
            raise SitlError(f"world.priority {prio}: must be below the realtime chain's "
                            f"level {min(chain)}")
    return str(p)


def sitl_deployment(field: dict[str, Any], world: dict[str, Any], ports: Callable[[str], int],
                    robot_type: str | None = None, live_port: int | None = None
                    ) -> tuple[dict[str, Any], list[Substitution]]:
    """The SITL deployment of a field deployment (parsed TOML), with the world file's
    `[world]` table, and every substitution made. `live_port`: run the live server on
    127.0.0.1 at this port (0: a free one; `rockwalk sitl --live`); None: only the
    deployment's own live server, if it has one, on loopback."""
    from firmware_bridge.robot import RobotError, robot_class

    if "world" not in world:
        raise SitlError("the world file has no [world] table")
    out = copy.deepcopy(field)
    subs: list[Substitution] = []
    services: dict[str, Any] = out.setdefault("services", {})
    for name in ADDED:
        if name in services:
            raise SitlError(f"the deployment already has a service '{name}': a field file "
                            "runs no world and no embedded router (SITL adds them)")
    realtime = any(str(s.get("priority", "")).startswith("realtime")
                   for s in services.values())
    router = f"tcp/127.0.0.1:{ports('tcp')}"
    _set(out, "bus.router", router, subs, "the site router: an embedded router on loopback")
    for k in ("tls", "users_file"):
        if out.get("bus", {}).get(k):
            raise SitlError(f"bus.{k}: SITL runs an embedded router without TLS or a users "
                            "file; give a deployment without them")
    router_svc = {"kind": "router", **({"priority": "realtime"} if realtime else {})}
    _set(out, "services.router", router_svc, subs, "the embedded router")
    wp = world["world"]
    emulators = dict(wp.get("emulators", {}))
    index: dict[str, int] = {}
    for name, s in services.items():
        if name in ADDED:
            continue
        kind = s.get("kind")
        params = s.get("params", {})
        if kind == "robot":
            rtype = str(s.get("robot_type", ""))
            if robot_type == "sim" and rtype != "sim":
                _set(out, f"services.{name}.robot_type", "sim", subs,
                     "--robot-type sim: the emulator-free robot model")
                _set(out, f"services.{name}.params.backend", dict(emulators.get("sim", {})),
                     subs, "the sim robot's lag and latency (world file)")
                continue
            try:
                cls = robot_class(rtype)
            except RobotError as e:
                raise SitlError(f"services.{name}.robot_type: {e}") from None
            i = index.get(rtype, 0)
            index[rtype] = i + 1
            backend = params.get("backend", {})
            for k, v in cls.sitl_endpoint(backend, i, ports).items():
                _set(out, f"services.{name}.params.backend.{k}", v, subs,
                     f"the {cls.emulator or rtype} emulator of {s.get('robot_id', name)}")
        elif kind == "mocap":
            _set(out, f"services.{name}.params.system", "sitl", subs,
                 "the world's mocap system")
            _set(out, f"services.{name}.params.hostname", f"127.0.0.1:{ports('tcp')}", subs,
                 "the world's mocap system on loopback")
        elif kind == "imu":
            _set(out, f"services.{name}.params.interface", "socketcand", subs,
                 "the world's IMU node on a socketcand CAN link")
            _set(out, f"services.{name}.params.options",
                 {"host": "127.0.0.1", "port": ports("tcp")}, subs,
                 "the world's IMU node on loopback")
    params = copy.deepcopy(wp)
    prio = params.pop("priority", None)
    sim = {"kind": "sim", "backend": "dae", "params": params}
    if realtime and prio:  # the world file's class for it: below the chain (checked)
        sim["priority"] = _below_chain(str(prio), services)
    _set(out, "services.sim", sim, subs, "the world: the 3D DAE and the device emulators")
    _live(out, subs, live_port)
    # the router and the world first: the launcher starts services in file order
    out["services"] = {k: services[k] for k in (*ADDED, *[n for n in services
                                                         if n not in ADDED])}
    return out, subs


def _live(out: dict[str, Any], subs: list[Substitution], live_port: int | None) -> None:
    """The live server of a SITL run on loopback: the deployment's own (its host moved to
    127.0.0.1, its port to `live_port` when given), or, with `live_port` given and none in the
    deployment, one added on 127.0.0.1:live_port (0: a free port)."""
    services = out["services"]
    own = [n for n, s in services.items() if s.get("kind") == "viz"]
    for name in own:
        _set(out, f"services.{name}.params.host", "127.0.0.1", subs,
             "the live server on loopback")
        if live_port is not None:
            _set(out, f"services.{name}.params.port", live_port, subs, "its port (--live-port)")
    if live_port is not None and not own:
        _set(out, "services.viz", {"kind": "viz"}, subs,
             "--live: the live server (Foxglove's WebSocket protocol)")
        _set(out, "services.viz.params.host", "127.0.0.1", subs, "on loopback")
        _set(out, "services.viz.params.port", live_port, subs, "its port (--live-port)")


def undo(sitl: dict[str, Any], subs: list[Substitution]) -> dict[str, Any]:
    """The deployment before the substitutions (the check that SITL changed nothing else)."""
    out = copy.deepcopy(sitl)
    for s in reversed(subs):
        parts = s.key.split(".")
        d = out
        for p in parts[:-1]:
            d = d[p]
        if s.was is None:
            d.pop(parts[-1], None)
        else:
            d[parts[-1]] = copy.deepcopy(s.was)
    return out


def prune_empty(d: Any) -> Any:
    """d without empty tables (a params table SITL had to create is left empty by `undo`)."""
    if not isinstance(d, dict):
        return d
    out = {k: prune_empty(v) for k, v in d.items()}
    return {k: v for k, v in out.items() if v != {}}
