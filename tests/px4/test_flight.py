"""planner.flight: the flight phases around the gait (formation with slack cables, pre-tension,
slackening, landing), the ramps that never jump a vehicle's setpoint, and the feed-forward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.flight import FlightConfig, FlightPlan, cable_loads, min_jerk, slack_point

C = np.array([0.0, 0.0, 0.96])
TAUT = {"q0": (np.array([-0.87, -0.29, 1.40]), np.zeros(3)),
        "q1": (np.array([0.87, -0.29, 1.40]), np.zeros(3))}


def _dist(p: np.ndarray) -> float:
    return float(np.linalg.norm(p - C))


def _len(rid: str) -> float:
    return _dist(TAUT[rid][0])


def plan(**cfg) -> FlightPlan:
    return FlightPlan(["q0", "q1"], [_len("q0"), _len("q1")], FlightConfig(**cfg))


def test_min_jerk_ends_at_rest() -> None:
    assert min_jerk(0.0) == (0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0)
    h, dh = min_jerk(0.5)
    assert h == pytest.approx(0.5) and dh == pytest.approx(1.875)
    assert min_jerk(2.0) == (1.0, 0.0) and min_jerk(-1.0) == (0.0, 0.0)


def test_slack_point_is_on_the_cable_ray_shorter_by_the_slack() -> None:
    p = slack_point(C, TAUT["q0"][0], 1.0, 0.15)
    assert _dist(p) == pytest.approx(0.85)
    u = (TAUT["q0"][0] - C) / _dist(TAUT["q0"][0])
    assert np.allclose((p - C) / 0.85, u)


def test_phases_pretension_taut_then_slacken_land_done_after_the_walk() -> None:
    fl = plan(slack_m=0.15, pretension_m=0.02, pretension_s=4.0, slacken_s=3.0, land_s=1.0)
    meas = {k: v[0] for k, v in TAUT.items()}
    out = fl.targets(0.0, C, TAUT, meas)
    assert fl.phase == "FORMATION"
    assert fl.pretension(10.0) and not fl.pretension(10.5)  # only from FORMATION
    for t in np.arange(10.0, 14.0, 0.02):
        out = fl.targets(float(t), C, TAUT, meas)
    assert fl.phase == "PRETENSION"
    fl.targets(14.01, C, TAUT, meas)
    assert fl.phase == "TAUT"
    # the cables are taken up to their length plus the pre-tension overshoot
    out = fl.targets(20.0, C, TAUT, meas)
    for rid in TAUT:
        assert _dist(out[rid][0]) == pytest.approx(_len(rid) + 0.02, abs=1e-9)
    fl.on_gait(21.0, "IDLE")
    assert fl.phase == "TAUT"  # IDLE before any walking: keep holding
    fl.on_gait(22.0, "WALK")
    fl.on_gait(40.0, "RAISE")
    fl.on_gait(45.0, "IDLE")
    assert fl.phase == "SLACKEN"
    out = fl.targets(48.01, C, TAUT, meas)
    assert fl.phase == "LAND"
    for rid in TAUT:  # landing from the slack formation
        assert _dist(out[rid][0]) == pytest.approx(_len(rid) - 0.15, abs=0.06)
    assert fl.targets(49.1, C, TAUT, meas) == {} and fl.phase == "DONE"


def test_an_abort_is_held_then_the_vehicles_slacken_and_land() -> None:
    fl = plan(abort_hold_s=3.0)
    fl.pretension(0.0)
    fl.targets(5.0, C, TAUT, {})
    assert fl.phase == "TAUT"
    fl.on_gait(6.0, "SWING_UP")
    fl.on_gait(7.0, "ABORT")
    fl.on_gait(9.9, "ABORT")
    assert fl.phase == "TAUT"  # hold first
    fl.on_gait(10.1, "ABORT")
    assert fl.phase == "SLACKEN"
    # an abort before the cables were ever tensioned lands at once after the hold
    fl2 = plan(abort_hold_s=1.0)
    fl2.on_gait(0.0, "ABORT")
    fl2.on_gait(1.2, "ABORT")
    assert fl2.phase == "LAND"


def test_targets_never_jump_from_where_the_vehicle_is() -> None:
    """The first target is the vehicle's measured position (a restarted planner does not yank
    it), the catch blend is smooth, and a formation that turns half round (the object's
    precession) is followed at max_speed, never jumped to."""
    fl = plan(catch_s=2.0, max_speed=1.5)
    here = {"q0": np.array([-0.5, 0.3, 1.2]), "q1": np.array([0.6, 0.2, 1.3])}
    dt = 0.01
    prev = None
    turned = {k: (np.array([-v[0][0], -v[0][1], v[0][2]]), v[1]) for k, v in TAUT.items()}
    speeds = []
    for k in range(600):
        t = k * dt
        taut = TAUT if t < 3.0 else turned
        out = fl.targets(t, C, taut, here)
        if prev is None:
            for rid in out:
                assert np.allclose(out[rid][0], here[rid], atol=1e-9)
        else:
            speeds += [float(np.linalg.norm(out[r][0] - prev[r][0])) / dt for r in out]
        prev = out
    assert max(speeds) <= 1.5 + 1e-6
    assert max(speeds) > 1.4  # the turn was followed at the limit
    # after the turn the targets have reached the turned formation (slack formation point)
    for rid in out:
        target = slack_point(C, turned[rid][0], _len(rid), 0.15)
        assert np.allclose(out[rid][0], target, atol=1e-6)


def test_tension_feed_forward_only_on_a_tight_cable() -> None:
    fl = plan(vehicle_mass_kg=0.25, pretension_s=1.0)
    fl.pretension(0.0)
    fl.targets(1.5, C, TAUT, {})
    assert fl.phase == "TAUT"
    tight = {k: C + (v[0] - C) * 1.0 for k, v in TAUT.items()}
    out = fl.targets(2.0, C, TAUT, tight, {"q0": 1.45, "q1": 1.45},
                     c_acceleration=np.array([0.5, 0.0, 0.0]))
    for rid in TAUT:
        u = (TAUT[rid][0] - C) / _len(rid)
        assert np.allclose(out[rid][2], np.array([0.5, 0.0, 0.0]) + 1.45 / 0.25 * u)
    slack = {k: C + (v[0] - C) * 0.8 for k, v in TAUT.items()}
    fl2 = plan(vehicle_mass_kg=0.25, pretension_s=1.0)
    fl2.pretension(0.0)
    out = fl2.targets(1.5, C, TAUT, slack, {"q0": 1.45, "q1": 1.45})
    assert all(np.allclose(v[2], 0.0) for v in out.values())


def test_cable_loads_share_the_force_at_c_on_the_measured_cables() -> None:
    """The loads balance the force at C up to a ground share along GC, along the measured
    cables; a cable measured short of its length carries nothing; as the object leans further
    (more force needed at C) the loads grow with it."""
    g_hat = np.array([0.0, 0.6, 0.8])
    lengths = {rid: _len(rid) for rid in TAUT}
    meas = {rid: v[0] for rid, v in TAUT.items()}
    F = np.array([0.0, -1.2, 1.9])
    loads = cable_loads(C, F, g_hat, meas, lengths)
    pull = -(loads["q0"] + loads["q1"])  # what the cables apply at C
    resid = pull - F  # = s * g_hat, the ground's share
    s = float(resid @ g_hat)
    assert np.allclose(resid, s * g_hat, atol=1e-9)
    for rid in TAUT:  # each load pulls its vehicle toward C along its measured cable
        u = (meas[rid] - C) / _len(rid)
        assert np.linalg.norm(np.cross(loads[rid], u)) < 1e-9 and loads[rid] @ u < 0
    more = cable_loads(C, 1.5 * F, g_hat, meas, lengths)
    assert np.linalg.norm(more["q0"]) > 1.4 * np.linalg.norm(loads["q0"])
    short = dict(meas, q1=C + 0.8 * (meas["q1"] - C))
    one = cable_loads(C, F, g_hat, short, lengths)
    assert np.allclose(one["q1"], 0.0) and np.linalg.norm(one["q0"]) > 0


def test_measured_feed_forward_balances_the_load_and_stops_on_slacken() -> None:
    fl = plan(vehicle_mass_kg=0.25, pretension_s=1.0, slacken_s=1.0, feedforward="measured")
    fl.pretension(0.0)
    fl.targets(1.5, C, TAUT, {})
    assert fl.phase == "TAUT"
    meas = {rid: v[0] for rid, v in TAUT.items()}
    F = np.array([0.0, -1.2, 1.9])
    g_hat = np.array([0.0, 0.6, 0.8])
    loads = fl.loads(C, F, g_hat, meas)
    a_c = np.array([0.5, 0.0, 0.0])
    out = fl.targets(2.0, C, TAUT, meas, c_acceleration=a_c, loads=loads)
    for rid in TAUT:
        assert np.allclose(out[rid][2], a_c - loads[rid] / 0.25)
    # with the cables taut a vehicle lagging 3 cm inside its length still counts as tight
    lag = dict(meas, q0=C + (1.0 - 0.03 / _len("q0")) * (meas["q0"] - C))
    assert np.linalg.norm(fl.loads(C, F, g_hat, lag)["q0"]) > 0
    fl.slacken(3.0)
    out = fl.targets(3.1, C, TAUT, meas, loads=loads)
    assert all(np.allclose(v[2], 0.0) for v in out.values())  # paid out: no load to balance
    with pytest.raises(ValueError, match="feedforward"):
        FlightConfig(feedforward="guess").validate()


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="pretension_s"):
        FlightConfig(pretension_s=0.0).validate()
    with pytest.raises(ValueError, match="slack_m"):
        FlightConfig(slack_m=-0.1).validate()
    with pytest.raises(ValueError, match="lengths"):
        FlightPlan(["a"], [1.0, 2.0])
    assert math.isfinite(FlightConfig().max_speed)


def test_feedforward_inputs_follow_the_config() -> None:
    """FlightPlan.feedforward: the loads along G->C of the current state and C's acceleration
    with feedforward = "measured", nothing with "planned" (the planned tensions are fed)."""
    meas = {rid: v[0] for rid, v in TAUT.items()}
    F = np.array([0.0, -1.2, 1.9])
    G = C - np.array([0.0, 0.6, 0.8]) * 1.3
    a_c = np.array([0.5, 0.0, 0.0])
    fl = plan(vehicle_mass_kg=0.25, pretension_s=1.0, feedforward="measured")
    fl.pretension(0.0)
    fl.targets(1.5, C, TAUT, {})
    loads, acc = fl.feedforward(C, G, F, a_c, meas)
    want = fl.loads(C, F, np.array([0.0, 0.6, 0.8]), meas)
    assert set(loads) == set(want) and all(np.allclose(loads[k], want[k]) for k in want)
    assert any(np.linalg.norm(v) > 0 for v in loads.values()) and np.allclose(acc, a_c)
    assert plan(vehicle_mass_kg=0.25).feedforward(C, G, F, a_c, meas) == (None, None)


def test_a_diverged_object_estimate_never_feeds_a_vehicle_more_than_max_accel() -> None:
    # a SITL run's estimate diverged mid-walk: its force at C reached hundreds of N, the
    # feed-forward -274 m/s^2, and both 0.25 kg vehicles flew off in OFFBOARD. Bounded, each
    # target keeps the direction of its feed-forward and at most max_accel; a normal load
    # (the object leaning on its cables) passes unchanged
    fl = plan(vehicle_mass_kg=0.25, pretension_s=1.0, feedforward="measured")
    fl.pretension(0.0)
    fl.targets(1.5, C, TAUT, {})
    meas = {rid: v[0] for rid, v in TAUT.items()}
    g_hat = np.array([0.0, 0.6, 0.8])
    normal = fl.targets(2.0, C, TAUT, meas, c_acceleration=np.zeros(3),
                        loads=fl.loads(C, np.array([0.0, -1.2, 1.9]), g_hat, meas))
    assert fl.accel_clipped == 0
    assert all(0 < np.linalg.norm(v[2]) < 30.0 for v in normal.values())
    F = np.array([-40.0, 15.0, 60.0])  # a diverged estimate's force at C
    loads = fl.loads(C, F, g_hat, meas)
    raw = {rid: -loads[rid] / 0.25 for rid in TAUT}
    assert max(np.linalg.norm(a) for a in raw.values()) > 100.0
    out = fl.targets(2.1, C, TAUT, meas, c_acceleration=np.zeros(3), loads=loads)
    for rid, (_, _, acc) in out.items():
        assert np.linalg.norm(acc) <= 30.0 + 1e-9
        if np.linalg.norm(raw[rid]) > 30.0:
            assert np.allclose(acc / np.linalg.norm(acc), raw[rid] / np.linalg.norm(raw[rid]))
    assert fl.accel_clipped == sum(np.linalg.norm(a) > 30.0 for a in raw.values()) > 0
    with pytest.raises(ValueError, match="max_accel"):
        FlightConfig(max_accel=0.0).validate()
