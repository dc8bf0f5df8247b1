"""Cable geometry and the robot allocation: statics at C, the inverse, slack, bad input."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics import dae
from dynamics.kinematics import configuration, consistent_velocity, points
from dynamics.object import PRESETS
from planner import cables
from planner.allocation import (
    SETTINGS,
    allocate,
    c_from_robots,
    force_at_c,
    heading_from_psi,
    solve,
    static_force,
    team_for_setting,
)
from planner.cables import CableError

OBJ = PRESETS["large-steel"]
P = np.array(OBJ.params)


def sample(c, v=None):
    return SimpleNamespace(position=np.asarray(c, float),
                           velocity=np.zeros(3) if v is None else np.asarray(v, float))


def state(nutation_deg, phi=0.0, phid=0.0, psi=0.0, a_c=(0.0, 0.0)):
    """(q, qd, lam, points) of the object with C at rest at the origin (or accelerating)."""
    q = configuration(OBJ, np.zeros(3), math.radians(nutation_deg), phi=phi, psi=psi)
    qd = consistent_velocity(OBJ, q, phid)
    pts = points(OBJ, q)
    ref = np.array([pts["C"][0], pts["C"][1], 0.0, 0.0, a_c[0], a_c[1]])
    _, lam = dae.accelerations(np.concatenate([q, qd]), P, ref, np.zeros(3), 0.0, 0.0)
    return q, qd, lam, pts, ref


# the paper's formations: Fig. 12 (acute, obtuse), Fig. 13 (90, 120 deg)
PAPER = [("dual-arm-cable", 46.4, 76.8), ("dual-arm-cable", 29.8, 159.0),
         ("dual-quad-cable", 55.0, 90.0), ("dual-quad-cable", 55.0, 120.0)]


def test_force_at_c_is_the_same_motion_and_carries_the_static_share_of_weight():
    # any force along GC leaves the motion unchanged: the DAE must agree for force_at_c's pick
    q, qd, lam, pts, ref = state(55.0, phi=0.3, phid=0.8, a_c=(0.2, -0.3))
    y = np.concatenate([q, qd])
    qdd0, _ = dae.accelerations(y, P, ref, np.zeros(3), 0.0, 0.0)
    F = force_at_c(OBJ, q, qd, lam)
    qdd1, lam1 = dae.accelerations(y, P, ref, F, 0.0, 0.0)
    assert np.allclose(qdd1, qdd0, atol=1e-10)
    # the total force at C with F applied differs from lam only along GC
    g_hat = (pts["C"] - pts["G"]) / np.linalg.norm(pts["C"] - pts["G"])
    diff = np.array([lam1[2], lam1[3], 0.0]) + F - np.array([lam[2], lam[3], 0.0])
    assert np.linalg.norm(np.cross(diff, g_hat)) < 1e-9
    # lateral part kept, no horizontal part along the lean direction
    e = (pts["C"] - pts["G"])[:2]
    e /= np.linalg.norm(e)
    assert abs(F[:2] @ e) < 1e-12
    # at rest: f_z = m g * (horizontal offset of CM from G) / (that of C), along the lean
    F0, C, G = static_force(OBJ, math.radians(55.0))
    pts0 = points(OBJ, configuration(OBJ, np.zeros(3), math.radians(55.0)))
    lean = (C - G)[:2] / np.linalg.norm((C - G)[:2])
    share = ((pts0["CM"] - G)[:2] @ lean) / ((C - G)[:2] @ lean)
    assert F0[2] == pytest.approx(OBJ.mass * OBJ.g * share, rel=1e-9)
    assert 0.05 < share < 0.2


@pytest.mark.parametrize("setting,nut,angle", PAPER)
def test_paper_formations_balance_force_at_c_with_bounded_tensions(setting, nut, angle):
    team = team_for_setting(setting, OBJ, math.radians(nut), angle_deg=angle,
                            lengths=[1.05, 1.10])
    for phi, phid, acc in [(0.0, 0.0, (0, 0)), (0.4, 0.0, (0, 0)), (-0.3, 1.0, (0.3, 0.1))]:
        q, qd, lam, pts, _ = state(nut, phi, phid, a_c=acc)
        F = force_at_c(OBJ, q, qd, lam)
        head = heading_from_psi(q[2])
        anchors, sol = solve(team, pts["C"], F, head, pts["G"])
        g_hat = (pts["C"] - pts["G"]) / np.linalg.norm(pts["C"] - pts["G"])
        U = (anchors - pts["C"]) / team.lengths[:, None]
        # force balance at C to round-off
        assert np.linalg.norm(sol.tensions @ U - F - sol.ground_share * g_hat) < 1e-12 * (
            1 + np.linalg.norm(F))
        assert sol.feasible
        for r, t in zip(team.robots, sol.tensions, strict=True):
            assert r.t_min - 1e-9 <= t <= r.t_max + 1e-9 and t > 0
        # the formation keeps its shape: the angle between the cables
        assert math.degrees(math.acos(U[0] @ U[1])) == pytest.approx(angle, abs=1e-9)
        assert np.allclose(np.linalg.norm(anchors - pts["C"], axis=1), team.lengths)
        # the robots' net force, applied at C, moves the object exactly as the DAE needs
        y = np.concatenate([q, qd])
        ref = np.array([pts["C"][0], pts["C"][1], 0, 0, acc[0], acc[1]])
        qdd0, _ = dae.accelerations(y, P, ref, np.zeros(3), 0.0, 0.0)
        qdd1, _ = dae.accelerations(y, P, ref, sol.net_force, 0.0, 0.0)
        assert np.allclose(qdd0, qdd1, atol=1e-10)


def test_obtuse_v_has_larger_internal_force_than_acute():
    # Sec. VII-D: the obtuse V keeps theta small but the tensions fight each other
    res = {}
    for setting, nut, angle in PAPER[:2]:
        team = team_for_setting(setting, OBJ, math.radians(nut), angle_deg=angle)
        F, C, G = static_force(OBJ, math.radians(nut))
        _, sol = solve(team, C, F, heading_from_psi(0.0), G)
        res[angle] = sol
    assert res[159.0].internal_force > 3 * res[76.8].internal_force
    assert res[159.0].tensions.sum() > res[76.8].tensions.sum()


def test_v_stays_taut_over_a_free_rocking_period():
    team = team_for_setting("dual-quad-cable", OBJ, math.radians(55), angle_deg=120)
    q = configuration(OBJ, np.zeros(3), math.radians(55), phi=math.radians(30))
    C = points(OBJ, q)["C"]
    n = 1200
    refs = np.zeros((n, 3, 6))
    refs[:, :, 0], refs[:, :, 1] = C[0], C[1]
    traj, lam = np.zeros((n, 10)), np.zeros((n, 4))
    dae.rk4_run(np.concatenate([q, np.zeros(5)]), P, refs, np.zeros(3), 0.0, 1e-3, traj, lam,
                np.empty(0))
    assert traj[:, 4].min() < -0.5   # swung through to the other side
    tmin = math.inf
    for k in range(1, n, 25):
        qq = traj[k - 1, :5]
        pts = points(OBJ, qq)
        tg = allocate(team, sample(pts["C"]), force_at_c(OBJ, qq, None, lam[k]),
                      heading_from_psi(qq[2]), g_point=pts["G"], strict=True)
        tmin = min(tmin, *(t.tension_n for t in tg))
        assert not any(t.slack for t in tg)
    assert tmin > 0.5


@pytest.mark.parametrize("n", [3, 4])
def test_tetrahedron_and_more_cables_solve_with_least_total_tension(n):
    team = team_for_setting("dual-quad-cable", OBJ, math.radians(55), n_robots=n,
                            angle_deg=100, lengths=[1.0])
    F, C, G = static_force(OBJ, math.radians(55))
    anchors, sol = solve(team, C, F, heading_from_psi(0.0), G)
    assert sol.feasible and sol.residual < 1e-10
    assert np.all(sol.tensions >= 0.1 - 1e-9) and np.all(sol.tensions <= 9.0 + 1e-9)
    U = (anchors - C) / team.lengths[:, None]
    if n == 3:
        # a regular tetrahedron of cables: equal angles between every pair
        ang = [math.acos(U[i] @ U[j]) for i, j in ((0, 1), (1, 2), (0, 2))]
        assert np.ptp(ang) < 1e-9
        assert ang[0] == pytest.approx(cables.pair_angle(3, math.radians(100)))
    # least total tension: no random feasible tension set does better
    g_hat = (C - G) / np.linalg.norm(C - G)
    K = np.hstack([U.T, -g_hat[:, None]])
    rng = np.random.default_rng(1)
    null = np.linalg.svd(K)[2][3:]
    x0 = np.concatenate([sol.tensions, [sol.ground_share]])
    for _ in range(200):
        x = x0 + rng.normal(size=len(null)) @ null * rng.uniform(0, 3)
        if np.all(x[:n] >= 0.1) and np.all(x[:n] <= 9.0) and (x[:n] @ U)[2] <= OBJ.mass * OBJ.g:
            assert x[:n].sum() >= sol.tensions.sum() - 1e-9


@pytest.mark.parametrize("n", [1, 2, 3])
def test_inverse_recovers_c(n):
    team = team_for_setting("dual-arm-cable", OBJ, math.radians(50), n_robots=n,
                            angle_deg=90, lengths=[1.0, 1.2, 0.9][:n])
    rng = np.random.default_rng(n)
    for _ in range(20):
        psi = rng.uniform(-math.pi, math.pi)
        q, qd, lam, pts, _ = state(50.0, phi=rng.uniform(-0.4, 0.4), psi=psi)
        c = pts["C"] + np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0])
        tg = allocate(team, sample(c), force_at_c(OBJ, q, qd, lam), heading_from_psi(psi))
        pos = [t.position for t in tg]
        c1, taut = c_from_robots(team, pos)                 # from the formation alone
        assert np.linalg.norm(c1 - c) < 1e-9 and all(taut)
        # the object pulling C away from the robots: every cable taut, C stays within reach
        away = -np.mean([(p - c) / np.linalg.norm(p - c) for p in pos], axis=0)
        c2, taut2 = c_from_robots(team, pos, c_hint=c + 0.01 * away)
        assert all(taut2)
        assert np.all(np.linalg.norm(np.array(pos) - c2, axis=1) <= team.lengths + 1e-9)
        assert np.linalg.norm(c2 - c) < (0.011 if n < 3 else 1e-9)   # three cables pin C
        # the object pushing C toward the robots: the cables go slack
        _, taut3 = c_from_robots(team, pos, c_hint=c - 0.01 * away)
        assert not any(taut3)


def test_formation_commanded_wrong_is_reported_slack():
    team = team_for_setting("dual-quad-cable", OBJ, math.radians(55), angle_deg=120,
                            lengths=[1.05, 1.10])
    F, C, G = static_force(OBJ, math.radians(55))
    tg = allocate(team, sample(C), F, heading_from_psi(0.0), g_point=G)
    pos = [t.position.copy() for t in tg]
    # robot 1 flies 8 cm too close to C: its cable goes slack, robot 0 still holds C
    u1 = (pos[1] - C) / np.linalg.norm(pos[1] - C)
    pos[1] = pos[1] - 0.08 * u1
    c, taut = c_from_robots(team, pos, c_hint=C)
    assert taut == [True, False]
    assert np.linalg.norm(c - C) < 1e-9
    # both robots too close: C where the object puts it, nothing taut
    pos[0] = pos[0] - 0.05 * (pos[0] - C) / np.linalg.norm(pos[0] - C)
    c, taut = c_from_robots(team, pos, c_hint=C)
    assert taut == [False, False] and np.allclose(c, C)
    # robots too far apart pull C away from the object's C: both taut, C moves
    pos = [t.position + 0.1 * (t.position - C) / np.linalg.norm(t.position - C) for t in tg]
    c, taut = c_from_robots(team, pos, c_hint=C)
    assert taut == [True, True]
    assert np.allclose(np.linalg.norm(np.array(pos) - c, axis=1), team.lengths)


def test_tension_from_robot_measurements_round_trip():
    rng = np.random.default_rng(3)
    c = np.array([0.1, -0.2, 1.0])
    for _ in range(10):
        p = c + np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(0.3, 1)])
        T = rng.uniform(0.5, 8.0)
        u = (c - p) / np.linalg.norm(c - p)
        m, az = 1.2, rng.uniform(-1, 1)
        thrust_z = m * (az + 9.81) - T * u[2]   # m a_z = thrust_z - m g + T u_z
        assert cables.tension_from_thrust(thrust_z, m, az, p, c) == pytest.approx(T)
        f_tool = T * u + rng.normal(size=3) * 1e-12
        assert cables.tension_from_wrench(f_tool, p, c) == pytest.approx(T)


def test_caging_is_one_rigid_attachment():
    for setting in ("single-arm-caging", "single-quad-caging"):
        team = team_for_setting(setting, OBJ, math.radians(30))
        q, qd, lam, pts, _ = state(30.0)
        F = force_at_c(OBJ, q, qd, lam)
        (tg,) = allocate(team, sample(pts["C"], [0.1, 0, 0]), F, heading_from_psi(0.0),
                         g_point=pts["G"])
        assert np.allclose(tg.position + team.robots[0].offset, pts["C"])
        assert np.allclose(tg.velocity, [0.1, 0, 0])
        # caging pushes horizontally: the horizontal member of the family is lam itself
        assert tg.tension_n == pytest.approx(math.hypot(lam[2], lam[3]), rel=1e-9)
        c, taut = c_from_robots(team, [tg.position])
        assert np.allclose(c, pts["C"]) and taut == [True]


def test_every_setting_gives_one_target_per_robot_and_mixed_teams_work():
    for s in SETTINGS:
        team = team_for_setting(s, OBJ, math.radians(50))
        F, C, G = static_force(OBJ, math.radians(50))
        tg = allocate(team, sample(C), F, heading_from_psi(0.0), g_point=G, strict=True)
        assert [t.id for t in tg] == [r.id for r in team.robots]
        assert all(np.all(np.isfinite(t.position)) for t in tg)
    team = team_for_setting("dual-arm-cable", OBJ, math.radians(50), n_robots=3,
                            kinds=["arm", "quad", "arm"], angle_deg=90)
    assert [r.t_max for r in team.robots] == [98.0, 9.0, 98.0]
    F, C, G = static_force(OBJ, math.radians(50))
    tg = allocate(team, sample(C), F, heading_from_psi(0.0), g_point=G, strict=True)
    assert tg[1].tension_n <= 9.0 + 1e-9
    # the quadrotor's cable rises at least 10 deg above the horizontal
    assert all((t.position - C)[2] / np.linalg.norm(t.position - C) >= math.sin(
        math.radians(10)) - 1e-9 for t in tg)


def test_bad_input_errors_say_why():
    with pytest.raises(CableError, match="N = 0"):
        cables.solve_tensions(np.zeros((0, 3)), np.ones(3), None, 0.1, 1.0)
    with pytest.raises(CableError, match=r"1\.\.16 robots, got n_robots = 0"):
        team_for_setting("dual-arm-cable", OBJ, 0.8, n_robots=0)
    with pytest.raises(CableError, match=r"1\.\.16 robots, got n_robots = 1000"):
        team_for_setting("dual-arm-cable", OBJ, 0.8, n_robots=1000)  # at once, no search
    with pytest.raises(CableError, match=r"angle between cables must be in \(0, 180\)"):
        team_for_setting("dual-arm-cable", OBJ, 0.8, angle_deg=0.0)  # not the default
    with pytest.raises(CableError, match="too short to reach"):
        cables.locate_c(np.array([[0, 0, 2.0], [3.0, 0, 2.0]]), [1.0, 1.1], np.zeros(3))
    with pytest.raises(CableError, match="cable_length must be > 0"):
        team_for_setting("dual-arm-cable", OBJ, 0.8, lengths=[1.0, -1.0])
    with pytest.raises(CableError, match="unknown setting"):
        team_for_setting("triple-arm", OBJ, 0.8)
    with pytest.raises(CableError, match="lengths has 2 values for 3 robots"):
        team_for_setting("dual-quad-cable", OBJ, 0.8, n_robots=3, lengths=[1.0, 1.1])
    # an infeasible force cone: a V cannot pull C down and sideways hard
    team = team_for_setting("dual-quad-cable", OBJ, math.radians(55), angle_deg=60)
    F, C, G = static_force(OBJ, math.radians(55))
    bad = np.array([0.0, 0.0, 0.0]) + np.array([40.0, 0.0, 0.0])
    with pytest.raises(CableError, match="outside the cone|t_max"):
        allocate(team, sample(C), bad, heading_from_psi(0.0), g_point=G, strict=True)
    tg = allocate(team, sample(C), bad, heading_from_psi(0.0), g_point=G)
    assert any(t.slack for t in tg) and all(np.all(np.isfinite(t.position)) for t in tg)
    with pytest.raises(CableError, match="too flat|too wide"):
        team_for_setting("dual-quad-cable", OBJ, math.radians(55), angle_deg=175)
    with pytest.raises(CableError, match="finite"):
        allocate(team, sample([np.nan, 0, 1]), F, 0.0)


def test_adapt_tilt_holds_the_object_where_it_would_stand_up():
    # below ~35 deg the point-mass large-steel stands up by itself: a V tilted backward cannot
    # push C forward; re-tilting the formation forward pulls it instead, and the formation
    # returns to its nominal tilt once that works again
    team = team_for_setting("dual-arm-cable", OBJ, math.radians(46.4), angle_deg=76.8)
    nominal = team.tilt
    for nut in (10.0, 20.0, 30.0, 46.4):
        F, C, G = static_force(OBJ, math.radians(nut))
        fresh = team_for_setting("dual-arm-cable", OBJ, math.radians(46.4), angle_deg=76.8)
        fixed = allocate(fresh, sample(C), F, heading_from_psi(0.0), g_point=G)
        assert any(t.slack for t in fixed) == (nut < 35.0)
        tg = allocate(team, sample(C), F, heading_from_psi(0.0), g_point=G, strict=True,
                      adapt_tilt=True)
        assert not any(t.slack for t in tg)
        assert (team.tilt > 0) == (nut < 35.0)
    assert team.tilt == nominal


def test_measured_tensions_of_a_mixed_team():
    from planner.allocation import RobotMeasurement, measured_tensions

    team = team_for_setting("dual-arm-cable", OBJ, math.radians(55), kinds=["arm", "quad"],
                            angle_deg=100)
    F, C, G = static_force(OBJ, math.radians(55))
    tg = allocate(team, sample(C), F, heading_from_psi(0.0), g_point=G, strict=True)
    u = [(C - t.position) / np.linalg.norm(C - t.position) for t in tg]   # robot -> C
    # what the robots would measure with the planned tensions acting on them
    arm = RobotMeasurement(tool_force=tg[0].tension_n * u[0])
    m = 1.5
    quad = RobotMeasurement(thrust_z=m * OBJ.g - tg[1].tension_n * u[1][2], mass=m)
    est = measured_tensions(team, [t.position for t in tg], C, [arm, quad])
    assert est == pytest.approx([tg[0].tension_n, tg[1].tension_n], rel=1e-9)
    assert measured_tensions(team, [t.position for t in tg], C, [None, RobotMeasurement()]) \
        == [None, None]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 4), angle=st.floats(40.0, 150.0), tilt=st.floats(-40.0, 40.0),
       heading=st.floats(-3.0, 3.0), seed=st.integers(0, 10_000))
def test_solver_meets_any_reachable_force_with_no_more_tension(n, angle, tilt, heading, seed):
    # a force made from positive tensions (plus a ground share) is met exactly, within the
    # bounds, and with no more total tension than the tensions that made it
    rng = np.random.default_rng(seed)
    U = cables.cable_directions(n, math.radians(angle), math.radians(tilt), heading)
    g_hat = np.array([math.cos(heading) * 0.7, math.sin(heading) * 0.7, 0.714])
    g_hat /= np.linalg.norm(g_hat)
    t_true = rng.uniform(0.5, 5.0, n)
    s = rng.uniform(-2.0, 2.0)
    F = t_true @ U - s * g_hat
    sol = cables.solve_tensions(U, F, g_hat, 0.1, 10.0)
    assert sol.feasible
    assert sol.residual < 1e-9 * (1 + np.linalg.norm(F))
    assert np.all(sol.tensions >= 0.1 - 1e-9) and np.all(sol.tensions <= 10.0 + 1e-9)
    assert sol.tensions.sum() <= t_true.sum() + 1e-7
    assert sol.internal_force >= -1e-9


def test_taut_cables_hold_c_on_the_v_circle_where_slack_ones_would_let_it_float():
    """locate_c_taut: rigid rods (the simulate model the SITL world uses for sim robots): C is
    at each cable's length from its anchor, nearest to where the object puts it; the
    slack-capable locate_c leaves a hint inside both spheres where it is."""
    from planner.cables import locate_c, locate_c_taut

    P = np.array([[-0.6, 0.8, 1.6], [0.6, 0.8, 1.6]])
    L = np.array([1.0, 1.0])
    hint = np.array([0.05, 0.3, 1.45])  # inside both spheres: both cables would be slack
    c_slack, taut_slack = locate_c(P, L, hint)
    assert np.allclose(c_slack, hint) and not any(taut_slack)
    c, taut = locate_c_taut(P, L, hint)
    assert all(taut)
    assert np.allclose(np.linalg.norm(P - c, axis=1), L, atol=1e-12)
    # nearest to the hint on the circle: the circle's other points are all farther
    m = P.mean(axis=0)
    r = math.sqrt(1.0 - 0.6 ** 2)
    ring = [m + r * np.array([0.0, math.cos(a), math.sin(a)]) for a in np.linspace(0, 6.28, 629)]
    assert np.linalg.norm(c - hint) <= min(np.linalg.norm(x - hint) for x in ring) + 1e-9
    # one rod: on its sphere along the hint's direction; three: the tetrahedron apex
    c1, _ = locate_c_taut(P[:1], L[:1], hint)
    assert np.linalg.norm(c1 - P[0]) == pytest.approx(1.0)
    P3 = np.vstack([P, [0.0, -0.4, 1.6]])
    c3, t3 = locate_c_taut(P3, np.ones(3), np.array([0.0, 0.3, 1.0]))
    assert all(t3) and np.allclose(np.linalg.norm(P3 - c3, axis=1), 1.0, atol=1e-9)
    assert c3[2] < 1.6  # the apex below the anchors, nearer the hint


def test_rods_the_object_cannot_reach_leave_c_where_the_object_has_it():
    """locate_c_taut with the object's contact point: where the rods' circle does not meet the
    sphere about G through C (the object cannot be on both rods), the cables are not both taut
    and C is where the slack-capable model puts it (the object's own C, within reach), not a
    point of the rods metres away."""
    from planner.cables import locate_c_taut

    P = np.array([[-0.6, 0.0, 2.0], [0.6, 0.0, 2.0]])
    L = np.array([1.0, 1.0])
    c_obj = np.array([0.0, 0.1, 1.3])       # inside both cables' reach
    g = np.array([0.0, 0.0, 2.0])   # the sphere about g through c lies inside the rods' circle
    c, taut = locate_c_taut(P, L, c_obj, contact=g)
    assert np.allclose(c, c_obj) and not any(taut)
    # where they meet, C is on both rods and on the sphere
    g2 = np.array([0.0, 0.4, 0.0])
    c2, taut2 = locate_c_taut(P, L, c_obj, contact=g2)
    assert all(taut2)
    assert np.allclose(np.linalg.norm(P - c2, axis=1), L)
    assert np.linalg.norm(c2 - g2) == pytest.approx(np.linalg.norm(c_obj - g2))
