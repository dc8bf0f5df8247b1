"""Performance prediction (Sec. VII-F1): our reading of the paper's method."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import kinematics
from dynamics.energy import amplitude_energy
from dynamics.object import PRESETS
from dynamics.predict import amplitude_after_loss, predict, tilt, tilt_rates


def test_amplitude_after_loss_removes_the_energy():
    obj = PRESETS["large-steel"]
    n, a = math.radians(20), math.radians(30)
    a2 = amplitude_after_loss(obj, n, a, 0.04)
    assert a2 < a
    assert amplitude_energy(obj, n, a2) == pytest.approx(0.96 * amplitude_energy(obj, n, a),
                                                         rel=1e-10)


def test_tilt_is_a_rolling_rotation_about_a_horizontal_axis_holding_C_height():
    obj = PRESETS["moai"]
    n = math.radians(15)
    q = kinematics.configuration(obj, np.zeros(3), nutation=n, phi=math.radians(18))
    dq = tilt_rates(obj, q)
    A, _ = kinematics.constraint_matrix(obj, q)
    np.testing.assert_allclose(A[:2] @ dq, 0, atol=1e-12)          # rolls without slipping
    vC = kinematics.jacobians(obj, q)["C"] @ dq
    assert abs(vC[2]) < 1e-12                                        # C's height held
    G = kinematics.points(obj, q)["G"]
    C = kinematics.points(obj, q)["C"]
    assert abs(vC[:2] @ (C - G)[:2]) < 1e-12                         # C swings about G
    assert np.linalg.norm(vC) > 0.1
    w = kinematics.frame_b(q[2], q[3]) @ np.array([0, dq[3], dq[4]]) + [0, 0, dq[2]]
    assert abs(w[2]) < 1e-12                                         # horizontal axis
    # after the tilt the object is in the release pose at the new spin
    q2 = tilt(obj, q, math.radians(20))
    assert kinematics.points(obj, q2)["C"][2] == pytest.approx(C[2], abs=1e-10)
    h = obj.height_for_nutation(n)
    assert q2[3] == pytest.approx(kinematics.nutation_at(obj, h, math.radians(20)), abs=1e-10)


def test_no_loss_no_walk_and_more_loss_walks_further():
    obj = PRESETS["large-steel"]
    n, a = math.radians(20), math.radians(30)
    p0 = predict(obj, n, a, 0.0)
    assert p0.tilt < 1e-12 and p0.forward_per_step < 1e-12
    p3, p5 = predict(obj, n, a, 0.03), predict(obj, n, a, 0.05)
    assert 0 < p3.tilt < p5.tilt
    assert 0 < p3.forward_per_step < p5.forward_per_step
    # left and right tilts cancel: no heading drift over a cycle; the walk is a zigzag of C'
    assert abs(p5.heading_drift) < 1e-10
    assert p5.precession == pytest.approx(-math.cos(n) * (a - p5.amplitude_end), rel=0.1)
    # the cycle agrees with the pivot-walker (compass) estimate
    assert p5.forward_per_step == pytest.approx(p5.forward_compass, rel=0.1)
    assert p5.speed == pytest.approx(p5.forward_per_step / (0.5 * p5.period))
    # steady: a second cycle advances as far as the first
    p5b = predict(obj, n, a, 0.05, cycles=2)
    assert p5b.forward_per_step == pytest.approx(p5.forward_per_step, rel=1e-6)


def test_report_against_paper():
    """Not a fit: print the comparison with the paper's printed predictions."""
    obj = PRESETS["large-steel"]
    for nut, paper in ((20, 1.9), (25, 1.1), (30, 0.8)):
        f = [predict(obj, math.radians(nut), math.radians(30), loss).forward_per_step * 100
             for loss in (0.03, 0.05)]
        print(f"large-steel nutation {nut}: {f[0]:.2f}-{f[1]:.2f} cm/step (paper {paper} cm)")
    moai = PRESETS["moai"]
    for amp, loss, paper in ((20, 0.15, 4.1), (15, 0.10, 1.3)):
        p = predict(moai, math.radians(15), math.radians(amp), loss)
        print(f"moai amplitude {amp} loss {loss}: {p.forward_per_step * 100:.2f} cm/step, "
              f"{p.speed * 100:.2f} cm/s (paper {paper} cm)")
        assert p.forward_per_step > 0
