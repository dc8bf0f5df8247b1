"""Compiled pieces of the estimator: rotations, the rolling process model and the measurement
residuals with their Jacobians.

Filter state x (12): q = (x_D, y_D, psi, theta, phi), the Euler rates (psi_dot, theta_dot,
phi_dot), the gyro bias b (IMU frame, rad/s) and delta, the yaw of the IMU's reference frame
in {s}. The velocity of D is not a state: it follows from the Euler rates by rolling without
slipping (the material velocity of G is zero), which is how G is propagated between frames.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dynamics import dae

_jit = nb.njit(cache=True, nogil=True)

NX = 12
IPSI, ITH, IPHI = 2, 3, 4
IRATE = 5
IBIAS = 8
IDELTA = 11
NKIN = 8  # states moved by the process model
_FD = 1e-6


@_jit
def quat_to_matrix(q):
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@_jit
def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0:
        q *= -1.0
    return q


@_jit
def log_rot(R):
    """Rotation vector of R (axis times angle)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    ang = math.acos(c)
    v = np.empty(3)
    v[0] = R[2, 1] - R[1, 2]
    v[1] = R[0, 2] - R[2, 0]
    v[2] = R[1, 0] - R[0, 1]
    s = math.sin(ang)
    if ang < 1e-7:
        k = 0.5
    elif s < 1e-6:
        # near pi: the axis from the diagonal (only reached by gross outliers)
        k = 0.0
        v[0] = ang * math.sqrt(max(0.0, 0.5 * (R[0, 0] + 1.0)))
        v[1] = ang * math.sqrt(max(0.0, 0.5 * (R[1, 1] + 1.0)))
        v[2] = ang * math.sqrt(max(0.0, 0.5 * (R[2, 2] + 1.0)))
        return v
    else:
        k = 0.5 * ang / s
    v *= k
    return v


@_jit
def exp_rot(w):
    """Rotation matrix of the rotation vector w (Rodrigues)."""
    a = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    K = np.zeros((3, 3))
    K[0, 1] = -w[2]
    K[0, 2] = w[1]
    K[1, 0] = w[2]
    K[1, 2] = -w[0]
    K[2, 0] = -w[1]
    K[2, 1] = w[0]
    R = np.eye(3)
    if a < 1e-9:
        return R + K
    R += math.sin(a) / a * K + (1.0 - math.cos(a)) / (a * a) * (K @ K)
    return R


@_jit
def rot_z(a):
    R = np.eye(3)
    c, s = math.cos(a), math.sin(a)
    R[0, 0] = c
    R[0, 1] = -s
    R[1, 0] = s
    R[1, 1] = c
    return R


@_jit
def body_rotation(psi, theta, phi):
    """R_sb: the object's body frame (spinning with phi) in {s}; frame_b(psi, theta) Rz(phi)."""
    cps, sps, cth, sth = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    cph, sph = math.cos(phi), math.sin(phi)
    R = np.empty((3, 3))
    # x_b = (-sps cth, cps cth, -sth), y_b = (-cps, -sps, 0), z_b = (-sps sth, cps sth, cth)
    R[0, 0] = -sps * cth * cph - cps * sph
    R[1, 0] = cps * cth * cph - sps * sph
    R[2, 0] = -sth * cph
    R[0, 1] = sps * cth * sph - cps * cph
    R[1, 1] = -cps * cth * sph - sps * cph
    R[2, 1] = sth * sph
    R[0, 2] = -sps * sth
    R[1, 2] = cps * sth
    R[2, 2] = cth
    return R


@_jit
def euler_map(theta, phi):
    """E with omega_body = E (psi_dot, theta_dot, phi_dot) (same map as kinematics.euler_map)."""
    sth, cth, sph, cph = math.sin(theta), math.cos(theta), math.sin(phi), math.cos(phi)
    E = np.zeros((3, 3))
    E[0, 0] = -cph * sth
    E[1, 0] = sph * sth
    E[2, 0] = cth
    E[0, 1] = sph
    E[1, 1] = cph
    E[2, 2] = 1.0
    return E


