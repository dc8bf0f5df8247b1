"""The object's mechanical energy: the one definition the estimator, the planner and the
reports use.

E = T + V with T the kinetic energy of the point mass and V = m g z_CM (ground at z = 0).
The oscillation energy E_osc = E - V_eq(h) is E above the equilibrium (phi = 0) that the object
would have with C at its current height h: zero at rest in equilibrium, and the quantity the
energy controller regulates.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics import dae
from dynamics.object import ObjectModel


def mechanical_energy(obj: ObjectModel, q: np.ndarray, qd: np.ndarray) -> float:
    """E = T + V (J)."""
    T, V = dae.energy(np.concatenate([q[:5], qd[:5]]), obj.params)
    return T + V


def equilibrium_potential(obj: ObjectModel, c_height: float) -> float:
    """V at the equilibrium phi = 0 with C at height c_height (theta = acos(h / L))."""
    th = math.acos(max(-1.0, min(1.0, c_height / obj.apex_height)))
    return obj.mass * obj.g * (obj.radius * math.sin(th) + obj.z_cm * math.cos(th)
                               - obj.x_cm * math.sin(th))


def oscillation_energy(obj: ObjectModel, q: np.ndarray, qd: np.ndarray) -> float:
    """E_osc = E - V_eq(height of C) (J)."""
    c = dae.c_position(q, obj.params)
    return mechanical_energy(obj, q, qd) - equilibrium_potential(obj, float(c[2]))


def potential_at_rest(obj: ObjectModel, c_height: float, phi: float) -> float:
    """V with C at height c_height and the spin phi (theta from the holonomic constraint)."""
    from dynamics.kinematics import nutation_at

    th = nutation_at(obj, c_height, phi)
    return obj.mass * obj.g * (obj.radius * math.sin(th) + obj.z_cm * math.cos(th)
                               - obj.x_cm * math.cos(phi) * math.sin(th))


def amplitude_energy(obj: ObjectModel, nutation: float, amplitude: float) -> float:
    """E_osc of free rocking at spin amplitude `amplitude` with C held at L cos(nutation)."""
    h = obj.height_for_nutation(nutation)
    return potential_at_rest(obj, h, amplitude) - equilibrium_potential(obj, h)
