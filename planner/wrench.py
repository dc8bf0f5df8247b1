"""Mechanics of the object-robot-ground interaction used by the gait (Sec. V-A1, Fig. 6a).

`lateral_limits` gives the largest lateral accelerations of C to the left and right that the
composite wrench cone at G (friction cone of G plus the line of the force at C) can balance;
`contact_force_at_g` recovers the full contact force at G (the DAE gives its horizontal part as
a multiplier, the vertical part follows from the moment balance of the point mass) so the gait
can judge slip and lift-off at G.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from dynamics import dae
from dynamics.kinematics import points
from dynamics.object import ObjectModel


@dataclass
class LateralLimits:
    """Lateral acceleration bounds of C along the tilt direction (m/s^2, both >= floor)."""

    left: float   # largest acceleration along -y_g
    right: float  # largest acceleration along +y_g

    @property
    def symmetric(self) -> float:
        return min(self.left, self.right)


def tilt_frame(psi: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal unit vectors (x_g, y_g) at G: x_g the lean direction from G toward C' (the
    walking direction), y_g tangent to the base at G (the tilt direction)."""
    xg = np.array([-math.sin(psi), math.cos(psi), 0.0])
    yg = np.array([-math.cos(psi), -math.sin(psi), 0.0])
    return xg, yg


def lateral_limits(obj: ObjectModel, q: np.ndarray, mu: float, floor: float = 0.2
                   ) -> LateralLimits:
    """a_max^left / a_max^right of Fig. 6(a) for the configuration q, mapped to C.

    In the y_g z_g plane through G, with the object a point mass at CM and the robot force at C
    along y_g (|f_y| >> |f_x|, |f_z| as in Sec. V-A), balance of forces and of moments about CM
    gives the friction force needed at G for a lateral CM acceleration a:
        f_Gy = m (y_cm g + (z_c - z_cm) a) / z_c,   with |f_Gy| <= mu m g
    (y_cm, z_cm: CM relative to G; z_c: height of C). So a lies in
        [(-mu g z_c - y_cm g) / (z_c - z_cm), (mu g z_c - y_cm g) / (z_c - z_cm)].
    With G fixed the object turns about G, so C accelerates z_c / z_cm times faster than CM.
    `floor` keeps the bounds usable when the static analysis leaves one side empty (the object
    is then accelerating back toward phi = 0 anyway)."""
    if not mu > 0:
        raise ValueError(f"friction coefficient must be > 0, got {mu}")
    P = points(obj, q)
    _, yg = tilt_frame(float(q[2]))
    rel = P["CM"] - P["G"]
    y_cm = float(rel @ yg)
    z_cm = max(float(rel[2]), 1e-6)
    z_c = max(float(P["C"][2] - P["G"][2]), z_cm + 1e-6)
    g = obj.g
    lo = (-mu * g * z_c - y_cm * g) / (z_c - z_cm)
    hi = (mu * g * z_c - y_cm * g) / (z_c - z_cm)
    scale = z_c / z_cm
    return LateralLimits(left=max(-lo * scale, floor), right=max(hi * scale, floor))


@nb.njit(cache=True)
def _contact_force(y, p, ref, c_spin):
    qdd, lam = dae.accelerations(y, p, ref, np.zeros(3), c_spin, 0.0)
    m, R, L, xcm, zcm, g = p[0], p[1], p[2], p[3], p[4], p[5]
    D = np.empty(3)
    CM = np.empty(3)
    C = np.empty(3)
    G = np.empty(3)
    dae.points(y[0], y[1], y[2], y[3], y[4], m, R, L, xcm, zcm, g, D, CM, C, G)
    J0 = np.empty((3, 5))
    J1 = np.empty((3, 5))
    JC = np.empty((3, 5))
    JG = np.empty((3, 5))
    eps = 1e-6
    dae.jacobians(y[0], y[1], y[2], y[3], y[4], m, R, L, xcm, zcm, g, J0, JC, JG)
    dae.jacobians(y[0] + eps * y[5], y[1] + eps * y[6], y[2] + eps * y[7], y[3] + eps * y[8],
                  y[4] + eps * y[9], m, R, L, xcm, zcm, g, J1, JC, JG)
    az = 0.0
    for j in range(5):
        az += (J1[2, j] * (y[5 + j] + eps * qdd[j]) - J0[2, j] * y[5 + j]) / eps
    rg = G - CM
    rc = C - CM
    # r x (0, 0, f) = (r_y f, -r_x f, 0); r x (fx, fy, 0) = (-r_z fy, r_z fx, r_x fy - r_y fx)
    A = np.zeros((4, 2))
    b = np.zeros(4)
    A[0, 0] = rg[1]
    A[1, 0] = -rg[0]
    A[0, 1] = rc[1]
    A[1, 1] = -rc[0]
    b[0] = -(-rg[2] * lam[1] - rc[2] * lam[3])
    b[1] = -(rg[2] * lam[0] + rc[2] * lam[2])
    b[2] = -(rg[0] * lam[1] - rg[1] * lam[0] + rc[0] * lam[3] - rc[1] * lam[2])
    A[3, 0] = 1.0
    A[3, 1] = 1.0
    b[3] = m * (az + g)
    AtA = A.T @ A
    Atb = A.T @ b
    det = AtA[0, 0] * AtA[1, 1] - AtA[0, 1] * AtA[1, 0]
    fgz = (AtA[1, 1] * Atb[0] - AtA[0, 1] * Atb[1]) / det
    out = np.empty(3)
    out[0] = lam[0]
    out[1] = lam[1]
    out[2] = fgz
    return out


def contact_force_at_g(obj: ObjectModel, y: np.ndarray, ref: np.ndarray,
                       c_spin: float = 0.0) -> np.ndarray:
    """Full contact force at G (3-vector, world frame) for state y = (q, qd) with C following
    `ref` = (x, y, vx, vy, ax, ay). Horizontal part: the DAE multiplier. Vertical parts at G and
    C: from the vertical force balance m (a_CM,z + g) = f_Gz + f_Cz and the moment balance about
    CM (a point mass carries no moment), solved together by least squares."""
    return _contact_force(np.ascontiguousarray(y, dtype=float), np.array(obj.params),
                          np.ascontiguousarray(ref, dtype=float), float(c_spin))


def friction_usage(f_g: np.ndarray) -> float:
    """|f_horizontal| / f_normal at G (inf when G is unloaded): slip when above mu."""
    fn = float(f_g[2])
    if fn <= 0:
        return math.inf
    return math.hypot(float(f_g[0]), float(f_g[1])) / fn
