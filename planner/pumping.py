"""Energy pumping by a tilt in the model (eq. 7, Fig. 7): the change of the oscillation energy
over one step as a function of the tilt u, computed with the 3D DAE.

The object starts at rest at the extreme phi = -amplitude with C at the nutation's height; C
is tilted by u along y_g (min-jerk, `tilt_time`), and the energy is read at the next extreme.
`pumping_gain` is the slope at u = 0 (the prior of the energy controller's identification);
`pumping_fit` sweeps u and fits the affine law E~ = kappa u + c with its R^2.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from dynamics import dae
from dynamics.energy import oscillation_energy
from dynamics.kinematics import configuration, consistent_velocity
from dynamics.object import ObjectModel
from planner.trajectory import Move
from planner.wrench import tilt_frame


def energy_change(obj: ObjectModel, nutation_deg: float, amplitude_deg: float, u: float,
                  tilt_time: float = 0.3, c_spin: float = 0.0, dt: float = 1e-3,
                  direction: tuple[float, float] = (1.0, 0.0)) -> float:
    """E_osc at the next extreme minus E_osc at the start, for a tilt u (m) along
    direction = (component along y_g, component along x_g) at the extreme phi < 0."""
    q = configuration(obj, np.zeros(3), nutation=math.radians(nutation_deg),
                      phi=-math.radians(amplitude_deg))
    y = np.concatenate([q, consistent_velocity(obj, q, 0.0)])
    e0 = oscillation_energy(obj, y[:5], y[5:])
    c0 = dae.c_position(q, obj.params)
    xg, yg = tilt_frame(float(q[2]))
    mv = Move(0.0, tilt_time, u * (direction[0] * yg + direction[1] * xg))
    # long enough for a half period of any preset (and cheap)
    n = int(3.0 / dt)
    refs = np.zeros((n, 3, 6))
    ks = np.arange(n) * dt
    for j, off in enumerate((0.0, 0.5 * dt, dt)):
        d, v, a = mv.eval_many(ks + off)
        refs[:, j, 0] = c0[0] + d[:, 0]
        refs[:, j, 1] = c0[1] + d[:, 1]
        refs[:, j, 2:4] = v[:, :2]
        refs[:, j, 4:6] = a[:, :2]
    traj = np.empty((n, 10))
    dae.rk4_run(y, np.array(obj.params), refs, np.zeros(3), c_spin, dt, traj, np.empty((0, 4)),
                np.empty(0))
    pd = traj[:, 9]
    k0 = int(0.05 / dt)
    # first turn of the spin rate after it has become positive
    pos = np.where(pd[k0:] > 0)[0]
    if len(pos) == 0:
        return math.nan
    start = k0 + pos[0]
    turn = np.where(pd[start:] <= 0)[0]
    if len(turn) == 0:
        return math.nan
    k = start + turn[0]
    return oscillation_energy(obj, traj[k, :5], traj[k, 5:]) - e0


@lru_cache(maxsize=64)
def pumping_gradient(obj: ObjectModel, nutation_deg: float, amplitude_deg: float,
                     tilt_time: float = 0.3, du: float = 0.01) -> tuple[float, float]:
    """(dE~/du along y_g, along x_g) at u = 0 (J/m) for a tilt at the extreme phi < 0 (at
    phi > 0 the y_g part changes sign by symmetry). Which way a tilt pumps depends on the
    object: large-steel pumps along y_g as in the paper, the slimmer presets mostly along x_g."""
    out = []
    for d in ((1.0, 0.0), (0.0, 1.0)):
        ep = energy_change(obj, nutation_deg, amplitude_deg, du, tilt_time, direction=d)
        em = energy_change(obj, nutation_deg, amplitude_deg, -du, tilt_time, direction=d)
        out.append((ep - em) / (2 * du))
    if not all(math.isfinite(v) for v in out) or math.hypot(*out) <= 0:
        raise ValueError(f"{obj.name}: no energy pumping by tilting at nutation {nutation_deg}"
                         f" deg, amplitude {amplitude_deg} deg")
    return float(out[0]), float(out[1])


@lru_cache(maxsize=64)
def pumping_gain(obj: ObjectModel, nutation_deg: float, amplitude_deg: float,
                 tilt_time: float = 0.3, du: float = 0.01) -> float:
    """d(E~)/du at u = 0 (J/m), by central difference in the model."""
    ep = energy_change(obj, nutation_deg, amplitude_deg, du, tilt_time)
    em = energy_change(obj, nutation_deg, amplitude_deg, -du, tilt_time)
    k = (ep - em) / (2 * du)
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"{obj.name}: no energy pumping by tilting at nutation {nutation_deg}"
                         f" deg, amplitude {amplitude_deg} deg")
    return float(k)


def pumping_fit(obj: ObjectModel, nutation_deg: float, amplitude_deg: float,
                tilt_time: float = 0.3, u_max: float = 0.04, n: int = 9,
                c_spin: float = 0.0) -> dict:
    """Sweep u in [-u_max, u_max], fit E~ = kappa u + c; returns kappa, c, r2 and the points."""
    us = np.linspace(-u_max, u_max, n)
    es = np.array([energy_change(obj, nutation_deg, amplitude_deg, float(u), tilt_time, c_spin)
                   for u in us])
    A = np.column_stack([us, np.ones_like(us)])
    (kappa, c), *_ = np.linalg.lstsq(A, es, rcond=None)
    res = es - A @ np.array([kappa, c])
    ss = float(np.sum((es - es.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res**2)) / ss if ss > 0 else math.nan
    return {"kappa_j_per_m": float(kappa), "c_j": float(c), "r2": r2,
            "u_m": us.tolist(), "energy_change_j": es.tolist()}


@lru_cache(maxsize=128)
def pumping_gain_along(obj: ObjectModel, nutation_deg: float, amplitude_deg: float,
                       tilt_time: float, direction: tuple[float, float],
                       du: float = 0.02) -> float:
    """dE~/du (J/m) for tilts along `direction` = (y_g part, x_g part) at phi < 0, by a central
    difference of +-du (a secant over the tilt sizes the gait uses, not only the slope at 0)."""
    ep = energy_change(obj, nutation_deg, amplitude_deg, du, tilt_time, direction=direction)
    em = energy_change(obj, nutation_deg, amplitude_deg, -du, tilt_time, direction=direction)
    return float((ep - em) / (2 * du))
