"""The symbolic model equals the paper's printed Appendix (eq. 14, 15, 18), the generated code is
current, and the structured solve of (3) equals the dense solve."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from dynamics import dae, symbolic
from dynamics.object import PRESETS


@pytest.fixture(scope="module")
def model():
    return symbolic.derive()


def _paper(md):
    s = md.sym
    _, _, ps, th, ph = s.q
    xd, yd, psd, thd, phd = s.qd
    m, R, L, X, Z, g = s.m, s.R, s.L, s.xcm, s.zcm, s.g
    c, sn = sp.cos, sp.sin
    cps, sps, cth, sth, cph, sph = c(ps), sn(ps), c(th), sn(th), c(ph), sn(ph)
    # eq. (14) as printed
    T = sp.Rational(1, 2) * m * (
        R**2 * thd**2 * cth**2 - 2 * R * thd**2 * X * cth**2 * cph - sn(2 * th) * R * thd**2 * Z
        + 2 * sth * sph * R * thd * phd * X * cth + xd**2 - 2 * cps * xd * psd * X * cth * cph
        + 2 * sps * sph * xd * psd * X - 2 * cps * sth * xd * psd * Z
        + 2 * sps * sth * xd * thd * X * cph - 2 * sps * xd * thd * Z * cth
        + 2 * sps * sph * xd * phd * X * cth - 2 * cps * xd * phd * X * cph + yd**2
        - 2 * sps * yd * psd * X * cth * cph - 2 * cps * sph * yd * psd * X
        - 2 * sps * sth * yd * psd * Z - 2 * cps * sth * yd * thd * X * cph
        + 2 * cps * yd * thd * Z * cth - 2 * cps * sph * yd * phd * X * cth
        - 2 * sps * yd * phd * X * cph + psd**2 * X**2 * cth**2 * cph**2
        - psd**2 * X**2 * cph**2 + psd**2 * X**2 + 2 * sth * psd**2 * X * Z * cth * cph
        - psd**2 * Z**2 * cth**2 + psd**2 * Z**2 + 2 * sth * sph * psd * thd * X**2 * cph
        - 2 * sph * psd * thd * X * Z * cth + 2 * psd * phd * X**2 * cth
        + 2 * sth * psd * phd * X * Z * cph + thd**2 * X**2 * cph**2 + thd**2 * Z**2
        - 2 * sph * thd * phd * X * Z + phd**2 * X**2)
    # eq. (15)
    V = m * g * (R * sth + Z * cth - X * cph * sth)
    # eq. (18)
    A = sp.Matrix([
        [1, 0, -R * cps * cth, R * sps * sth, -R * cps],
        [0, 1, -R * cth * sps, -R * cps * sth, -R * sps],
        [1, 0, R * sps * sph - L * cps * sth - R * cps * cth * cph,
         R * sps * cph * sth - L * sps * cth, R * cth * sps * sph - R * cps * cph],
        [0, 1, -R * cps * sph - L * sps * sth - R * cth * cph * sps,
         L * cps * cth - R * cph * cps * sth, -R * cph * sps - R * cps * cth * sph],
    ])
    return T, V, A


def test_T_V_A_equal_the_printed_appendix(model):
    T, V, A = _paper(model)
    assert sp.simplify(sp.expand(sp.expand_trig(model.T - T))) == 0
    assert sp.simplify(model.V - V) == 0
    diff = (model.A - A).applyfunc(sp.simplify)
    assert diff == sp.zeros(4, 5)


def test_printed_formulas_numerically_at_random_points(model):
    """Independent of simplify: evaluate both at random states and parameters."""
    T, V, A = _paper(model)
    s = model.sym
    args = (*s.q, *s.qd, s.m, s.R, s.L, s.xcm, s.zcm, s.g)
    f_ours = sp.lambdify(args, [model.T, model.V, model.A], "numpy")
    f_paper = sp.lambdify(args, [T, V, A], "numpy")
    rng = np.random.default_rng(1)
    for _ in range(20):
        v = np.concatenate([rng.uniform(-3, 3, 10), rng.uniform(0.1, 3, 6)])
        a, b = f_ours(*v), f_paper(*v)
        assert a[0] == pytest.approx(b[0], rel=1e-12, abs=1e-12)
        assert a[1] == pytest.approx(b[1], rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(np.array(a[2], float), np.array(b[2], float), atol=1e-12)


def test_generated_code_is_current():
    assert symbolic.generate() == symbolic.GENERATED.read_text(), (
        "dynamics/_generated.py is stale: run `python -m dynamics.symbolic`")


@pytest.mark.parametrize("name", list(PRESETS))
def test_structured_solve_equals_dense_solve(name):
    obj = PRESETS[name]
    p = np.array(obj.params)
    rng = np.random.default_rng(7)
    for _ in range(25):
        y = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 1), rng.uniform(0.1, 1.2, 1),
                            rng.uniform(-2, 2, 1), rng.uniform(-1, 1, 5)])
        ref = rng.uniform(-1, 1, 6)
        fext = rng.uniform(-5, 5, 3) * obj.mass
        c_spin = float(rng.uniform(0, 0.5)) * obj.mass
        qdd, lam = dae.accelerations(y, p, ref, fext, c_spin, 0.0)
        qdd_d, lam_d = dae.solve_dense(y, obj.params, ref, fext, c_spin)
        scale_q = max(1.0, float(np.max(np.abs(qdd_d))))
        scale_l = max(1.0, float(np.max(np.abs(lam_d))))
        np.testing.assert_allclose(qdd, qdd_d, atol=1e-9 * scale_q)
        np.testing.assert_allclose(lam, lam_d, atol=1e-9 * scale_l)
