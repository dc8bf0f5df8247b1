"""The bus's message types: one msgspec Struct per type, declared once, JSON on the wire.

Every message carries `t_meas`, the monotonic time (s, CLOCK_MONOTONIC, shared by the processes
of one machine) at which its data was measured, so latency and staleness are measurable end to
end. Messages are decoded with validation at the boundary (`decode`): wrong types, missing
fields, vectors of the wrong length or non-finite numbers raise `DecodeError`; the bus drops
and counts such messages. JSON (not msgpack) so an MCAP log opens in Foxglove as it is.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any

import msgspec

Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Vec4 = Annotated[list[float], msgspec.Meta(min_length=4, max_length=4)]
Vec5 = Annotated[list[float], msgspec.Meta(min_length=5, max_length=5)]
Id = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")]


class DecodeError(ValueError):
    """A payload that does not match its key's schema."""


class Msg(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base: the monotonic measurement time of the data."""

    t_meas: float


class ObjectStateMsg(Msg):
    """The object's estimated state (paper's q = (x_D, y_D, psi, theta, phi), q_dot), contact
    point G, disk centre D, control point C, energy E and oscillation energy. `t_pub`: when
    its publisher sent it (monotonic; 0 in logs from before it existed), for the latency per
    hop. `t_meas` is the measurement time of one input, named by `input` (its key below rw/1/,
    e.g. "sensor/imu/object", or "sim/truth"), which that input's publisher put on the bus at
    `t_in_pub` (0: unknown): t_in_pub - t_meas is the sensor's own delay (a sensor model's
    latency in SITL, the mocap system's in the field), apart from the chain's."""

    q: Vec5
    qd: Vec5
    G: Vec3
    D: Vec3
    C: Vec3
    energy: float = 0.0
    energy_osc: float = 0.0
    energy_std: float = 0.0
    valid: bool = True
    source: str = ""
    t_pub: float = 0.0
    input: str = ""
    t_in_pub: float = 0.0


class SimTruthMsg(ObjectStateMsg):
    """Ground truth of the SITL world (sim-only key): the object state plus the horizontal
    multipliers lam = (f_G^x, f_G^y, f_C^x, f_C^y), whether the object fell, and the world's
    rolling invariants since it started (sim.world.World.invariants): the contact point's path
    on the floor and the arc its rim rolled (m), the largest constraint residuals the
    projection found (m, m/s), the translation it made (slide, m), and with cables the most
    the object's C was beyond a held cable's length (m)."""

    lam: Vec4 = msgspec.field(default_factory=lambda: [0.0] * 4)
    fell: bool = False
    c_robots: Vec3 = msgspec.field(default_factory=lambda: [0.0] * 3)
    contact_path_m: float = 0.0
    rim_arc_m: float = 0.0
    constraint_residual_max: float = 0.0
    velocity_residual_max: float = 0.0
    slide_m: float = 0.0
    cable_stretch_max_m: float = 0.0


class SetpointMsg(Msg):
    """A position target for one robot with velocity/acceleration feed-forward. `deadline` is
    the monotonic time after which it must not be executed; `t_pub` when the planner sent it."""

    robot_id: Id
    position: Vec3
    velocity: Vec3
    acceleration: Vec3
    deadline: float
    t_pub: float
    seq: int = 0
    phase: str = ""


class RobotStateMsg(Msg):
    """A robot's measured attachment point. `sp_t_meas`/`sp_t_recv`: measurement time and
    arrival time at the robot of the last executed setpoint (latency measurement -> robot)."""

    robot_id: Id
    position: Vec3
    velocity: Vec3
    acceleration: Vec3 = msgspec.field(default_factory=lambda: [0.0] * 3)
    mode: str = ""
    ok: bool = True
    holding: bool = False
    sp_seq: int = -1
    sp_t_meas: float = 0.0
    sp_t_recv: float = 0.0
    rejected: int = 0
    # vehicle fields (px4; defaults for robots without them): thrust in % of the maximum (-1:
    # unknown), attitude (w, x, y, z, world frame, FLU body; empty: unknown), armed, in the
    # air, battery % (-1: unknown), radio link up, the backend's watchdog (track|hold|land|idle)
    thrust_pct: float = -1.0
    attitude: list[float] = msgspec.field(default_factory=list)
    armed: bool = False
    in_air: bool = False
    battery_pct: float = -1.0
    link: bool = True
    watchdog: str = ""


class ImuMsg(Msg):
    """An IMU sample on the object: orientation (w, x, y, z), body rates, specific force.
    `t_pub`: when it was put on the bus (0: unknown); t_pub - t_meas is the sensor's delay."""

    sensor_id: Id
    quat: Vec4
    gyro: Vec3
    accel: Vec3
    t_pub: float = 0.0


