"""The Gait's interface: commands, the state machine's guards, ABORT on leaving the envelope,
staleness, and samples that are always finite."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.kinematics import configuration, consistent_velocity, points
from dynamics.object import PRESETS
from dynamics.state import ObjectState
from planner.gait import PHASES, CSample, Gait, GaitConfig

LARGE = PRESETS["large-steel"]


def _state(t: float, nutation_deg: float = 3.0, phi: float = 0.0, phi_dot: float = 0.0,
           valid: bool = True) -> ObjectState:
    q = configuration(LARGE, np.zeros(3), nutation=math.radians(nutation_deg), phi=phi)
    qd = consistent_velocity(LARGE, q, phi_dot)
    P = points(LARGE, q)
    return ObjectState(t=t, q=q, qd=qd, G=P["G"], D=P["D"], C=P["C"], valid=valid)


@pytest.fixture(scope="module")
def c0() -> np.ndarray:
    return _state(0.0).C


def test_start_needs_state_and_idle(c0):
    g = Gait(LARGE, GaitConfig(), c0)
    assert g.phase == "IDLE" and set(PHASES) >= {g.phase}
    r = g.command("start", 0.0)
    assert not r["ok"] and "state" in r["error"]
    g.update(_state(0.0))
    assert g.command("start", 0.0)["ok"] and g.phase == "TIP_FORWARD"
    assert not g.command("start", 0.1)["ok"]
    assert not g.command("warp", 0.1)["ok"]
    assert not g.command("heading", 0.1, deg="north")["ok"]
    assert not g.command("circle", 0.1, radius=-1)["ok"]
    st = g.command("status", 0.1)
    assert st["ok"] and st["phase"] == "TIP_FORWARD" and st["gains"][0] < 0


def test_tip_forward_moves_c_along_the_lean_direction(c0):
    g = Gait(LARGE, GaitConfig(nutation=20.0), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    s0 = g.sample(0.0)
    s1 = g.sample(g.cfg.tip_time)
    assert isinstance(s1, CSample)
    d = s1.position - s0.position
    # psi = 0: the lean direction x_g is +y; C must end L (sin 20 - sin 3) further out
    L = LARGE.apex_height
    assert d[1] == pytest.approx(L * (math.sin(math.radians(20)) - math.sin(math.radians(3))),
                                 rel=1e-6)
    assert abs(d[0]) < 1e-9
    assert np.allclose(s1.velocity, 0.0)


@pytest.mark.parametrize("mode", ["measured", "contact"])
def test_tip_forward_height_of_c(c0, mode):
    """"measured": the height last measured, at rest vertically; "contact": the height the
    object will have, C on the sphere about G: at the end of the tip, L cos(20 deg)."""
    g = Gait(LARGE, GaitConfig(nutation=20.0, c_height=mode), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    t_mid, t_end = 0.5 * g.cfg.tip_time, g.cfg.tip_time - 0.01
    g.update(_state(t_mid))  # the object still upright: the height is planned, not measured
    mid = g.sample(t_mid)
    g.update(_state(t_end))
    end = g.sample(g.cfg.tip_time)
    L = LARGE.apex_height
    if mode == "measured":
        assert end.position[2] == pytest.approx(c0[2], abs=1e-12)
        assert mid.velocity[2] == 0.0 and mid.acceleration[2] == 0.0
    else:
        assert end.position[2] == pytest.approx(L * math.cos(math.radians(20.0)), abs=1e-9)
        # C's velocity is normal to GC (the body point at G is at rest)
        gc = mid.position - _state(0.0).G
        assert float(mid.velocity @ gc) == pytest.approx(0.0, abs=1e-9)
        assert mid.velocity[2] < 0.0
    with pytest.raises(ValueError, match="c_height"):
        GaitConfig(c_height="free").validate()


def test_abort_on_nutation_out_of_bounds_holds_c(c0):
    g = Gait(LARGE, GaitConfig(), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    g.update(_state(1.0, nutation_deg=3.0))
    g.update(_state(1.01, nutation_deg=70.0))
    assert g.phase == "ABORT" and "nutation" in g.reasons[-1]
    # C comes to rest and stays
    a, b = g.sample(1.5), g.sample(5.0)
    assert np.allclose(a.position, b.position) and np.allclose(b.velocity, 0.0)
    assert g.command("reset", 5.0)["ok"] and g.phase == "IDLE"


def test_abort_on_spin_out_of_bounds(c0):
    g = Gait(LARGE, GaitConfig(), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    g.update(_state(0.5, nutation_deg=20.0, phi=math.radians(85.0)))
    assert g.phase == "ABORT" and "spin" in g.reasons[-1]


def test_stale_state_aborts_at_sample_time(c0):
    g = Gait(LARGE, GaitConfig(stale_after=0.25), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    g.update(_state(0.1))
    g.sample(0.3)
    assert g.phase == "TIP_FORWARD"
    g.update(_state(0.3, valid=False))  # an invalid state does not refresh
    g.sample(0.4)
    assert g.phase == "ABORT" and "stale" in g.reasons[-1]


def test_nan_state_is_ignored_and_samples_stay_finite(c0):
    g = Gait(LARGE, GaitConfig(), c0)
    g.update(_state(0.0))
    g.command("start", 0.0)
    bad = _state(0.05)
    bad.q = bad.q.copy()
    bad.q[4] = math.nan
    g.update(bad)
    assert g.phase == "TIP_FORWARD"
    for t in np.linspace(0.0, 3.0, 31):
        s = g.sample(float(t))
        assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.velocity))
        assert np.all(np.isfinite(s.acceleration))


def _kicked(c0, slip_time: float, until: float) -> Gait:
    """A gait whose C is kicked by a huge acceleration with little friction at G (it cannot
    be balanced there), updated until `until` s."""
    g = Gait(LARGE, GaitConfig(friction=0.05, slip_time=slip_time), c0)
    g.update(_state(0.0, nutation_deg=20.0))
    g.command("start", 0.0)
    from planner.trajectory import Move
    g.traj.add(Move(0.0, 0.05, np.array([0.2, 0.0, 0.0])))
    for t in np.arange(0.0, until, 0.005):
        g.update(_state(float(t), nutation_deg=20.0))
    return g


def test_slip_at_g_aborts_after_slip_time(c0):
    g = _kicked(c0, slip_time=0.02, until=0.05)
    assert g.phase == "ABORT" and ("slip" in g.reasons[-1] or "lift-off" in g.reasons[-1])
    if "slip" in g.reasons[-1]:  # the reason says what was judged, the status its peak
        assert "nutation 20.0 deg" in g.reasons[-1] and "planned acceleration" in g.reasons[-1]
        assert g.status()["friction_peak"] > 0.05
    else:
        assert g.status()["friction_peak"] == math.inf


def test_a_slip_shorter_than_slip_time_does_not_abort(c0):
    """The judgement is on the estimate: a stretch of bad judgements shorter than slip_time
    (a noisy estimate) leaves the gait moving; the peak is still reported."""
    g = _kicked(c0, slip_time=0.15, until=0.1)
    assert g.phase == "TIP_FORWARD", g.reasons
    assert g.status()["friction_peak"] > 0.05


def test_config_validation():
    with pytest.raises(ValueError):
        GaitConfig(nutation=95).validate()
    with pytest.raises(ValueError):
        GaitConfig(upright=25, nutation=20).validate()
    with pytest.raises(ValueError):
        GaitConfig(tilt_mode="sideways").validate()
