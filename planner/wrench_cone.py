"""The composite wrench cone of Fig. 6(a) for any line(s) of the robot force at C.

planner.wrench.lateral_limits (the gait's) takes the force at C horizontal along y_g, right for
caging. A cable can only pull along itself, and a V's cables pull up as well as sideways, which
unloads G and lowers the lateral acceleration G's friction can carry. This module solves the
same balance as a small LP for a set of lines at C: in the y_g z_g plane through G, a point mass
at CM with lateral acceleration a (G fixed), contact force f_G in the friction cone, and
t_k >= 0 along each cable (free sign for a caging line):

    f_G + sum_k t_k w_k - m g e_z = m a e_y,      (G - CM) x f_G + (C - CM) x sum_k t_k w_k = 0,
    f_Gz >= 0,  |f_Gy| <= mu f_Gz.

The extreme a (left and right) are the limits; as in planner.wrench, they are mapped to C by
the rotation about G (C accelerates (z_C - z_G) / (z_CM - z_G) times faster than CM).
"""

from __future__ import annotations

import math

import numpy as np

from dynamics.kinematics import points
from dynamics.object import ObjectModel
from planner.wrench import LateralLimits, tilt_frame


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def planar_limits(g_pt: np.ndarray, cm: np.ndarray, c: np.ndarray, mass: float, grav: float,
                  mu: float, lines: list[np.ndarray], two_sided: list[bool] | None = None,
                  t_max: float | None = None, inertia: float = 0.0) -> tuple[float, float]:
    """(a_left, a_right) of C (m/s^2, both >= 0 when the rest state is balanced) for the
    planar points G, CM, C (y, z) and the unit lines w_k of the robot force at C. `inertia`:
    moment of inertia about CM (0 for the paper's point mass); the body then turns about G
    with angular acceleration -a / (z_CM - z_G), which the moments about CM must supply."""
    from scipy.optimize import linprog

    if not mu > 0:
        raise ValueError(f"friction coefficient must be > 0, got {mu}")
    n = len(lines)
    if n == 0:
        raise ValueError("no line of force at C: N = 0 robots cannot balance the object")
    two = list(two_sided) if two_sided is not None else [False] * n
    G = np.asarray(g_pt, float)
    M = np.asarray(cm, float)
    C = np.asarray(c, float)
    W = [np.asarray(w, float) / np.linalg.norm(w) for w in lines]
    # x = (fGy, fGz, t_1..t_n, a)
    nv = n + 3
    A = np.zeros((3, nv))
    b = np.zeros(3)
    A[0, 0], A[1, 1] = 1.0, 1.0
    for k, w in enumerate(W):
        A[0, 2 + k], A[1, 2 + k] = w[0], w[1]
        A[2, 2 + k] = _cross(C - M, w)
    A[0, -1] = -mass
    b[1] = mass * grav
    A[2, -1] = inertia / max(M[1] - G[1], 1e-9)
    A[2, 0] = _cross(G - M, np.array([1.0, 0.0]))
    A[2, 1] = _cross(G - M, np.array([0.0, 1.0]))
    Aub = np.zeros((2, nv))
    Aub[0, 0], Aub[0, 1] = 1.0, -mu          # fGy - mu fGz <= 0
    Aub[1, 0], Aub[1, 1] = -1.0, -mu         # -fGy - mu fGz <= 0
    hi = t_max if t_max is not None else None
    bounds = [(None, None), (0.0, None)] + [((None if two[k] else 0.0), hi)
                                            for k in range(n)] + [(None, None)]
    out = []
    for sign in (1.0, -1.0):                  # min a (left), max a (right)
        cost = np.zeros(nv)
        cost[-1] = sign
        r = linprog(cost, A_ub=Aub, b_ub=np.zeros(2), A_eq=A, b_eq=b, bounds=bounds,
                    method="highs")
        if r.status == 3:
            out.append(math.inf)
        elif r.status != 0:
            raise ValueError("the robot force at C cannot balance the object at rest here "
                             f"({r.message})")
        else:
            out.append(float(r.x[-1]))
    scale = (C[1] - G[1]) / max(M[1] - G[1], 1e-9)
    return -out[0] * scale, out[1] * scale


def cable_lateral_limits(obj: ObjectModel, q: np.ndarray, mu: float,
                         directions: np.ndarray) -> LateralLimits:
    """a_max^left / a_max^right of C for the configuration q when the robots pull at C along
    the given cable directions (n, 3; from C toward each robot), projected on the y_g z_g
    plane through G. Left is along -y_g, right along +y_g (planner.wrench.tilt_frame)."""
    P = points(obj, np.asarray(q, float))
    _, yg = tilt_frame(float(q[2]))
    ez = np.array([0.0, 0.0, 1.0])

    def plane(v: np.ndarray) -> np.ndarray:
        return np.array([float(v @ yg), float(v @ ez)])

    lines = []
    for d in np.asarray(directions, float).reshape(-1, 3):
        w = plane(d)
        if np.linalg.norm(w) > 1e-9:
            lines.append(w)
    if not lines:
        raise ValueError("no cable has a component in the lateral plane")
    left, right = planar_limits(plane(P["G"]), plane(P["CM"]), plane(P["C"]), obj.mass, obj.g,
                                mu, lines)
    return LateralLimits(left=left, right=right)
