"""UR10 / UR10e kinematics: forward and analytic inverse kinematics, joint limits, reachability.

Standard Denavit-Hartenberg parameters of Universal Robots (A_i = Rz(q_i) Tz(d_i) Tx(a_i)
Rx(alpha_i)). The inverse is the closed form of the UR geometry (three parallel axes 2, 3, 4):
up to 8 solutions (shoulder left/right x wrist up/down x elbow up/down); `ik_nearest` picks the
one closest to the current joints, which is what a servo loop needs (no branch flips).

A UR pose is base-frame `[x, y, z, rx, ry, rz]` (metres, axis-angle in radians). Pure module:
numpy only, no I/O, so the backend and the controller emulator share exactly this model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


class KinematicsError(ValueError):
    """A pose or joint vector that the arm cannot take; the message says why."""


@dataclass(frozen=True)
class URModel:
    """One UR model: DH parameters, joint position/speed/acceleration limits, reach."""

    name: str
    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]  # rad/s
    qdd_max: float  # rad/s^2, the emulator's protective-stop threshold
    reach: float  # m, from the shoulder axis (datasheet reach)
    min_radius: float = 0.20  # m, no targets inside this cylinder about the base axis
    tcp_speed_max: float = 3.0  # m/s

    def dh(self) -> list[tuple[float, float, float]]:
        return list(zip(self.d, self.a, self.alpha, strict=True))


_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi

MODELS: dict[str, URModel] = {
    "ur10": URModel(
        name="ur10",
        d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
        a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
        alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
        # every joint turns +-360 deg; the elbow is kept to +-180 deg (self-collision)
        q_min=(-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI),
        q_max=(_TWO_PI, _TWO_PI, math.pi, _TWO_PI, _TWO_PI, _TWO_PI),
        qd_max=tuple(math.radians(v) for v in (120, 120, 180, 180, 180, 180)),
        qdd_max=40.0,
        reach=1.30,
    ),
    "ur10e": URModel(
        name="ur10e",
        d=(0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
        a=(0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
        alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
        q_min=(-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI),
        q_max=(_TWO_PI, _TWO_PI, math.pi, _TWO_PI, _TWO_PI, _TWO_PI),
        qd_max=tuple(math.radians(v) for v in (120, 120, 180, 180, 180, 180)),
        qdd_max=40.0,
        reach=1.30,
    ),
}


def get_model(name: str) -> URModel:
    """The model called `name` (ur10, ur10e), with a clear error otherwise."""
    try:
        return MODELS[name.lower()]
    except KeyError:
        raise KinematicsError(
            f"unknown UR model '{name}'; known: {', '.join(sorted(MODELS))}"
        ) from None


# ---------------------------------------------------------------- rotations and poses


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Axis-angle (UR rx, ry, rz) -> 3x3 rotation (Rodrigues)."""
    rv = np.asarray(rv, dtype=float)
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.eye(3)
    k = rv / th
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * kx + (1.0 - math.cos(th)) * (kx @ kx)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> axis-angle with angle in [0, pi]; robust near 0 and pi."""
    r = np.asarray(r, dtype=float)
    c = max(-1.0, min(1.0, (np.trace(r) - 1.0) * 0.5))
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    if math.pi - th < 1e-6:
        # axis from the symmetric part: R = 2 k k^T - I
        m = (r + np.eye(3)) * 0.5
        i = int(np.argmax(np.diag(m)))
        k = m[:, i] / math.sqrt(max(m[i, i], 1e-300))
        return k / np.linalg.norm(k) * th
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w / (2.0 * math.sin(th)) * th


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """UR pose [x, y, z, rx, ry, rz] -> 4x4 homogeneous transform."""
    p = np.asarray(pose, dtype=float)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise KinematicsError(f"a UR pose is 6 finite numbers [x,y,z,rx,ry,rz], got {p!r}")
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(p[3:])
    t[:3, 3] = p[:3]
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform -> UR pose [x, y, z, rx, ry, rz]."""
    return np.concatenate([t[:3, 3], matrix_to_rotvec(t[:3, :3])])