@_jit
def angles_from_rotation(R):
    """(psi, theta, phi) of the object's body rotation R_sb (inverse of body_rotation)."""
    zx, zy, zz = R[0, 2], R[1, 2], R[2, 2]
    theta = math.acos(min(1.0, max(-1.0, zz)))
    psi = math.atan2(-zx, zy)
    # Rz(phi) = frame_b^T R: first column (cos phi, sin phi, 0)
    cps, sps, cth, sth = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    xb0, xb1, xb2 = -sps * cth, cps * cth, -sth
    yb0, yb1 = -cps, -sps
    c = xb0 * R[0, 0] + xb1 * R[1, 0] + xb2 * R[2, 0]
    s = yb0 * R[0, 0] + yb1 * R[1, 0]
    return psi, theta, math.atan2(s, c)


@_jit
def rolling_velocity(x, R):
    """(xd_D, yd_D) from the Euler rates: the material velocity of G is zero."""
    cps, sps, cth, sth = math.cos(x[2]), math.sin(x[2]), math.cos(x[3]), math.sin(x[3])
    psid, thd, phid = x[5], x[6], x[7]
    xd = R * (cps * cth * psid - sps * sth * thd + cps * phid)
    yd = R * (sps * cth * psid + cps * sth * thd + sps * phid)
    return xd, yd


@_jit
def full_state(x, R):
    """y = (q, q_dot) for the dynamics from the filter state."""
    y = np.empty(10)
    for i in range(5):
        y[i] = x[i]
    xd, yd = rolling_velocity(x, R)
    y[5] = xd
    y[6] = yd
    y[7] = x[5]
    y[8] = x[6]
    y[9] = x[7]
    return y


@_jit
def _f(x, p, ref, fext, c_spin, sc):
    """Time derivative of the 8 kinematic states: rolling for D, the DAE for the rates."""
    y = full_state(x, p[1])
    qdd, _lam = dae.accelerations(y, p, ref, fext, c_spin, 0.0)
    out = np.empty(NKIN)
    out[0] = y[5]
    out[1] = y[6]
    out[2] = x[5]
    out[3] = x[6]
    out[4] = x[7]
    out[5] = qdd[2]
    out[6] = qdd[3]
    out[7] = qdd[4]
    return out


