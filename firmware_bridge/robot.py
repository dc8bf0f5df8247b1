"""The robot role: one interface, backends registered by name and picked by config.

A robot holds the control point C (caging) or one cable anchor. The robot service turns the
planner's setpoints into the firmware's language through a backend of this interface; the type
of each robot (`sim`, `px4`, `ur`, ...) is a config value. A new robot type is a new module in
`firmware_bridge/robots/` that decorates its class with `@register("name")`.
"""

from __future__ import annotations

import importlib
import math
import pkgutil
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class RobotError(RuntimeError):
    """A robot refused or failed a request; the message says what to fix."""


class SetpointRejected(RobotError):
    """A setpoint that must never reach the firmware (NaN, outside the geofence, too fast)."""


@dataclass
class Setpoint:
    """A position target in the world frame with velocity/acceleration feed-forward.

    t_meas: monotonic time of the measurement the setpoint was computed from;
    deadline: monotonic time after which it must not be executed."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t_meas: float = 0.0
    deadline: float = math.inf


@dataclass
class RobotState:
    """What a robot reports: where its attachment point (TCP, vehicle + offset) is."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    mode: str = ""
    ok: bool = True
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class Limits:
    """Geofence (axis-aligned box, world frame), speed and acceleration limits of one robot
    (a setpoint's acceleration is the firmware's feed-forward: beyond what the robot can make
    it is a fault upstream, never a command)."""

    fence_min: np.ndarray = field(default_factory=lambda: np.full(3, -np.inf))
    fence_max: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    max_speed: float = math.inf
    max_accel: float = math.inf

    def check(self, sp: Setpoint) -> None:
        """Raise SetpointRejected unless the setpoint is finite, inside the fence and the speed
        limit."""
        for name in ("position", "velocity", "acceleration"):
            v = np.asarray(getattr(sp, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise SetpointRejected(f"setpoint {name} is not a finite 3-vector: {v!r}")
        p = np.asarray(sp.position, dtype=float)
        if np.any(p < self.fence_min) or np.any(p > self.fence_max):
            raise SetpointRejected(
                f"setpoint {p.round(3).tolist()} is outside the geofence "
                f"{self.fence_min.tolist()}..{self.fence_max.tolist()}"
            )
        speed = float(np.linalg.norm(sp.velocity))
        if speed > self.max_speed:
            raise SetpointRejected(f"setpoint speed {speed:.3f} m/s exceeds {self.max_speed} m/s")
        accel = float(np.linalg.norm(sp.acceleration))
        if accel > self.max_accel:
            raise SetpointRejected(f"setpoint acceleration {accel:.1f} m/s^2 exceeds "
                                   f"{self.max_accel:g} m/s^2")

    def outside(self, position: np.ndarray) -> float:
        """How far (m) a measured position lies outside the fence: 0 inside it, inf when the
        position is not a finite 3-vector."""
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return math.inf
        excess = np.maximum(self.fence_min - p, 0.0) + np.maximum(p - self.fence_max, 0.0)
        return float(np.linalg.norm(np.nan_to_num(excess, posinf=0.0)))


def _limit_or_none(v: Any) -> float:
    """A limit from config: a positive number, else (absent, 0, negative) no limit."""
    x = float(v or 0.0)
    return x if x > 0 else math.inf


Ports = Callable[[str], int]  # ("udp" | "tcp") -> a free port on 127.0.0.1
# backend keys of every robot: its limits, and how long its service waits for it at start
COMMON_KEYS = frozenset({"fence_min", "fence_max", "max_speed", "max_accel",
                         "connect_timeout_s", "prepare_timeout_s"})


class Robot(ABC):
    """One robot. Methods are async because every real backend talks to firmware.

    A backend class also declares what the rest of the system asks about it (services, the
    planner and the SITL never test a type's name): `flies` (takes off and lands: landed or
    disarmed during the gait means down), `fixed_base` (an arm on a base: a workspace whose edge
    the gait must respect), `wants_mocap` (its service forwards the robot's mocap pose to it),
    `emulator` (the SITL device emulator that stands in for its hardware, "" for none) and
    `sitl_endpoint` (the config keys that point it at that emulator on loopback)."""

    type_name: str = ""
    flies: bool = False
    fixed_base: bool = False
    wants_mocap: bool = False
    emulator: str = ""
    # the keys of its backend table it reads (besides COMMON_KEYS): anything else is a typo
    config_keys: frozenset[str] = frozenset()

    @classmethod
    def sitl_endpoint(cls, config: Mapping[str, Any], index: int, ports: Ports
                      ) -> dict[str, Any]:
        """The backend config keys that replace its hardware endpoint in SITL (robot `index`
        of its type in the deployment; `ports` gives free loopback ports); {} for none."""
        del config, index, ports
        return {}

    def __init__(self, robot_id: str, config: Mapping[str, Any]) -> None:
        self.robot_id = robot_id
        self.config = dict(config)
        self.limits = Limits(
            fence_min=np.asarray(config.get("fence_min", [-np.inf] * 3), dtype=float),
            fence_max=np.asarray(config.get("fence_max", [np.inf] * 3), dtype=float),
            max_speed=float(config.get("max_speed", math.inf)),
            max_accel=_limit_or_none(config.get("max_accel")),
        )

    @abstractmethod
    async def connect(self) -> None:
        """Reach the firmware and wait until it is healthy."""

    @abstractmethod
    async def prepare(self, start: Setpoint) -> None:
        """Bring the robot to the start of the gait (take off, move to the start pose)."""

    @abstractmethod
    async def send(self, sp: Setpoint) -> None:
        """Execute one setpoint; call `self.limits.check(sp)` before anything reaches firmware."""

    @abstractmethod
    async def hold(self) -> None:
        """Stop where it is (arm: servo stop; quadrotor: position hold)."""

    @abstractmethod
    async def finish(self) -> None:
        """End of run or long silence: land and disarm, or stop the arm program."""

    @abstractmethod
    async def state(self) -> RobotState:
        """The latest measured state."""

    async def close(self) -> None:  # noqa: B027 - optional hook, most backends need nothing
        """Release connections."""


_REGISTRY: dict[str, type[Robot]] = {}


def register(name: str) -> Callable[[type[Robot]], type[Robot]]:
    """Class decorator: make a Robot backend available under `name`."""

    def deco(cls: type[Robot]) -> type[Robot]:
        cls.type_name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def _discover() -> None:
    import firmware_bridge.robots as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        importlib.import_module(f"firmware_bridge.robots.{info.name}")


def robot_types() -> list[str]:
    _discover()
    return sorted(_REGISTRY)


def robot_class(type_name: str) -> type[Robot]:
    """The backend class registered as `type_name` (its capabilities, without building one)."""
    _discover()
    try:
        return _REGISTRY[type_name]
    except KeyError:
        raise RobotError(
            f"unknown robot type '{type_name}'; available: {', '.join(sorted(_REGISTRY))}"
        ) from None


def create_robot(type_name: str, robot_id: str, config: Mapping[str, Any]) -> Robot:
    """The backend registered as `type_name`, built from its config section."""
    return robot_class(type_name)(robot_id, config)
