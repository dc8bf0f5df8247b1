"""The point-mass path of the compiled solve (`pm_angle`, `pm_rate`: M = m J^T J,
h = m J^T Jdot qdot + grad V) equals the general Lagrangian path (`dyn_terms`: M, h, A, Adot qdot
from T and V) and the dense solve of (3) to round-off, with and without Baumgarte terms; the
projection is the correction of least kinetic energy and rolls C onto its reference; the batch
kernel steps each object as `rk4_run` does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import _generated as gen
from dynamics import dae, integrate
from dynamics.object import PRESETS
from dynamics.period import release_state

TOL = 1e-12


def _random_state(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 1),
                           rng.uniform(0.1, 1.2, 1), rng.uniform(-2, 2, 1),
                           rng.uniform(-1, 1, 5)])


def _general_terms(y: np.ndarray, params: tuple) -> tuple[np.ndarray, ...]:
    M, h, A, Adq = np.empty((5, 5)), np.empty(5), np.empty((4, 5)), np.empty(4)
    gen.dyn_terms(*y, *params, M, h, A, Adq)
    return M, h, A, Adq


def _point_mass_terms(y: np.ndarray, params: tuple) -> tuple[np.ndarray, ...]:
    """M, h, A, Adq rebuilt from the point-mass outputs (J's unit x_D, y_D columns included)."""
    m, R, L, xcm, zcm, g = params
    tr = [f(v) for v in y[2:5] for f in (math.sin, math.cos)]
    at = gen.pm_angle(*tr, R, L, xcm, zcm)
    rt = gen.pm_rate(*tr, *y[7:10], R, L, xcm, zcm)
    J = np.array([[1.0, 0.0, at[0], at[1], at[2]],
                  [0.0, 1.0, at[3], at[4], at[5]],
                  [0.0, 0.0, 0.0, at[6], at[7]]])
    A = np.array([[1.0, 0.0, *at[8:11]], [0.0, 1.0, *at[11:14]],
                  [1.0, 0.0, *at[14:17]], [0.0, 1.0, *at[17:20]]])
    a0 = np.array(rt[:3])
    M = m * J.T @ J
    h = m * J.T @ a0 + m * g * J[2]
    return M, h, A, np.array(rt[3:])


@pytest.mark.parametrize("name", list(PRESETS))
def test_point_mass_terms_equal_the_lagrangian_terms(name):
    params = PRESETS[name].params
    rng = np.random.default_rng(3)
    for _ in range(50):
        y = _random_state(rng)
        for general, point in zip(_general_terms(y, params), _point_mass_terms(y, params),
                                  strict=True):
            scale = max(1.0, float(np.max(np.abs(general))))
            np.testing.assert_allclose(point, general, rtol=0, atol=TOL * scale)


def test_horizontal_c_offset_and_vertical_jacobian_row():
    """pm_angle's C - D and J_C's z row against the generated points and jacobians."""
    obj = PRESETS["moai"]
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = _random_state(rng)[:5]
        tr = [f(v) for v in q[2:5] for f in (math.sin, math.cos)]
        at = gen.pm_angle(*tr, *obj.params[1:5])
        D, CM, C, G = (np.empty(3) for _ in range(4))
        gen.points(*q, *obj.params, D, CM, C, G)
        JCM, JC, JG = (np.empty((3, 5)) for _ in range(3))
        gen.jacobians(*q, *obj.params, JCM, JC, JG)
        np.testing.assert_allclose(at[20:22], (C - D)[:2], rtol=0, atol=1e-14)
        np.testing.assert_allclose(at[22:24], JC[2, 3:5], rtol=0, atol=1e-14)
        np.testing.assert_allclose(dae.c_position(q, obj.params), C, rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", list(PRESETS))
def test_point_mass_solve_equals_dense_solve_to_round_off(name):
    obj = PRESETS[name]
    p = np.array(obj.params)
    rng = np.random.default_rng(11)
    for _ in range(40):
        y = _random_state(rng)
        ref = rng.uniform(-1, 1, 6)
        fext = rng.uniform(-5, 5, 3) * obj.mass
        c_spin = float(rng.uniform(0, 0.5)) * obj.mass
        qdd, lam = dae.accelerations(y, p, ref, fext, c_spin, 0.0)
        qdd_d, lam_d = dae.solve_dense(y, obj.params, ref, fext, c_spin)
        np.testing.assert_allclose(qdd, qdd_d, rtol=0,
                                   atol=TOL * max(1.0, float(np.max(np.abs(qdd_d)))))
        np.testing.assert_allclose(lam, lam_d, rtol=0,
                                   atol=TOL * max(1.0, float(np.max(np.abs(lam_d)))))


def test_baumgarte_terms_equal_a_dense_solve_with_the_same_right_hand_side():
    """alpha > 0: A qdd = -Adq + (0, 0, a_C) - 2 alpha (A qd - (0, 0, v_C)) - alpha^2 (0, 0, e_C)
    with e_C the horizontal position error of C, solved densely with M and h."""
    obj = PRESETS["large-steel"]
    p = np.array(obj.params)
    rng = np.random.default_rng(5)
    alpha = 7.0
    for _ in range(20):
        y = _random_state(rng)
        ref = rng.uniform(-1, 1, 6)
        M, h, A, Adq = _general_terms(y, obj.params)
        vel = A @ y[5:]
        vel[2:] -= ref[2:4]
        pos = np.zeros(4)
        pos[2:] = dae.c_position(y[:5], obj.params)[:2] - ref[:2]
        rhs = -Adq + np.array([0.0, 0.0, ref[4], ref[5]]) - 2 * alpha * vel - alpha**2 * pos
        K = np.zeros((9, 9))
        K[:4, :5] = A
        K[4:, :5] = M
        K[4:, 5:] = -A.T
        x = np.linalg.solve(K, np.concatenate([rhs, -h]))
        qdd, lam = dae.accelerations(y, p, ref, np.zeros(3), 0.0, alpha)
        np.testing.assert_allclose(qdd, x[:5], rtol=0, atol=TOL * max(1.0, np.max(np.abs(x))))
        np.testing.assert_allclose(lam, x[5:], rtol=0, atol=TOL * max(1.0, np.max(np.abs(x))))


def test_projection_is_the_correction_of_least_kinetic_energy():
    """q_dot onto A q_dot = (0, 0, v_C) by the correction that minimises dq^T M dq (what an
    impulse at G and C does), M the general mass matrix; C already on its reference leaves
    the configuration as it is (bit for bit on the grid of x_D, y_D)."""
    obj = PRESETS["medium-steel"]
    p = np.array(obj.params)
    rng = np.random.default_rng(6)
    for _ in range(20):
        y = _random_state(rng)
        ref = rng.uniform(-1, 1, 6)
        ref[:2] = dae.c_position(y[:5], obj.params)[:2]
        yp = y.copy()
        dae.project(yp, p, ref)
        M, _, A, _ = _general_terms(y, obj.params)   # M, A depend on the angles only
        target = np.array([0.0, 0.0, ref[2], ref[3]])
        K = np.zeros((9, 9))
        K[:5, :5] = M
        K[:5, 5:] = A.T
        K[5:, :5] = A
        dq = np.linalg.solve(K, np.concatenate([np.zeros(5), target - A @ y[5:]]))[:5]
        np.testing.assert_allclose(yp[5:], y[5:] + dq, rtol=0, atol=1e-12)
        np.testing.assert_allclose(A @ yp[5:], target, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(yp[2:5], y[2:5])
        c = dae.c_position(yp[:5], obj.params)[:2]
        assert np.all(np.abs(c - ref[:2]) <= np.spacing(np.abs(yp[:2])))


def test_projection_rolls_the_object_onto_a_jumped_reference():
    """C off its reference by millimetres is brought back by rolling: the configuration change
    keeps the rim point at G in place (A_G dq = 0 up to second order), where moving x_D, y_D
    (sliding the object) would not."""
    obj = PRESETS["large-steel"]
    p = np.array(obj.params)
    rng = np.random.default_rng(7)
    for _ in range(20):
        y = release_state(obj, rng.uniform(0.2, 0.9), rng.uniform(-0.5, 0.5))
        c = dae.c_position(y[:5], obj.params)
        e = rng.uniform(-3e-3, 3e-3, 2)
        ref = np.array([c[0] + e[0], c[1] + e[1], 0.0, 0.0, 0.0, 0.0])
        yp = y.copy()
        dae.project(yp, p, ref)
        c1 = dae.c_position(yp[:5], obj.params)[:2]
        assert np.all(np.abs(c1 - ref[:2]) <= np.spacing(np.abs(yp[:2])))
        _, _, A, _ = _general_terms(0.5 * (y + yp), obj.params)
        dq = yp[:5] - y[:5]
        slide = np.linalg.norm(A[:2] @ dq)
        assert slide < 1e-3 * np.linalg.norm(e), (slide, e)
        assert np.linalg.norm(dq[2:]) > 0.1 * np.linalg.norm(e) / obj.apex_height  # it rolled


def test_batch_steps_each_object_like_rk4_run():
    objs = list(PRESETS.values())
    Y = np.array([release_state(o, math.radians(20 + 2 * i), math.radians(10 + 3 * i))
                  for i, o in enumerate(objs)])
    P = np.array([o.params for o in objs])
    R = np.array([integrate.held_ref(o, y) for o, y in zip(objs, Y, strict=True)])
    cs = np.resize([0.0, 0.1, 0.3, 0.05], len(objs)) * P[:, 0]  # a rolling loss per object
    dt, n = 1e-3, 300
    Yb = Y.copy()
    dae.rk4_batch(Yb, P, R, cs, dt, n)
    for i in range(len(objs)):
        y = Y[i].copy()
        refs = np.broadcast_to(R[i], (n, 3, 6)).copy()
        dae.rk4_run(y, P[i], refs, np.zeros(3), float(cs[i]), dt, np.empty((0, 10)),
                    np.empty((0, 4)), np.empty(0))
        np.testing.assert_array_equal(Yb[i], y)
        # damped: the motion has lost energy, the constraints still hold
        T0, V0 = dae.energy(Y[i], objs[i].params)
        T1, V1 = dae.energy(y, objs[i].params)
        if cs[i] > 0:
            assert T1 + V1 < T0 + V0
        res_v, res_c = integrate.constraint_residual(objs[i], y, R[i])
        assert res_v < 1e-13 and res_c < 1e-12


def test_a_reference_that_jumps_far_is_met_without_blowing_up_and_counted_as_a_slide():
    """An input that jumps by half a metre (a world whose robots' C leapt) moves the object by
    at most ROLL_MAX of rolling per step; the rest is a slide, which the step's stats count,
    so a run that rests on it is flagged rather than integrated into nonsense."""
    obj = PRESETS["large-steel"]
    p = np.array(obj.params)
    y = release_state(obj, 0.7, 0.2)
    c = dae.c_position(y[:5], obj.params)
    n = 50
    refs = np.zeros((n, 3, 6))
    refs[..., 0], refs[..., 1] = c[0] + 0.5, c[1] - 0.3
    stats = np.zeros(dae.N_STATS)
    dae.rk4_run(y, p, refs, np.zeros(3), 0.0, 1e-3, np.empty((0, 10)), np.empty((0, 4)),
                stats)
    assert np.all(np.isfinite(y)) and abs(y[3]) < 1.5
    assert stats[dae.STAT_SLIDE] > 0.4          # the jump, counted as what it is
    assert stats[dae.STAT_RES_C] > 0.5          # and the residual that shows it
    c1 = dae.c_position(y[:5], obj.params)[:2]
    assert np.allclose(c1, refs[-1, 2, :2], atol=1e-9)