@_jit
def _rk4(x, p, ref, fext, c_spin, dt, sc):
    k1 = _f(x, p, ref, fext, c_spin, sc)
    xt = x.copy()
    for i in range(NKIN):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    k2 = _f(xt, p, ref, fext, c_spin, sc)
    for i in range(NKIN):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    k3 = _f(xt, p, ref, fext, c_spin, sc)
    for i in range(NKIN):
        xt[i] = x[i] + dt * k3[i]
    k4 = _f(xt, p, ref, fext, c_spin, sc)
    xn = x.copy()
    for i in range(NKIN):
        xn[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return xn, k1


@_jit
def _transition(x, k1, p, ref, fext, c_spin, dt, sc):
    """F = I + dt J + dt^2/2 J^2 with J the finite-difference Jacobian of the model at x
    (x_D, y_D, the bias and delta do not enter it)."""
    J = np.zeros((NX, NX))
    xt = x.copy()
    for j in range(2, NKIN):
        xt[:] = x
        xt[j] += _FD
        fj = _f(xt, p, ref, fext, c_spin, sc)
        for i in range(NKIN):
            J[i, j] = (fj[i] - k1[i]) / _FD
    return np.eye(NX) + dt * J + 0.5 * dt * dt * (J @ J)


@_jit
def propagate(x, p, a_c, c_spin, dt):
    """One RK4 step of the constrained process model and its state-transition matrix F
    (a_c: the horizontal acceleration of C, zero when unknown)."""
    ref = np.zeros(6)
    ref[4] = a_c[0]
    ref[5] = a_c[1]
    fext = np.zeros(3)
    sc = 0  # no scratch: dae.accelerations is the public kernel
    xn, k1 = _rk4(x, p, ref, fext, c_spin, dt, sc)
    return xn, _transition(x, k1, p, ref, fext, c_spin, dt, sc)


@_jit
def gyro_residual(x, z, R_bi):
    """Innovation of a gyro sample z (IMU frame) and H: z = R_bi^T E(q) rates + b."""
    rates = x[5:8]
    E = euler_map(x[3], x[4])
    RiT = R_bi.T
    pred = RiT @ (E @ rates)
    y = np.empty(3)
    for i in range(3):
        y[i] = z[i] - pred[i] - x[IBIAS + i]
    H = np.zeros((3, NX))
    RE = RiT @ E
    for i in range(3):
        for j in range(3):
            H[i, IRATE + j] = RE[i, j]
        H[i, IBIAS + i] = 1.0
    for j in (ITH, IPHI):
        th = x[3] + _FD if j == ITH else x[3]
        ph = x[4] + _FD if j == IPHI else x[4]
        pj = RiT @ (euler_map(th, ph) @ rates)
        for i in range(3):
            H[i, j] = (pj[i] - pred[i]) / _FD
    return y, H


@_jit
def imu_quat_residual(x, R_meas, R_bi):
    """Innovation of the IMU's fused orientation R_meas = Rz(-delta) R_sb(q) R_bi (rotation
    vector in the IMU frame) and H (the Euler map, and the yaw offset delta)."""
    R_pred = rot_z(-x[IDELTA]) @ body_rotation(x[2], x[3], x[4]) @ R_bi
    y = log_rot(R_pred.T @ R_meas)
    H = np.zeros((3, NX))
    RE = R_bi.T @ euler_map(x[3], x[4])
    for i in range(3):
        for j in range(3):
            H[i, IPSI + j] = RE[i, j]
        H[i, IDELTA] = -R_pred[2, i]
    return y, H


@_jit
def mocap_residual(x, pos, R_meas, R_bm, r_bm, R):
    """Innovation of a mocap pose of the object (position, then rotation vector in the marker
    frame) and H; the pose is p = D + R_sb r_bm, R = R_sb R_bm."""
    Rsb = body_rotation(x[2], x[3], x[4])
    y = np.empty(6)
    p = Rsb @ r_bm
    p[0] += x[0]
    p[1] += x[1]
    p[2] += R * math.sin(x[3])
    for i in range(3):
        y[i] = pos[i] - p[i]
    R_pred = Rsb @ R_bm
    e = log_rot(R_pred.T @ R_meas)
    for i in range(3):
        y[3 + i] = e[i]
    H = np.zeros((6, NX))
    H[0, 0] = 1.0
    H[1, 1] = 1.0
    for j in (IPSI, ITH, IPHI):
        a = x[2] + _FD if j == IPSI else x[2]
        b = x[3] + _FD if j == ITH else x[3]
        c = x[4] + _FD if j == IPHI else x[4]
        pj = body_rotation(a, b, c) @ r_bm
        pj[2] += R * math.sin(b)
        for i in range(3):
            H[i, j] = (pj[i] - (p[i] - (x[i] if i < 2 else 0.0))) / _FD
    RE = R_bm.T @ euler_map(x[3], x[4])
    for i in range(3):
        for j in range(3):
            H[3 + i, IPSI + j] = RE[i, j]
    return y, H


@_jit
def c_residual(x, c_meas, p, n):
    """Innovation of the position of C (from the robot state) and H: the horizontal position
    (n = 2) or also its height (n = 3)."""
    D = np.empty(3)
    CM = np.empty(3)
    C = np.empty(3)
    G = np.empty(3)
    m, R, L, xcm, zcm, g = p[0], p[1], p[2], p[3], p[4], p[5]
    dae.points(x[0], x[1], x[2], x[3], x[4], m, R, L, xcm, zcm, g, D, CM, C, G)
    JCM = np.empty((3, 5))
    JC = np.empty((3, 5))
    JG = np.empty((3, 5))
    dae.jacobians(x[0], x[1], x[2], x[3], x[4], m, R, L, xcm, zcm, g, JCM, JC, JG)
    y = np.empty(n)
    H = np.zeros((n, NX))
    for i in range(n):
        y[i] = c_meas[i] - C[i]
        for j in range(5):
            H[i, j] = JC[i, j]
    return y, H


@_jit
def energy_and_gradient(x, p):
    """E = T + V at the filter state and its gradient over the 8 kinematic states."""
    out = np.empty(2)
    y = full_state(x, p[1])
    dae.energy_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9],
                     p[0], p[1], p[2], p[3], p[4], p[5], out)
    e0 = out[0] + out[1]
    grad = np.zeros(NX)
    xt = x.copy()
    for j in range(2, NKIN):
        xt[:] = x
        xt[j] += _FD
        y = full_state(xt, p[1])
        dae.energy_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9],
                         p[0], p[1], p[2], p[3], p[4], p[5], out)
        grad[j] = (out[0] + out[1] - e0) / _FD
    return e0, grad


