"""Availability of the passive oscillatory dynamics (Sec. IV-C).

The object rocks passively at a nutation when, with C held at L cos(nutation), its centre of
mass is lowest at phi = 0 over the whole reachable set of spins (the integral curve through the
annulus of G, Sec. IV-B), so that gravity always pulls it back to phi = 0 like a roly-poly toy.
We check, in order: the point-mass model is not singular (x_CM != R), the height of C is
reachable, V''(0) > 0 (phi = 0 is a stable equilibrium), and V(phi) > V(0) for every reachable
spin 0 < |phi| <= phi_max (V is even in phi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynamics.contact import max_spin
from dynamics.energy import potential_at_rest
from dynamics.object import ObjectError, ObjectModel
from dynamics.period import potential_curvature


@dataclass
class Availability:
    """Whether the object oscillates passively at this nutation, and why (or why not)."""

    oscillates: bool
    reason: str
    curvature: float          # V''(0), J/rad^2 (nan if not computed)
    max_spin: float           # largest reachable spin, rad (nan if not computed)
    lowest_spin: float        # spin of the lowest CM on the reachable set, rad

    def to_dict(self) -> dict:
        return {"oscillates": self.oscillates, "reason": self.reason,
                "curvature_J_per_rad2": self.curvature,
                "max_spin_deg": math.degrees(self.max_spin),
                "lowest_spin_deg": math.degrees(self.lowest_spin)}


def check(obj: ObjectModel, nutation: float, samples: int = 721) -> Availability:
    """Sec. IV-C test for `obj` with C held at L cos(nutation) (nutation in rad)."""
    nan = float("nan")
    if abs(obj.x_cm - obj.radius) < 1e-6 * obj.radius:
        return Availability(False, f"x_cm = radius = {obj.radius} m: the CM lies on the axis CG "
                            "and gravity has no moment about it (singular point-mass model)",
                            nan, nan, nan)
    if not 0.0 < nutation < math.pi / 2:
        return Availability(False, f"nutation {math.degrees(nutation):.2f} deg is outside "
                            "(0, 90) deg: C cannot be held at L cos(nutation) > 0", nan, nan, nan)
    h = obj.height_for_nutation(nutation)
    k = potential_curvature(obj, nutation)
    phi_max = max_spin(obj, nutation)
    phis = np.linspace(0.0, phi_max, samples)
    try:
        V = np.array([potential_at_rest(obj, h, p) for p in phis])
    except ObjectError as e:
        return Availability(False, f"height of C not reachable: {e}", k, phi_max, nan)
    i_low = int(np.argmin(V))
    if not k > 0:
        return Availability(
            False, f"V''(0) = {k:.4g} J/rad^2 <= 0: phi = 0 is not a stable equilibrium (the CM "
            f"is too high or the base edge too curved for nutation {math.degrees(nutation):.1f} "
            "deg)", k, phi_max, float(phis[i_low]))
    if i_low != 0 or np.any(V[1:] <= V[0]):
        j = int(np.argmax(V[1:] <= V[0])) + 1
        return Availability(
            False, f"the CM is not lowest at phi = 0: V({math.degrees(phis[j]):.1f} deg) <= V(0) "
            f"(lowest at spin {math.degrees(phis[i_low]):.1f} deg)", k, phi_max,
            float(phis[i_low]))
    return Availability(
        True, f"CM lowest at phi = 0 on the reachable set (|phi| <= "
        f"{math.degrees(phi_max):.1f} deg), V''(0) = {k:.4g} J/rad^2 > 0", k, phi_max, 0.0)
