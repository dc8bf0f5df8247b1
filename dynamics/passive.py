"""Passive rocking with C held fixed: the conservation figures of both integrators.

Released at rest at spin = amplitude with C at L cos(nutation), the object rocks freely; the
energy E = T + V must stay constant, the constraint residual |A q_dot - (0, 0, v_C)| and the drift
of C must stay at round-off. The energy drift is reported relative to the oscillation energy
E_osc (E above the equilibrium for this height of C), the part that matters and the stricter
figure (E itself has an arbitrary zero).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dynamics import dae, integrate
from dynamics.energy import amplitude_energy
from dynamics.kinematics import constraint_matrix, points
from dynamics.object import ObjectModel
from dynamics.period import period_quadrature, release_state


@dataclass
class PassiveRun:
    """Samples and figures of one passive run."""

    t: np.ndarray
    y: np.ndarray
    energy: np.ndarray             # E(t), J
    period: float                  # s, from the turning points (nan if fewer than 2)
    energy_drift_rel: float        # max |E - E0| / E_osc
    constraint_residual_max: float  # m/s, max |A q_dot - (0, 0, v_C)|
    c_drift: float                 # m, max |C - C0| (3D)
    sim_time: float                # s simulated


Trajectory = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # y0, t, y, turning times


def figures(obj: ObjectModel, nutation: float, amplitude: float, traj: Trajectory,
            max_samples: int = 200_000) -> PassiveRun:
    """The conservation figures of a trajectory from `adaptive_trajectory`/`fixed_trajectory`.

    Long trajectories are evaluated on every k-th sample only (at most `max_samples`, the last
    one always included), so their maxima are taken over those samples."""
    y0, t, y, turning = traj
    if len(t) > max_samples:
        idx = np.unique(np.append(np.arange(0, len(t), -(-len(t) // max_samples)), len(t) - 1))
        t, y = t[idx], y[idx]
    p = obj.params
    c0 = dae.c_position(y0[:5], p)
    E = np.empty(len(t))
    res = 0.0
    drift = 0.0
    for k in range(len(t)):
        T, V = dae.energy(y[k], p)
        E[k] = T + V
        A, _ = constraint_matrix(obj, y[k, :5], y[k, 5:])
        res = max(res, float(np.max(np.abs(A @ y[k, 5:]))))
        drift = max(drift, float(np.linalg.norm(points(obj, y[k])["C"] - c0)))
    T0, V0 = dae.energy(y0, p)
    eosc = amplitude_energy(obj, nutation, amplitude)
    T_est = period_quadrature(obj, nutation, amplitude, nodes=32)
    return PassiveRun(t, y, E, period_from_turning(turning, T_est),
                      float(np.max(np.abs(E - (T0 + V0)))) / eosc, res, drift, float(t[-1]))


def period_from_turning(turning: np.ndarray, t_est: float) -> float:
    """Full period from turning-point times of a release at rest at t = 0 (t_k = k T / 2),
    by least squares with k = round(2 t / t_est)."""
    turning = np.asarray(turning, dtype=float)
    if len(turning) < 1:
        return float("nan")
    k = np.round(2.0 * turning / t_est)
    ok = k > 0
    if not np.any(ok):
        return float("nan")
    k, tt = k[ok], turning[ok]
    return float(2.0 * np.sum(k * tt) / np.sum(k * k))


def adaptive_trajectory(obj: ObjectModel, nutation: float, amplitude: float, periods: float, *,
                        samples_per_period: int = 100, rtol: float = 1e-11, atol: float = 1e-12,
                        progress: Callable[[int, int], None] | None = None) -> Trajectory:
    """DOP853 over `periods` periods in chunks of about one period (progress after each).
    Chunk ends sit at 1/8 period past a full period, away from every event."""
    y0 = release_state(obj, nutation, amplitude)
    T_est = period_quadrature(obj, nutation, amplitude, nodes=32)
    t_end = periods * T_est
    ends = [min(t_end, (i + 1.125) * T_est) for i in range(max(1, math.ceil(periods - 0.125)))]
    if ends[-1] < t_end:
        ends.append(t_end)
    ref = integrate.held_ref(obj, y0)
    ts, ys, turning = [np.array([0.0])], [y0[None, :]], []
    y = y0
    t0 = 0.0
    for i, t1 in enumerate(ends):
        n = max(2, int(round(samples_per_period * (t1 - t0) / T_est)) + 1)
        sol = integrate.simulate(obj, y, t1, t0=t0, c_ref=ref, rtol=rtol, atol=atol,
                                 t_eval=np.linspace(t0, t1, n))
        ts.append(sol.t[1:])
        ys.append(sol.y[1:])
        turning.extend(sol.turning_t.tolist())
        y = sol.y[-1]
        t0 = t1
        if progress is not None:
            progress(i + 1, len(ends))
    return y0, np.concatenate(ts), np.concatenate(ys), np.array(turning)


def fixed_trajectory(obj: ObjectModel, nutation: float, amplitude: float, periods: float, *,
                     dt: float = 1e-3, progress: Callable[[int, int], None] | None = None
                     ) -> Trajectory:
    """Fixed-step RK4 with projection (`dae.rk4_run`) at step dt over `periods` periods."""
    y0 = release_state(obj, nutation, amplitude)
    T_est = period_quadrature(obj, nutation, amplitude, nodes=32)
    n = int(math.ceil(periods * T_est / dt))
    run = integrate.run_fixed(obj, y0, dt, n, progress=progress)
    t = np.concatenate([[0.0], run.t])
    y = np.vstack([y0, run.y])
    # turning points: sign changes of phi_dot, located by linear interpolation
    pd = y[:, 9]
    idx = np.nonzero(pd[:-1] * pd[1:] < 0)[0]
    turning = t[idx] + dt * pd[idx] / (pd[idx] - pd[idx + 1])
    return y0, t, y, turning


def run_adaptive(obj: ObjectModel, nutation: float, amplitude: float, periods: float,
                 **kw) -> PassiveRun:
    """Adaptive run and its figures."""
    return figures(obj, nutation, amplitude,
                   adaptive_trajectory(obj, nutation, amplitude, periods, **kw))


def run_fixed_step(obj: ObjectModel, nutation: float, amplitude: float, periods: float,
                   **kw) -> PassiveRun:
    """Fixed-step run and its figures."""
    return figures(obj, nutation, amplitude,
                   fixed_trajectory(obj, nutation, amplitude, periods, **kw))
