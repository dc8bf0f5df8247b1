"""planner.allocation.FormationHeading: the heading a cable formation is oriented by."""

from __future__ import annotations

import math

import pytest

from planner.allocation import FormationHeading, heading_from_psi

DEG = math.radians


def test_held_near_upright_where_the_precession_is_undefined() -> None:
    f = FormationHeading(heading_from_psi(0.0))
    for k in range(200):  # 2 s of a wildly wandering psi at 3 deg of nutation
        h = f.update(0.01 * k, DEG(90.0) * math.sin(0.3 * k), DEG(3.0))
    assert h == pytest.approx(heading_from_psi(0.0), abs=1e-12)


def test_a_step_does_not_turn_it_and_a_turn_does() -> None:
    f = FormationHeading(heading_from_psi(0.0))
    # rocking: psi swings +-15 deg at the step period (0.8 s) about a fixed heading
    hs = [f.update(0.01 * k, DEG(15.0) * math.sin(2 * math.pi * 0.01 * k / 0.8), DEG(20.0))
          for k in range(800)]
    assert max(abs(h - heading_from_psi(0.0)) for h in hs) < DEG(3.0)
    # the walk turned by 30 deg: followed, never faster than 10 deg/s, reached in ~10 s
    t0 = 7.99  # the last rocking sample
    prev = hs[-1]
    for k in range(1, 2001):
        h = f.update(t0 + 0.01 * k, DEG(30.0), DEG(20.0))
        assert abs(h - prev) <= DEG(10.0) * 0.01 + 1e-12
        prev = h
    assert h == pytest.approx(heading_from_psi(DEG(30.0)), abs=DEG(0.5))


def test_follows_across_the_wrap_the_short_way() -> None:
    f = FormationHeading(math.remainder(heading_from_psi(DEG(88.0)), math.tau))  # 178 deg
    for k in range(1, 3001):
        h = f.update(0.01 * k, DEG(94.0), DEG(20.0))  # the lean at 184 = -176 deg
        assert abs(math.remainder(h - DEG(181.0), math.tau)) <= DEG(3.0) + 1e-9  # the short way
    assert math.remainder(h - DEG(-176.0), math.tau) == pytest.approx(0.0, abs=DEG(0.5))
    assert f.heading == pytest.approx(h)


def test_nan_input_keeps_the_last_heading() -> None:
    f = FormationHeading(1.0)
    f.update(0.0, 0.2, DEG(20.0))
    h = f.update(0.1, math.nan, DEG(20.0))
    assert math.isfinite(h) and f.update(0.2, 0.3, math.nan) == h
