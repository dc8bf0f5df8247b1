"""The PX4 parameters the emulator knows, with PX4's types and (mostly) PX4's defaults.

Integer parameters travel over MAVLink with the bytewise encoding: the int32 bits are put in
the float field of PARAM_VALUE / PARAM_SET unchanged
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim.px4_emulator.multirotor import ControlGains

INT32 = 6  # MAV_PARAM_TYPE_INT32
REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    name: str
    type: int
    value: float | int


# EKF2_EV_CTRL bits: 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw.
# EKF2_HGT_REF: 0 baro, 1 GNSS, 2 range, 3 vision.
# COM_OBL_RC_ACT: 0 position, 1 altitude, 2 manual, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm.
DEFAULTS: list[tuple[str, int, float | int]] = [
    ("SYS_AUTOSTART", INT32, 4001),
    ("MAV_TYPE", INT32, 2),
    ("EKF2_EV_CTRL", INT32, 0),
    ("EKF2_HGT_REF", INT32, 1),
    ("EKF2_GPS_CTRL", INT32, 7),
    ("EKF2_EV_DELAY", REAL32, 0.0),
    ("EKF2_EVP_NOISE", REAL32, 0.1),
    ("COM_OF_LOSS_T", REAL32, 1.0),
    ("COM_OBL_RC_ACT", INT32, 0),
    ("COM_FAIL_ACT_T", REAL32, 5.0),
    ("COM_DISARM_LAND", REAL32, 2.0),
    ("COM_DISARM_PRFLT", REAL32, 10.0),
    ("COM_RC_IN_MODE", INT32, 4),
    ("NAV_DLL_ACT", INT32, 0),
    ("MIS_TAKEOFF_ALT", REAL32, 2.5),
    ("MPC_TKO_SPEED", REAL32, 1.5),
    ("MPC_LAND_SPEED", REAL32, 0.7),
    ("MPC_XY_P", REAL32, 0.95),
    ("MPC_Z_P", REAL32, 1.0),
    ("MPC_XY_VEL_P_ACC", REAL32, 1.8),
    ("MPC_XY_VEL_I_ACC", REAL32, 0.4),
    ("MPC_XY_VEL_D_ACC", REAL32, 0.2),
    ("MPC_Z_VEL_P_ACC", REAL32, 4.0),
    ("MPC_Z_VEL_I_ACC", REAL32, 2.0),
    ("MPC_XY_VEL_MAX", REAL32, 12.0),
    ("MPC_Z_VEL_MAX_UP", REAL32, 3.0),
    ("MPC_Z_VEL_MAX_DN", REAL32, 1.5),
    ("MPC_TILTMAX_AIR", REAL32, 45.0),
    ("MPC_THR_MIN", REAL32, 0.12),
    ("MPC_THR_MAX", REAL32, 1.0),
    ("MPC_THR_HOVER", REAL32, 0.2),
    ("CAL_GYRO0_ID", INT32, 1310988),
    ("CAL_ACC0_ID", INT32, 1310988),
    ("CAL_MAG0_ID", INT32, 197388),
    ("BAT1_N_CELLS", INT32, 4),
    ("BAT_LOW_THR", REAL32, 0.15),
]


def int_to_wire(v: int) -> float:
    """Bytewise encoding: the int32 bits reinterpreted as the float32 of the MAVLink field."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def wire_to_int(f: float) -> int:
    """Inverse of int_to_wire."""
    return struct.unpack("<i", struct.pack("<f", float(f)))[0]


class ParamTable:
    """Ordered parameter store with PX4's indices."""

    def __init__(self, overrides: dict[str, float | int] | None = None) -> None:
        self._params: list[Param] = [Param(n, t, v) for n, t, v in DEFAULTS]
        self._index = {p.name: i for i, p in enumerate(self._params)}
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float | int:
        return self._params[self._index[name]].value

    def get(self, name: str) -> Param:
        return self._params[self._index[name]]

    def at(self, index: int) -> Param:
        return self._params[index]

    def index(self, name: str) -> int:
        return self._index[name]

    def set(self, name: str, value: float | int) -> Param:
        if name not in self._index:
            raise KeyError(f"unknown PX4 parameter {name!r}")
        p = self._params[self._index[name]]
        p.value = int(value) if p.type == INT32 else float(value)
        return p

    def wire_value(self, p: Param) -> float:
        return int_to_wire(int(p.value)) if p.type == INT32 else float(p.value)


def apply_gains(g: ControlGains, p: ParamTable) -> None:
    """PX4's multicopter position-control parameters -> the model's controller gains (the
    emulator on every PARAM_SET, the offline harness once)."""
    g.xy_p, g.z_p = float(p["MPC_XY_P"]), float(p["MPC_Z_P"])
    g.xy_vel_p, g.xy_vel_i = float(p["MPC_XY_VEL_P_ACC"]), float(p["MPC_XY_VEL_I_ACC"])
    g.xy_vel_d = float(p["MPC_XY_VEL_D_ACC"])
    g.z_vel_p, g.z_vel_i = float(p["MPC_Z_VEL_P_ACC"]), float(p["MPC_Z_VEL_I_ACC"])
    g.xy_vel_max = float(p["MPC_XY_VEL_MAX"])
    g.z_vel_max_up, g.z_vel_max_dn = float(p["MPC_Z_VEL_MAX_UP"]), float(p["MPC_Z_VEL_MAX_DN"])
    g.tilt_max_deg = float(p["MPC_TILTMAX_AIR"])
    g.thr_min, g.thr_max = float(p["MPC_THR_MIN"]), float(p["MPC_THR_MAX"])