class MocapMsg(Msg):
    """A motion-capture rigid-body pose (world frame, quaternion w, x, y, z). `t_pub`: when it
    was put on the bus (0: unknown); t_pub - t_meas is the mocap system's and the bridge's
    delay."""

    body: Id
    position: Vec3
    quat: Vec4
    t_pub: float = 0.0


class GaitEventMsg(Msg):
    """A gait event (step end / middle, phase change); `data` carries the gait's own fields."""

    kind: str
    step: int = 0
    phase: str = ""
    data: dict[str, Any] = msgspec.field(default_factory=dict)


class GaitStatusMsg(Msg):
    """The planner's gait status, published at a low rate."""

    phase: str
    steps: int = 0
    data: dict[str, Any] = msgspec.field(default_factory=dict)


class HealthMsg(Msg):
    """A service's health at 1 Hz: lifecycle state and counters."""

    service: Id
    kind: str
    state: str
    pid: int
    uptime_s: float
    msgs_in: int = 0
    msgs_out: int = 0
    decode_errors: int = 0
    deadline_misses: int = 0
    counters: dict[str, int] = msgspec.field(default_factory=dict)
    sched: str = ""  # the CPU scheduling in effect (services/sched.py)


# key pattern -> message type (docs/architecture.md, the bus). `*` is one key chunk.
V = "rw/1"
KEY_TYPES: list[tuple[str, type[Msg]]] = [
    (f"{V}/object/state", ObjectStateMsg),
    (f"{V}/robot/*/setpoint", SetpointMsg),
    (f"{V}/robot/*/state", RobotStateMsg),
    (f"{V}/sensor/imu/*", ImuMsg),
    (f"{V}/sensor/mocap/*", MocapMsg),
    (f"{V}/gait/event", GaitEventMsg),
    (f"{V}/gait/status", GaitStatusMsg),
    (f"{V}/health/*", HealthMsg),
    (f"{V}/sim/truth", SimTruthMsg),
]
TYPES_BY_NAME: dict[str, type[Msg]] = {f"rw.{t.__name__}": t for _, t in KEY_TYPES}


class Keys:
    """The key expressions of the bus."""

    OBJECT_STATE = f"{V}/object/state"
    GAIT_EVENT = f"{V}/gait/event"
    GAIT_STATUS = f"{V}/gait/status"
    SIM_TRUTH = f"{V}/sim/truth"
    ALL = f"{V}/**"

    @staticmethod
    def setpoint(robot_id: str) -> str:
        return f"{V}/robot/{robot_id}/setpoint"

    @staticmethod
    def robot_state(robot_id: str) -> str:
        return f"{V}/robot/{robot_id}/state"

    @staticmethod
    def imu(sensor_id: str) -> str:
        return f"{V}/sensor/imu/{sensor_id}"

    @staticmethod
    def mocap(body: str) -> str:
        return f"{V}/sensor/mocap/{body}"

    @staticmethod
    def health(service: str) -> str:
        return f"{V}/health/{service}"

    @staticmethod
    def alive(service: str) -> str:
        return f"{V}/alive/{service}"

    @staticmethod
    def ctl(service: str, cmd: str) -> str:
        return f"{V}/ctl/{service}/{cmd}"


def _match(pattern: str, key: str) -> bool:
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k, strict=True))


def type_for_key(key: str) -> type[Msg] | None:
    """The message type of a key, None for keys without a schema."""
    for pattern, t in KEY_TYPES:
        if _match(pattern, key):
            return t
    return None


def schema_name(t: type[Msg]) -> str:
    return f"rw.{t.__name__}"


def json_schema(t: type[Msg]) -> bytes:
    """The JSON schema of a type, self-contained (the MCAP channel's schema)."""
    s = msgspec.json.schema(t)
    s["title"] = schema_name(t)
    return json.dumps(s).encode()


_encoder = msgspec.json.Encoder()
_decoders: dict[type, msgspec.json.Decoder] = {}


def _finite(v: Any) -> bool:
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, list):
        return all(_finite(x) for x in v)
    return True


def encode(msg: Msg) -> bytes:
    """Wire bytes of a message. Non-finite numbers are refused here (JSON has no NaN)."""
    for f in msg.__struct_fields__:
        if not _finite(getattr(msg, f)):
            raise ValueError(f"{type(msg).__name__}.{f} is not finite: {getattr(msg, f)!r}")
    return _encoder.encode(msg)


def decode(t: type[Msg], data: bytes) -> Any:
    """Decode and validate; raise DecodeError with the reason."""
    dec = _decoders.get(t)
    if dec is None:
        dec = _decoders[t] = msgspec.json.Decoder(t)
    try:
        return dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise DecodeError(f"{schema_name(t)}: {e}") from None
