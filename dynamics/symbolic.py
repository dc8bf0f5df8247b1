"""Symbolic derivation of the object's dynamics (Appendix of the paper) and code generation.

Everything the integrators evaluate is derived here from the geometry alone: the frame {b}
(eq. 11), the positions of D, CM, C and G, then T (eq. 13), V (eq. 15), the Pfaffian constraint
matrix A (eq. 18: the material velocity of G and the horizontal velocity of C), and from the
Lagrangian the mass matrix M, the remaining terms h and the constraint drift Adot*qdot.
The object is a point mass at CM, so the integrators use the specialised form M = m J^T J,
h = m J^T (Jdot qdot) + grad V (J = J_CM, grad V = m g J[2, :]): `pm_angle` and `pm_rate`
evaluate J, A, C - D and the drift terms from the sines and cosines of the angles, which the
caller computes once and shares. `python -m dynamics.symbolic` rewrites
`dynamics/_generated.py`; a test checks it is current.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

GENERATED = Path(__file__).with_name("_generated.py")


@dataclass(frozen=True)
class Symbols:
    q: tuple[sp.Symbol, ...]
    qd: tuple[sp.Symbol, ...]
    m: sp.Symbol
    R: sp.Symbol
    L: sp.Symbol
    xcm: sp.Symbol
    zcm: sp.Symbol
    g: sp.Symbol


@dataclass(frozen=True)
class Model:
    sym: Symbols
    xb: sp.Matrix
    yb: sp.Matrix
    zb: sp.Matrix
    r_D: sp.Matrix
    r_CM: sp.Matrix
    r_C: sp.Matrix
    r_G: sp.Matrix
    J_CM: sp.Matrix
    J_C: sp.Matrix
    J_G: sp.Matrix
    T: sp.Expr
    V: sp.Expr
    A: sp.Matrix
    M: sp.Matrix
    h: sp.Matrix
    Adq: sp.Matrix
    a0_CM: sp.Matrix   # Jdot_CM qdot: the acceleration of CM at q_ddot = 0


def symbols() -> Symbols:
    q = sp.symbols("x_D y_D psi theta phi", real=True)
    qd = sp.symbols("xd_D yd_D psid thetad phid", real=True)
    m, R, L, xcm, zcm, g = sp.symbols("m R L x_CM z_CM g", positive=True)
    return Symbols(tuple(q), tuple(qd), m, R, L, xcm, zcm, g)


@cache
def derive() -> Model:
    s = symbols()
    _, _, psi, th, ph = s.q
    cps, sps, cth, sth, cph, sph = (sp.cos(psi), sp.sin(psi), sp.cos(th), sp.sin(th),
                                    sp.cos(ph), sp.sin(ph))
    # eq. 11: x_b points to G, y_b is parallel to the ground, z_b is the disk axis
    xb = sp.Matrix([-sps * cth, cps * cth, -sth])
    yb = sp.Matrix([-cps, -sps, 0])
    zb = sp.Matrix([-sps * sth, cps * sth, cth])
    # z_D = R sin(theta) keeps the rim on the ground
    r_D = sp.Matrix([s.q[0], s.q[1], s.R * sth])

    def body_point(x: sp.Expr, z: sp.Expr) -> sp.Matrix:
        """A point fixed in the object at (x, 0, z) of the body frame at phi = 0."""
        return r_D + x * cph * xb + x * sph * yb + z * zb

    r_CM = body_point(s.xcm, s.zcm)
    r_C = body_point(s.R, s.L)
    r_G = r_D + s.R * xb
    qv = sp.Matrix(s.q)
    qdv = sp.Matrix(s.qd)
    J_CM = r_CM.jacobian(qv)
    J_C = r_C.jacobian(qv)
    # material velocity of the rim point at G: v_D + omega x (G - D), omega = psid z_s +
    # thetad y_b + phid z_b
    omega = s.qd[2] * sp.Matrix([0, 0, 1]) + s.qd[3] * yb + s.qd[4] * zb
    v_Gmat = r_D.jacobian(qv) * qdv + omega.cross(s.R * xb)
    J_G = v_Gmat.jacobian(qdv)
    v_CM = J_CM * qdv
    T = sp.Rational(1, 2) * s.m * (v_CM.T * v_CM)[0, 0]
    V = s.m * s.g * r_CM[2]
    A = sp.Matrix.vstack(J_G[0:2, :], J_C[0:2, :])
    A = A.applyfunc(sp.simplify)
    dT_dqd = sp.Matrix([sp.diff(T, v) for v in s.qd])
    M = dT_dqd.jacobian(qdv)
    # h = d/dt(dT/dqd) - M qdd - dT/dq + dV/dq
    h = dT_dqd.jacobian(qv) * qdv - sp.Matrix([sp.diff(T, v) for v in s.q]) + sp.Matrix(
        [sp.diff(V, v) for v in s.q]
    )
    Adq = sp.zeros(4, 1)
    for k in range(5):
        Adq += sp.diff(A, s.q[k]) * s.qd[k] * qdv
    a0_CM = (J_CM * qdv).jacobian(qv) * qdv
    return Model(s, xb, yb, zb, r_D, r_CM, r_C, r_G, J_CM, J_C, J_G, T, V, A, M, h, Adq, a0_CM)


TRIG = sp.symbols("s_psi c_psi s_theta c_theta s_phi c_phi", real=True)


def _trig_free(md: Model, e: sp.Expr) -> sp.Expr:
    """e with sin/cos of psi, theta, phi replaced by the symbols TRIG."""
    _, _, psi, th, ph = md.sym.q
    rep = {sp.sin(psi): TRIG[0], sp.cos(psi): TRIG[1], sp.sin(th): TRIG[2],
           sp.cos(th): TRIG[3], sp.sin(ph): TRIG[4], sp.cos(ph): TRIG[5]}
    out = e.xreplace(rep)
    if out.has(psi, th, ph):
        raise ValueError(f"angle left after replacing sin/cos: {out}")
    return out


def point_mass_terms(md: Model) -> tuple[list[sp.Expr], list[sp.Expr]]:
    """The outputs of `pm_angle` and `pm_rate`, after checking the structure the compiled
    solve relies on: J_CM and A have unit x_D, y_D columns, the angle columns do not involve
    psi's row of z, J_C's horizontal rows are A's C rows, V = m g z_CM."""
    s = md.sym
    J, JC, A = md.J_CM, md.J_C, md.A
    unit = sp.Matrix([[1, 0], [0, 1]])
    if (J[0:2, 0:2] != unit or J[2, 0:3] != sp.zeros(1, 3) or JC[2, 0:3] != sp.zeros(1, 3)
            or A[0:2, 0:2] != unit or A[2:4, 0:2] != unit):
        raise ValueError("J_CM, J_C or A lost the structure the compiled solve assumes")
    if (JC[0:2, :] - A[2:4, :]).applyfunc(sp.simplify) != sp.zeros(2, 5):
        raise ValueError("J_C's horizontal rows differ from A's C rows")
    if sp.simplify(md.V - s.m * s.g * md.r_CM[2]) != 0:
        raise ValueError("V is not m g z_CM")
    angle = [J[0, 2], J[0, 3], J[0, 4], J[1, 2], J[1, 3], J[1, 4], J[2, 3], J[2, 4]]
    angle += [A[i, j] for i in range(4) for j in range(2, 5)]
    angle += [md.r_C[0] - md.r_D[0], md.r_C[1] - md.r_D[1], JC[2, 3], JC[2, 4]]
    rate = [*md.a0_CM, *md.Adq]
    return [_trig_free(md, e) for e in angle], [_trig_free(md, e) for e in rate]


