"""Contact kinematics (Sec. IV-B): annulus of G, the path of G over one step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import contact, integrate, kinematics
from dynamics.object import PRESETS
from dynamics.period import period_quadrature, release_state


@pytest.mark.parametrize("name", list(PRESETS))
def test_step_path_rolls_the_rim_and_follows_the_heading_field(name):
    obj = PRESETS[name]
    nut, amp = math.radians(20), math.radians(25)
    s = contact.step_path(obj, nut, amp)
    # rolling without slipping: G travels on the ground the rim arc R * 2A
    assert s.arc_length == pytest.approx(2 * obj.radius * amp, rel=1e-9)
    assert s.chord < s.arc_length
    assert s.chord == pytest.approx(np.linalg.norm(s.G[-1] - s.G[0]))
    # the path is tangent to the heading of the base, eq. (6): V = b x g / |b x g|
    for q in s.q[::20]:
        dG = contact.g_velocity_along(q, kinematics.null_direction(obj, q), obj.radius)
        zb = kinematics.frame_b(q[2], q[3])[:, 2]
        V = np.cross(zb, [0.0, 0.0, 1.0])
        V /= np.linalg.norm(V)
        assert abs(dG[0] * V[1] - dG[1] * V[0]) < 1e-10 * np.linalg.norm(dG)
    # G stays inside the annulus, on the inner circle at phi = 0
    r = np.linalg.norm(s.G, axis=1)
    assert np.all(r >= s.annulus_inner - 1e-12) and np.all(r <= s.annulus_outer + 1e-12)
    assert s.annulus_inner == pytest.approx(obj.apex_height * math.sin(nut), rel=1e-12)
    assert np.min(r) == pytest.approx(s.annulus_inner, rel=1e-6)
    # symmetric step: the heading change is the change of psi, odd in the spin
    assert s.heading_change == pytest.approx(s.q[-1, 2] - s.q[0, 2])
    assert s.heading_change != 0.0


def test_annulus_outer_circle_at_phi_pi():
    obj = PRESETS["large-steel"]
    nut = math.radians(20)
    inner, outer, phi_out = contact.annulus(obj, nut)
    assert phi_out == math.pi
    assert outer == pytest.approx(contact.contact_radius(obj, nut, math.pi))
    # a steep nutation limits the spin to where the base stands vertical
    _, _, phi_lim = contact.annulus(obj, math.radians(80))
    assert phi_lim < math.pi
    h = obj.height_for_nutation(math.radians(80))
    assert kinematics.nutation_at(obj, h, phi_lim) == pytest.approx(math.pi / 2, abs=1e-9)


def test_simulated_contact_point_follows_the_kinematic_path():
    """The DAE's G over half a period lies on the integral curve, and the precession agrees."""
    obj = PRESETS["medium-steel"]
    nut, amp = math.radians(25), math.radians(20)
    s = contact.step_path(obj, nut, amp, n_points=401)
    T = period_quadrature(obj, nut, amp)
    y0 = release_state(obj, nut, -amp)
    sol = integrate.simulate(obj, y0, 0.5 * T, t_eval=np.linspace(0, 0.5 * T, 12))
    for y in sol.y[1:-1]:
        # the kinematic curve at the same spin, C at the origin as in the DAE
        _, qk = contact.integral_curve(obj, y0[:5], float(y[4]), n_points=2)
        np.testing.assert_allclose(y[:5], qk[-1], atol=1e-8)
        G = kinematics.points(obj, y[:5])["G"][:2]
        assert np.min(np.linalg.norm(s.G - G, axis=1)) < s.chord / 400
    assert sol.y[-1, 2] - sol.y[0, 2] == pytest.approx(s.heading_change, rel=1e-6)
