"""World (ENU-like) <-> PX4 NED/FRD conversions: known vectors, round trips, rotation algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.frames import (
    R_NED_ENU,
    ned_to_world,
    quat_from_euler,
    quat_ned_to_world,
    quat_to_euler,
    quat_to_matrix,
    quat_world_to_ned,
    world_to_ned,
    yaw_ned_to_world,
    yaw_world_to_ned,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def test_known_vectors() -> None:
    # east, north, up in the world are (0,1,0), (1,0,0), (0,0,-1) in NED
    assert np.allclose(world_to_ned([1, 0, 0]), [0, 1, 0])
    assert np.allclose(world_to_ned([0, 1, 0]), [1, 0, 0])
    assert np.allclose(world_to_ned([0, 0, 1]), [0, 0, -1])
    # 2 m up at (3 east, 4 north) -> north 4, east 3, down -2
    assert np.allclose(world_to_ned([3, 4, 2]), [4, 3, -2])
    assert np.allclose(ned_to_world([4, 3, -2]), [3, 4, 2])
    # gravity points down in both
    assert np.allclose(world_to_ned([0, 0, -9.81]), [0, 0, 9.81])


def test_vectorised_and_bad_shape() -> None:
    v = np.arange(12.0).reshape(4, 3)
    assert np.allclose(world_to_ned(v), v @ R_NED_ENU.T)
    with pytest.raises(ValueError, match="3 components"):
        world_to_ned([1.0, 2.0])


def test_matrix_is_a_proper_rotation() -> None:
    assert np.allclose(R_NED_ENU @ R_NED_ENU.T, np.eye(3))
    assert math.isclose(np.linalg.det(R_NED_ENU), 1.0)


@given(st.tuples(finite, finite, finite))
def test_vector_round_trip(v: tuple[float, float, float]) -> None:
    assert np.allclose(ned_to_world(world_to_ned(v)), v)
    assert np.allclose(world_to_ned(ned_to_world(v)), v)
    assert math.isclose(np.linalg.norm(world_to_ned(v)), np.linalg.norm(v), abs_tol=1e-9)


def test_known_attitudes() -> None:
    # level body facing east in the world: FRD body facing east in NED = yaw +90 deg in NED
    q = quat_world_to_ned([1, 0, 0, 0])
    r, p, y = quat_to_euler(q)
    assert abs(r) < 1e-12 and abs(p) < 1e-12 and math.isclose(y, math.pi / 2)
    # level body facing north in the world (world yaw +90 deg) = NED identity
    q = quat_world_to_ned(quat_from_euler(0, 0, math.pi / 2))
    assert np.allclose(q, [1, 0, 0, 0])
    # a body rolled right in NED (roll +10 deg, FRD) tilts its FLU z axis toward world... east side
    # when facing north: the FLU up axis gets a positive east (world x) component
    q_w = quat_ned_to_world(quat_from_euler(math.radians(10), 0, 0))
    up_body_in_world = quat_to_matrix(q_w) @ np.array([0, 0, 1.0])
    assert up_body_in_world[0] > 0.17 and abs(up_body_in_world[1]) < 1e-12


@given(angle, st.floats(-1.5, 1.5), angle)
@settings(max_examples=200)
def test_attitude_consistent_with_vectors(roll: float, pitch: float, yaw: float) -> None:
    """Rotating a body vector in the world then converting equals converting the attitude and
    the body vector (FLU -> FRD: y and z flip) and rotating in NED."""
    q_w = quat_from_euler(roll, pitch, yaw)
    q_n = quat_world_to_ned(q_w)
    b_flu = np.array([0.3, -1.2, 0.7])
    b_frd = np.array([b_flu[0], -b_flu[1], -b_flu[2]])
    lhs = world_to_ned(quat_to_matrix(q_w) @ b_flu)
    rhs = quat_to_matrix(q_n) @ b_frd
    assert np.allclose(lhs, rhs, atol=1e-9)
    back = quat_ned_to_world(q_n)
    assert np.allclose(quat_to_matrix(back), quat_to_matrix(q_w), atol=1e-9)
    assert back[0] >= 0


@given(angle)
def test_yaw_round_trip_and_matches_quaternion(yaw: float) -> None:
    yn = yaw_world_to_ned(yaw)
    assert -math.pi < yn <= math.pi
    assert math.isclose(math.cos(yaw_ned_to_world(yn)), math.cos(yaw), abs_tol=1e-9)
    assert math.isclose(math.sin(yaw_ned_to_world(yn)), math.sin(yaw), abs_tol=1e-9)
    _, _, y_q = quat_to_euler(quat_world_to_ned(quat_from_euler(0, 0, yaw)))
    assert math.isclose(math.cos(y_q - yn), 1.0, abs_tol=1e-9)


def test_bad_quaternion() -> None:
    with pytest.raises(ValueError, match="quaternion"):
        quat_world_to_ned([0, 0, 0, 0])
    with pytest.raises(ValueError, match="quaternion"):
        quat_ned_to_world([1, 0, float("nan"), 0])
