"""The augmented system (3) of the paper: q_ddot and the multipliers lambda, compiled.

State y = (q, q_dot) with q = (x_D, y_D, psi, theta, phi). The four constraint rows are the
material velocity of G (rolling without slipping) and the horizontal velocity of C, whose motion
is the input: a reference `ref` = (x_C, y_C, vx_C, vy_C, ax_C, ay_C). So

    A q_ddot = -Adot q_dot + (0, 0, a_C) - Baumgarte terms,   M q_ddot + h - A^T lam = zeta,

with zeta = -c_spin * phi_dot on the spin (rolling resistance) plus J_C^T F for an external force
F at C. lam = (f_G^x, f_G^y, f_C^x, f_C^y): the horizontal contact force at G and the force the
robot applies at C. (3) is solved by its block structure: A's x_D, y_D columns are the identity
in both row pairs, so the difference of the C and G rows acts on the angles only, which gives the
one-dimensional null space in closed form and leaves a scalar equation along it. The object is
a point mass at CM, so the compiled path uses M = m J^T J and h = m J^T (Jdot q_dot) + grad V
(J = J_CM, `pm_angle` / `pm_rate` of `_generated`): n^T M n = m |J n|^2 and so on. It works on
scalars and tuples, no arrays, and shares the sines and cosines of the angles and the
angle-only terms between the projection at the end of a step and the first stage of the next.
`dyn_terms` (the general M, h from T) and `solve_dense`, the plain numpy solve of (3), check it.

`rk4_run` projects every step back onto the constraints the way the physics would: C onto its
reference by *rolling* (the configuration change of least kinetic metric that keeps the rim
point at G in place), q_dot by the correction of least kinetic energy (Gauss: what an impulse
at G and C does). An input that jumps therefore never slides the object, and the run's
rolling invariants (the contact point's path on the floor against the arc its rim rolled,
the residuals found, any slide) are accumulated for the world to report.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dynamics import _generated as gen

_jit = nb.njit(cache=True, fastmath=False, nogil=True)
dyn_terms = _jit(gen.dyn_terms)
constraint_terms = _jit(gen.constraint_terms)
points = _jit(gen.points)
jacobians = _jit(gen.jacobians)
energy_terms = _jit(gen.energy)
# the parts of one step are inlined into `_step` at numba's IR level: calls would pass the
# tuples through memory and break the dependency chains the CPU can overlap; `_step` itself is
# a plain function so it compiles once for rk4_run and rk4_batch
_inline = nb.njit(cache=True, fastmath=False, nogil=True, inline="always")
pm_angle = _inline(gen.pm_angle)
pm_rate = _inline(gen.pm_rate)


# The compiled path works on scalars and tuples (no scratch arrays, so values stay in registers)
# and uses the point-mass form M = m J^T J, h = m J^T a0 + grad V with J = J_CM and
# a0 = Jdot_CM qdot. `geo` is the angle-only part: the sines and cosines of psi, theta, phi and
# `pm_angle` of them, shared between the projection at the end of a step and the first stage
# of the next one (the projection changes neither angle).


@_inline
def _geometry(q2, q3, q4, p):
    """(trig, pm_angle terms) at the angles q2, q3, q4 = psi, theta, phi."""
    tr = (math.sin(q2), math.cos(q2), math.sin(q3), math.cos(q3), math.sin(q4), math.cos(q4))
    at = pm_angle(tr[0], tr[1], tr[2], tr[3], tr[4], tr[5], p[1], p[2], p[3], p[4])
    return tr, at


@_inline
def _solve(tr, at, x0, x1, v0, v1, v2, v3, v4, p, ref, fext, c_spin, alpha):
    """(q_ddot, lam) as two tuples from the geometry of the angles, the position of D and
    q_dot (see the module docstring)."""
    m, R, L, xcm, zcm, g = p[0], p[1], p[2], p[3], p[4], p[5]
    j02, j03, j04, j12, j13, j14, j23, j24 = at[0], at[1], at[2], at[3], at[4], at[5], at[6], \
        at[7]
    g02, g03, g04, g12, g13, g14 = at[8], at[9], at[10], at[11], at[12], at[13]
    c02, c03, c04, c12, c13, c14 = at[14], at[15], at[16], at[17], at[18], at[19]
    rt = pm_rate(tr[0], tr[1], tr[2], tr[3], tr[4], tr[5], v2, v3, v4, R, L, xcm, zcm)
    # right-hand side of A qdd = rhs, with Baumgarte stabilisation of both constraints
    rhs0 = -rt[3]
    rhs1 = -rt[4]
    rhs2 = ref[4] - rt[5]
    rhs3 = ref[5] - rt[6]
    if alpha > 0.0:
        vg0 = v0 + g02 * v2 + g03 * v3 + g04 * v4
        vg1 = v1 + g12 * v2 + g13 * v3 + g14 * v4
        vc0 = v0 + c02 * v2 + c03 * v3 + c04 * v4
        vc1 = v1 + c12 * v2 + c13 * v3 + c14 * v4
        rhs0 -= 2.0 * alpha * vg0
        rhs1 -= 2.0 * alpha * vg1
        rhs2 -= 2.0 * alpha * (vc0 - ref[2]) + alpha * alpha * (x0 + at[20] - ref[0])
        rhs3 -= 2.0 * alpha * (vc1 - ref[3]) + alpha * alpha * (x1 + at[21] - ref[1])
    # Da = A_C,angles - A_G,angles (2x3) and the inverse of its Gram matrix
    d00 = c02 - g02
    d01 = c03 - g03
    d02 = c04 - g04
    d10 = c12 - g12
    d11 = c13 - g13
    d12 = c14 - g14
    k00 = d00 * d00 + d01 * d01 + d02 * d02
    k01 = d00 * d10 + d01 * d11 + d02 * d12
    k11 = d10 * d10 + d11 * d11 + d12 * d12
    idet = 1.0 / (k00 * k11 - k01 * k01)
    i00 = k11 * idet
    i01 = -k01 * idet
    i11 = k00 * idet
    e0 = rhs2 - rhs0
    e1 = rhs3 - rhs1
    w0 = i00 * e0 + i01 * e1
    w1 = i01 * e0 + i11 * e1
    # particular solution qdd_p
    p2 = d00 * w0 + d10 * w1
    p3 = d01 * w0 + d11 * w1
    p4 = d02 * w0 + d12 * w1
    p0 = rhs0 - (g02 * p2 + g03 * p3 + g04 * p4)
    p1 = rhs1 - (g12 * p2 + g13 * p3 + g14 * p4)
    # null direction n of A
    n2 = d01 * d12 - d02 * d11
    n3 = d02 * d10 - d00 * d12
    n4 = d00 * d11 - d01 * d10
    n0 = -(g02 * n2 + g03 * n3 + g04 * n4)
    n1 = -(g12 * n2 + g13 * n3 + g14 * n4)
    # generalised forces f = zeta - grad V: gravity, spin damping and a force at C
    mg = m * g
    f0 = fext[0]
    f1 = fext[1]
    f2 = c02 * fext[0] + c12 * fext[1]
    f3 = c03 * fext[0] + c13 * fext[1] + at[22] * fext[2] - mg * j23
    f4 = c04 * fext[0] + c14 * fext[1] + at[23] * fext[2] - mg * j24 - c_spin * v4
    # CM accelerations: J n, and J qdd_p + a0
    jn0 = n0 + j02 * n2 + j03 * n3 + j04 * n4
    jn1 = n1 + j12 * n2 + j13 * n3 + j14 * n4
    jn2 = j23 * n3 + j24 * n4
    b0 = p0 + j02 * p2 + j03 * p3 + j04 * p4 + rt[0]
    b1 = p1 + j12 * p2 + j13 * p3 + j14 * p4 + rt[1]
    b2 = j23 * p3 + j24 * p4 + rt[2]
    # along n: n^T (m J^T (J (qdd_p + s n) + a0) - f) = 0
    # (1 / den depends on the angles only: off the critical path)
    iden = 1.0 / (m * (jn0 * jn0 + jn1 * jn1 + jn2 * jn2))
    num = n0 * f0 + n1 * f1 + n2 * f2 + n3 * f3 + n4 * f4 - m * (jn0 * b0 + jn1 * b1 + jn2 * b2)
    s = num * iden
    qdd = (p0 + s * n0, p1 + s * n1, p2 + s * n2, p3 + s * n3, p4 + s * n4)
    # multipliers from A^T lam = r = M qdd + h - zeta = m J^T a - f, a = CM acceleration
    a0 = m * (b0 + s * jn0)
    a1 = m * (b1 + s * jn1)
    a2 = m * (b2 + s * jn2)
    r0 = a0 - f0
    r1 = a1 - f1
    r2 = j02 * a0 + j12 * a1 - f2
    r3 = j03 * a0 + j13 * a1 + j23 * a2 - f3
    r4 = j04 * a0 + j14 * a1 + j24 * a2 - f4
    t2 = r2 - (c02 * r0 + c12 * r1)
    t3 = r3 - (c03 * r0 + c13 * r1)
    t4 = r4 - (c04 * r0 + c14 * r1)
    u0 = d00 * t2 + d01 * t3 + d02 * t4
    u1 = d10 * t2 + d11 * t3 + d12 * t4
    l0 = -(i00 * u0 + i01 * u1)
    l1 = -(i01 * u0 + i11 * u1)
    return qdd, (l0, l1, r0 - l0, r1 - l1)


ROLL_TOL = 1e-9  # m: C off its reference by more than this is brought back by rolling
ROLL_MAX = 0.005  # m: at most this much per step; the rest of a larger jump is a slide (counted)


@_inline
def _null_dir(at):
    """The null direction N of A (the one motion with C and G at rest) as (u0, u1, w2, w3, w4),
    and Da = A_C - A_G on the angles (2x3, row-major)."""
    g02, g03, g04, g12, g13, g14 = at[8], at[9], at[10], at[11], at[12], at[13]
    d00 = at[14] - g02
    d01 = at[15] - g03
    d02 = at[16] - g04
    d10 = at[17] - g12
    d11 = at[18] - g13
    d12 = at[19] - g14
    n2 = d01 * d12 - d02 * d11
    n3 = d02 * d10 - d00 * d12
    n4 = d00 * d11 - d01 * d10
    n0 = -(g02 * n2 + g03 * n3 + g04 * n4)
    n1 = -(g12 * n2 + g13 * n3 + g14 * n4)
    return (n0, n1, n2, n3, n4), (d00, d01, d02, d10, d11, d12)


@_inline
def _mass_weighted(at, e_g0, e_g1, e_d0, e_d1):
    """The correction dq of least kinetic energy, dq^T M dq = m |J_CM dq|^2 (Gauss), with
    A_G dq = e_g (rows of G) and Da dq_angles = e_d (rows of C less those of G): a particular
    solution plus the part along the null direction N that minimises |J_CM dq|."""
    g02, g03, g04, g12, g13, g14 = at[8], at[9], at[10], at[11], at[12], at[13]
    N, d = _null_dir(at)
    d00, d01, d02, d10, d11, d12 = d
    k00 = d00 * d00 + d01 * d01 + d02 * d02
    k01 = d00 * d10 + d01 * d11 + d02 * d12
    k11 = d10 * d10 + d11 * d11 + d12 * d12
    idet = 1.0 / (k00 * k11 - k01 * k01)
    c0 = (k11 * e_d0 - k01 * e_d1) * idet
    c1 = (k00 * e_d1 - k01 * e_d0) * idet
    w2 = d00 * c0 + d10 * c1
    w3 = d01 * c0 + d11 * c1
    w4 = d02 * c0 + d12 * c1
    u0 = e_g0 - (g02 * w2 + g03 * w3 + g04 * w4)
    u1 = e_g1 - (g12 * w2 + g13 * w3 + g14 * w4)
    j02, j03, j04, j12, j13, j14, j23, j24 = at[0], at[1], at[2], at[3], at[4], at[5], at[6], \
        at[7]
    jp0 = u0 + j02 * w2 + j03 * w3 + j04 * w4
    jp1 = u1 + j12 * w2 + j13 * w3 + j14 * w4
    jp2 = j23 * w3 + j24 * w4
    jn0 = N[0] + j02 * N[2] + j03 * N[3] + j04 * N[4]
    jn1 = N[1] + j12 * N[2] + j13 * N[3] + j14 * N[4]
    jn2 = j23 * N[3] + j24 * N[4]
    t = -(jn0 * jp0 + jn1 * jp1 + jn2 * jp2) / (jn0 * jn0 + jn1 * jn1 + jn2 * jn2)
    return (u0 + t * N[0], u1 + t * N[1], w2 + t * N[2], w3 + t * N[3], w4 + t * N[4])


@_inline
def _project_t(y, tr, at, p, ref):
    """y (10-tuple, geometry tr, at) put back on the constraints: C's horizontal position on
    the reference and q_dot on the velocity rows. Returns (y, tr, at, res_c, res_v, slide).

    Position: C off its reference (an input that jumped, a projection of a robot's state) is
    brought back by *rolling*, the configuration change of least kinetic metric that keeps
    the rim point at G in place (A_G dq = 0, up to two Newton steps, the angles move), so the
    object never slides to meet its input (up to ROLL_MAX per step: what is left of an input
    that jumped farther is a slide, and counted as one); the last round-off is put on x_D, y_D
    so that C as
    `c_position` evaluates it lands on the reference bit for bit where the floating-point grid
    allows (that residual translation is `slide`, m). Velocity: the correction of least kinetic
    energy onto A q_dot = (0, 0, v_C) (Gauss's principle: what an impulse at G and C does).
    res_c, res_v: the constraint residuals found before the corrections (m, m/s)."""
    x0, x1, q2, q3, q4 = y[0], y[1], y[2], y[3], y[4]
    e0 = ref[0] - (x0 + at[20])
    e1 = ref[1] - (x1 + at[21])
    res_c = math.sqrt(e0 * e0 + e1 * e1)
    for _ in range(2):
        ee = e0 * e0 + e1 * e1
        if ee <= ROLL_TOL * ROLL_TOL:
            break
        k = 1.0 if ee <= ROLL_MAX * ROLL_MAX else ROLL_MAX / math.sqrt(ee)
        dq = _mass_weighted(at, 0.0, 0.0, k * e0, k * e1)
        x0 += dq[0]
        x1 += dq[1]
        q2 += dq[2]
        q3 += dq[3]
        q4 += dq[4]
        tr, at = _geometry(q2, q3, q4, p)
        e0 = ref[0] - (x0 + at[20])
        e1 = ref[1] - (x1 + at[21])
    # the last round-off on x_D, y_D, refined once so that x_D + (C - D) is the reference bit
    # for bit (a run restarted from y with C held where it is then holds the same reference)
    z0 = ref[0] - at[20]
    z0 += ref[0] - (z0 + at[20])
    z1 = ref[1] - at[21]
    z1 += ref[1] - (z1 + at[21])
    slide = math.sqrt((z0 - x0) ** 2 + (z1 - x1) ** 2)
    v0, v1, v2, v3, v4 = y[5], y[6], y[7], y[8], y[9]
    g02, g03, g04, g12, g13, g14 = at[8], at[9], at[10], at[11], at[12], at[13]
    eg0 = -(v0 + g02 * v2 + g03 * v3 + g04 * v4)
    eg1 = -(v1 + g12 * v2 + g13 * v3 + g14 * v4)
    ed0 = ref[2] - ((at[14] - g02) * v2 + (at[15] - g03) * v3 + (at[16] - g04) * v4)
    ed1 = ref[3] - ((at[17] - g12) * v2 + (at[18] - g13) * v3 + (at[19] - g14) * v4)
    res_v = math.sqrt(eg0 * eg0 + eg1 * eg1 + ed0 * ed0 + ed1 * ed1)
    dv = _mass_weighted(at, eg0, eg1, ed0, ed1)
    return ((z0, z1, q2, q3, q4, v0 + dv[0], v1 + dv[1], v2 + dv[2], v3 + dv[3], v4 + dv[4]),
            tr, at, res_c, res_v, slide)


@_inline
def _deriv(y, tr, at, p, ref, fext, c_spin, alpha):
    """(dy/dt, lam) for the 10-tuple y whose angles have the geometry (tr, at)."""
    qdd, lam = _solve(tr, at, y[0], y[1], y[5], y[6], y[7], y[8], y[9], p, ref, fext, c_spin,
                      alpha)
    return (y[5], y[6], y[7], y[8], y[9], qdd[0], qdd[1], qdd[2], qdd[3], qdd[4]), lam


@_inline
def _axpy(y, k, h):
    """y + h k for 10-tuples."""
    return (y[0] + h * k[0], y[1] + h * k[1], y[2] + h * k[2], y[3] + h * k[3], y[4] + h * k[4],
            y[5] + h * k[5], y[6] + h * k[6], y[7] + h * k[7], y[8] + h * k[8], y[9] + h * k[9])


@_jit
def _step(y, tr, at, p, r0, rh, r1, fext, c_spin, dt):
    """One RK4 step with projection from the 10-tuple y (geometry tr, at): the new state, the
    multipliers at the start, the geometry of the new state and the projection's residuals
    and slide (`_project_t`)."""
    k1, lam = _deriv(y, tr, at, p, r0, fext, c_spin, 0.0)
    yt = _axpy(y, k1, 0.5 * dt)
    tr, at = _geometry(yt[2], yt[3], yt[4], p)
    k2, _ = _deriv(yt, tr, at, p, rh, fext, c_spin, 0.0)
    yt = _axpy(y, k2, 0.5 * dt)
    tr, at = _geometry(yt[2], yt[3], yt[4], p)
    k3, _ = _deriv(yt, tr, at, p, rh, fext, c_spin, 0.0)
    yt = _axpy(y, k3, dt)
    tr, at = _geometry(yt[2], yt[3], yt[4], p)
    k4, _ = _deriv(yt, tr, at, p, r1, fext, c_spin, 0.0)
    h = dt / 6.0
    yn = (y[0] + h * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
          y[1] + h * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
          y[2] + h * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
          y[3] + h * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
          y[4] + h * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
          y[5] + h * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
          y[6] + h * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
          y[7] + h * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
          y[8] + h * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
          y[9] + h * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9]))
    tr, at = _geometry(yn[2], yn[3], yn[4], p)
    yp, tr, at, res_c, res_v, slide = _project_t(yn, tr, at, p, r1)
    return yp, lam, tr, at, res_c, res_v, slide


@_inline
def _t6(a):
    """The first 6 entries of an array as a tuple (parameters and C references are passed on
    as tuples: no views, no reference counting in the step)."""
    return (a[0], a[1], a[2], a[3], a[4], a[5])


@_inline
def _t3(a):
    return (a[0], a[1], a[2])


@_inline
def _ref(refs, k, j):
    """refs[k, j] as a 6-tuple."""
    return (refs[k, j, 0], refs[k, j, 1], refs[k, j, 2], refs[k, j, 3], refs[k, j, 4],
            refs[k, j, 5])


@_inline
def _load(y):
    return (y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9])


@_jit
def _store(y, t):
    for i in range(10):
        y[i] = t[i]


@_jit
def _solve_y(y, p, ref, fext, c_spin, alpha):
    """(q_ddot, lam) tuples at the 10-tuple y (one compiled copy for `accelerations` and
    `_accel`)."""
    tr, at = _geometry(y[2], y[3], y[4], p)
    return _solve(tr, at, y[0], y[1], y[5], y[6], y[7], y[8], y[9], p, ref, fext, c_spin, alpha)


@_jit
def _accel(y, p, ref, fext, c_spin, alpha, qdd, lam, M, h, A, Adq, JCM, JC, JG, D, CM, C, G):
    """`accelerations` into qdd and lam (the other scratch arrays are left untouched; the
    signature is kept for the callers that pass `_scratch()`)."""
    a, b = _solve_y(_load(y), _t6(p), _t6(ref), _t3(fext), c_spin, alpha)
    for i in range(5):
        qdd[i] = a[i]
    for i in range(4):
        lam[i] = b[i]


@_jit
def _scratch():
    return (np.empty(5), np.empty(4), np.empty((5, 5)), np.empty(5), np.empty((4, 5)),
            np.empty(4), np.empty((3, 5)), np.empty((3, 5)), np.empty((3, 5)), np.empty(3),
            np.empty(3), np.empty(3), np.empty(3))


@_jit
def accelerations(y, p, ref, fext, c_spin, alpha):
    """(q_ddot, lam) at state y for the C reference `ref` (see module docstring)."""
    a, b = _solve_y(_load(y), _t6(p), _t6(ref), _t3(fext), c_spin, alpha)
    qdd = np.empty(5)
    lam = np.empty(4)
    for i in range(5):
        qdd[i] = a[i]
    for i in range(4):
        lam[i] = b[i]
    return qdd, lam


@_jit
def project(y, p, ref):
    """Put y (10-array) back on the constraints, in place (`_project_t`: C onto the reference
    by rolling, q_dot by the correction of least kinetic energy)."""
    pt = _t6(p)
    tr, at = _geometry(y[2], y[3], y[4], pt)
    yp, _, _, _, _, _ = _project_t(_load(y), tr, at, pt, _t6(ref))
    _store(y, yp)


# what `rk4_run` accumulates into `stats` (pass an array of length 0 to skip)
STAT_PATH, STAT_ARC, STAT_RES_C, STAT_RES_V, STAT_SLIDE = range(5)
N_STATS = 5


@_jit
def rk4_run(y, p, refs, fext, c_spin, dt, traj, lam_out, stats):
    """Fixed-step RK4 with projection, in place on y, over len(refs) steps.

    refs[k] holds the C reference at t_k, t_k + dt/2 and t_k + dt (shape (n, 3, 6)); traj[k]
    receives y after step k and lam_out[k] the multipliers at its start (pass arrays of length 0
    to skip recording). stats (length N_STATS, or 0 to skip) accumulates the rolling invariants:
    the length of the contact point's path on the floor (STAT_PATH) and of the arc its rim
    rolled through, R |d phi| (STAT_ARC): equal while the object rolls without slipping; the
    largest constraint residuals the projection found (STAT_RES_C in m, STAT_RES_V in m/s) and
    the translation it put on x_D, y_D (STAT_SLIDE, m)."""
    rec = traj.shape[0] > 0
    reclam = lam_out.shape[0] > 0
    st = stats.shape[0] >= N_STATS
    yt = _load(y)
    pt = _t6(p)
    ft = _t3(fext)
    R = pt[1]
    tr, at = _geometry(yt[2], yt[3], yt[4], pt)
    gx = yt[0] - R * tr[0] * tr[3]
    gy = yt[1] + R * tr[1] * tr[3]
    path, arc, res_c, res_v, slide = 0.0, 0.0, 0.0, 0.0, 0.0
    for k in range(refs.shape[0]):
        phi = yt[4]
        yt, lam, tr, at, rc, rv, sl = _step(yt, tr, at, pt, _ref(refs, k, 0),
                                            _ref(refs, k, 1), _ref(refs, k, 2), ft, c_spin, dt)
        if st:
            hx = yt[0] - R * tr[0] * tr[3]
            hy = yt[1] + R * tr[1] * tr[3]
            path += math.sqrt((hx - gx) ** 2 + (hy - gy) ** 2)
            arc += R * abs(yt[4] - phi)
            gx, gy = hx, hy
            res_c = max(res_c, rc)
            res_v = max(res_v, rv)
            slide += sl
        if reclam:
            for i in range(4):
                lam_out[k, i] = lam[i]
        if rec:
            for i in range(10):
                traj[k, i] = yt[i]
    _store(y, yt)
    if st:
        stats[STAT_PATH] += path
        stats[STAT_ARC] += arc
        stats[STAT_RES_C] = max(stats[STAT_RES_C], res_c)
        stats[STAT_RES_V] = max(stats[STAT_RES_V], res_v)
        stats[STAT_SLIDE] += slide


@_jit
def _run_held(y, p, r, fext, c_spin, dt, n_steps):
    """n_steps of `_step` in place on y with C held at r (one object of `rk4_batch`; a plain
    function so the parallel loop does not see the inlined tuples)."""
    yt = _load(y)
    pt = _t6(p)
    rt = _t6(r)
    ft = _t3(fext)
    tr, at = _geometry(yt[2], yt[3], yt[4], pt)
    for _ in range(n_steps):
        yt, lam, tr, at, _, _, _ = _step(yt, tr, at, pt, rt, rt, rt, ft, c_spin, dt)
    _store(y, yt)


@nb.njit(cache=True, parallel=True, nogil=True)
def rk4_batch(Y, P, refs, c_spin, dt, n_steps):
    """N objects stepped together (prange over objects), each with C held at refs[i]."""
    fext = np.zeros(3)
    for i in nb.prange(Y.shape[0]):
        _run_held(Y[i], P[i], refs[i], fext, c_spin[i], dt, n_steps)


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


@_jit
def _c_horizontal(q0, q1, q2, q3, q4, p):
    """C's horizontal position x_D + (C - D) as the projection evaluates it."""
    tr, at = _geometry(q2, q3, q4, _t6(p))
    return q0 + at[20], q1 + at[21]


def c_position(q: np.ndarray, p: tuple) -> np.ndarray:
    """Position of C in the world frame (horizontally bit for bit what the projection of
    `rk4_run` puts on the reference)."""
    D, CM, C, G = (np.empty(3) for _ in range(4))
    qf = [float(v) for v in q[:5]]
    points(*qf, *p, D, CM, C, G)
    C[0], C[1] = _c_horizontal(*qf, np.asarray(p, dtype=np.float64))
    return C

