"""The real motion-capture bridge: rigid-body poses from Vicon, OptiTrack, Qualisys or VRPN.

Built on `motioncapture` (libmotioncapture's Python binding), whose systems are picked by name
with a string config, the same for every vendor; the system `sitl` is the SITL world's
emulated mocap system (sim/mocap_emulator.py) behind the same interface. This module only
reads frames and turns them into `MocapPose` samples with their capture timestamps; it does no
estimation. It handles what real mocap rooms do: a body that is lost (occluded: missing from
the frame, or NaN), frames that stop coming (a gap), and a server that restarts (the connection
is rebuilt with backoff).

The capture time of a frame is the reception time minus the system's configured latency, since
the binding exposes no per-frame timestamp.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

SYSTEMS = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "vrpn", "nokov",
           "motionanalysis", "fzmotion", "mock", "sitl")


class MocapError(RuntimeError):
    """A mocap configuration that cannot work; the message says what to fix."""


@dataclass
class MocapPose:
    """One rigid body in one frame (world frame, quaternion w, x, y, z)."""

    t: float
    body: str
    position: np.ndarray
    quat: np.ndarray
    frame: int


class _System(Protocol):
    rigidBodies: Mapping[str, Any]

    def waitForNextFrame(self) -> None: ...


Connector = Callable[[str, dict[str, str]], _System]


@dataclass
class _Quat:
    w: float
    x: float
    y: float
    z: float


@dataclass
class _Body:
    position: np.ndarray
    rotation: _Quat


class SitlMocap:
    """The SITL world's mocap system (sim/mocap_emulator.py) as a client sees a vendor's:
    `waitForNextFrame()` then `rigidBodies`. hostname "HOST:PORT"; one JSON line per frame."""

    def __init__(self, hostname: str, timeout_s: float = 2.0) -> None:
        host, _, port = hostname.rpartition(":")
        if not host or not port.isdigit():
            raise MocapError(f"mocap system 'sitl' needs hostname HOST:PORT, got '{hostname}'")
        self._sock = socket.create_connection((host, int(port)), timeout=timeout_s)
        self._file = self._sock.makefile("rb")
        self.rigidBodies: dict[str, _Body] = {}

    def waitForNextFrame(self) -> None:  # noqa: N802 - the vendor bindings' name
        line = self._file.readline()
        if not line:
            raise ConnectionError("the SITL mocap system closed the connection")
        try:
            bodies = json.loads(line)["bodies"]
            self.rigidBodies = {str(k): _Body(np.array(v[:3], float), _Quat(*map(float, v[3:7])))
                                for k, v in bodies.items()}
        except (ValueError, KeyError, TypeError, IndexError) as e:
            raise ValueError(f"malformed SITL mocap frame: {e}") from None


def _connect_motioncapture(system: str, cfg: dict[str, str]) -> _System:
    if system == "sitl":
        return SitlMocap(cfg.get("hostname", ""))
    import motioncapture

    return motioncapture.connect(system, cfg)


@dataclass
class MocapConfig:
    """Which system, where, and which bodies to publish."""

    system: str = "mock"
    hostname: str = ""
    bodies: list[str] = field(default_factory=list)
    latency_s: float = 0.0
    gap_s: float = 0.1
    reconnect_initial_s: float = 0.2
    reconnect_max_s: float = 5.0
    extra: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any]) -> MocapConfig:
        known = {"system", "hostname", "bodies", "latency_s", "gap_s", "reconnect_initial_s",
                 "reconnect_max_s", "extra"}
        unknown = sorted(set(m) - known)
        if unknown:
            raise MocapError(f"mocap config: unknown key(s) {', '.join(unknown)}; "
                             f"allowed: {', '.join(sorted(known))}")
        cfg = cls(**{k: m[k] for k in m})
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.system not in SYSTEMS:
            raise MocapError(f"mocap config: system '{self.system}' is not one of "
                             f"{', '.join(SYSTEMS)}")
        if self.system != "mock" and not self.hostname:
            raise MocapError(f"mocap config: system '{self.system}' needs 'hostname'")
        for name in ("latency_s", "gap_s", "reconnect_initial_s", "reconnect_max_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise MocapError(f"mocap config: '{name}' must be a number >= 0, got {v!r}")

    def connect_args(self) -> dict[str, str]:
        args = {str(k): str(v) for k, v in self.extra.items()}
        if self.hostname:
            args["hostname"] = self.hostname
        return args


@dataclass
class MocapCounters:
    frames: int = 0
    poses: int = 0
    lost: int = 0
    gaps: int = 0
    reconnects: int = 0
    errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class MocapBridge:
    """Reads frames on its own thread and hands poses to `on_pose` (keep it short).

    `on_event(kind, info)` reports 'lost' / 'found' bodies, 'gap' and 'reconnect'."""

    def __init__(self, config: MocapConfig, on_pose: Callable[[MocapPose], None],
                 on_event: Callable[[str, dict[str, Any]], None] | None = None,
                 connector: Connector = _connect_motioncapture,
                 clock: Callable[[], float] = time.monotonic) -> None:
        config.validate()
        self.config = config
        self.on_pose = on_pose
        self.on_event = on_event or (lambda kind, info: None)
        self.connector = connector
        self.clock = clock
        self.counters = MocapCounters()
        self._visible: dict[str, bool] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame_t: float | None = None
        self._frame = 0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def handle_frame(self, bodies: Mapping[str, Any], t_rx: float) -> list[MocapPose]:
        """Turn one frame into poses (public so the frame logic is testable on its own)."""
        t_cap = t_rx - self.config.latency_s
        if self._last_frame_t is not None and t_rx - self._last_frame_t > self.config.gap_s:
            self.counters.gaps += 1
            self.on_event("gap", {"seconds": t_rx - self._last_frame_t})
        self._last_frame_t = t_rx
        self._frame += 1
        self.counters.frames += 1
        wanted = self.config.bodies or sorted(set(bodies) | set(self._visible))
        out: list[MocapPose] = []
        for name in wanted:
            rb = bodies.get(name)
            pose = None
            if rb is not None:
                p = np.asarray(rb.position, dtype=float).reshape(3)
                r = rb.rotation
                qv = np.array([r.w, r.x, r.y, r.z], dtype=float)
                n = float(np.linalg.norm(qv))
                if np.all(np.isfinite(p)) and np.all(np.isfinite(qv)) and n > 0.5:
                    pose = MocapPose(t_cap, name, p, qv / n, self._frame)
            was = self._visible.get(name)
            if pose is None:
                if was is not False:
                    self.counters.lost += 1
                    self.on_event("lost", {"body": name})
                self._visible[name] = False
                continue
            if was is False:
                self.on_event("found", {"body": name})
            self._visible[name] = True
            out.append(pose)
        self.counters.poses += len(out)
        return out

    def _run(self) -> None:
        backoff = self.config.reconnect_initial_s
        first = True
        while not self._stop.is_set():
            try:
                system = self.connector(self.config.system, self.config.connect_args())
            except Exception as e:  # the vendor SDKs raise plain RuntimeErrors
                self.counters.errors += 1
                self.on_event("error", {"error": str(e)})
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.config.reconnect_max_s)
                continue
            if not first:
                self.counters.reconnects += 1
                self.on_event("reconnect", {})
            first = False
            backoff = self.config.reconnect_initial_s
            try:
                while not self._stop.is_set():
                    system.waitForNextFrame()
                    for pose in self.handle_frame(system.rigidBodies, self.clock()):
                        self.on_pose(pose)
            except Exception as e:
                self.counters.errors += 1
                self.on_event("error", {"error": str(e)})
                self._stop.wait(backoff)
