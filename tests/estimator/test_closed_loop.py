"""The gait closed through the estimator on emulated sensors (sim.estimated observer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.closedloop import ClosedLoopSim, SimConfig
from sim.estimated import make_estimated_observer


def _walk(obj, steps: int, mode: str = "fused", seed: int = 1):
    obs = make_estimated_observer(obj, seed=seed, mode=mode)
    errs: list[tuple[float, float, float]] = []

    def observer(t, y):
        st = obs(t, y)
        # phi and psi share an axis near upright: compare once tipped (theta > 10 deg)
        if st.valid and y[3] > math.radians(10.0):
            errs.append((st.q[4] - y[4], st.q[3] - y[3], st.qd[4] - y[9]))
        return st

    sim = ClosedLoopSim(obj, sim_config=SimConfig(seed=seed), observer=observer)
    res = sim.run(steps)
    return res, obs, np.array(errs)


@pytest.mark.parametrize("mode", ["fused", "imu_only"])
def test_gait_walks_through_the_estimator(obj, mode):
    res, obs, e = _walk(obj, 6, mode)
    s = res.summary
    assert not s["fell"] and s["final_phase"] == "IDLE"
    assert s["steps"] == 6
    assert s["net_forward_m"] > 0.02
    assert s["energy_error_rel_rms"] < 0.1
    c = obs.estimator.counters
    assert c["imu"] > 500 and c["control_point"] > 500
    assert c.get("mocap", 0) == (0 if mode == "imu_only" else c["mocap"]) and \
        (mode == "imu_only" or c["mocap"] > 500)
    rms = np.degrees(np.sqrt(np.mean(e**2, axis=0)))
    assert rms[0] < (0.5 if mode == "fused" else 1.0)  # phi
    assert rms[2] < 3.0                                 # phi_dot


@pytest.mark.slow
def test_300_steps_of_large_steel_through_the_estimator(obj):
    res, obs, e = _walk(obj, 300)
    s = res.summary
    assert not s["fell"] and s["steps"] == 300
    assert s["energy_error_rel_rms"] < 0.1
    assert math.degrees(float(np.sqrt(np.mean(e[:, 0] ** 2)))) < 0.5
