"""Passive rocking with C held fixed conserves energy; constraints and C stay at round-off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import integrate, passive
from dynamics.object import PRESETS
from dynamics.period import period_quadrature, release_state


@pytest.mark.parametrize("name,nut,amp", [("large-steel", 20, 20), ("moai", 15, 20)])
def test_energy_conservation_10_periods(name, nut, amp):
    obj = PRESETS[name]
    n, a = math.radians(nut), math.radians(amp)
    ad = passive.run_adaptive(obj, n, a, 10)
    fx = passive.run_fixed_step(obj, n, a, 10, dt=1e-3)
    print(f"{name}: drift/E_osc adaptive {ad.energy_drift_rel:.2e}, fixed 1 kHz "
          f"{fx.energy_drift_rel:.2e}; residual {ad.constraint_residual_max:.1e} / "
          f"{fx.constraint_residual_max:.1e} m/s; C drift {ad.c_drift:.1e} / {fx.c_drift:.1e} m")
    assert ad.sim_time == pytest.approx(10 * period_quadrature(obj, n, a), rel=1e-6)
    assert ad.energy_drift_rel < 1e-6
    assert fx.energy_drift_rel < 1e-6
    # constraint residual (m/s) and drift of C (m) at round-off
    assert ad.constraint_residual_max < 1e-9
    assert fx.constraint_residual_max < 1e-13
    assert ad.c_drift < 1e-10 and fx.c_drift < 1e-10
    # both integrators give the same period as the quadrature
    T = period_quadrature(obj, n, a)
    assert ad.period == pytest.approx(T, rel=1e-6)
    assert fx.period == pytest.approx(T, rel=1e-5)
    # and the motion is a rocking between -amplitude and +amplitude
    assert np.max(ad.y[:, 4]) == pytest.approx(a, abs=1e-6)
    assert np.min(ad.y[:, 4]) == pytest.approx(-a, abs=1e-4)


def test_events_are_quarter_periods():
    obj = PRESETS["small-steel"]
    n, a = math.radians(25), math.radians(15)
    T = period_quadrature(obj, n, a)
    sol = integrate.simulate(obj, release_state(obj, n, a), 2.1 * T)
    np.testing.assert_allclose(sol.phi_zero_t, T * np.array([0.25, 0.75, 1.25, 1.75]),
                               rtol=1e-7)
    np.testing.assert_allclose(sol.turning_t, T * np.array([0.5, 1.0, 1.5, 2.0]), rtol=1e-7)
    np.testing.assert_allclose(np.abs(sol.turning_y[:, 4]), a, atol=1e-8)
    np.testing.assert_allclose(sol.phi_zero_y[:, 4], 0, atol=1e-12)
    # terminal after two turning points
    sol2 = integrate.simulate(obj, release_state(obj, n, a), 5 * T, max_events=2)
    assert sol2.t[-1] == pytest.approx(T, rel=1e-7)


def test_fixed_step_driver_forms_agree_and_report_progress():
    """C held (None), a 6-vector, a callable and a sampled (n, 3, 6) array give one result."""
    obj = PRESETS["large-steel"]
    y0 = release_state(obj, 0.35, 0.3)
    ref = integrate.held_ref(obj, y0)
    calls = []
    a = integrate.run_fixed(obj, y0, 1e-3, 1500, chunk=400,
                            progress=lambda d, t: calls.append((d, t)))
    b = integrate.run_fixed(obj, y0, 1e-3, 1500, c_ref=ref)
    c = integrate.run_fixed(obj, y0, 1e-3, 1500, c_ref=lambda t: ref)
    d = integrate.run_fixed(obj, y0, 1e-3, 1500,
                            c_ref=np.broadcast_to(ref, (1500, 3, 6)).copy())
    assert calls == [(400, 1500), (800, 1500), (1200, 1500), (1500, 1500)]
    for r in (b, c, d):
        np.testing.assert_array_equal(r.y, a.y)
    assert a.y.shape == (1500, 10) and a.lam.shape == (1500, 4)
    with pytest.raises(ValueError, match="shape"):
        integrate.run_fixed(obj, y0, 1e-3, 10, c_ref=np.zeros((5, 3, 6)))
