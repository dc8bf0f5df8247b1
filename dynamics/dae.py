"""The augmented system (3) of the paper: q_ddot and the multipliers lambda, compiled.

State y = (q, q_dot) with q = (x_D, y_D, psi, theta, phi). The four constraint rows are the
material velocity of G (rolling without slipping) and the horizontal velocity of C, whose motion
is the input: a reference `ref` = (x_C, y_C, vx_C, vy_C, ax_C, ay_C). So

    A q_ddot = -Adot q_dot + (0, 0, a_C) - Baumgarte terms,   M q_ddot + h - A^T lam = zeta,

with zeta = -c_spin * phi_dot on the spin (rolling resistance) plus J_C^T F for an external force
F at C. lam = (f_G^x, f_G^y, f_C^x, f_C^y): the horizontal contact force at G and the force the
robot applies at C. (3) is solved by its block structure: A's x_D, y_D columns are the identity
in both row pairs, so the difference of the C and G rows acts on the angles only, which gives the
one-dimensional null space in closed form and leaves a scalar equation along it. `solve_dense`
is the plain numpy solve of (3), used to check it.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from dynamics import _generated as gen

_jit = nb.njit(cache=True, fastmath=False, nogil=True)
dyn_terms = _jit(gen.dyn_terms)
constraint_terms = _jit(gen.constraint_terms)
points = _jit(gen.points)
jacobians = _jit(gen.jacobians)
energy_terms = _jit(gen.energy)


@_jit
def _accel(y, p, ref, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G):
    m, R, L, xcm, zcm, g = p[0], p[1], p[2], p[3], p[4], p[5]
    dyn_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9],
              m, R, L, xcm, zcm, g, M, h, A, Adq)
    # right-hand side of A qdd = rhs, with Baumgarte stabilisation of both constraints
    rhs0 = -Adq[0]
    rhs1 = -Adq[1]
    rhs2 = ref[4] - Adq[2]
    rhs3 = ref[5] - Adq[3]
    if alpha > 0.0:
        vg0 = 0.0
        vg1 = 0.0
        vc0 = 0.0
        vc1 = 0.0
        for j in range(5):
            vg0 += A[0, j] * y[5 + j]
            vg1 += A[1, j] * y[5 + j]
            vc0 += A[2, j] * y[5 + j]
            vc1 += A[3, j] * y[5 + j]
        points(y[0], y[1], y[2], y[3], y[4], m, R, L, xcm, zcm, g, D, CM, C, G)
        rhs0 -= 2.0 * alpha * vg0
        rhs1 -= 2.0 * alpha * vg1
        rhs2 -= 2.0 * alpha * (vc0 - ref[2]) + alpha * alpha * (C[0] - ref[0])
        rhs3 -= 2.0 * alpha * (vc1 - ref[3]) + alpha * alpha * (C[1] - ref[1])
    # Da = A_C,angles - A_G,angles (2x3)
    d00 = A[2, 2] - A[0, 2]
    d01 = A[2, 3] - A[0, 3]
    d02 = A[2, 4] - A[0, 4]
    d10 = A[3, 2] - A[1, 2]
    d11 = A[3, 3] - A[1, 3]
    d12 = A[3, 4] - A[1, 4]
    g00 = d00 * d00 + d01 * d01 + d02 * d02
    g01 = d00 * d10 + d01 * d11 + d02 * d12
    g11 = d10 * d10 + d11 * d11 + d12 * d12
    det = g00 * g11 - g01 * g01
    i00 = g11 / det
    i01 = -g01 / det
    i11 = g00 / det
    e0 = rhs2 - rhs0
    e1 = rhs3 - rhs1
    w0 = i00 * e0 + i01 * e1
    w1 = i01 * e0 + i11 * e1
    # particular solution qdd_p
    qdd[2] = d00 * w0 + d10 * w1
    qdd[3] = d01 * w0 + d11 * w1
    qdd[4] = d02 * w0 + d12 * w1
    qdd[0] = rhs0 - (A[0, 2] * qdd[2] + A[0, 3] * qdd[3] + A[0, 4] * qdd[4])
    qdd[1] = rhs1 - (A[1, 2] * qdd[2] + A[1, 3] * qdd[3] + A[1, 4] * qdd[4])
    # null direction n of A
    n2 = d01 * d12 - d02 * d11
    n3 = d02 * d10 - d00 * d12
    n4 = d00 * d11 - d01 * d10
    n0 = -(A[0, 2] * n2 + A[0, 3] * n3 + A[0, 4] * n4)
    n1 = -(A[1, 2] * n2 + A[1, 3] * n3 + A[1, 4] * n4)
    # generalised forces zeta: spin damping and a force at C
    f0 = -h[0]
    f1 = -h[1]
    f2 = -h[2]
    f3 = -h[3]
    f4 = -h[4] - c_spin * y[9]
    if fext[0] != 0.0 or fext[1] != 0.0 or fext[2] != 0.0:
        jacobians(y[0], y[1], y[2], y[3], y[4], m, R, L, xcm, zcm, g, JCM, JC, JG)
        f0 += JC[0, 0] * fext[0] + JC[1, 0] * fext[1] + JC[2, 0] * fext[2]
        f1 += JC[0, 1] * fext[0] + JC[1, 1] * fext[1] + JC[2, 1] * fext[2]
        f2 += JC[0, 2] * fext[0] + JC[1, 2] * fext[1] + JC[2, 2] * fext[2]
        f3 += JC[0, 3] * fext[0] + JC[1, 3] * fext[1] + JC[2, 3] * fext[2]
        f4 += JC[0, 4] * fext[0] + JC[1, 4] * fext[1] + JC[2, 4] * fext[2]
    # along n: n^T (M (qdd_p + s n) - f) = 0
    num = n0 * f0 + n1 * f1 + n2 * f2 + n3 * f3 + n4 * f4
    den = 0.0
    for i in range(5):
        ni = n0 if i == 0 else n1 if i == 1 else n2 if i == 2 else n3 if i == 3 else n4
        mq = 0.0
        mn = 0.0
        for j in range(5):
            nj = n0 if j == 0 else n1 if j == 1 else n2 if j == 2 else n3 if j == 3 else n4
            mq += M[i, j] * qdd[j]
            mn += M[i, j] * nj
        num -= ni * mq
        den += ni * mn
    s = num / den
    qdd[0] += s * n0
    qdd[1] += s * n1
    qdd[2] += s * n2
    qdd[3] += s * n3
    qdd[4] += s * n4
    # multipliers from A^T lam = M qdd - f
    r0 = -f0
    r1 = -f1
    r2 = -f2
    r3 = -f3
    r4 = -f4
    for j in range(5):
        r0 += M[0, j] * qdd[j]
        r1 += M[1, j] * qdd[j]
        r2 += M[2, j] * qdd[j]
        r3 += M[3, j] * qdd[j]
        r4 += M[4, j] * qdd[j]
    t2 = r2 - (A[2, 2] * r0 + A[3, 2] * r1)
    t3 = r3 - (A[2, 3] * r0 + A[3, 3] * r1)
    t4 = r4 - (A[2, 4] * r0 + A[3, 4] * r1)
    u0 = d00 * t2 + d01 * t3 + d02 * t4
    u1 = d10 * t2 + d11 * t3 + d12 * t4
    lam[0] = -(i00 * u0 + i01 * u1)
    lam[1] = -(i01 * u0 + i11 * u1)
    lam[2] = r0 - lam[0]
    lam[3] = r1 - lam[1]


@_jit
def _scratch():
    return (np.empty(5), np.empty(4), np.empty((5, 5)), np.empty(5), np.empty((4, 5)),
            np.empty(4), np.empty((3, 5)), np.empty((3, 5)), np.empty((3, 5)), np.empty(3),
            np.empty(3), np.empty(3), np.empty(3))


@_jit
def accelerations(y, p, ref, fext, c_spin, alpha):
    """(q_ddot, lam) at state y for the C reference `ref` (see module docstring)."""
    qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G = _scratch()
    _accel(y, p, ref, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G)
    return qdd, lam


@_jit
def _solve4(S, b):
    """Solve the 4x4 system S x = b in place (partial pivoting); returns x."""
    n = 4
    for k in range(n):
        piv = k
        big = abs(S[k, k])
        for i in range(k + 1, n):
            if abs(S[i, k]) > big:
                big = abs(S[i, k])
                piv = i
        if piv != k:
            for j in range(n):
                S[k, j], S[piv, j] = S[piv, j], S[k, j]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, n):
            f = S[i, k] / S[k, k]
            for j in range(k, n):
                S[i, j] -= f * S[k, j]
            b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= S[k, j] * b[j]
        b[k] = acc / S[k, k]
    return b


@_jit
def project(y, p, ref, A, Adq, D, CM, C, G, S, e):
    """Put y back on the constraints exactly: C's horizontal position (x_D, y_D enter linearly
    with unit coefficients) and the velocity rows (least-norm correction of q_dot)."""
    m, R, L, xcm, zcm, g = p[0], p[1], p[2], p[3], p[4], p[5]
    points(y[0], y[1], y[2], y[3], y[4], m, R, L, xcm, zcm, g, D, CM, C, G)
    y[0] += ref[0] - C[0]
    y[1] += ref[1] - C[1]
    constraint_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9],
                     m, R, L, xcm, zcm, g, A, Adq)
    for i in range(4):
        acc = 0.0
        for j in range(5):
            acc += A[i, j] * y[5 + j]
        e[i] = acc
        for k in range(4):
            sik = 0.0
            for j in range(5):
                sik += A[i, j] * A[k, j]
            S[i, k] = sik
    e[2] -= ref[2]
    e[3] -= ref[3]
    x = _solve4(S, e)
    for j in range(5):
        corr = 0.0
        for i in range(4):
            corr += A[i, j] * x[i]
        y[5 + j] -= corr


@_jit
def _rk4_step(y, p, r0, rh, r1, fext, c_spin, alpha, dt, k1, k2, k3, k4, yt, qdd, lam, M, h, A,
              Adq, JCM, JC, JG, D, CM, C, G, S, e):
    _accel(y, p, r0, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G)
    for i in range(5):
        k1[i] = y[5 + i]
        k1[5 + i] = qdd[i]
        yt[i] = y[i] + 0.5 * dt * k1[i]
        yt[5 + i] = y[5 + i] + 0.5 * dt * k1[5 + i]
    _accel(yt, p, rh, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G)
    for i in range(5):
        k2[i] = yt[5 + i]
        k2[5 + i] = qdd[i]
    for i in range(10):
        yt[i] = y[i] + 0.5 * dt * k2[i]
    _accel(yt, p, rh, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G)
    for i in range(5):
        k3[i] = yt[5 + i]
        k3[5 + i] = qdd[i]
    for i in range(10):
        yt[i] = y[i] + dt * k3[i]
    _accel(yt, p, r1, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G)
    for i in range(5):
        k4[i] = yt[5 + i]
        k4[5 + i] = qdd[i]
    for i in range(10):
        y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    project(y, p, r1, A, Adq, D, CM, C, G, S, e)


@_jit
def rk4_run(y, p, refs, fext, c_spin, dt, traj, lam_out):
    """Fixed-step RK4 with projection, in place on y, over len(refs) steps.

    refs[k] holds the C reference at t_k, t_k + dt/2 and t_k + dt (shape (n, 3, 6)); traj[k]
    receives y after step k and lam_out[k] the multipliers at its start (pass arrays of length 0
    to skip recording)."""
    k1 = np.empty(10)
    k2 = np.empty(10)
    k3 = np.empty(10)
    k4 = np.empty(10)
    yt = np.empty(10)
    qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G = _scratch()
    S = np.empty((4, 4))
    e = np.empty(4)
    rec = traj.shape[0] > 0
    reclam = lam_out.shape[0] > 0
    for k in range(refs.shape[0]):
        _rk4_step(y, p, refs[k, 0], refs[k, 1], refs[k, 2], fext, c_spin, 0.0, dt, k1, k2, k3,
                  k4, yt, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G, S, e)
        if reclam:
            for i in range(4):
                lam_out[k, i] = lam[i]
        if rec:
            for i in range(10):
                traj[k, i] = y[i]


@nb.njit(cache=True, parallel=True, nogil=True)
def rk4_batch(Y, P, refs, c_spin, dt, n_steps):
    """N objects stepped together (prange over objects), each with C held at refs[i]."""
    fext = np.zeros(3)
    for i in nb.prange(Y.shape[0]):
        k1 = np.empty(10)
        k2 = np.empty(10)
        k3 = np.empty(10)
        k4 = np.empty(10)
        yt = np.empty(10)
        qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G = _scratch()
        S = np.empty((4, 4))
        e = np.empty(4)
        y = Y[i]
        r = refs[i]
        for _ in range(n_steps):
            _rk4_step(y, P[i], r, r, r, fext, c_spin[i], 0.0, dt, k1, k2, k3, k4, yt, qdd, lam,
                      M, h, A, Adq, JCM, JC, JG, D, CM, C, G, S, e)


@_jit
def rhs(y, p, ref, fext, c_spin, alpha):
    """dy/dt for an adaptive integrator (with Baumgarte stabilisation alpha)."""
    qdd, lam = accelerations(y, p, ref, fext, c_spin, alpha)
    out = np.empty(10)
    out[:5] = y[5:]
    out[5:] = qdd
    return out


def solve_dense(y: np.ndarray, p: tuple, ref: np.ndarray, fext: np.ndarray | None = None,
                c_spin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Reference solve of (3) with a dense 9x9 numpy solve (no stabilisation)."""
    M = np.empty((5, 5))
    h = np.empty(5)
    A = np.empty((4, 5))
    Adq = np.empty(4)
    gen.dyn_terms(*y, *p, M, h, A, Adq)
    zeta = np.zeros(5)
    zeta[4] = -c_spin * y[9]
    if fext is not None:
        JCM, JC, JG = np.empty((3, 5)), np.empty((3, 5)), np.empty((3, 5))
        gen.jacobians(*y[:5], *p, JCM, JC, JG)
        zeta += JC.T @ fext
    K = np.zeros((9, 9))
    K[:4, :5] = -A
    K[4:, :5] = M
    K[4:, 5:] = -A.T
    b = np.concatenate([Adq - np.array([0.0, 0.0, ref[4], ref[5]]), -h + zeta])
    x = np.linalg.solve(K, b)
    return x[:5], x[5:]


def energy(y: np.ndarray, p: tuple) -> tuple[float, float]:
    """(T, V) at state y."""
    out = np.empty(2)
    energy_terms(*[float(v) for v in y], *p, out)
    return float(out[0]), float(out[1])


def c_position(q: np.ndarray, p: tuple) -> np.ndarray:
    """Position of C in the world frame."""
    D, CM, C, G = (np.empty(3) for _ in range(4))
    points(*[float(v) for v in q[:5]], *p, D, CM, C, G)
    return C