@_jit
def mahalanobis2(y, H, P, R):
    """y^T S^-1 y with S = H P H^T + R (inf when S is singular)."""
    S = H @ P @ H.T + R
    try:
        v = np.linalg.solve(S, y)
    except Exception:  # noqa: BLE001 - numba raises a generic error on singular S
        return np.inf
    return float(y @ v)


@_jit
def stack(y1, H1, y2, H2):
    """One measurement from two (the IMU's gyro and orientation)."""
    n1, n2 = y1.shape[0], y2.shape[0]
    y = np.empty(n1 + n2)
    H = np.empty((n1 + n2, H1.shape[1]))
    y[:n1] = y1
    y[n1:] = y2
    H[:n1] = H1
    H[n1:] = H2
    return y, H


@_jit
def propagate_cov(x, P, Qc, p, a_c, c_spin, dt, max_step):
    """x over dt in RK4 steps of at most max_step and P with one transition matrix (the
    output of a state query, a few tens of ms ahead of the filter)."""
    ref = np.zeros(6)
    ref[4] = a_c[0]
    ref[5] = a_c[1]
    fext = np.zeros(3)
    sc = 0  # no scratch: dae.accelerations is the public kernel
    n = max(1, int(math.ceil(dt / max_step)))
    h = dt / n
    x0 = x.copy()
    k0 = _f(x0, p, ref, fext, c_spin, sc)
    for _ in range(n):
        x, _k = _rk4(x, p, ref, fext, c_spin, h, sc)
    x[3] = min(max(x[3], 0.02), 1.55)
    F = _transition(x0, k0, p, ref, fext, c_spin, dt, sc)
    return x, F @ P @ F.T + Qc * dt


@_jit
def outputs(x, P, p):
    """D, C, G, q_dot and the variance of E = T + V (first order) at the filter state."""
    D = np.empty(3)
    CM = np.empty(3)
    C = np.empty(3)
    G = np.empty(3)
    dae.points(x[0], x[1], x[2], x[3], x[4], p[0], p[1], p[2], p[3], p[4], p[5], D, CM, C, G)
    y = full_state(x, p[1])
    _, grad = energy_and_gradient(x, p)
    var = grad @ P @ grad
    return D, C, G, y[5:].copy(), var


@_jit
def gated_update(x, P, y, H, R, gate):
    """Kalman update in Joseph form, x + K y and (I - K H) P (I - K H)^T + K R K^T, applied
    only when the Mahalanobis distance y^T S^-1 y is below `gate`. Returns (applied, d2, x, P);
    the same equations as filterpy's ExtendedKalmanFilter.update, without its per-call
    copies."""
    PHt = P @ H.T
    S = H @ PHt + R
    try:
        Si = np.linalg.inv(S)
    except Exception:  # noqa: BLE001 - numba raises a generic error on singular S
        return False, np.inf, x, P
    d2 = float(y @ (Si @ y))
    if not (d2 <= gate):
        return False, d2, x, P
    K = PHt @ Si
    xn = x + K @ y
    IKH = np.eye(x.shape[0]) - K @ H
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    Pn = 0.5 * (Pn + Pn.T)
    return True, d2, xn, Pn
