"""Kinematics: Euler rates <-> body rates, configurations and velocities on the constraints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import kinematics as K
from dynamics.object import PRESETS, ObjectError

OBJS = list(PRESETS.values())


def test_body_rates_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), rng.uniform(0.05, 1.5),
                      rng.uniform(-3, 3)])
        rates = rng.uniform(-2, 2, 3)
        w = K.euler_rates_to_body(q, rates)
        np.testing.assert_allclose(K.body_to_euler_rates(q, w), rates, atol=1e-10)


def test_body_rate_is_the_angular_velocity_of_the_rotation():
    """omega_body from E(q) equals the skew part of R^T dR/dt (finite differences)."""
    q = np.array([0.0, 0.0, 0.3, 0.4, -0.2])
    rates = np.array([0.5, -0.3, 1.1])
    h = 1e-6
    qp, qm = q.copy(), q.copy()
    qp[2:] += h * rates
    qm[2:] -= h * rates
    Rd = (K.body_rotation(qp) - K.body_rotation(qm)) / (2 * h)
    W = K.body_rotation(q).T @ Rd
    w = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(w, K.euler_rates_to_body(q, rates), atol=1e-8)


def test_gimbal_lock_is_a_clear_error():
    with pytest.raises(ObjectError, match="theta = 0"):
        K.body_to_euler_rates(np.zeros(5), np.ones(3))


@pytest.mark.parametrize("obj", OBJS, ids=lambda o: o.name)
def test_configuration_puts_C_exactly_where_asked(obj):
    rng = np.random.default_rng(5)
    for _ in range(20):
        c = np.array([*rng.uniform(-3, 3, 2), rng.uniform(0.3, 0.99) * obj.apex_height])
        phi, psi = rng.uniform(-2, 2), rng.uniform(-3, 3)
        q = K.configuration(obj, c, phi=phi, psi=psi)
        np.testing.assert_allclose(K.points(obj, q)["C"], c, atol=1e-12)
        assert q[4] == phi and q[2] == psi
    # with a nutation: C at L cos(nutation), theta = nutation at phi = 0
    q = K.configuration(obj, np.array([1.0, 2.0, 99.0]), nutation=math.radians(20))
    C = K.points(obj, q)["C"]
    assert C[2] == pytest.approx(obj.apex_height * math.cos(math.radians(20)), abs=1e-13)
    assert q[3] == pytest.approx(math.radians(20), abs=1e-13)
    np.testing.assert_allclose(C[:2], [1.0, 2.0], atol=1e-13)


def test_unreachable_height_names_the_limit():
    obj = PRESETS["large-steel"]
    with pytest.raises(ObjectError, match="limit"):
        K.configuration(obj, np.array([0, 0, 2 * obj.apex_height]))
    with pytest.raises(ObjectError, match="outside"):
        K.configuration(obj, np.zeros(3), nutation=math.radians(95))


@pytest.mark.parametrize("obj", OBJS, ids=lambda o: o.name)
def test_null_direction_and_consistent_velocity(obj):
    q = K.configuration(obj, np.zeros(3), nutation=0.3, phi=0.4)
    A, _ = K.constraint_matrix(obj, q)
    n = K.null_direction(obj, q)
    assert n[4] == 1.0
    np.testing.assert_allclose(A @ n, 0, atol=1e-12)
    v = np.array([0.1, -0.2, 0.0])
    qd = K.consistent_velocity(obj, q, 0.7, v)
    np.testing.assert_allclose(A @ qd, [0, 0, 0.1, -0.2], atol=1e-12)
    # the contact point's material velocity is zero, and with C at rest C does not move at all
    J = K.jacobians(obj, q)
    np.testing.assert_allclose(J["G"] @ n, 0, atol=1e-12)
    np.testing.assert_allclose(J["C"] @ n, 0, atol=1e-12)