def pose_inverse(pose: np.ndarray) -> np.ndarray:
    return matrix_to_pose(np.linalg.inv(pose_to_matrix(pose)))


def pose_trans(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """URScript pose_trans: the pose b expressed in frame a, composed (a * b)."""
    return matrix_to_pose(pose_to_matrix(a) @ pose_to_matrix(b))


# ---------------------------------------------------------------- forward kinematics


def _dh_matrix(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk_frames(model: URModel, q: np.ndarray) -> list[np.ndarray]:
    """Transforms base->frame i for i = 1..6 (the last one is the flange)."""
    q = np.asarray(q, dtype=float)
    t = np.eye(4)
    out = []
    for qi, (d, a, al) in zip(q, model.dh(), strict=True):
        t = t @ _dh_matrix(float(qi), d, a, al)
        out.append(t)
    return out


def fk(model: URModel, q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Base -> TCP transform (4x4) for joints q; `tcp` is the flange->TCP pose (setTcp)."""
    t = fk_frames(model, q)[-1]
    if tcp is not None:
        t = t @ pose_to_matrix(tcp)
    return t


def fk_pose(model: URModel, q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Base -> TCP as a UR pose [x, y, z, rx, ry, rz]."""
    return matrix_to_pose(fk(model, q, tcp))


def jacobian(model: URModel, q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian (6x6, base frame): [v; w] of the TCP = J qdot."""
    frames = fk_frames(model, q)
    t_end = frames[-1] @ pose_to_matrix(tcp) if tcp is not None else frames[-1]
    return jacobian_from_frames(frames, t_end)


def jacobian_from_frames(frames: list[np.ndarray], t_end: np.ndarray) -> np.ndarray:
    """The geometric Jacobian from already computed frames (fk_frames) and the TCP transform."""
    p_end = t_end[:3, 3]
    j = np.zeros((6, 6))
    z_prev, p_prev = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    for i in range(6):
        r = p_end - p_prev
        j[0, i] = z_prev[1] * r[2] - z_prev[2] * r[1]
        j[1, i] = z_prev[2] * r[0] - z_prev[0] * r[2]
        j[2, i] = z_prev[0] * r[1] - z_prev[1] * r[0]
        j[3:, i] = z_prev
        z_prev, p_prev = frames[i][:3, 2], frames[i][:3, 3]
    return j


# ---------------------------------------------------------------- inverse kinematics


def _wrap(x: float) -> float:
    """Angle to (-pi, pi]."""
    return math.atan2(math.sin(x), math.cos(x))


def ik_all(
    model: URModel, target: np.ndarray, tcp: np.ndarray | None = None, q6_hint: float = 0.0,
    verify: bool = True,
) -> list[np.ndarray]:
    """All (up to 8) joint solutions in (-pi, pi] reaching the 4x4 base->TCP `target`.

    Closed form: q1 from the wrist centre, q5 from the flange position, q6 from the
    orientation, then the planar 3-link problem (q2, q3, q4). At the wrist singularity
    (sin q5 = 0) q6 is free and takes `q6_hint`."""
    _, _, _, d4, _, d6 = model.d
    a2, a3 = model.a[1], model.a[2]
    t06 = np.asarray(target, dtype=float)
    if tcp is not None:
        t06 = t06 @ np.linalg.inv(pose_to_matrix(tcp))
    sols: list[np.ndarray] = []
    p05 = t06 @ np.array([0.0, 0.0, -d6, 1.0])
    r = math.hypot(p05[0], p05[1])
    if r < abs(d4) - 1e-12:
        return sols  # wrist centre inside the shoulder-offset cylinder: no q1
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(max(-1.0, min(1.0, d4 / r))) if r > 0 else 0.0
    px, py = t06[0, 3], t06[1, 3]
    t60 = np.linalg.inv(t06)
    for s1 in (1.0, -1.0):
        q1 = psi + s1 * phi + _HALF_PI
        c1, sn1 = math.cos(q1), math.sin(q1)
        c5 = (px * sn1 - py * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        c5 = max(-1.0, min(1.0, c5))
        for s5 in (1.0, -1.0):
            q5 = s5 * math.acos(c5)
            sin5 = math.sin(q5)
            if abs(sin5) < 1e-9:
                q6 = q6_hint
            else:
                q6 = math.atan2(
                    (-t60[1, 0] * sn1 + t60[1, 1] * c1) / sin5,
                    (t60[0, 0] * sn1 - t60[0, 1] * c1) / sin5,
                )
            t01 = _dh_matrix(q1, model.d[0], model.a[0], model.alpha[0])
            t45 = _dh_matrix(q5, model.d[4], model.a[4], model.alpha[4])
            t56 = _dh_matrix(q6, model.d[5], model.a[5], model.alpha[5])
            t14 = np.linalg.inv(t01) @ t06 @ np.linalg.inv(t45 @ t56)
            p14 = t14[:3, 3]
            n14 = math.hypot(p14[0], p14[1])
            if n14 < 1e-12:
                continue
            c3 = (n14 * n14 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            c3 = max(-1.0, min(1.0, c3))
            for s3 in (1.0, -1.0):
                q3 = s3 * math.acos(c3)
                q2 = math.atan2(p14[1], p14[0]) - math.atan2(
                    a3 * math.sin(q3), a2 + a3 * math.cos(q3)
                )
                t12 = _dh_matrix(q2, model.d[1], model.a[1], model.alpha[1])
                t23 = _dh_matrix(q3, model.d[2], model.a[2], model.alpha[2])
                t34 = np.linalg.inv(t12 @ t23) @ t14
                q4 = math.atan2(t34[1, 0], t34[0, 0])
                sols.append(np.array([_wrap(v) for v in (q1, q2, q3, q4, q5, q6)]))
    if not verify:
        return sols
    # keep only true solutions (guards the numerical edge cases above)
    good = []
    for s in sols:
        err = fk(model, s) - t06
        if np.max(np.abs(err[:3, 3])) < 1e-6 and np.max(np.abs(err[:3, :3])) < 1e-6:
            good.append(s)
    return good


def _nearest_branch(q: np.ndarray, q_near: np.ndarray, model: URModel) -> np.ndarray | None:
    """Shift each joint by multiples of 2 pi to be closest to q_near, inside the limits."""
    out = np.empty(6)
    for i in range(6):
        base = q[i] + _TWO_PI * round((q_near[i] - q[i]) / _TWO_PI)
        cands = [base + k * _TWO_PI for k in (-1, 0, 1)]
        cands = [c for c in cands if model.q_min[i] - 1e-9 <= c <= model.q_max[i] + 1e-9]
        if not cands:
            return None
        out[i] = min(cands, key=lambda c: abs(c - q_near[i]))
    return out


def ik_nearest(
    model: URModel,
    target: np.ndarray,
    q_near: np.ndarray,
    tcp: np.ndarray | None = None,
) -> np.ndarray:
    """The IK solution inside the joint limits closest (max joint move) to `q_near`.

    `target` is a 4x4 transform or a UR pose. Raises KinematicsError if none exists."""
    t = np.asarray(target, dtype=float)
    if t.shape == (6,):
        t = pose_to_matrix(t)
    q_near = np.asarray(q_near, dtype=float)
    t06 = t @ np.linalg.inv(pose_to_matrix(tcp)) if tcp is not None else t
    # candidates unverified (8 FKs cost as much as the IK); the chosen one is verified below
    sols = ik_all(model, t06, None, q6_hint=float(q_near[5]), verify=False)
    if not sols:
        raise KinematicsError(
            f"pose {matrix_to_pose(t).round(4).tolist()} is out of reach of the {model.name}"
        )
    ranked = []
    for s in sols:
        b = _nearest_branch(s, q_near, model)
        if b is not None:
            ranked.append((float(np.max(np.abs(b - q_near))), b))
    ranked.sort(key=lambda cb: cb[0])
    for _, b in ranked:
        err = fk(model, b) - t06
        if np.max(np.abs(err[:3, 3])) < 1e-6 and np.max(np.abs(err[:3, :3])) < 1e-6:
            return b
    if not ranked:
        raise KinematicsError(
            f"pose {matrix_to_pose(t).round(4).tolist()} needs joints outside the limits"
        )
    raise KinematicsError(
        f"pose {matrix_to_pose(t).round(4).tolist()} is out of reach of the {model.name}"
    )


# ---------------------------------------------------------------- limits and workspace


def joint_limit_violation(model: URModel, q: np.ndarray) -> str | None:
    """None if q is inside the joint limits, else which joint and by how much."""
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        return f"joint vector is not 6 finite numbers: {q!r}"
    for i in range(6):
        if q[i] < model.q_min[i] or q[i] > model.q_max[i]:
            return (
                f"joint {i} at {math.degrees(q[i]):.1f} deg is outside "
                f"[{math.degrees(model.q_min[i]):.0f}, {math.degrees(model.q_max[i]):.0f}] deg"
            )
    return None


@dataclass
class Workspace:
    """Where targets are allowed, in the base frame: a shell about the shoulder (reach margin)
    outside a cylinder about the base axis, above a floor; plus IK within joint limits."""

    model: URModel
    margin: float = 0.05  # m kept from full stretch (a singular, slow region)
    z_min: float = -math.inf  # m, base frame
    z_max: float = math.inf
    extras: dict[str, float] = field(default_factory=dict)

    def check_position(self, p: np.ndarray) -> str | None:
        """None if the TCP position p (base frame) is inside the shell, else why not."""
        p = np.asarray(p, dtype=float)
        shoulder = np.array([0.0, 0.0, self.model.d[0]])
        dist = float(np.linalg.norm(p - shoulder))
        if dist > self.model.reach - self.margin:
            return (
                f"target {p.round(3).tolist()} is {dist:.3f} m from the shoulder, beyond the "
                f"reach {self.model.reach - self.margin:.3f} m (reach - margin)"
            )
        radial = math.hypot(p[0], p[1])
        if radial < self.model.min_radius:
            return (
                f"target {p.round(3).tolist()} is {radial:.3f} m from the base axis, inside the "
                f"{self.model.min_radius:.2f} m exclusion cylinder"
            )
        if p[2] < self.z_min or p[2] > self.z_max:
            return f"target height {p[2]:.3f} m is outside [{self.z_min}, {self.z_max}] m"
        return None

    def distance_to_edge(self, p: np.ndarray) -> float:
        """Signed distance (m) of the TCP position p (base frame) to the nearest boundary of the
        shell: > 0 inside. What a gait needs to see the workspace edge coming (the paper's
        walks ended at ~1.4 m because the arm's base is fixed)."""
        p = np.asarray(p, dtype=float)
        shoulder = np.array([0.0, 0.0, self.model.d[0]])
        d = [
            (self.model.reach - self.margin) - float(np.linalg.norm(p - shoulder)),
            math.hypot(p[0], p[1]) - self.model.min_radius,
            p[2] - self.z_min,
            self.z_max - p[2],
        ]
        return float(min(d))

    def solve(
        self, pose: np.ndarray, q_near: np.ndarray, tcp: np.ndarray | None = None
    ) -> np.ndarray:
        """Joints for `pose` (base frame, UR pose) nearest q_near, or KinematicsError."""
        why = self.check_position(np.asarray(pose, dtype=float)[:3])
        if why:
            raise KinematicsError(why)
        return ik_nearest(self.model, pose, q_near, tcp)
