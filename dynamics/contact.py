"""Contact kinematics of the constrained object (Sec. IV-B, Fig. 4).

With C held fixed, the contact point G lies on an annulus about C' (the foot of C on the
ground): on the inner circle at phi = 0 (stable equilibrium) and on the outer circle at
phi = pi, or at the largest spin the object can reach with the base not past vertical
(theta <= 90 deg). During a step (free rocking from one turning point to the other) G follows
an integral curve of the heading field (eq. 6); we get it by integrating the null direction of
A(q) with the spin as the parameter: dq/dphi = n(q), n scaled to unit spin rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from dynamics import kinematics
from dynamics.object import ObjectModel
from dynamics.period import check_pose


def g_velocity_along(q: np.ndarray, dq: np.ndarray, radius: float) -> np.ndarray:
    """Rate of the geometric contact point G = D + R x_b along dq (ground-plane 2-vector)."""
    psi, th = q[2], q[3]
    cps, sps, cth, sth = math.cos(psi), math.sin(psi), math.cos(th), math.sin(th)
    gx = dq[0] + radius * (-cps * cth * dq[2] + sps * sth * dq[3])
    gy = dq[1] + radius * (-sps * cth * dq[2] - cps * sth * dq[3])
    return np.array([gx, gy])


def max_spin(obj: ObjectModel, nutation: float) -> float:
    """The largest spin in [0, pi] reachable with C at L cos(nutation) and theta <= 90 deg."""
    h = obj.height_for_nutation(nutation)

    def f(phi: float) -> float:
        return kinematics.nutation_at(obj, h, phi) - 0.5 * math.pi

    if f(math.pi) <= 0:
        return math.pi
    return brentq(f, 0.0, math.pi, xtol=1e-13)


def contact_radius(obj: ObjectModel, nutation: float, phi: float) -> float:
    """Distance |G - C'| on the ground at spin phi for C at L cos(nutation)."""
    q = kinematics.configuration(obj, np.zeros(3), nutation=nutation, phi=phi)
    G = kinematics.points(obj, q)["G"]
    return float(math.hypot(G[0], G[1]))


def annulus(obj: ObjectModel, nutation: float) -> tuple[float, float, float]:
    """(inner radius, outer radius, spin at the outer circle) of the annulus of G (m, m, rad)."""
    if not 0.0 < nutation < math.pi / 2:
        check_pose(obj, nutation, 0.1)
    phi_out = max_spin(obj, nutation)
    return contact_radius(obj, nutation, 0.0), contact_radius(obj, nutation, phi_out), phi_out


def _null_rhs(obj: ObjectModel):
    def f(phi: float, q: np.ndarray) -> np.ndarray:
        qq = q.copy()
        qq[4] = phi
        return kinematics.null_direction(obj, qq)
    return f


def integral_curve(obj: ObjectModel, q0: np.ndarray, phi_end: float, n_points: int = 201,
                   rtol: float = 1e-11, atol: float = 1e-13) -> tuple[np.ndarray, np.ndarray]:
    """q along the passive motion (C and G at rest) from q0 to spin phi_end: (phis, qs)."""
    phi0 = float(q0[4])
    phis = np.linspace(phi0, phi_end, n_points)
    sol = solve_ivp(_null_rhs(obj), (phi0, phi_end), np.asarray(q0, dtype=float),
                    method="DOP853", rtol=rtol, atol=atol, t_eval=phis)
    if not sol.success:
        raise RuntimeError(f"integral curve failed: {sol.message}")
    qs = sol.y.T.copy()
    qs[:, 4] = phis
    return phis, qs


@dataclass
class StepPath:
    """The path of G over one step (spin from -amplitude to +amplitude, C fixed at C')."""

    phi: np.ndarray        # (n,) spin samples
    q: np.ndarray          # (n, 5)
    G: np.ndarray          # (n, 2) contact point on the ground
    arc_length: float      # m
    chord: float           # m, |G(end) - G(start)|
    heading_change: float  # rad, change of the precession psi over the step
    annulus_inner: float   # m
    annulus_outer: float   # m


def step_path(obj: ObjectModel, nutation: float, amplitude: float,
              n_points: int = 201) -> StepPath:
    """Integrate the passive motion from spin -amplitude to +amplitude with C at the origin."""
    check_pose(obj, nutation, amplitude)
    q0 = kinematics.configuration(obj, np.zeros(3), nutation=nutation, phi=-amplitude)
    phis, qs = integral_curve(obj, q0, amplitude, n_points)
    G = np.array([kinematics.points(obj, q)["G"][:2] for q in qs])
    # arc length by Gauss-Legendre on |dG/dphi| along the dense curve
    nodes, w = np.polynomial.legendre.leggauss(48)
    nodes = amplitude * nodes
    w = amplitude * w
    sol = solve_ivp(_null_rhs(obj), (-amplitude, amplitude), q0, method="DOP853", rtol=1e-11,
                    atol=1e-13, dense_output=True)
    arc = 0.0
    for ph, wi in zip(nodes, w, strict=True):
        q = sol.sol(ph)
        q[4] = ph
        n = kinematics.null_direction(obj, q)
        arc += wi * float(np.linalg.norm(g_velocity_along(q, n, obj.radius)))
    inner, outer, _ = annulus(obj, nutation)
    return StepPath(phi=phis, q=qs, G=G, arc_length=arc,
                    chord=float(np.linalg.norm(G[-1] - G[0])),
                    heading_change=float(qs[-1, 2] - qs[0, 2]),
                    annulus_inner=inner, annulus_outer=outer)
