"""The period of free rocking with C held fixed (Sec. IV-A, Fig. 3b).

The object is released at rest at spin phi = amplitude with C at height L cos(nutation) (the
nutation of docs/architecture.md). With C and G at rest the motion has one degree of
freedom: q moves
along the null direction n of A(q), scaled to unit spin rate, so q_dot = phi_dot n and

    E = 1/2 m_eff(phi) phi_dot^2 + V(phi),   m_eff(phi) = m |J_CM(q) n(q)|^2,

with theta(phi) from the holonomic constraint (`kinematics.nutation_at`). By the rotational
symmetry about the vertical through C, m_eff and V depend on phi only, and V is even in phi, so

    T = 2 * integral_{-A}^{A} sqrt(m_eff / (2 (V(A) - V(phi)))) dphi.

The substitution phi = A sin(u) removes the inverse-square-root singularity at the turning
points (the integrand becomes smooth), so Gauss-Legendre quadrature converges fast. The
linearised period is 2 pi sqrt(m_eff(0) / V''(0)), with V''(0) in closed form.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics import integrate, kinematics
from dynamics.energy import potential_at_rest
from dynamics.object import ObjectError, ObjectModel


def check_pose(obj: ObjectModel, nutation: float, amplitude: float) -> None:
    """Raise ObjectError naming the limit if the release pose cannot exist."""
    if not 0.0 < nutation < math.pi / 2:
        raise ObjectError(f"nutation {math.degrees(nutation):.2f} deg is outside (0, 90) deg")
    if not 0.0 < amplitude < math.pi:
        raise ObjectError(
            f"amplitude {math.degrees(amplitude):.2f} deg is outside (0, 180) deg"
        )
    # raises with the height limit if C cannot be at that height at this spin
    th = kinematics.nutation_at(obj, obj.height_for_nutation(nutation), amplitude)
    if th > math.pi / 2:
        raise ObjectError(
            f"{obj.name}: amplitude {math.degrees(amplitude):.1f} deg at nutation "
            f"{math.degrees(nutation):.1f} deg tips the base past vertical (theta = "
            f"{math.degrees(th):.1f} deg > 90 deg); use a smaller amplitude or nutation"
        )


def release_state(obj: ObjectModel, nutation: float, amplitude: float,
                  c: np.ndarray | None = None, psi: float = 0.0) -> np.ndarray:
    """y0 = (q, 0): at rest at spin `amplitude` (either sign), C at (c_x, c_y, L cos(nutation))."""
    check_pose(obj, nutation, abs(amplitude))
    c = np.zeros(3) if c is None else np.asarray(c, dtype=float)
    q = kinematics.configuration(obj, c, nutation=nutation, phi=amplitude, psi=psi)
    return np.concatenate([q, np.zeros(5)])


def reduced_terms(obj: ObjectModel, nutation: float, phi: float) -> tuple[float, float]:
    """(m_eff(phi), V(phi)) of the reduced 1-DOF system for C at height L cos(nutation)."""
    h = obj.height_for_nutation(nutation)
    q = kinematics.configuration(obj, np.zeros(3), nutation=nutation, phi=phi)
    n = kinematics.null_direction(obj, q)
    v = kinematics.jacobians(obj, q)["CM"] @ n
    return obj.mass * float(v @ v), potential_at_rest(obj, h, phi)


def potential_curvature(obj: ObjectModel, nutation: float) -> float:
    """V''(0) (J/rad^2). Near phi = 0, theta = theta0 + R phi^2 / (2L) + O(phi^4), so
    V'' = m g [ (R cos th0 - z_CM sin th0 - x_CM cos th0) R / L + x_CM sin th0 ]."""
    R, L, x, z = obj.radius, obj.apex_height, obj.x_cm, obj.z_cm
    s, c = math.sin(nutation), math.cos(nutation)
    return obj.mass * obj.g * ((R * c - z * s - x * c) * R / L + x * s)


def linearized_period(obj: ObjectModel, nutation: float) -> float:
    """Small-amplitude period 2 pi sqrt(m_eff(0) / V''(0)) (s)."""
    k = potential_curvature(obj, nutation)
    if not k > 0:
        raise ObjectError(
            f"{obj.name}: phi = 0 is not a stable equilibrium at nutation "
            f"{math.degrees(nutation):.1f} deg (V''(0) = {k:.4g} J/rad^2 <= 0)"
        )
    m0, _ = reduced_terms(obj, nutation, 0.0)
    return 2.0 * math.pi * math.sqrt(m0 / k)


def period_quadrature(obj: ObjectModel, nutation: float, amplitude: float,
                      nodes: int = 96) -> float:
    """Full period by energy quadrature of the reduced system (s)."""
    check_pose(obj, nutation, amplitude)
    u, w = np.polynomial.legendre.leggauss(nodes)
    u = 0.5 * math.pi * u           # nodes on (-pi/2, pi/2)
    w = 0.5 * math.pi * w
    _, VA = reduced_terms(obj, nutation, amplitude)
    total = 0.0
    for ui, wi in zip(u, w, strict=True):
        phi = amplitude * math.sin(ui)
        m, V = reduced_terms(obj, nutation, phi)
        dv = VA - V
        if not dv > 0:
            raise ObjectError(
                f"{obj.name}: no oscillation at nutation {math.degrees(nutation):.1f} deg, "
                f"amplitude {math.degrees(amplitude):.1f} deg (V(phi) >= V(amplitude) inside)"
            )
        total += wi * math.sqrt(m / (2.0 * dv)) * amplitude * math.cos(ui)
    return 2.0 * total


def period_simulation(obj: ObjectModel, nutation: float, amplitude: float,
                      rtol: float = 1e-11, atol: float = 1e-12) -> float:
    """Full period by simulation of the DAE: the time of the second turning point (s)."""
    y0 = release_state(obj, nutation, amplitude)
    t_guess = 4.0 * period_quadrature(obj, nutation, amplitude, nodes=24)
    sol = integrate.simulate(obj, y0, t_guess, rtol=rtol, atol=atol, max_events=2)
    if len(sol.turning_t) < 2:
        raise ObjectError(
            f"{obj.name}: the object did not come back to rest within {t_guess:.2f} s "
            f"({sol.message})"
        )
    return float(sol.turning_t[1])


def period(obj: ObjectModel, nutation: float, amplitude: float, method: str = "sim") -> float:
    """Full period of free rocking (s) by `method` "sim" or "quadrature"."""
    if method == "sim":
        return period_simulation(obj, nutation, amplitude)
    if method == "quadrature":
        return period_quadrature(obj, nutation, amplitude)
    raise ValueError(f"unknown method '{method}'; use 'sim' or 'quadrature'")
