"""UR10/UR10e kinematics: FK(IK(x)) = x, the 8 branches, known poses, Jacobian, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge import ur_kinematics as K

MODELS = ["ur10", "ur10e"]


@pytest.mark.parametrize("name", MODELS)
def test_zero_configuration_matches_the_dh_geometry(name: str) -> None:
    m = K.get_model(name)
    d1, _, _, d4, d5, d6 = m.d
    a2, a3 = m.a[1], m.a[2]
    # all joints at zero: arm stretched along -x, wrist offsets along -y, flange pointing -y
    t = K.fk(m, np.zeros(6))
    np.testing.assert_allclose(t[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-12)
    np.testing.assert_allclose(t[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)


def test_ur10_home_pose_known_values() -> None:
    """UR10 at [0, -90, 90, -90, -90, 0] deg: upper arm up, forearm and wrist-2 link
    horizontal, flange pointing down: p = (a3 - d5, -d4, d1 - a2 - d6)."""
    m = K.get_model("ur10")
    q = np.radians([0, -90, 90, -90, -90, 0])
    t = K.fk(m, q)
    np.testing.assert_allclose(t[:3, 3], [-0.5723 - 0.1157, -0.163941, 0.1273 + 0.612 - 0.0922],
                               atol=1e-9)
    np.testing.assert_allclose(t[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


@pytest.mark.parametrize("name", MODELS)
def test_fk_of_ik_is_identity_and_the_start_joints_are_among_the_solutions(name: str) -> None:
    m = K.get_model(name)
    rng = np.random.default_rng(7)
    counts = []
    for _ in range(300):
        q = rng.uniform(-math.pi, math.pi, 6)
        t = K.fk(m, q)
        sols = K.ik_all(m, t)
        counts.append(len(sols))
        for s in sols:
            np.testing.assert_allclose(K.fk(m, s), t, atol=1e-8)
        wrapped = np.arctan2(np.sin(q), np.cos(q))
        assert any(np.allclose(s, wrapped, atol=1e-7) for s in sols)
    # a generic pose has 8 solutions (shoulder x wrist x elbow)
    assert np.mean(np.array(counts) == 8) > 0.7


def test_ik_nearest_returns_the_current_joints_and_follows_them_continuously() -> None:
    m = K.get_model("ur10")
    q = np.array([0.4, -1.2, 1.4, -1.8, -1.57, 0.3])
    np.testing.assert_allclose(K.ik_nearest(m, K.fk(m, q), q), q, atol=1e-8)
    # a joint beyond +-pi stays on its branch (no 2 pi jump)
    q2 = q.copy()
    q2[5] = 4.0
    np.testing.assert_allclose(K.ik_nearest(m, K.fk(m, q2), q2), q2, atol=1e-8)
    # a 1 mm path: consecutive solutions move by < 0.01 rad
    tcp = np.array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0])
    prev = q
    start = K.fk(m, q, tcp)
    for k in range(1, 50):
        target = start.copy()
        target[0, 3] += 0.001 * k
        qk = K.ik_nearest(m, target, prev, tcp)
        assert np.max(np.abs(qk - prev)) < 0.01
        np.testing.assert_allclose(K.fk(m, qk, tcp), target, atol=1e-8)
        prev = qk


def test_pose_round_trips_including_rotations_near_pi() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        for ang in (rng.uniform(0, math.pi), math.pi - 1e-9, 1e-10):
            rv = axis * ang
            r = K.rotvec_to_matrix(rv)
            np.testing.assert_allclose(K.rotvec_to_matrix(K.matrix_to_rotvec(r)), r, atol=1e-7)
    pose = np.array([0.3, -0.2, 0.5, math.pi, 0.0, 0.0])
    np.testing.assert_allclose(K.pose_to_matrix(K.pose_inverse(pose)) @ K.pose_to_matrix(pose),
                               np.eye(4), atol=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    m = K.get_model("ur10e")
    q = np.array([0.2, -1.0, 1.3, -1.5, -1.4, 0.7])
    tcp = np.array([0.0, 0.05, 0.2, 0.0, 0.0, 0.0])
    j = K.jacobian(m, q, tcp)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        t1, t0 = K.fk(m, q + dq, tcp), K.fk(m, q - dq, tcp)
        v = (t1[:3, 3] - t0[:3, 3]) / (2 * h)
        w = K.matrix_to_rotvec(t1[:3, :3] @ t0[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(j[:3, i], v, atol=1e-6)
        np.testing.assert_allclose(j[3:, i], w, atol=1e-6)


def test_joint_limits_and_workspace_refuse_with_reasons() -> None:
    m = K.get_model("ur10")
    q = np.zeros(6)
    assert K.joint_limit_violation(m, q) is None
    q[2] = 3.5  # elbow beyond 180 deg
    assert "joint 2" in (K.joint_limit_violation(m, q) or "")
    assert "finite" in (K.joint_limit_violation(m, np.full(6, np.nan)) or "")
    ws = K.Workspace(m)
    assert ws.check_position(np.array([0.8, 0.3, 0.3])) is None
    assert "reach" in (ws.check_position(np.array([1.6, 0.0, 0.3])) or "")
    assert "cylinder" in (ws.check_position(np.array([0.05, 0.0, 0.6])) or "")
    with pytest.raises(K.KinematicsError, match="reach"):
        ws.solve(np.array([2.0, 0.0, 0.0, math.pi, 0.0, 0.0]), np.zeros(6))
    with pytest.raises(K.KinematicsError, match="unknown UR model"):
        K.get_model("ur3000")
    # every point the shell accepts that IK solves is reproduced exactly
    rng = np.random.default_rng(11)
    near = np.radians([0, -90, 90, -90, -90, 0])
    solved = 0
    for _ in range(200):
        p = rng.uniform([-1.2, -1.2, -0.3], [1.2, 1.2, 1.2])
        if ws.check_position(p) is not None:
            continue
        pose = np.concatenate([p, [math.pi, 0.0, 0.0]])
        try:
            qs = ws.solve(pose, near)
        except K.KinematicsError:
            continue
        solved += 1
        np.testing.assert_allclose(K.fk_pose(m, qs)[:3], p, atol=1e-8)
        assert K.joint_limit_violation(m, qs) is None
    assert solved > 50


def test_distance_to_the_workspace_edge_is_signed_and_consistent_with_the_check() -> None:
    ws = K.Workspace(K.get_model("ur10"), z_min=-0.2)
    shoulder_z = ws.model.d[0]
    # along +x at shoulder height: the edge is at reach - margin = 1.25 m
    for x in (0.5, 1.0, 1.2, 1.3):
        d = ws.distance_to_edge(np.array([x, 0.0, shoulder_z]))
        assert d == pytest.approx(min(1.25 - x, x - 0.2), abs=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(500):
        p = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 1.5])
        assert (ws.distance_to_edge(p) > 0) == (ws.check_position(p) is None)
