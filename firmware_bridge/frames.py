"""World frame {s} (ENU-like: x east, y north, z up) <-> PX4 local NED and body FRD.

The one place where rockwalk converts between its world frame and PX4's frames, so every
vector or attitude that crosses the MAVLink boundary goes through these functions.

- Vectors (positions, velocities, accelerations, forces): NED = (y, x, -z) of the world vector.
  This is the proper rotation by pi about the axis (1, 1, 0)/sqrt(2); it is its own inverse.
- Attitudes: rockwalk body frames are FLU (x forward, y left, z up), PX4 bodies are FRD.
  A quaternion q (w, x, y, z, Hamilton) maps body vectors into the parent frame:
  q_ned_frd = q_ned_enu * q_enu_flu * q_flu_frd.
- Yaw: heading of the body x axis, world yaw counter-clockwise from east, NED yaw clockwise
  from north: yaw_ned = pi/2 - yaw_world.
"""

from __future__ import annotations

import math

import numpy as np

# Rotation matrix taking world (ENU) components to NED components (symmetric, self-inverse).
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

_S = math.sqrt(0.5)
_Q_NED_ENU = np.array([0.0, _S, _S, 0.0])  # pi about (1, 1, 0)/sqrt(2)
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])  # pi about x


def _as_vec(v: np.ndarray | list[float] | tuple[float, ...], name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{name} must have 3 components in its last axis, got shape {a.shape}")
    return a


def world_to_ned(v: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """World (x east, y north, z up) vector(s) -> NED (north, east, down); shape (..., 3)."""
    a = _as_vec(v, "world vector")
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_world(v: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """NED (north, east, down) vector(s) -> world (x east, y north, z up); shape (..., 3)."""
    a = _as_vec(v, "NED vector")
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _as_quat(q: np.ndarray | list[float] | tuple[float, ...], name: str) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(a)) if a.shape == (4,) else 0.0
    if a.shape != (4,) or not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"{name} must be a finite non-zero quaternion (w, x, y, z), got {q!r}")
    return a / n


def _canonical(q: np.ndarray) -> np.ndarray:
    """q and -q are the same attitude: return the one with w >= 0."""
    return -q if q[0] < 0 else q


def quat_world_to_ned(q_world_flu: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Attitude of an FLU body in the world frame -> attitude of its FRD body in NED."""
    q = _as_quat(q_world_flu, "world attitude")
    return _canonical(quat_multiply(quat_multiply(_Q_NED_ENU, q), _Q_FLU_FRD))


def quat_ned_to_world(q_ned_frd: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Attitude of an FRD body in NED -> attitude of its FLU body in the world frame."""
    q = _as_quat(q_ned_frd, "NED attitude")
    # Both fixed rotations are by pi, hence self-inverse up to sign.
    return _canonical(quat_multiply(quat_multiply(_Q_NED_ENU, q), _Q_FLU_FRD))


def quat_to_matrix(q: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z): body vector -> parent vector."""
    w, x, y, z = _as_quat(q, "quaternion")
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of the intrinsic z-y'-x'' (yaw, pitch, roll) rotation."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: np.ndarray | list[float] | tuple[float, ...]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of the z-y'-x'' convention, the inverse of quat_from_euler."""
    w, x, y, z = _as_quat(q, "quaternion")
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_world_to_ned(yaw_world: float) -> float:
    """Heading counter-clockwise from east (world) -> clockwise from north (NED), in (-pi, pi]."""
    return _wrap(math.pi / 2 - yaw_world)


def yaw_ned_to_world(yaw_ned: float) -> float:
    """Heading clockwise from north (NED) -> counter-clockwise from east (world)."""
    return _wrap(math.pi / 2 - yaw_ned)


def _wrap(a: float) -> float:
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi
