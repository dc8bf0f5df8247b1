"""Performance prediction of rock-and-walk (Sec. VII-F1): object, nutation, amplitude and the
energy lost per step -> tilt, precession, net forward distance per step and speed.

The paper states the method in three sentences; this is our reading, made computable:

1. A step is the passive motion with C fixed (`contact.integral_curve`), from the turning point
   at spin -A to the other side. With a fraction `loss` of the oscillation energy lost during
   the step, the object stops at the spin A' < A with E_osc(A') = (1 - loss) E_osc(A)
   (`energy.amplitude_energy`), short of where a lossless step would put G.
2. The tilt (Sec. V-B1, Fig. 6a) compensates that discrepancy: at the turning point the robot
   moves C sideways and the object, rolling without slipping, turns about a horizontal axis
   through G (the planar picture of Fig. 6a: it is tilted in the y_g z_g plane) until the spin is
   back at A with C at its height L cos(nutation). Then G is at the amplitude position relative to
   C: the object is in the release pose of the next step. With C's height held, C can only move
   horizontally and perpendicular to G C' (C stays on a sphere about G), so the tilt swings C'
   about G; that is the precession between steps. We integrate it with the spin as parameter
   (`tilt_rates`). The tilt u is the horizontal displacement of C, |C'_i C'_(i+1)|; the
   precession is the change of psi over the tilt (about -cos(theta) (A - A')).
   (Moving C along y_g exactly, with the height held, is possible only at phi = 0; for phi != 0
   the height-held motions of C are the ones perpendicular to G C'. A rotation about a
   horizontal axis is our reading of "tilt"; the passive motion could be added to it without
   moving C, so this choice is the one modelling assumption of the prediction.)
3. Steps alternate sides (the next one runs from +A to -A', tilt to -A, mirrored), so the yaw of
   the left and right tilts cancels and a two-step cycle is a pure translation of the whole
   pose; the net forward distance per step is half of it, measured on C'. As a cross-check we
   also give the compass estimate chord * sin(|precession| / 2): a rigid two-footed walker with
   its feet a chord apart that pivots alternately by +-precession about each foot.
4. Speed: a step takes half a period of free rocking at amplitude A (`period.period_quadrature`),
   the fastest achievable; speed = forward per step / (T / 2).

Nothing here is fitted to the paper's printed numbers. How it compares (this reading, computed):
large-steel, amplitude 30 deg, loss 3-5 %: 0.14-0.24 / 0.14-0.23 / 0.13-0.22 cm per step at
nutation 20/25/30 deg (paper's prediction 1.9 / 1.1 / 0.8 cm, measured 1.07 / 0.93 / 0.84 cm);
moai at nutation 15 deg: 0.53 cm per step, 1.2 cm/s at amplitude 20 deg and 15 % loss (paper
4.1 cm, 10.3 cm/s), 0.20 cm, 0.49 cm/s at 15 deg and 10 % (paper 1.3 cm, 3.3 cm/s); period
0.89 s / 0.81 s (paper 0.8 s). The quasi-static tilt that just restores the energy is an order
of magnitude smaller than the tilts of the experiments (Fig. 7: up to 10 cm), so this reading
underestimates the precession per step, and with it the forward distance, by about 8x; it
also gives a much weaker fall with nutation than the paper's 1.9 / 1.1 / 0.8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from dynamics import kinematics
from dynamics.contact import integral_curve
from dynamics.energy import amplitude_energy
from dynamics.object import ObjectError, ObjectModel
from dynamics.period import check_pose, period_quadrature


def amplitude_after_loss(obj: ObjectModel, nutation: float, amplitude: float,
                         loss: float) -> float:
    """The spin A' where a step that lost `loss` of E_osc(amplitude) turns back (rad)."""
    if not 0.0 <= loss < 1.0:
        raise ObjectError(f"loss fraction {loss} is outside [0, 1)")
    e0 = amplitude_energy(obj, nutation, amplitude)
    if not e0 > 0:
        raise ObjectError(f"{obj.name}: no oscillation energy at amplitude "
                          f"{math.degrees(amplitude):.1f} deg (E_osc = {e0:.3g} J)")
    if loss == 0.0:
        return amplitude
    target = (1.0 - loss) * e0
    return brentq(lambda a: amplitude_energy(obj, nutation, a) - target, 1e-12, amplitude,
                  xtol=1e-14)


