"""Closed-loop rock-and-walk (planner + robot model + 3D DAE): upright -> walking -> upright
for every preset, long straight walks, heading and position feedback, noise and latency.
The 1000-step runs are marked slow; each has a shorter default version."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.object import PRESETS
from planner.gait import GaitConfig
from sim.closedloop import ClosedLoopSim, SimConfig, calibrate_c_spin, free_loss

FULL = ["IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE", "IDLE"]


def _run(obj="large-steel", nutation=20.0, steps=20, guidance=None, gait=None, **sim):
    g = GaitConfig(nutation=nutation, **(gait or {}))
    s = ClosedLoopSim(PRESETS[obj], g, SimConfig(**sim))
    res = s.run(steps, guidance=guidance)
    return s, res, res.summary


def test_loss_calibration_by_simulation():
    obj = PRESETS["large-steel"]
    c = calibrate_c_spin(obj, 20.0, 40.0, 0.04)
    assert free_loss(obj, 20.0, 40.0, c) == pytest.approx(0.04, rel=1e-3)
    assert free_loss(obj, 20.0, 40.0, 0.0) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("obj,nutation", [
    ("large-steel", 20.0), ("large-steel", 25.0), ("large-steel", 30.0),
    ("medium-steel", 20.0), ("medium-steel", 25.0), ("medium-steel", 30.0),
    ("small-steel", 20.0), ("small-steel", 25.0), ("small-steel", 30.0),
    ("moai", 15.0), ("moai", 20.0),
])
def test_upright_to_walking_to_upright(obj, nutation):
    s, res, out = _run(obj, nutation, steps=12)
    assert out["phases"] == FULL, out["reasons"]
    assert not out["fell"] and out["steps"] == 12
    # walking: the rocking holds the energy setpoint (lowered when the swing-up stalls)
    amp_set = out["amplitude_deg_mean"]
    assert amp_set > 8.0
    assert out["amplitude_deg_std"] < 0.1 * amp_set
    assert out["energy_error_rel_rms"] < 0.2
    if obj == "large-steel":
        assert abs(amp_set - 40.0) < 1.5 and not s.gait.reasons
        assert out["energy_error_rel_rms"] < 0.05
    # back upright with the rocking taken out (near upright the spin is nearly free, so the
    # residual energy, not the spin angle, says the object is at rest)
    y = res.y[-1]
    assert math.degrees(y[3]) == pytest.approx(GaitConfig().upright, abs=1.0)
    assert res.energy_osc[-1] < 0.02 * s.gait.e_desired
    # it moved: C' ends away from where it started
    assert np.hypot(*(res.c[-1, :2] - res.c[0, :2])) > 0.005


def _straight(steps):
    s, res, out = _run(steps=steps, guidance={"heading": 90.0})
    assert not out["fell"] and out["phases"] == FULL
    assert out["steps"] == steps
    assert out["amplitude_deg_std"] <= 2.0
    assert abs(out["amplitude_deg_mean"] - 40.0) < 1.0
    assert out["heading_error_deg_max"] <= 3.0
    # it walks: forward per step along the commanded heading, at the paper's order
    assert out["forward_per_step_m"] > 0.006
    assert out["net_forward_m"] > 0.006 * steps
    return out


def test_straight_walk_200_steps_with_heading_feedback():
    _straight(200)


@pytest.mark.slow
def test_straight_walk_1000_steps_with_heading_feedback():
    _straight(1000)


def test_waypoint_1p4_m_ahead_reached_within_5_cm():
    # C' starts at y ~ 0.43 after the tip-forward (psi = 0: lean direction +y)
    s, res, out = _run(steps=1000, guidance={"waypoint": (0.0, 0.434 + 1.4)})
    assert not out["fell"] and out["phases"] == FULL
    assert s.gait.heading_ctl.reached
    assert out["waypoint_miss_m"] <= 0.05
    assert out["steps"] < 1000


def _circle(steps, min_turn):
    s, res, out = _run(steps=steps, guidance={"circle": 0.6})
    assert not out["fell"]
    assert out["circle_radius_error_m_rms"] < 0.06
    assert out["circle_radius_error_m_max"] < 0.15
    assert out["circle_radius_error_m_max_settled"] < 0.08
    assert out["circle_turn_deg"] > min_turn


def test_circle_0p6_m_half_turn():
    _circle(140, 160.0)


@pytest.mark.slow
def test_circle_0p6_m_full_turns():
    _circle(600, 720.0)


def test_walks_with_imu_noise_and_50_ms_latency():
    s, res, out = _run(steps=60, noise=True, latency_ms=50.0, seed=4)
    assert not out["fell"] and out["phases"] == FULL, out["reasons"]
    assert out["amplitude_deg_std"] <= 2.0
    assert out["forward_per_step_m"] > 0.003


@pytest.mark.parametrize("seed", [3, 8, 29])
def test_heading_held_within_3_deg_under_imu_noise_and_50_ms_latency(seed):
    """400 steps with IMU noise and 50 ms latency, heading commanded: the direction G walks
    (10-step windows) stays within 3 deg of it once settled (the seeds are the worst of 32 for
    the heading loop before it was tuned: 3.9, 3.9 and 3.8 deg)."""
    s, res, out = _run(steps=400, guidance={"heading": 90.0}, noise=True, latency_ms=50.0,
                       seed=seed)
    assert not out["fell"] and out["phases"] == FULL, out["reasons"]
    assert out["heading_settled_step"] < 60, out["heading_settled_step"]  # 60: never settled
    assert out["heading_error_deg_max"] <= 3.0, out["heading_error_deg_max"]
    assert out["forward_per_step_m"] > 0.008


def test_large_nutation_holds_the_heading_it_walks_off_in():
    """The dual-quad V (Sec. VII-E): large-steel at 55 deg pumps with tilts whose y_g part
    points the other way than at small nutation, and C' swings L sin(theta) about G with every
    turn. The heading held after the walk-off is the contact point's, and the steering turns
    the object toward it: it walks forward along the held heading, not back or sideways."""
    s, res, out = _run(nutation=55.0, steps=40,
                       gait={"amplitude": 34.0, "upright": 50.0, "c_accel_max": 6.0})
    assert not out["fell"] and out["steps"] == 40
    g = s.gait.heading_ctl.guidance
    assert g is not None and g.mode == "heading"
    assert out["net_forward_m"] > 0.002 * 40
    assert out["heading_error_deg_max"] <= 5.0
