"""Kinematics of the constrained object: frames, the points D, G, C, CM, Euler rates, and the
configurations and velocities consistent with the constraints.

Frames follow the paper (eq. 11): {s} world, z up; {b} at the disk centre D with x_b toward the
contact point G, y_b parallel to the ground, z_b the disk axis; the object itself is {b} turned by
the spin phi about z_b. q = (x_D, y_D, psi, theta, phi): precession, nutation, spin.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics import _generated as gen
from dynamics.object import ObjectError, ObjectModel


def frame_b(psi: float, theta: float) -> np.ndarray:
    """Columns x_b, y_b, z_b of {b} in {s} (eq. 11)."""
    cps, sps, cth, sth = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    return np.array([[-sps * cth, -cps, -sps * sth],
                     [cps * cth, -sps, cps * sth],
                     [-sth, 0.0, cth]])


def body_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation from the object's body frame (spinning with phi) to {s}."""
    cph, sph = math.cos(q[4]), math.sin(q[4])
    rz = np.array([[cph, -sph, 0.0], [sph, cph, 0.0], [0.0, 0.0, 1.0]])
    return frame_b(q[2], q[3]) @ rz


def points(obj: ObjectModel, q: np.ndarray) -> dict[str, np.ndarray]:
    """World positions of D (disk centre), CM, C (control point) and G (contact point)."""
    D, CM, C, G = (np.empty(3) for _ in range(4))
    gen.points(*[float(v) for v in q[:5]], *obj.params, D, CM, C, G)
    return {"D": D, "CM": CM, "C": C, "G": G}


def jacobians(obj: ObjectModel, q: np.ndarray) -> dict[str, np.ndarray]:
    """3x5 velocity Jacobians of CM and C (position derivatives) and of the rim point at G."""
    JCM, JC, JG = (np.empty((3, 5)) for _ in range(3))
    gen.jacobians(*[float(v) for v in q[:5]], *obj.params, JCM, JC, JG)
    return {"CM": JCM, "C": JC, "G": JG}


def constraint_matrix(obj: ObjectModel, q: np.ndarray, qd: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A(q) (eq. 18) and Adot(q, qd) qd."""
    A = np.empty((4, 5))
    Adq = np.empty(4)
    qd = np.zeros(5) if qd is None else qd
    gen.constraint_terms(*[float(v) for v in q[:5]], *[float(v) for v in qd[:5]], *obj.params,
                         A, Adq)
    return A, Adq


def euler_map(q: np.ndarray) -> np.ndarray:
    """E(q) with omega_body = E(q) @ (psid, thetad, phid), the angular velocity of the object
    expressed in its own (spinning) body frame."""
    Rb = body_rotation(q)
    fb = frame_b(q[2], q[3])
    cols = np.column_stack([np.array([0.0, 0.0, 1.0]), fb[:, 1], fb[:, 2]])
    return Rb.T @ cols


def euler_rates_to_body(q: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Body angular velocity (object frame) from the Euler rates (psid, thetad, phid)."""
    return euler_map(q) @ rates


def body_to_euler_rates(q: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """Euler rates (psid, thetad, phid) from the body angular velocity; singular at theta = 0,
    where precession and spin share an axis."""
    E = euler_map(q)
    if abs(math.sin(q[3])) < 1e-9:
        raise ObjectError("Euler rates are undefined at nutation theta = 0 (gimbal lock)")
    return np.linalg.solve(E, omega_body)


def nutation_at(obj: ObjectModel, c_height: float, phi: float) -> float:
    """Nutation theta at spin phi for C at height c_height (the holonomic constraint solved
    exactly): c_z = R sin(theta) (1 - cos(phi)) + L cos(theta)."""
    a = obj.radius * (1.0 - math.cos(phi))
    L = obj.apex_height
    rho = math.hypot(a, L)
    if not 0.0 < c_height <= rho:
        raise ObjectError(
            f"{obj.name}: C at height {c_height:.4f} m cannot be reached at spin "
            f"{math.degrees(phi):.1f} deg (limit 0 < height <= {rho:.4f} m)"
        )
    return math.atan2(a, L) + math.acos(c_height / rho)


def height_about_contact(g: np.ndarray, radius: float, position: np.ndarray,
                         velocity: np.ndarray, acceleration: np.ndarray
                         ) -> tuple[float, float, float] | None:
    """Height of C, and its rate and acceleration, for C's horizontal motion (position,
    velocity, acceleration; the first two components are used) with the object turning about
    the contact point g: C on the sphere |C - g| = radius. The body point at G is at rest while
    the object rolls, so C's velocity is normal to GC and its height follows its horizontal
    motion; a robot that holds C rigidly (a taut cable, a gripper) must be sent that height,
    not the one last measured. None where C would not be above g (|C' - g'| near radius)."""
    d = np.asarray(position, float)[:2] - np.asarray(g, float)[:2]
    v = np.asarray(velocity, float)[:2]
    a = np.asarray(acceleration, float)[:2]
    s2 = radius * radius - float(d @ d)
    if not s2 > (0.05 * radius) ** 2:
        return None
    s = math.sqrt(s2)
    dv = float(d @ v)
    vz = -dv / s
    az = -(float(v @ v) + float(d @ a)) / s - dv * dv / (s2 * s)
    return float(g[2]) + s, vz, az


def configuration(obj: ObjectModel, c: np.ndarray, nutation: float | None = None,
                  phi: float = 0.0, psi: float = 0.0) -> np.ndarray:
    """q with C exactly at `c` (3-vector) and the given spin and precession.

    With `nutation` given, the height of C is taken from it (C at L cos(nutation), the CLI's
    definition of nutation) and c[2] is ignored."""
    c = np.asarray(c, dtype=float)
    if nutation is not None:
        if not 0.0 < nutation < math.pi / 2:
            raise ObjectError(
                f"nutation {math.degrees(nutation):.2f} deg is outside (0, 90) deg"
            )
        cz = obj.height_for_nutation(nutation)
    else:
        cz = float(c[2])
    theta = nutation_at(obj, cz, phi)
    q = np.array([0.0, 0.0, psi, theta, phi])
    C = points(obj, q)["C"]
    q[0] = c[0] - C[0]
    q[1] = c[1] - C[1]
    return q


def null_direction(obj: ObjectModel, q: np.ndarray) -> np.ndarray:
    """The null space of A(q), scaled so its spin component is 1: the one passive motion with
    C and G at rest."""
    A, _ = constraint_matrix(obj, q)
    _, _, vt = np.linalg.svd(A)
    n = vt[-1]
    if abs(n[4]) < 1e-12:
        raise ObjectError("the passive motion has no spin component here")
    return n / n[4]


def consistent_velocity(obj: ObjectModel, q: np.ndarray, phi_dot: float,
                        c_velocity: np.ndarray | None = None) -> np.ndarray:
    """q_dot satisfying A q_dot = (0, 0, v_C) with the given spin rate."""
    A, _ = constraint_matrix(obj, q)
    b = np.zeros(4)
    if c_velocity is not None:
        b[2:] = np.asarray(c_velocity, dtype=float)[:2]
    # particular solution with zero spin rate, plus phi_dot along the null direction
    Ar = A[:, :4]
    qd = np.zeros(5)
    qd[:4] = np.linalg.solve(Ar, b)
    return qd + phi_dot * null_direction(obj, q)
