"""planner.flight for a caging robot (single-quad-caging): the load of the object on the C it
holds, fed forward as the acceleration that balances it from its arrival at C to its landing.
The planner's load is the world's (sim.px4_emulator.coupling.caging_response): the same DAE."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.kinematics import configuration, consistent_velocity
from dynamics.object import load_object
from planner.allocation import static_force
from planner.flight import CAGE_M, FlightConfig, FlightPlan, caging_loads
from sim.px4_emulator.coupling import caging_response

OBJ = load_object("large-steel")


def _static(nutation_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    F, C, G = static_force(OBJ, math.radians(nutation_deg))
    return F, C, (C - G) / np.linalg.norm(C - G)


def test_caging_load_is_the_horizontal_member_the_world_applies() -> None:
    """The object pushes a robot holding C with the horizontal member of the force at C (the U
    slides along the rod, the part along GC goes to the ground): at nutation 20 deg it is the
    world's caging reaction (-f0 of the DAE), 1.1 N pushing the robot back toward upright;
    a robot farther than CAGE_M from C holds nothing, and two holding robots share it."""
    F, C, gh = _static(20.0)
    q = np.asarray(configuration(OBJ, np.zeros(3), math.radians(20.0)), float)
    f0, _ = caging_response(np.array(OBJ.params), np.concatenate(
        [q, consistent_velocity(OBJ, q, 0.0)]))
    near = C + np.array([0.01, -0.02, 0.30])  # height does not matter: the rod slides
    loads = caging_loads(C, F, gh, {"q0": near}, ["q0"])
    assert loads["q0"] == pytest.approx(-f0, abs=1e-9)
    assert loads["q0"][2] == 0.0 and 1.0 < np.linalg.norm(loads["q0"]) < 1.2
    far = C + np.array([CAGE_M + 0.01, 0.0, 0.0])
    assert np.all(caging_loads(C, F, gh, {"q0": far}, ["q0"])["q0"] == 0.0)
    assert np.all(caging_loads(C, F, gh, {"q0": None}, ["q0"])["q0"] == 0.0)
    two = caging_loads(C, F, gh, {"q0": near, "q1": C}, ["q0", "q1"])
    assert two["q0"] == pytest.approx(-f0 / 2, abs=1e-9)
    assert two["q1"] == pytest.approx(-f0 / 2, abs=1e-9)


def test_caging_feed_forward_in_every_phase_while_holding_c() -> None:
    """The target acceleration of a caging robot balances the load it holds, F_h / m, in the
    formation (it holds C from its arrival, before any start), during the gait and while the
    team's cables would slacken; none without vehicle_mass_kg or without loads."""
    F, C, gh = _static(20.0)
    m = 0.25
    fl = FlightPlan(["q0"], [None], FlightConfig(vehicle_mass_kg=m, feedforward="measured"))
    target = {"q0": (C.copy(), np.zeros(3))}
    measured = {"q0": C.copy()}
    a_c = np.array([0.5, -0.2, 0.0])

    def acc(t: float) -> np.ndarray:
        loads, c_acc = fl.feedforward(C, C - gh, F, a_c, measured)
        return fl.targets(t, C, target, measured, c_acceleration=c_acc, loads=loads)["q0"][2]

    fh = -caging_loads(C, F, gh, measured, ["q0"])["q0"]
    assert acc(0.0) == pytest.approx(fh / m, abs=1e-9)  # FORMATION: no C acceleration yet
    fl.pretension(0.1)
    fl.advance(5.0)
    assert fl.phase == "TAUT"
    assert acc(5.0) == pytest.approx(a_c + fh / m, abs=1e-9)
    fl.slacken(6.0)
    assert acc(6.0) == pytest.approx(fh / m + a_c, abs=1e-9)  # s = 1 at the ramp's start
    plain = FlightPlan(["q0"], [None], FlightConfig(feedforward="measured"))
    loads, c_acc = plain.feedforward(C, C - gh, F, a_c, measured)
    out = plain.targets(0.0, C, target, measured, c_acceleration=c_acc, loads=loads)
    assert np.all(out["q0"][2] == 0.0)
