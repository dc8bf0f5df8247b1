"""The stride of a real closed-loop run (`rockwalk simulate`): it is the net displacement of the
contact point G, and `rockwalk report` gives the same figures from a log of the same run."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from analysis.report import analyse
from dynamics.object import PRESETS
from planner.gait import GaitConfig
from services import messages as m
from services.mcaplog import McapLog
from sim.closedloop import ClosedLoopSim, SimConfig


@pytest.fixture(scope="module")
def run():
    sim = ClosedLoopSim(PRESETS["large-steel"], GaitConfig(nutation=20.0), SimConfig())
    res = sim.run(16, guidance={"heading": 90.0})
    return sim, res


def test_the_stride_is_the_net_displacement_of_g(run) -> None:
    sim, res = run
    s = res.summary
    ends = np.array([st.t for st in sim.gait.steps if st.phase == "WALK"])
    assert s["steps"] == len(ends) == 16 and s["commanded_heading_deg"] == 90.0

    def mean_g(a: float, b: float) -> np.ndarray:  # G sampled at the state rate, evenly
        sel = (res.t >= a) & (res.t <= b)
        return res.g[sel, :2].mean(axis=0)

    d = mean_g(ends[-3], ends[-1]) - mean_g(ends[0], ends[2])
    assert s["net_forward_m"] == pytest.approx(d[1], abs=1e-3)  # along +y, the command
    assert s["net_forward_m"] > 0.1
    # the zigzag's vertices (G at the ends of step), midway between neighbours: the same walk
    k = np.clip(np.searchsorted(res.t, ends), 0, len(res.t) - 1)
    mid = 0.5 * (res.g[k[1:], :2] + res.g[k[:-1], :2])
    per_step = (mid[-1] - mid[0])[1] / (len(mid) - 1)
    assert s["forward_per_step_m"] == pytest.approx(per_step, rel=0.15)
    travel = math.degrees(math.atan2(*(mid[-1] - mid[0])[::-1]))
    assert s["travel_heading_deg"] == pytest.approx(travel, abs=5.0)
    assert s["heading_error_deg"] == pytest.approx(s["travel_heading_deg"] - 90.0, abs=1e-9)
    assert abs(s["path_turn_deg"]) < 10.0


def test_report_and_simulate_measure_the_same_run_alike(run, tmp_path) -> None:
    """The run written as a SITL log (truth, the planner's step events and status) reads back
    to the same stride: one function, the same inputs."""
    sim, res = run
    p = tmp_path / "run.mcap"
    log = McapLog(p, flush_s=0.0)
    ns = 1_000_000_000
    for i, (t, y, g) in enumerate(zip(res.t, res.y, res.g, strict=True)):
        log.write_bus("rw/1/sim/truth", m.encode(m.SimTruthMsg(
            t_meas=float(t), q=y[:5].tolist(), qd=y[5:].tolist(), G=g.tolist(),
            D=[0.0, 0.0, 0.3], C=res.c[i].tolist())), ns + i)
    for j, st in enumerate(sim.gait.steps):
        data = dataclasses.asdict(st)
        for k in ("c", "g"):
            data[k] = [float(v) for v in data[k]]
        log.write_bus("rw/1/gait/event", m.encode(m.GaitEventMsg(
            t_meas=st.t, kind="step", step=st.step, phase=st.phase, data=data)),
            ns + len(res.t) + j)
    status = sim.gait.status()
    status["guidance"] = {k: (list(v) if isinstance(v, tuple) else v)
                          for k, v in status["guidance"].items()}
    log.write_bus("rw/1/gait/status", m.encode(m.GaitStatusMsg(
        t_meas=float(res.t[-1]), phase=sim.gait.phase, data=status)), ns + 10 ** 8)
    log.close()
    r = analyse(p)
    s = res.summary
    for k in ("steps", "net_forward_m", "forward_per_step_m", "travel_heading_deg",
              "heading_error_deg", "path_turn_deg"):
        assert r[k] == pytest.approx(s[k], rel=1e-9, abs=1e-12), k
    assert r["outcome"] == "walked", r["outcome_reason"]
