"""The estimator converges on what the bridge decodes from the cross-process CAN link under 20 %
frame loss, garbage, wrong IDs, truncated frames and a sender reset, with the bridge's host
time base (the field path: node clock mapped onto the monotonic clock)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("estimator.filter", reason="the estimator has not landed")

from dynamics.object import load_object  # noqa: E402
from estimator.filter import EstimatorConfig, ObjectEstimator  # noqa: E402
from sim.sensors import ImuSpec, scripted_walk  # noqa: E402

from .test_cross_process import Run, assert_bit_exact, recorded  # noqa: E402

DURATION = 7.0


def test_estimator_converges_on_bridge_output_with_faults(tmp_path: Path) -> None:
    rec = tmp_path / "sent.jsonl"
    run = Run(["--transport", "socketcand", "--port", "0", "--truth", "walk", "--object",
               "large-steel", "--nutation", "20", "--amplitude", "22", "--duration",
               str(DURATION), "--loss", "0.2", "--garbage", "0.2", "--wrong-id", "0.2",
               "--truncate", "0.02", "--reset-at", "3.5", "--seed", "7"], record=rec,
              time_base="host")
    truth = scripted_walk(load_object("large-steel"), DURATION + 0.1,
                          nutation=math.radians(20), amplitude=math.radians(22))
    run.wait(timeout=120)
    h = run.close()
    sent = recorded(rec)
    assert_bit_exact(run.samples, sent)
    assert h["sender_resets"] == 1 and h["samples_missed"] > 0.4 * len(sent)
    t = np.array([s.t for s in run.samples])
    assert np.all(np.diff(t) > 0)     # host time goes on through the sender reset

    obj = load_object("large-steel")
    spec = ImuSpec()
    est = ObjectEstimator(obj, EstimatorConfig(imu_mount=tuple(spec.mount),
                                               imu_yaw_offset=spec.yaw_offset))
    by_key = {(r["seq"], r["t_us"]): r for r in sent}
    e_th, e_phi = [], []
    for k, s in enumerate(run.samples):
        t_sim = by_key[(s.seq, s.t_us)]["t"]
        i = int(round(t_sim / 0.001))
        est.push_control_point(s.t, truth.c[i])       # C as the robot state reports it
        est.push_imu(s)
        if k % 3 == 0 and t_sim > 2.0:
            st = est.state(s.t)
            e_th.append(st.q[3] - truth.y[i, 3])
            e_phi.append(st.q[4] - truth.y[i, 4])
    rms_th = math.degrees(float(np.sqrt(np.mean(np.square(e_th)))))
    rms_phi = math.degrees(float(np.sqrt(np.mean(np.square(e_phi)))))
    amp = math.degrees(float(np.max(np.abs(truth.y[2000:, 4]))))
    print(f"rms theta {rms_th:.3f} deg, rms phi {rms_phi:.3f} deg of {amp:.1f} deg, "
          f"{len(run.samples)} of {len(sent)} samples decoded")
    assert len(e_th) > 50
    # nutation and spin tracked to a small fraction of the rocking amplitude
    assert rms_th < 0.5 and rms_phi < 0.15 * amp, (rms_th, rms_phi, amp, est.counters)
