"""Integrators for the augmented system (3): adaptive with events, and a fixed-step driver.

`simulate` integrates y = (q, q_dot) with scipy's DOP853 at tight tolerances on `dae.rhs`
(Baumgarte stabilisation with gain alpha) and locates the events of the rocking motion: the
spin crossing the equilibrium (phi = 0) and the turning points (phi_dot = 0), where a step ends.
`run_fixed` drives `dae.rk4_run` (fixed step, exact projection onto the constraints) for C held
fixed, a sampled C trajectory or a callable, in chunks so a progress callback can report.

The control point C is the input: its horizontal reference is (x_C, y_C, vx_C, vy_C, ax_C, ay_C).
A "C reference" argument may be None (C held where it is in y0), a 6-vector (held there), or a
callable t -> 6-vector or t -> object with `position`, `velocity`, `acceleration` (CSample).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from dynamics import dae
from dynamics.object import ObjectModel

CRef = None | np.ndarray | Callable[[float], Any]
Progress = Callable[[int, int], None] | None


def ref_vector(sample: Any) -> np.ndarray:
    """The 6-vector C reference from a 6-vector or a CSample-like object."""
    if hasattr(sample, "position"):
        p = np.asarray(sample.position, dtype=float)
        v = np.asarray(sample.velocity, dtype=float)
        a = np.asarray(sample.acceleration, dtype=float)
        return np.array([p[0], p[1], v[0], v[1], a[0], a[1]])
    r = np.asarray(sample, dtype=float)
    if r.shape != (6,):
        raise ValueError(f"a C reference must have 6 components (x, y, vx, vy, ax, ay), got "
                         f"shape {r.shape}")
    return r


def held_ref(obj: ObjectModel, y0: np.ndarray) -> np.ndarray:
    """The reference that holds C where it is at state y0 (at rest)."""
    c = dae.c_position(y0[:5], obj.params)
    return np.array([c[0], c[1], 0.0, 0.0, 0.0, 0.0])


def _ref_fn(obj: ObjectModel, y0: np.ndarray, c_ref: CRef) -> Callable[[float], np.ndarray]:
    if c_ref is None:
        r = held_ref(obj, y0)
        return lambda t: r
    if callable(c_ref):
        return lambda t: ref_vector(c_ref(t))
    r = ref_vector(c_ref)
    return lambda t: r


@dataclass
class Solution:
    """Result of `simulate`: samples, the event times and states, and solver statistics."""

    t: np.ndarray                     # (n,)
    y: np.ndarray                     # (n, 10)
    phi_zero_t: np.ndarray            # times where phi crosses 0
    phi_zero_y: np.ndarray            # (k, 10)
    turning_t: np.ndarray             # times where phi_dot = 0 (ends of steps)
    turning_y: np.ndarray             # (k, 10)
    nfev: int = 0
    success: bool = True
    message: str = ""
    sol: Any = field(default=None, repr=False)   # dense output (OdeSolution) if requested


def simulate(obj: ObjectModel, y0: np.ndarray, t_end: float, c_ref: CRef = None, *,
             t0: float = 0.0, fext: np.ndarray | None = None, c_spin: float = 0.0,
             alpha: float = 10.0, rtol: float = 1e-11, atol: float = 1e-12,
             max_step: float = np.inf, t_eval: np.ndarray | None = None,
             max_events: int | None = None, dense: bool = False) -> Solution:
    """Adaptive DOP853 integration from y0 over [t0, t_end] with phi = 0 and phi_dot = 0 events.

    `alpha` is the Baumgarte gain (1/s) that pulls the velocity rows and C's position back onto
    the constraints; `max_events` stops at that many turning points (e.g. 2 for one full period
    from rest). An event exactly at t0 (release at rest has phi_dot = 0) is not counted."""
    y0 = np.asarray(y0, dtype=float).copy()
    if y0.shape != (10,):
        raise ValueError(f"y0 must be the 10-vector (q, q_dot), got shape {y0.shape}")
    if not np.all(np.isfinite(y0)):
        raise ValueError("y0 contains NaN or inf")
    if not t_end > t0:
        raise ValueError(f"t_end = {t_end} must be after t0 = {t0}")
    p = np.array(obj.params)
    fx = np.zeros(3) if fext is None else np.asarray(fext, dtype=float)
    ref = _ref_fn(obj, y0, c_ref)
    cs = float(c_spin)
    al = float(alpha)

    def f(t: float, y: np.ndarray) -> np.ndarray:
        return dae.rhs(y, p, ref(t), fx, cs, al)

    eps = 1e-9 * max(1.0, abs(t_end - t0))

    def ev_phi(t: float, y: np.ndarray) -> float:
        return y[4]

    def ev_turn(t: float, y: np.ndarray) -> float:
        return y[9]

    if max_events is not None:
        # solve_ivp counts a root exactly at t0 (release at rest) as an occurrence
        ev_turn.terminal = max_events + (1 if y0[9] == 0.0 else 0)  # type: ignore[attr-defined]
    events = [ev_phi, ev_turn]
    res = solve_ivp(f, (t0, t_end), y0, method="DOP853", rtol=rtol, atol=atol,
                    max_step=max_step, t_eval=t_eval, events=events, dense_output=dense)

    def keep(te: np.ndarray, ye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        te = np.asarray(te, dtype=float)
        ye = np.asarray(ye, dtype=float).reshape(-1, 10)
        m = te > t0 + eps
        return te[m], ye[m]

    pz_t, pz_y = keep(res.t_events[0], res.y_events[0])
    tu_t, tu_y = keep(res.t_events[1], res.y_events[1])
    return Solution(t=res.t, y=res.y.T.copy(), phi_zero_t=pz_t, phi_zero_y=pz_y,
                    turning_t=tu_t, turning_y=tu_y, nfev=int(res.nfev),
                    success=bool(res.success), message=str(res.message),
                    sol=res.sol if dense else None)


def refs_for(obj: ObjectModel, y0: np.ndarray, c_ref: CRef, t0: float, dt: float,
             n_steps: int) -> np.ndarray:
    """The (n, 3, 6) reference array of `dae.rk4_run` (C at t_k, t_k + dt/2, t_k + dt)."""
    if c_ref is None or not callable(c_ref):
        r = held_ref(obj, y0) if c_ref is None else ref_vector(c_ref)
        return np.broadcast_to(r, (n_steps, 3, 6)).copy()
    refs = np.empty((n_steps, 3, 6))
    nxt = ref_vector(c_ref(t0))
    for k in range(n_steps):
        tk = t0 + k * dt
        refs[k, 0] = nxt
        refs[k, 1] = ref_vector(c_ref(tk + 0.5 * dt))
        nxt = ref_vector(c_ref(tk + dt))
        refs[k, 2] = nxt
    return refs


@dataclass
class FixedRun:
    """Result of `run_fixed`: times t_k + dt after each step, states and multipliers."""

    t: np.ndarray          # (n,)
    y: np.ndarray          # (n, 10) state after each step (empty if record=False)
    lam: np.ndarray        # (n, 4) multipliers at the start of each step (empty if not recorded)
    y_end: np.ndarray      # final state


def run_fixed(obj: ObjectModel, y0: np.ndarray, dt: float, n_steps: int, c_ref: CRef = None,
              *, t0: float = 0.0, fext: np.ndarray | None = None, c_spin: float = 0.0,
              record: bool = True, chunk: int = 2000, progress: Progress = None) -> FixedRun:
    """Fixed-step RK4 with projection (`dae.rk4_run`) for C held fixed (None or a 6-vector),
    a sampled trajectory (an (n, 3, 6) array as `dae.rk4_run` takes it) or a callable.

    `progress(done, total)` is called after each chunk of steps."""
    if not dt > 0 or not np.isfinite(dt):
        raise ValueError(f"dt must be > 0, got {dt}")
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    y = np.asarray(y0, dtype=float).copy()
    p = np.array(obj.params)
    fx = np.zeros(3) if fext is None else np.asarray(fext, dtype=float)
    if isinstance(c_ref, np.ndarray) and c_ref.ndim == 3:
        if c_ref.shape != (n_steps, 3, 6):
            raise ValueError(f"sampled C trajectory must have shape ({n_steps}, 3, 6), got "
                             f"{c_ref.shape}")
        refs_all: np.ndarray | None = np.ascontiguousarray(c_ref, dtype=float)
    else:
        refs_all = None
    traj = np.empty((n_steps if record else 0, 10))
    lam = np.empty((n_steps if record else 0, 4))
    done = 0
    chunk = max(1, int(chunk))
    while done < n_steps:
        n = min(chunk, n_steps - done)
        if refs_all is not None:
            refs = refs_all[done:done + n]
        else:
            refs = refs_for(obj, y, c_ref, t0 + done * dt, dt, n)
        tr = traj[done:done + n] if record else traj
        lo = lam[done:done + n] if record else lam
        dae.rk4_run(y, p, refs, fx, float(c_spin), float(dt), tr, lo, np.empty(0))
        done += n
        if progress is not None:
            progress(done, n_steps)
    t = t0 + dt * np.arange(1, n_steps + 1)
    return FixedRun(t=t, y=traj, lam=lam, y_end=y)


def constraint_residual(obj: ObjectModel, y: np.ndarray, c_ref: np.ndarray) -> tuple[float, float]:
    """(velocity residual |A q_dot - (0, 0, v_C)| in m/s, horizontal position error of C in m)."""
    from dynamics.kinematics import constraint_matrix

    A, _ = constraint_matrix(obj, y[:5], y[5:])
    v = A @ y[5:]
    v[2:] -= c_ref[2:4]
    c = dae.c_position(y[:5], obj.params)
    return float(np.max(np.abs(v))), float(np.hypot(c[0] - c_ref[0], c[1] - c_ref[1]))