def tilt_rates(obj: ObjectModel, q: np.ndarray) -> np.ndarray:
    """dq/dphi of the tilt: a rotation about a horizontal axis through G (Fig. 6a) with the object
    rolling without slipping and C's height held.

    omega = psi_dot z_s + theta_dot y_b + phi_dot z_b has no vertical part when
    psi' = -cos(theta) (y_b is horizontal); theta' follows from v_C,z = 0 and x_D', y_D' from the
    rolling rows of A. C then moves horizontally, perpendicular to G C'."""
    A, _ = kinematics.constraint_matrix(obj, q)
    JC = kinematics.jacobians(obj, q)["C"]
    dq = np.zeros(5)
    dq[4] = 1.0
    dq[2] = -math.cos(q[3])
    if abs(JC[2, 3]) < 1e-12:
        raise ObjectError("the tilt is singular here (C's height does not depend on theta)")
    dq[3] = -(JC[2, 2] * dq[2] + JC[2, 4]) / JC[2, 3]
    dq[:2] = -(A[0:2, 2:] @ dq[2:])
    return dq


def tilt(obj: ObjectModel, q0: np.ndarray, phi_end: float) -> np.ndarray:
    """q after the tilt from q0 to spin phi_end."""
    def f(phi: float, q: np.ndarray) -> np.ndarray:
        qq = q.copy()
        qq[4] = phi
        return tilt_rates(obj, qq)

    sol = solve_ivp(f, (float(q0[4]), phi_end), np.asarray(q0, dtype=float), method="DOP853",
                    rtol=1e-11, atol=1e-13)
    if not sol.success:
        raise RuntimeError(f"tilt integration failed: {sol.message}")
    q = sol.y[:, -1].copy()
    q[4] = phi_end
    return q


@dataclass
class Prediction:
    """Predicted rock-and-walk performance (SI units, angles in rad)."""

    amplitude: float            # A
    amplitude_end: float        # A', where a lossy step turns back
    tilt: float                 # m, horizontal displacement of C per tilt
    precession: float           # rad, yaw of the object per tilt (alternating sign)
    forward_per_step: float     # m, net, from the two-step cycle
    forward_compass: float      # m, chord * sin(|precession| / 2), cross-check
    heading_drift: float        # rad per cycle (zero by symmetry; a check)
    period: float               # s, free rocking at amplitude A
    speed: float                # m/s, forward per step / (period / 2)
    chord: float                # m, |G(end) - G(start)| of a lossy step
    c_path: np.ndarray          # (5, 2) C' at the start, after tilt 1, after tilt 2, ...


def predict(obj: ObjectModel, nutation: float, amplitude: float, loss: float,
            cycles: int = 1) -> Prediction:
    """Rock-and-walk performance for the given object, nutation, amplitude and loss (rad)."""
    check_pose(obj, nutation, amplitude)
    a_end = amplitude_after_loss(obj, nutation, amplitude, loss)
    q = kinematics.configuration(obj, np.zeros(3), nutation=nutation, phi=-amplitude)
    cs = [kinematics.points(obj, q)["C"][:2].copy()]
    psis = [float(q[2])]
    chord = 0.0
    side = 1.0
    precession = 0.0
    for _ in range(2 * cycles):
        _, qs = integral_curve(obj, q, side * a_end, n_points=2)
        q_step = qs[-1]
        if chord == 0.0:
            g0 = kinematics.points(obj, q)["G"][:2]
            g1 = kinematics.points(obj, q_step)["G"][:2]
            chord = float(np.linalg.norm(g1 - g0))
        q = tilt(obj, q_step, side * amplitude) if a_end < amplitude else q_step
        if precession == 0.0:
            precession = float(q[2] - q_step[2])
        cs.append(kinematics.points(obj, q)["C"][:2].copy())
        psis.append(float(q[2]))
        side = -side
    cs_arr = np.array(cs)
    u = float(np.linalg.norm(cs_arr[1] - cs_arr[0]))
    fwd = float(np.linalg.norm(cs_arr[-1] - cs_arr[0])) / (2 * cycles)
    T = period_quadrature(obj, nutation, amplitude)
    return Prediction(amplitude=amplitude, amplitude_end=a_end, tilt=u, precession=precession,
                      forward_per_step=fwd, forward_compass=chord * abs(math.sin(0.5 * precession)),
                      heading_drift=(psis[-1] - psis[0]) / cycles, period=T,
                      speed=fwd / (0.5 * T), chord=chord, c_path=cs_arr)
