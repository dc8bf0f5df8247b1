"""Fixtures of the CLI tests: a real zenoh router on a free loopback port, a small run log."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from services import messages as m
from services.bus import BusConfig, open_session
from services.launcher import free_port
from services.mcaplog import McapLog

STEP_M = 0.012   # the log's walk: the object (C, and G's zigzag) moves this far along +y per step
N_STEPS = 8
AMPLITUDE_DEG = 35.0


@pytest.fixture
def router():
    """An embedded zenoh router on 127.0.0.1 at a free port; its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    s = open_session(BusConfig(mode="router", connect=[], listen=[ep]))
    yield ep
    s.close()


@pytest.fixture
def run_log(tmp_path):
    """A run's log as the logger writes it: N_STEPS walking steps of STEP_M along +y (the
    heading the gait holds) at AMPLITUDE_DEG, the sim's truth, one robot's states; its path
    and those figures."""
    path = tmp_path / "run.mcap"
    log = McapLog(path, flush_s=0.0)
    t0 = 1_000_000_000
    for k in range(N_STEPS):
        side = 1 if k % 2 else -1
        rec = {"t": float(k), "step": k, "phase": "WALK", "side": side,
               "extreme": math.radians(AMPLITUDE_DEG) * side, "energy": 0.3, "tilt": 0.02,
               "heading": math.pi / 2, "heading_error": 0.0, "c": [0.0, k * STEP_M, 1.4]}
        log.write_bus("rw/1/gait/event", m.encode(m.GaitEventMsg(
            t_meas=float(k), kind="step", step=k, phase="WALK", data=rec)), t0 + k * 10**8)
    for k in range(40):
        t = 0.2 * k
        y = STEP_M * t  # one step a second; G zigzags 0.15 m either side of its advance
        q = [0.0, y, 0.0, math.radians(20.0), math.radians(AMPLITUDE_DEG) * math.sin(t)]
        g_x = 0.15 * math.cos(math.pi * t)
        log.write_bus("rw/1/sim/truth", m.encode(m.SimTruthMsg(
            t_meas=t, q=q, qd=[0.0] * 5, G=[g_x, y, 0.0], D=[0.0, y, 0.3],
            C=[0.0, y, 1.4])), t0 + 10**9 + k * 10**7)
        log.write_bus("rw/1/robot/arm0/state", m.encode(m.RobotStateMsg(
            t_meas=t, robot_id="arm0", position=[0.0, 0.01 * k, 1.4], velocity=[0.0] * 3,
            sp_seq=k, sp_t_meas=t - 0.004, sp_t_recv=t)), t0 + 10**9 + k * 10**7 + 1)
    log.close()
    return SimpleNamespace(path=path, n_steps=N_STEPS, step_m=STEP_M,
                           amplitude_deg=AMPLITUDE_DEG)
