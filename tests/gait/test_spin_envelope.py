"""The gait's spin envelope applies only where the spin is defined (away from upright)."""

from __future__ import annotations

import math

import numpy as np

from dynamics.kinematics import configuration, points
from dynamics.object import load_object
from dynamics.state import ObjectState
from planner.gait import Gait, GaitConfig

OBJ = load_object("large-steel")


def _state(t: float, nutation_deg: float, phi_deg: float) -> ObjectState:
    c = np.array([0.0, 0.0, OBJ.height_for_nutation(math.radians(nutation_deg))])
    q = configuration(OBJ, c, math.radians(nutation_deg))
    q[4] = math.radians(phi_deg)  # the spin as an estimate reports it
    p = points(OBJ, q)
    return ObjectState(t=t, q=q, qd=np.zeros(5), G=p["G"], D=p["D"], C=p["C"])


def _started(nutation_deg: float) -> Gait:
    s0 = _state(0.0, nutation_deg, 0.0)
    g = Gait(OBJ, GaitConfig(nutation=20.0, amplitude=40.0), s0.C)
    g.update(s0)
    g.command("start", 0.0)
    return g


def test_a_wandering_spin_estimate_at_upright_does_not_abort_the_tip() -> None:
    g = _started(3.0)
    g.update(_state(0.01, 3.0, -123.0))  # what an EKF reported at 3 deg of nutation
    assert str(g.phase) == "TIP_FORWARD"


def test_a_spin_out_of_bounds_while_leaning_aborts() -> None:
    g = _started(20.0)
    g.update(_state(0.01, 20.0, 85.0))
    assert str(g.phase) == "ABORT"
    assert any("spin 85.0 deg out of bounds" in r for r in g.status()["reasons"])
