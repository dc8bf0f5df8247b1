"""The multirotor model and its PX4-style controller, without MAVLink: hover thrust, the
response to an external force, tracking bandwidth, limits, ground contact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.px4_emulator.multirotor import G, Multirotor, MultirotorParams, PositionTarget

DT = 0.004


def fly(m: Multirotor, tgt: PositionTarget, seconds: float) -> list[np.ndarray]:
    out = []
    for _ in range(int(seconds / DT)):
        m.control(tgt, DT)
        m.step(DT)
        out.append(m.position.copy())
    return out


def test_hover_thrust_is_twenty_percent_and_grows_with_a_downward_force() -> None:
    m = Multirotor()
    tgt = PositionTarget(position=np.array([0.0, 0.0, 2.0]))
    fly(m, tgt, 8.0)
    assert abs(m.position[2] - 2.0) < 0.02
    assert m.thrust_pct == pytest.approx(20.0, abs=0.3)
    # the cables pull down with 4.4 N: thrust rises by 4.4 / F_max = 6 points (the paper: ~26 %)
    f = 4.4
    m.f_ext = np.array([0.0, 0.0, -f])
    fly(m, tgt, 10.0)
    assert abs(m.position[2] - 2.0) < 0.02  # the velocity integrator took the load
    expected = 100 * (m.p.mass * G + f) / m.p.max_thrust_n
    assert m.thrust_pct == pytest.approx(expected, abs=0.3)
    assert 25.0 < m.thrust_pct < 27.0


def test_horizontal_force_tilts_the_vehicle_into_it() -> None:
    m = Multirotor()
    tgt = PositionTarget(position=np.array([0.0, 0.0, 2.0]))
    fly(m, tgt, 3.0)
    m.f_ext = np.array([3.0, 0.0, 0.0])  # pushed toward +x
    traj = np.array(fly(m, tgt, 25.0))
    assert 0.3 < traj[:, 0].max() < 1.5  # blown off, then brought back by the integrator
    assert np.linalg.norm(m.position - [0, 0, 2]) < 0.03
    # the thrust axis leans against the push: its x component balances 3 N
    assert m.z_axis[0] * m.thrust * m.p.max_thrust_n == pytest.approx(-3.0, abs=0.1)


def test_step_response_has_px4_like_bandwidth() -> None:
    m = Multirotor()
    fly(m, PositionTarget(position=np.array([0.0, 0.0, 2.0])), 6.0)
    traj = np.array(fly(m, PositionTarget(position=np.array([1.0, 0.0, 2.0])), 10.0))
    x = traj[:, 0]
    t90 = np.argmax(x > 0.9) * DT
    assert 0.8 < t90 < 3.0  # the position loop is ~1 rad/s: neither instant nor sluggish
    assert x.max() < 1.25  # bounded overshoot
    assert abs(x[-1] - 1.0) < 0.02


def _sinusoid_rms(feed_forward: bool) -> float:
    m = Multirotor()
    fly(m, PositionTarget(position=np.array([0.0, 0.0, 2.0])), 5.0)
    errs = []
    w, a = 2.0, 0.3  # 0.3 m at 2 rad/s, a rocking-like motion of C
    for k in range(int(10 / DT)):
        t = k * DT
        ff = 1.0 if feed_forward else 0.0
        tgt = PositionTarget(position=np.array([a * math.sin(w * t), 0.0, 2.0]),
                             velocity=ff * np.array([a * w * math.cos(w * t), 0.0, 0.0]),
                             acceleration=ff * np.array([-a * w * w * math.sin(w * t), 0, 0]))
        m.control(tgt, DT)
        m.step(DT)
        if t > 3:
            errs.append(abs(m.position[0] - a * math.sin(w * (t + DT))))
    return float(np.sqrt(np.mean(np.square(errs))))


def test_feed_forward_tracks_a_sinusoid() -> None:
    with_ff, without = _sinusoid_rms(True), _sinusoid_rms(False)
    # PX4's defaults (P 0.95, velocity P 1.8, D on the measured acceleration) and the attitude
    # lag leave a few cm; position-only setpoints lag by most of the amplitude
    assert with_ff < 0.08
    assert without > 0.15
    assert with_ff < 0.4 * without


def test_tilt_and_thrust_limits_hold() -> None:
    m = Multirotor()
    fly(m, PositionTarget(position=np.array([0.0, 0.0, 2.0])), 3.0)
    tilts = []
    for _ in range(int(2 / DT)):
        m.control(PositionTarget(position=np.array([100.0, 0.0, 2.0])), DT)
        m.step(DT)
        tilts.append(math.degrees(math.acos(m.z_axis[2])))
        assert 0 <= m.thrust_sp <= 1.0
    assert max(tilts) < 45.0 + 3.0  # the attitude lag may overshoot the limit a little
    assert max(tilts) > 30.0


def test_ground_holds_an_idle_vehicle_and_gravity_drops_a_cut_one() -> None:
    m = Multirotor()
    for _ in range(500):
        m.idle()
        m.step(DT)
    assert m.on_ground and m.position[2] == 0.0 and m.thrust_pct == 0.0
    fly(m, PositionTarget(position=np.array([0.0, 0.0, 1.0])), 5.0)
    assert m.position[2] > 0.95
    t = 0.0
    while m.position[2] > 0.0 and t < 2.0:  # motors cut: free fall, 1 m in ~0.45 s
        m.idle()
        m.step(DT)
        t += DT
    assert 0.35 < t < 0.6 and m.on_ground


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="max_thrust_n"):
        MultirotorParams(mass=2.0, max_thrust_n=10.0)
