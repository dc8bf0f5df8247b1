"""The pymunk planar surrogate: energy per tilt (eq. 7), taut V, slip beyond a_max, slack,
lift-off, and the wrench cone of Fig. 6a."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli.main import main
from dynamics.kinematics import configuration, points
from dynamics.object import PRESETS
from planner.allocation import team_for_setting
from planner.cables import CableError
from planner.trajectory import MIN_JERK_PEAK_ACC
from planner.wrench import lateral_limits, tilt_frame
from planner.wrench_cone import cable_lateral_limits, planar_limits
from sim.planar.surrogate import PlanarSurrogate, SurrogateConfig, fit_affine, tilt_sweep

OBJ = PRESETS["large-steel"]
FAST = {"pre_tilt_time": 1.0, "settle_time": 0.6}


def held(setting: str, **kw) -> PlanarSurrogate:
    sim = PlanarSurrogate(OBJ, SurrogateConfig(setting=setting, **{**FAST, **kw}))
    sim.settle_at_extreme()
    return sim


def test_energy_per_tilt_is_affine_and_is_the_rolling_potential():
    tilts = [0.01, 0.0325, 0.055, 0.0775, 0.10]
    r = tilt_sweep(OBJ, SurrogateConfig(setting="dual-arm-cable", **FAST), tilts)
    assert r["fit"]["r2"] >= 0.95 and r["fit"]["slope"] > 0
    gains = np.array(r["energy_gain_j"])
    assert np.all(np.diff(gains) > 0)
    # held at rest, E is the potential of the rolled pose: m g (z_CM(x0 + u) - z_CM(x0))
    sim = PlanarSurrogate(OBJ, SurrogateConfig(setting="dual-arm-cable"))
    x0 = sim.cfg.pre_tilt
    mg = OBJ.mass * OBJ.g
    expect = [mg * (sim.geometry(x0 + u)[2][1] - sim.geometry(x0)[2][1]) for u in tilts]
    assert np.allclose(gains, expect, rtol=0.03, atol=2e-4)
    assert r["slip_events"] == 0 and r["liftoff_events"] == 0 and r["slack_events"] == 0


@pytest.mark.parametrize("nut,angle", [(46.4, 76.8), (29.8, 159.0)])
def test_paper_v_stays_taut_through_a_tilt(nut, angle):
    # Fig. 12: the acute (theta ~ 46 deg) and the obtuse (theta ~ 30 deg) V of the dual-arm runs
    sim = held("dual-arm-cable", nutation_deg=nut, angle_deg=angle)
    res = sim.tilt(0.08)
    assert res.slack_events == 0 and res.slip_events == 0
    assert res.min_tension_n > 0.1
    assert res.energy_gain_j > 0
    assert res.max_tension_n < sim.t_max


def test_obtuse_v_is_flat_in_the_plane_and_both_vs_hold_taut_at_rest():
    acute = PlanarSurrogate(OBJ, SurrogateConfig("dual-arm-cable", 46.4, 76.8, **FAST))
    obtuse = PlanarSurrogate(OBJ, SurrogateConfig("dual-arm-cable", 29.8, 159.0, **FAST))
    for s in (acute, obtuse):
        s.hold(0.3)
    # in the plane the obtuse V is nearly flat: its lines are almost horizontal
    assert abs(obtuse.lines[0][1]) < abs(acute.lines[0][1])
    ta, to = acute.tension_log[-1], obtuse.tension_log[-1]
    assert min(ta) > 0.2 and min(to) > 0.2


@pytest.mark.parametrize("setting", ["single-arm-caging", "dual-arm-cable"])
def test_slip_appears_beyond_a_max_and_not_within(setting):
    u = 0.05
    out = {}
    for factor in (0.8, 2.0):
        sim = held(setting)
        a_max = min(sim.wrench_limits())
        res = sim.tilt(u, math.sqrt(MIN_JERK_PEAK_ACC * u / (factor * a_max)))
        assert res.peak_accel == pytest.approx(factor * a_max)
        out[factor] = res
    assert out[0.8].slip_events == 0 and out[0.8].max_slip_speed < 0.01
    assert out[2.0].slip_events > 0 and out[2.0].max_slip_speed > 0.05


def test_fast_tilt_slackens_a_cable_and_pulling_up_lifts_off():
    sim = held("dual-quad-cable")
    a_max = min(sim.wrench_limits())
    res = sim.tilt(0.05, math.sqrt(MIN_JERK_PEAK_ACC * 0.05 / (3 * a_max)))
    assert res.slack_events > 0 and res.min_tension_n == pytest.approx(0.0, abs=1e-9)
    # the robots climb 5 cm in 50 ms: the cables lift the object off the ground at G
    sim = held("dual-quad-cable")
    start = [np.array(r.position) for r in sim.robots]
    sim._reset_counters()
    for i in range(1, 101):
        sim.step([p + np.array([0.0, 0.05 * min(1.0, i / 100)]) for p in start])
    assert sim.liftoff_events > 0


def test_formation_commanded_wrong_reports_slack():
    sim = held("dual-arm-cable")
    sim._reset_counters()
    tg = sim.robot_targets(sim._cx)
    # robot 1 comes 2 cm too close to C
    tg[1] = tg[1] - 0.02 * sim.lines[1]
    for _ in range(200):
        sim.step(tg)
    assert sim.slack_events >= 1
    assert sim.tension_log[-1][1] == 0.0 and sim.tension_log[-1][0] > 0.0


def test_wrench_cone_matches_the_gait_for_caging_and_is_lower_for_a_v():
    for nut, phi in [(30.0, 0.0), (46.4, 0.2), (55.0, -0.3)]:
        q = configuration(OBJ, np.zeros(3), math.radians(nut), phi=phi)
        gait = lateral_limits(OBJ, q, 0.6, floor=0.0)
        P = points(OBJ, q)
        _, yg = tilt_frame(float(q[2]))

        def plane(v, yg=yg):
            return np.array([v @ yg, v[2]])

        left, right = planar_limits(plane(P["G"]), plane(P["CM"]), plane(P["C"]), OBJ.mass,
                                    OBJ.g, 0.6, [np.array([1.0, 0.0])], [True])
        assert left == pytest.approx(gait.left, rel=1e-9)
        assert right == pytest.approx(gait.right, rel=1e-9)
        team = team_for_setting("dual-arm-cable", OBJ, math.radians(nut), angle_deg=76.8)
        v = cable_lateral_limits(OBJ, q, 0.6, team.directions(float(q[2]) + math.pi / 2))
        assert 0 < v.left < gait.left and 0 < v.right < gait.right


def test_fit_affine_and_bad_input():
    f = fit_affine(np.array([0.0, 1.0, 2.0]), np.array([1.0, 3.0, 5.0]))
    assert f["slope"] == pytest.approx(2.0) and f["r2"] == pytest.approx(1.0)
    with pytest.raises(CableError, match="unknown setting"):
        PlanarSurrogate(OBJ, SurrogateConfig(setting="triple-quad"))
    with pytest.raises(CableError, match="mu must be > 0"):
        PlanarSurrogate(OBJ, SurrogateConfig(mu=0.0))
    sim = PlanarSurrogate(OBJ, SurrogateConfig(**FAST))
    with pytest.raises(CableError, match="tilt must be"):
        sim.tilt(float("nan"))
    with pytest.raises(CableError, match="rolling range"):
        sim.c_offset(5.0)


def test_cli_surrogate_json(capsys):
    rc = main(["surrogate", "--setting", "single-quad-caging", "--tilt-sweep", "0.02:0.08:3",
               "--json"])
    out = capsys.readouterr()
    assert rc == 0
    d = json.loads(out.out)
    assert set(d) >= {"tilts_m", "energy_gain_j", "fit", "min_tension_n", "slack_events",
                      "slip_events"}
    assert d["tilts_m"] == pytest.approx([0.02, 0.05, 0.08])
    assert d["fit"]["r2"] >= 0.95 and d["slip_events"] == 0
    for argv, msg in [(["--tilt-sweep", "0.1:0.01:3"], "FIRST < LAST"),
                      (["--tilt-sweep", "abc"], "FIRST:LAST:COUNT"),
                      (["--tilt-sweep", "0.01:0.1:1"], "COUNT must be >= 2"),
                      (["--setting", "nope"], "invalid choice")]:
        rc = main(["surrogate", *argv, "--json"])
        o = capsys.readouterr()
        assert rc == 2 and o.out == "" and msg in o.err and o.err.count("\n") == 1
