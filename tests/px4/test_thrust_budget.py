"""The thrust budget of the dual-quad setting (planner.flight.static_thrust): what a
paper-class vehicle (0.25 kg, 12.26 N: 20 % hovering, ~100 % lifting 1 kg) needs to hold the
object at rest at the paper's nutation 55 deg, against the paper's Fig. 13(c) thrusts."""

from __future__ import annotations

import math

import pytest

from dynamics.object import load_object
from planner.flight import static_thrust

NUT = math.radians(55.0)


@pytest.mark.parametrize("angle,paper", [(90.0, 0.259), (120.0, 0.269)])
def test_the_papers_thrusts_are_what_the_18_kg_object_needs_at_rest(angle, paper):
    """large-steel (1.8 kg) at rest needs 25.7 / 27.1 %, within 0.3 % of the paper's measured
    25.9 / 26.9 %; with the add-on (2.6 kg) 28.7 / 31.1 %: at 120 deg more than the 30 % the
    walk may use before it has rocked at all."""
    light = static_thrust(load_object("large-steel"), "dual-quad-cable", NUT, 0.25, 12.26,
                          angle)
    heavy = static_thrust(load_object("large-steel-addon"), "dual-quad-cable", NUT, 0.25,
                          12.26, angle)
    assert len(light) == len(heavy) == 2
    assert light[0] == pytest.approx(light[1], abs=1e-9)  # the V is symmetric at rest
    assert light[0] == pytest.approx(paper, abs=0.003)
    assert heavy[0] == pytest.approx(0.287 if angle == 90.0 else 0.311, abs=0.002)
    # the tension grows with the object's weight, the vehicle's own part does not
    hover = 0.25 * 9.81 / 12.26
    assert (heavy[0] - hover) > (light[0] - hover) * 1.2


def test_a_vehicle_that_cannot_hover_is_refused():
    with pytest.raises(ValueError, match="max_thrust_n > m g"):
        static_thrust(load_object("large-steel"), "dual-quad-cable", NUT, 0.25, 2.0)


def test_caging_robots_hold_no_cable():
    assert static_thrust(load_object("large-steel"), "single-quad-caging", math.radians(20.0),
                         0.25, 12.26) == []
