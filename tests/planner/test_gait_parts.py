"""Unit tests of the gait's parts: trajectory, step events, energy control, wrench cone,
guidance, pumping (eq. 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.kinematics import configuration, consistent_velocity
from dynamics.object import PRESETS
from planner.energy_control import AffineRLS, EnergyController, design_gains
from planner.heading import Guidance, HeadingController, wrap
from planner.pumping import pumping_fit, pumping_gradient
from planner.trajectory import MIN_JERK_PEAK_ACC, CTrajectory, Move, min_jerk_duration
from planner.wrench import contact_force_at_g, friction_usage, lateral_limits

LARGE = PRESETS["large-steel"]


# ---------------------------------------------------------------- trajectory
def test_move_boundary_conditions_and_derivatives():
    v0 = np.array([0.1, -0.2, 0.0])
    a0 = np.array([1.0, 0.5, 0.0])
    m = Move(1.0, 0.5, np.array([0.03, -0.01, 0.0]), v0=v0, a0=a0)
    p, v, a = m.eval(1.0 + 1e-9)
    assert np.allclose(p, 0, atol=1e-9) and np.allclose(v, v0, atol=1e-6)
    assert np.allclose(a, a0, atol=1e-5)
    p, v, a = m.eval(1.5 - 1e-9)
    assert np.allclose(p, m.delta, atol=1e-8) and np.allclose(v, 0, atol=1e-6)
    # velocity and acceleration are the derivatives of position
    ts = np.linspace(1.05, 1.45, 9)
    h = 1e-6
    for t in ts:
        pp, vv, aa = m.eval(t)
        assert np.allclose((m.eval(t + h)[0] - m.eval(t - h)[0]) / (2 * h), vv, atol=1e-5)
        assert np.allclose((m.eval(t + h)[1] - m.eval(t - h)[1]) / (2 * h), aa, atol=1e-3)
    pv, vv, av = m.eval_many(ts)
    assert np.allclose(pv, [m.eval(t)[0] for t in ts])


def test_min_jerk_time_scaling_respects_acceleration_limit():
    d, amax = 0.05, 2.0
    T = min_jerk_duration(d, amax)
    m = Move(0.0, T, np.array([d, 0.0, 0.0]))
    _, _, a = m.eval_many(np.linspace(0, T, 2001))
    assert np.max(np.abs(a[:, 0])) == pytest.approx(amax, rel=1e-3)
    assert MIN_JERK_PEAK_ACC == pytest.approx(10 / math.sqrt(3))
    with pytest.raises(ValueError):
        min_jerk_duration(d, 0.0)


def test_trajectory_superposition_fold_and_halt():
    tr = CTrajectory(np.array([1.0, 2.0, 1.4]))
    tr.add(Move(0.0, 0.3, np.array([0.02, 0.0, 0.0])))
    tr.add(Move(0.2, 0.3, np.array([0.0, -0.03, 0.0])))
    p_before = tr.eval(0.25)[0]
    tr.fold(0.35)  # first move done
    assert len(tr.moves) == 1
    assert np.allclose(tr.eval(0.25 + 0.0)[0][0], 1.02)  # folded part is constant now
    assert np.allclose(tr.end_position(), [1.02, 1.97, 1.4])
    assert p_before[0] < 1.02
    tr.halt(0.3, 0.2)
    _, v, _ = tr.eval(0.5)
    assert np.allclose(v, 0.0)
    # the halt starts from the velocity at the halt time (no jump)
    tr2 = CTrajectory(np.zeros(3))
    tr2.add(Move(0.0, 0.4, np.array([0.1, 0, 0])))
    _, v_at, _ = tr2.eval(0.2)
    tr2.halt(0.2, 0.2)
    assert np.allclose(tr2.eval(0.2 + 1e-7)[1], v_at, atol=1e-4)


# ---------------------------------------------------------------- energy control
@pytest.mark.parametrize("poles", [(0.55, 0.55, 0.0), (0.5, 0.3, 0.2), (0.7, 0.6, 0.1)])
def test_gains_place_the_error_poles(poles):
    kappa = 0.6
    kp, ki, kd = design_gains(kappa, poles)
    # characteristic polynomial of the closed loop (energy_control docstring)
    coeffs = [1.0, -(2 + kappa * (kp + ki + kd)), 1 + kappa * (kp + 2 * kd), -kappa * kd]
    roots = np.sort_complex(np.roots(coeffs))
    assert np.allclose(roots, np.sort_complex(np.array(poles, complex)), atol=1e-6)


def test_energy_controller_regulates_affine_plant_with_identification():
    kappa_true, loss = 0.8, 0.013
    ctl = EnergyController(kappa0=0.5, loss0=0.005, u_min=0.0, u_max=0.1)
    ctl.set_setpoint(0.33)
    E = 0.30
    errs = []
    rng = np.random.default_rng(0)
    for _ in range(60):
        u = ctl.tilt(E + rng.normal(0, 1e-4))
        E = E + kappa_true * u - loss * E / 0.33
        errs.append(abs(0.33 - E))
    assert max(errs[-20:]) < 2e-3
    assert ctl.kappa == pytest.approx(kappa_true, rel=0.3)


def test_error_response_matches_design_without_saturation():
    kappa = 0.6
    ctl = EnergyController(kappa0=kappa, loss0=0.01, u_min=-10, u_max=10, identify=False)
    ctl.set_setpoint(1.0)
    E = 0.9
    e = []
    for _ in range(9):
        u = ctl.tilt(E)
        E = E + kappa * u - 0.01
        e.append(1.0 - E)
    # the error obeys the designed recursion e[j+1] = (p1 + p2) e[j] - p1 p2 e[j-1]
    for j in range(1, 7):
        assert e[j + 1] == pytest.approx(1.1 * e[j] - 0.3025 * e[j - 1], abs=1e-9)
    # and decays like k 0.55^k from the initial error 0.1
    assert abs(e[7]) < 0.1 * 8 * 0.55**8 * 2


def test_anti_windup_keeps_integral_bounded_when_saturated():
    ctl = EnergyController(kappa0=0.6, loss0=0.01, u_min=0.0, u_max=0.05, identify=False)
    ctl.set_setpoint(1.0)
    for _ in range(50):
        u = ctl.tilt(0.0)  # far below: saturates every step
        assert u == pytest.approx(0.05)
    assert ctl.sum_e == 0.0
    # when the energy arrives the tilt comes off the limit at once
    assert ctl.tilt(1.05) < 0.05


def test_rls_identifies_affine_law():
    rls = AffineRLS(1.0, 0.0, u_typical=0.02)
    rng = np.random.default_rng(2)
    for _ in range(300):  # the prior (5 tilts' worth) fades with the forgetting factor
        u = rng.uniform(0, 0.04)
        rls.update(u, 0.7 * u - 0.012 + rng.normal(0, 1e-5))
    assert rls.kappa == pytest.approx(0.7, rel=0.03)
    assert rls.c == pytest.approx(-0.012, abs=5e-4)


# ---------------------------------------------------------------- wrench cone / contact
def test_lateral_limits_grow_with_friction_and_mirror_with_spin():
    q0 = configuration(LARGE, np.zeros(3), nutation=math.radians(20))
    l1 = lateral_limits(LARGE, q0, 0.3)
    l2 = lateral_limits(LARGE, q0, 0.8)
    assert l1.left == pytest.approx(l1.right, rel=1e-6)
    assert l2.left > l1.left
    qp = configuration(LARGE, np.zeros(3), nutation=math.radians(20), phi=math.radians(30))
    qm = configuration(LARGE, np.zeros(3), nutation=math.radians(20), phi=math.radians(-30))
    lp, lm = lateral_limits(LARGE, qp, 0.5), lateral_limits(LARGE, qm, 0.5)
    assert lp.left == pytest.approx(lm.right, rel=1e-6) and lp.left != pytest.approx(lp.right)


def test_contact_force_carries_the_weight_at_rest():
    for phi in (0.0, 0.3):
        q = configuration(LARGE, np.zeros(3), nutation=math.radians(20), phi=phi)
        y = np.concatenate([q, consistent_velocity(LARGE, q, 0.0)])
        from dynamics import dae
        c = dae.c_position(q, LARGE.params)
        f = contact_force_at_g(LARGE, y, np.array([c[0], c[1], 0, 0, 0, 0.0]))
        # G carries most of the weight, C the rest; never negative at rest
        assert 0.5 * LARGE.mass * LARGE.g < f[2] <= LARGE.mass * LARGE.g + 1e-6
        assert friction_usage(f) < 0.5
    assert friction_usage(np.array([1.0, 0.0, -1.0])) == math.inf


# ---------------------------------------------------------------- guidance
def test_guidance_headings():
    hc = HeadingController()
    hc.set(Guidance("waypoint", target=(0.0, 1.4)))
    assert hc.desired_heading(np.array([0.0, 0.0])) == pytest.approx(math.pi / 2)
    assert not hc.reached
    hc.desired_heading(np.array([0.01, 1.38]))
    assert hc.reached
    hc.set(Guidance("circle", target=(0.0, 0.0), radius=0.6, direction=1))
    # on the circle at angle 0, counter-clockwise: tangent +y
    assert hc.desired_heading(np.array([0.6, 0.0])) == pytest.approx(math.pi / 2)
    # outside: turns inward
    assert hc.desired_heading(np.array([0.8, 0.0])) > math.pi / 2
    hc.set(Guidance("heading", heading=0.3, origin=(0.0, 0.0)))
    assert hc.desired_heading(np.array([5.0, -2.0])) == pytest.approx(0.3)
    s, e = hc.steer(0.2, 0.3)
    assert e == pytest.approx(0.1) and s > 0
    assert wrap(3 * math.pi) == pytest.approx(math.pi)


# ---------------------------------------------------------------- eq. 7
def test_energy_pumping_is_affine_in_small_tilts():
    fit = pumping_fit(LARGE, 20.0, 40.0, tilt_time=0.3, u_max=0.03, n=7)
    assert fit["r2"] > 0.995
    assert fit["kappa_j_per_m"] > 0
    # no tilt, no change (the model is conservative without rolling resistance)
    assert abs(fit["c_j"]) < 0.05 * fit["kappa_j_per_m"] * 0.03


def test_pumping_is_weaker_at_larger_nutation_for_large_steel():
    # Sec. V-C / Fig. 7: tilting pumps more when the object is more upright
    g20 = pumping_gradient(LARGE, 20.0, 30.0)
    g30 = pumping_gradient(LARGE, 30.0, 30.0)
    assert g20[0] > g30[0] > 0
