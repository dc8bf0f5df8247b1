"""analysis/truth.py: the world's rolling invariants and the estimator's error from a log's
ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.truth import estimator_accuracy, world_invariants


def _truth(n: int = 200, slide: float = 0.0) -> list[dict]:
    rows = []
    for k in range(n):
        t = 0.01 * k
        phi = 0.3 * math.sin(2.0 * t)
        rows.append({"t_meas": t, "q": [0.0, 0.0, 0.1 * t, 0.35, phi],
                     "G": [0.1 * t, 0.0, 0.0], "rim_arc_m": 0.35 * t,
                     "contact_path_m": (0.35 + slide) * t, "constraint_residual_max": 1e-6,
                     "velocity_residual_max": 1e-4, "slide_m": slide * t})
    return rows


def test_the_invariants_of_a_rolling_world_hold_and_a_sliding_one_is_caught():
    ok = world_invariants(_truth())
    assert ok["slip_ratio"] == pytest.approx(1.0) and ok["invariants_ok"]
    slid = world_invariants(_truth(slide=0.35 * 0.23))   # 23 % farther than it rolled
    assert slid["slip_ratio"] == pytest.approx(1.23) and not slid["invariants_ok"]
    assert world_invariants([{"t_meas": 0.0, "q": [0] * 5}]) is None   # no invariants logged


def test_a_world_whose_c_left_its_cables_is_caught():
    rows = _truth()
    assert world_invariants(rows)["cable_stretch_max_m"] == 0.0   # a world without cables
    rows[50]["cable_stretch_max_m"] = 0.004   # within a cable's give: holds
    assert world_invariants(rows)["invariants_ok"]
    rows[120]["cable_stretch_max_m"] = 0.125  # C 12.5 cm beyond a 1 m cable
    inv = world_invariants(rows)
    assert inv["cable_stretch_max_m"] == pytest.approx(0.125) and not inv["invariants_ok"]


def test_the_estimators_error_is_measured_against_the_truth_at_its_own_times():
    tr = _truth()
    rng = np.random.default_rng(0)
    st = []
    for r in tr[5:-5:2]:
        q = list(r["q"])
        q[4] += math.radians(0.5) * rng.standard_normal()
        st.append({"t_meas": r["t_meas"] + 0.003, "q": q, "G": [r["G"][0] + 0.002, 0.0, 0.0],
                   "valid": True})
    st.append({"t_meas": 0.5, "q": [9.0] * 5, "G": [9.0] * 3, "valid": False})  # ignored
    acc = estimator_accuracy(tr, st)
    assert acc["samples"] == len(st) - 1
    assert acc["rms_phi_deg"] == pytest.approx(0.5, rel=0.25)
    assert acc["rms_theta_deg"] < 1e-9
    assert acc["rms_psi_deg"] == pytest.approx(math.degrees(0.1 * 0.003), rel=0.05)  # 3 ms late
    assert acc["rms_G_m"] == pytest.approx(0.002, abs=3e-4)
    assert estimator_accuracy([], st) is None


def test_the_estimator_is_judged_while_the_object_leans_only():
    """Near upright the spin and the precession are one angle and G is anywhere on the base's
    edge: an estimate that splits the angle otherwise there is not an error."""
    tr = _truth()
    for r in tr[100:]:
        r["q"][3] = math.radians(2.0)              # stood up
    st = []
    for r in tr[5:-5:2]:
        q = list(r["q"])
        if r["q"][3] < 0.1:
            q[2] += 1.0
            q[4] -= 1.0                            # the same psi + phi, split another way
        st.append({"t_meas": r["t_meas"], "q": q, "G": list(r["G"]), "valid": True})
    acc = estimator_accuracy(tr, st)
    assert acc["samples"] == len([r for r in tr[5:100:2]])
    assert acc["rms_phi_deg"] < 1e-6 and acc["rms_psi_deg"] < 1e-6
    for r in tr:
        r["q"][3] = math.radians(2.0)
    assert estimator_accuracy(tr, st) is None     # never leaning: nothing to judge
