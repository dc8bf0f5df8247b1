"""Driven dynamics: dE/dt equals the power of the forces at C plus the damping power.

P = lam_C . v_C (the robot's horizontal constraint force; the contact force at G does no work
since the material point at G is at rest) + f_ext . v_C - c_spin phi_dot^2."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import simpson

from dynamics import dae, integrate, kinematics
from dynamics.object import PRESETS
from dynamics.period import release_state


def _c_motion(c0: np.ndarray, amp: float, w: float):
    def ref(t: float) -> np.ndarray:
        s, c = math.sin(w * t), math.cos(w * t)
        return np.array([c0[0] + amp * s, c0[1] + 0.5 * amp * (1 - c),
                         amp * w * c, 0.5 * amp * w * s,
                         -amp * w * w * s, 0.5 * amp * w * w * c])
    return ref


@pytest.mark.parametrize("name", ["large-steel", "moai"])
def test_energy_balance_along_a_driven_trajectory(name):
    obj = PRESETS[name]
    p = np.array(obj.params)
    y0 = release_state(obj, math.radians(20), math.radians(15))
    c0 = dae.c_position(y0[:5], obj.params)
    ref = _c_motion(c0, 0.04 * obj.apex_height, 3.0)
    y0[5:] = kinematics.consistent_velocity(obj, y0[:5], 0.3, ref(0.0)[2:4])
    fext = np.array([0.3, -0.2, 0.5]) * obj.mass
    c_spin = 0.05 * obj.mass
    t = np.linspace(0.0, 1.2, 2401)
    sol = integrate.simulate(obj, y0, 1.2, c_ref=ref, fext=fext, c_spin=c_spin, t_eval=t)
    assert sol.success
    E = np.empty(len(t))
    P = np.empty(len(t))
    P_damp = np.empty(len(t))
    for k, (tk, y) in enumerate(zip(sol.t, sol.y, strict=True)):
        T, V = dae.energy(y, obj.params)
        E[k] = T + V
        r = ref(tk)
        _, lam = dae.accelerations(y, p, r, fext, c_spin, 0.0)
        vC = kinematics.jacobians(obj, y[:5])["C"] @ y[5:]
        # C follows its reference; the G multipliers do no work
        np.testing.assert_allclose(vC[:2], r[2:4], atol=1e-8)
        P_damp[k] = -c_spin * y[9] ** 2
        P[k] = lam[2] * vC[0] + lam[3] * vC[1] + fext @ vC + P_damp[k]
    # pointwise: central differences of E (truncation error O(dt^2)) against P
    dE = np.gradient(E, t)
    scale = np.max(np.abs(P))
    assert np.max(np.abs(dE[2:-2] - P[2:-2])) < 1e-4 * scale
    # integrated: the work done equals the energy change
    work = simpson(P, x=t)
    assert E[-1] - E[0] == pytest.approx(work, abs=1e-8 * simpson(np.abs(P), x=t))
    # the damping alone takes energy out; the test is not trivially satisfied by it
    assert simpson(P_damp, x=t) < 0
    assert abs(E[-1] - E[0]) > 1e-3 * simpson(np.abs(P), x=t)


def test_a_csample_callable_drives_like_the_6_vector():
    """The gait's CSample (position, velocity, acceleration) is accepted as the C reference."""
    from dataclasses import dataclass

    @dataclass
    class Sample:
        t: float
        position: np.ndarray
        velocity: np.ndarray
        acceleration: np.ndarray

    obj = PRESETS["small-steel"]
    y0 = release_state(obj, math.radians(25), math.radians(10))
    c0 = dae.c_position(y0[:5], obj.params)
    ref = _c_motion(c0, 0.03, 4.0)

    def sample(t: float) -> Sample:
        r = ref(t)
        return Sample(t, np.array([r[0], r[1], c0[2]]), np.array([r[2], r[3], 0.0]),
                      np.array([r[4], r[5], 0.0]))

    y0[5:] = kinematics.consistent_velocity(obj, y0[:5], 0.0, ref(0.0)[2:4])
    a = integrate.simulate(obj, y0, 0.5, c_ref=ref, t_eval=np.array([0.5]))
    b = integrate.simulate(obj, y0, 0.5, c_ref=sample, t_eval=np.array([0.5]))
    np.testing.assert_array_equal(a.y, b.y)
    fa = integrate.run_fixed(obj, y0, 1e-3, 500, c_ref=ref)
    fb = integrate.run_fixed(obj, y0, 1e-3, 500, c_ref=sample)
    np.testing.assert_array_equal(fa.y_end, fb.y_end)
    # C follows the moving reference, and the two integrators agree
    c_end = dae.c_position(fa.y_end[:5], obj.params)
    np.testing.assert_allclose(c_end[:2], ref(0.5)[:2], atol=1e-12)
    np.testing.assert_allclose(fa.y_end, a.y[-1], atol=1e-7)
