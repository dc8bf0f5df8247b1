"""C's height for a horizontal motion of C (kinematics.height_about_contact) against the DAE: the
object driven by C's horizontal motion, height free, puts C where the sphere about G says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import dae
from dynamics.kinematics import configuration, consistent_velocity, height_about_contact, points
from dynamics.object import PRESETS
from planner.trajectory import Move


@pytest.mark.parametrize("delta", [(0.0, 0.08, 0.0), (0.06, 0.0, 0.0), (0.05, -0.06, 0.0)])
def test_height_follows_the_horizontal_motion_as_the_dae_does(delta):
    obj = PRESETS["large-steel"]
    q = configuration(obj, np.zeros(3), nutation=math.radians(50.0))
    y = np.concatenate([q, consistent_velocity(obj, q, 0.0)])
    P = points(obj, q)
    g, c0 = P["G"], P["C"]
    radius = float(np.linalg.norm(c0 - g))
    move = Move(0.0, 1.0, np.array(delta, float))
    dt, n = 1e-3, 1200
    ts = dt * (np.arange(n)[:, None] + np.array([0.0, 0.5, 1.0])[None, :])
    p, v, a = move.eval_many(ts.ravel())
    refs = np.empty((n, 3, 6))
    refs[..., 0:2] = (c0[:2] + p[:, :2]).reshape(n, 3, 2)
    refs[..., 2:4] = v[:, :2].reshape(n, 3, 2)
    refs[..., 4:6] = a[:, :2].reshape(n, 3, 2)
    traj = np.empty((n, 10))
    dae.rk4_run(y, np.array(obj.params), refs, np.zeros(3), 0.0, dt, traj, np.empty((0, 4)),
                np.empty(0))
    cz = np.array([points(obj, traj[k, :5])["C"][2] for k in range(n)])
    pred = np.array([height_about_contact(g, radius, c0 + p[3 * k + 2], v[3 * k + 2],
                                          a[3 * k + 2]) for k in range(n)])
    drop = cz[0] - cz[-1]
    assert abs(drop) > 1e-3  # the move changes C's height (forward: by ~10 cm)
    err = np.max(np.abs(pred[:, 0] - cz))
    print(f"drop {drop:.4f} m, height error {err:.2e} m")
    # forward or back G stays put (exact); a sideways move also rocks the object a little and
    # moves G (0.1 mm)
    assert err < max(2e-4, 1e-3 * abs(drop))
    # the rate and acceleration of the height are those of the DAE's C
    vz = np.gradient(cz, dt)
    az = np.gradient(vz, dt)
    assert np.max(np.abs(pred[5:-5, 1] - vz[5:-5])) < 5e-3
    assert np.max(np.abs(pred[10:-10, 2] - az[10:-10])) < 5e-2 * max(1.0, np.abs(az).max())


def test_at_rest_it_is_the_measured_height_and_none_beyond_the_sphere():
    obj = PRESETS["large-steel"]
    q = configuration(obj, np.zeros(3), nutation=math.radians(30.0), phi=math.radians(12.0))
    P = points(obj, q)
    r = float(np.linalg.norm(P["C"] - P["G"]))
    z, vz, az = height_about_contact(P["G"], r, P["C"], np.zeros(3), np.zeros(3))
    assert z == pytest.approx(P["C"][2], abs=1e-12)
    assert vz == 0.0 and az == 0.0
    far = P["G"] + np.array([r, 0.0, 0.0])
    assert height_about_contact(P["G"], r, far, np.zeros(3), np.zeros(3)) is None