def _emit(name: str, args: list[str], outputs: list[tuple[str, sp.Matrix | sp.Expr]]) -> str:
    """Straight-line Python (numba-compatible) for the outputs, common subexpressions shared."""
    flat: list[sp.Expr] = []
    slots: list[str] = []
    for out, expr in outputs:
        if isinstance(expr, sp.MatrixBase):
            for i in range(expr.shape[0]):
                for j in range(expr.shape[1]):
                    flat.append(expr[i, j])
                    slots.append(f"{out}[{i}, {j}]" if expr.shape[1] > 1 else f"{out}[{i}]")
        else:
            flat.append(expr)
            slots.append(f"{out}[0]")
    repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("x"), optimizations="basic")
    printer = PythonCodePrinter(
        {"fully_qualified_modules": False, "standard": "python3"}
    )
    lines = [f"def {name}({', '.join(args)}):"]
    for sym, e in repl:
        lines.append(f"    {sym} = {printer.doprint(e)}")
    for slot, e in zip(slots, reduced, strict=True):
        lines.append(f"    {slot} = {printer.doprint(e)}")
    return "\n".join(lines) + "\n"


def _emit_tuple(name: str, args: list[str], outputs: list[sp.Expr]) -> str:
    """Straight-line Python returning the outputs as one tuple (no arrays: the compiled caller
    keeps them in registers), common subexpressions shared."""
    repl, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("x"), optimizations="basic")
    printer = PythonCodePrinter({"fully_qualified_modules": False, "standard": "python3"})
    lines = [f"def {name}({', '.join(args)}):"]
    for sym, e in repl:
        lines.append(f"    {sym} = {printer.doprint(e)}")
    lines.append("    return (")
    for e in reduced:
        lines.append(f"        {printer.doprint(e)},")
    lines.append("    )")
    return "\n".join(lines) + "\n"


