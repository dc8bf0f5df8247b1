"""Availability of the passive oscillation (Sec. IV-C)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.availability import check
from dynamics.energy import potential_at_rest
from dynamics.object import PRESETS, ObjectModel
from dynamics.period import period_simulation


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_oscillate(name):
    a = check(PRESETS[name], math.radians(20))
    assert a.oscillates, a.reason
    assert a.curvature > 0 and "lowest at phi = 0" in a.reason


def test_high_cm_has_no_stable_equilibrium_and_indeed_falls_over():
    tall = ObjectModel("tall", 1.0, 0.1, 1.5, 0.05, 1.2)
    a = check(tall, math.radians(30))
    assert not a.oscillates and "V''(0)" in a.reason
    # the dynamics agrees: released near phi = 0 it does not come back
    h = tall.height_for_nutation(math.radians(30))
    V = [potential_at_rest(tall, h, p) for p in np.linspace(0, 0.5, 6)]
    assert all(b < c for b, c in zip(V[1:], V, strict=False))
    with pytest.raises(Exception, match="no oscillation|did not come back"):
        period_simulation(tall, math.radians(30), math.radians(5))


def test_local_minimum_only_is_rejected():
    """V''(0) > 0 but the CM is lower elsewhere on the reachable set."""
    tall = ObjectModel("tall", 1.0, 0.1, 1.5, 0.05, 1.2)
    a = check(tall, math.radians(5))
    assert a.curvature > 0
    assert not a.oscillates and "not lowest at phi = 0" in a.reason
    assert a.lowest_spin > 0


def test_nutation_limits():
    a = check(PRESETS["moai"], math.radians(90))
    assert not a.oscillates and "outside (0, 90)" in a.reason
