"""Period of free rocking: simulation (event times) vs energy quadrature vs linearisation."""

from __future__ import annotations

import math

import pytest

from dynamics import period as P
from dynamics.object import PRESETS, ObjectError

CASES = [("large-steel", 20, 10), ("large-steel", 30, 40), ("medium-steel", 25, 20),
         ("small-steel", 15, 30), ("moai", 15, 20), ("moai", 30, 5)]


@pytest.mark.parametrize("name,nut,amp", CASES)
def test_simulation_agrees_with_quadrature(name, nut, amp):
    obj = PRESETS[name]
    n, a = math.radians(nut), math.radians(amp)
    t_sim = P.period_simulation(obj, n, a)
    t_quad = P.period_quadrature(obj, n, a)
    assert abs(t_sim - t_quad) / t_quad < 1e-4
    # the quadrature itself is converged
    assert P.period_quadrature(obj, n, a, nodes=200) == pytest.approx(t_quad, rel=1e-8)


@pytest.mark.parametrize("name", list(PRESETS))
def test_tends_to_the_linearized_period(name):
    obj = PRESETS[name]
    n = math.radians(20)
    t0 = P.linearized_period(obj, n)
    ts = {a: P.period_quadrature(obj, n, math.radians(a)) for a in (8, 4, 2, 1)}
    errs = [abs(ts[a] - t0) / t0 for a in (8, 4, 2, 1)]
    # the deviation falls like amplitude^2 (a factor ~4 per halving) and is small at 1 deg
    for big, small in zip(errs, errs[1:], strict=False):
        assert 3.5 < big / small < 4.5
    assert errs[-1] < 1e-3
    # Richardson extrapolation to zero amplitude lands on the linearised period
    assert (4 * ts[1] - ts[2]) / 3 == pytest.approx(t0, rel=1e-5)
    # and the simulated small-amplitude period too
    assert P.period_simulation(obj, n, math.radians(1)) == pytest.approx(ts[1], rel=1e-6)


def test_linearized_curvature_matches_finite_differences():
    obj = PRESETS["moai"]
    n = math.radians(15)
    h = 1e-3
    _, vp = P.reduced_terms(obj, n, h)
    _, v0 = P.reduced_terms(obj, n, 0.0)
    fd = 2 * (vp - v0) / h**2
    assert fd == pytest.approx(P.potential_curvature(obj, n), rel=1e-5)


def test_moai_period_near_paper():
    """Sec. VII-F1b: 'the oscillation period of the object is 0.8 s' at nutation 15 deg."""
    obj = PRESETS["moai"]
    got = {a: P.period(obj, math.radians(15), math.radians(a)) for a in (15, 20)}
    print(f"moai, nutation 15 deg: period {got[15]:.3f} s at amplitude 15 deg, "
          f"{got[20]:.3f} s at 20 deg (paper: 0.8 s)")
    for t in got.values():
        assert abs(t - 0.8) / 0.8 < 0.15


def test_impossible_pose_names_the_limit():
    obj = PRESETS["large-steel"]
    with pytest.raises(ObjectError, match="past vertical"):
        P.period(obj, math.radians(80), math.radians(90))
    with pytest.raises(ObjectError, match="outside"):
        P.period(obj, math.radians(20), 0.0)
    with pytest.raises(ValueError, match="unknown method"):
        P.period(obj, 0.3, 0.3, "euler")