def generate() -> str:
    """Source text of `_generated.py`."""
    md = derive()
    s = md.sym
    scal = [str(v) for v in (*s.q, *s.qd, s.m, s.R, s.L, s.xcm, s.zcm, s.g)]
    pos = [str(v) for v in (*s.q, s.m, s.R, s.L, s.xcm, s.zcm, s.g)]
    head = (
        '"""Generated by `python -m dynamics.symbolic` from dynamics/symbolic.py. Do not edit."""\n'
        "# ruff: noqa\n"
        "from math import cos, sin\n\n\n"
    )
    body = [
        _emit("dyn_terms", [*scal, "M", "h", "A", "Adq"],
              [("M", md.M), ("h", md.h), ("A", md.A), ("Adq", md.Adq)]),
        _emit("constraint_terms", [*scal, "A", "Adq"], [("A", md.A), ("Adq", md.Adq)]),
        _emit("points", [*pos, "D", "CM", "C", "G"],
              [("D", md.r_D), ("CM", md.r_CM), ("C", md.r_C), ("G", md.r_G)]),
        _emit("jacobians", [*pos, "JCM", "JC", "JG"],
              [("JCM", md.J_CM), ("JC", md.J_C), ("JG", md.J_G)]),
        _emit("energy", [*scal, "E"], [("E", sp.Matrix([md.T, md.V]))]),
    ]
    angle, rate = point_mass_terms(md)
    trig = [str(v) for v in TRIG]
    geo = [str(v) for v in (s.R, s.L, s.xcm, s.zcm)]
    rates = [str(v) for v in s.qd[2:]]
    for e in angle:
        if not e.free_symbols <= {*TRIG, s.R, s.L, s.xcm, s.zcm}:
            raise ValueError(f"pm_angle output depends on more than the angles: {e}")
    for e in rate:
        if not e.free_symbols <= {*TRIG, *s.qd[2:], s.R, s.L, s.xcm, s.zcm}:
            raise ValueError(f"pm_rate output depends on more than angles and rates: {e}")
    body += [
        _emit_tuple("pm_angle", [*trig, *geo], angle),
        _emit_tuple("pm_rate", [*trig, *rates, *geo], rate),
    ]
    return head + "\n\n".join(body)


def main() -> int:
    GENERATED.write_text(generate())
    print(f"wrote {GENERATED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
