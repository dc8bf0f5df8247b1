"""Accuracy and speed of the object estimator against the DAE truth.

A scripted rock-and-walk of large-steel (sim.sensors.scripted_walk: 1 kHz RK4 of the DAE,
tilts of C at every end of step, spin damping) is sampled by the sensor models: a BNO055-class
IMU (100 Hz, noise, bias, bias drift, correlated orientation error, latency), mocap (240 Hz,
0.5 mm / 0.2 deg, 12 ms latency, 10 % frame loss, one 0.5 s dropout) and C from the robot state.
The estimator runs fused, IMU-only and mocap-only; the state is read at 200 Hz.

Figures (after a 2 s settling time): RMS errors of phi, theta, psi and phi_dot; RMS of the
oscillation energy error relative to the mean oscillation energy (E itself includes m g z and a
relative error of it would say nothing); RMS horizontal error of G; the largest G error inside
the dropout (at its end); the mean timing error of the step events (end and middle of step)
against the events of the truth; updates/s = samples pushed per second of wall time spent in the
estimator (push + state calls; CPU time of this single-threaded process).

    python bench/bench_estimator.py --json [--duration 20] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynamics import kinematics  # noqa: E402
from dynamics.energy import oscillation_energy  # noqa: E402
from dynamics.object import PRESETS, ObjectModel  # noqa: E402
from sim.estimated import EstimatedObserver, rotation_error_deg  # noqa: E402,F401
from sim.sensors import MocapSpec, Truth, scripted_walk  # noqa: E402

READ_EVERY = 5  # truth steps (1 kHz) between state reads: 200 Hz


def event_timing_ms(truth_events: list[dict], est_events: list[dict], t_min: float) -> float:
    """Mean |t_est - t_true| (ms) of the truth's events matched to the nearest estimated event
    of the same kind (within 0.2 s; an unmatched truth event counts 200 ms)."""
    errs = []
    for ev in truth_events:
        if ev["t"] < t_min:
            continue
        cands = [e["t"] for e in est_events if e["kind"] == ev["kind"]]
        d = min((abs(c - ev["t"]) for c in cands), default=0.2)
        errs.append(min(d, 0.2))
    return 1000.0 * float(np.mean(errs)) if errs else float("nan")


def evaluate(obj: ObjectModel, truth: Truth, mode: str, seed: int,
             dropout: tuple[float, float] | None, settle: float = 2.0) -> dict:
    """Run one estimator over the truth and return its figures."""
    mocap = MocapSpec(dropouts=[dropout] if dropout else [])
    obs = EstimatedObserver(obj, seed=seed, mode=mode, mocap=mocap)
    est = obs.estimator
    # the sensors first, so that the estimator alone is timed (one clock read per run)
    delivered = [obs.sample(float(t), y) for t, y in zip(truth.t, truth.y, strict=True)]
    n_in = sum(len(s) for s in delivered)
    rows = []
    w0 = time.process_time()
    for k, samples in enumerate(delivered):
        obs.feed(samples)
        if k % READ_EVERY == 0:
            rows.append((k, est.state(float(truth.t[k]))))
    wall = time.process_time() - w0
    e_phi, e_th, e_psi, e_pd, e_en, e_g, en_true, g_drop = [], [], [], [], [], [], [], []
    for k, st in rows:
        t = float(truth.t[k])
        if t < settle:
            continue
        y = truth.y[k]
        e_phi.append(st.q[4] - y[4])
        e_th.append(st.q[3] - y[3])
        e_psi.append(math.remainder(st.q[2] - y[2], 2 * math.pi))
        e_pd.append(st.qd[4] - y[9])
        eo = oscillation_energy(obj, y[:5], y[5:])
        en_true.append(eo)
        e_en.append(st.energy_osc - eo)
        g = kinematics.points(obj, y[:5])["G"]
        dg = float(np.hypot(*(st.G[:2] - g[:2])))
        e_g.append(dg)
        if dropout and dropout[0] <= t <= dropout[1] + 0.005:
            g_drop.append(dg)

    def rms(v: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(v))))

    return {
        "rms_phi_deg": math.degrees(rms(e_phi)),
        "rms_theta_deg": math.degrees(rms(e_th)),
        "rms_psi_deg": math.degrees(rms(e_psi)),
        "rms_phidot_deg_s": math.degrees(rms(e_pd)),
        "rms_energy_rel": rms(e_en) / float(np.mean(en_true)),
        "rms_G_m": rms(e_g),
        "max_G_dropout_m": max(g_drop) if g_drop else float("nan"),
        "event_timing_ms": event_timing_ms(truth.events, est.events, settle),
        "updates_per_s": n_in / wall if wall > 0 else float("nan"),
        "counters": dict(sorted(est.counters.items())),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--object", default="large-steel", choices=sorted(PRESETS))
    a = ap.parse_args(argv)
    obj = PRESETS[a.object]
    truth = scripted_walk(obj, a.duration)
    for mode in ("fused", "imu_only", "mocap_only"):  # compile / load the kernels first
        evaluate(obj, scripted_walk(obj, 0.3), mode, a.seed, None, settle=0.0)
    dropout = (0.5 * a.duration, 0.5 * a.duration + 0.5)
    fused = evaluate(obj, truth, "fused", a.seed, dropout)
    out = dict(fused)
    out["imu_only"] = evaluate(obj, truth, "imu_only", a.seed, dropout)
    out["mocap_only"] = evaluate(obj, truth, "mocap_only", a.seed, dropout)
    out["setup"] = {"object": obj.name, "duration_s": a.duration, "dropout_s": list(dropout),
                    "steps": sum(1 for e in truth.events if e["kind"] == "end"),
                    "c_spin": truth.c_spin}
    if a.json:
        print(json.dumps(out))
    else:
        for key in ("fused", "imu_only", "mocap_only"):
            r = fused if key == "fused" else out[key]
            print(key, {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
