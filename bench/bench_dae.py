"""Speed of the augmented system (3): fixed-step RK4 with projection at 1 kHz.

Figures (each measured after warming up the JIT, in one process):
- realtime_factor_1khz: one object (large-steel, passive rocking), `dae.rk4_run` at dt = 1 ms,
  simulated seconds per wall second (target >= 100 on one core);
- realtime_factor_1khz_driver: the same through `integrate.run_fixed` (reference arrays built in
  chunks, trajectory recorded), the way the simulators call it;
- batch_object_steps_per_s: N = 1000 objects stepped together by `dae.rk4_batch` (target >= 1e6;
  numba threads as configured, `numba_threads` says how many);
- numpy_realtime_factor and speedup_vs_numpy: a plain numpy RK4 on `dae.solve_dense` (a dense
  9x9 solve per stage, no compiled code) for a few hundred steps, as the baseline;
- the same figures per CPU-second of this process (`..._per_cpu_s`), and the load average: on a
  machine shared with other jobs the wall figures drop, the CPU ones much less.

    python bench/bench_dae.py --json [--seconds 20] [--batch 1000]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numba  # noqa: E402

from dynamics import dae, integrate  # noqa: E402
from dynamics.object import PRESETS  # noqa: E402
from dynamics.period import release_state  # noqa: E402

DT = 1e-3


CPU: dict[str, float] = {}   # smallest process CPU time of the last `_best` per label


def _best(fn, repeats: int = 3, label: str = "") -> float:
    """Smallest wall time of `repeats` calls (the machine is shared); the smallest CPU time of
    the process (all threads) goes to CPU[label]."""
    best = math.inf
    cpu = math.inf
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    if label:
        CPU[label] = cpu
    return best


def single(seconds: float) -> tuple[float, float]:
    obj = PRESETS["large-steel"]
    y0 = release_state(obj, math.radians(20), math.radians(20))
    p = np.array(obj.params)
    n = int(round(seconds / DT))
    refs = integrate.refs_for(obj, y0, None, 0.0, DT, n)
    empty_t, empty_l, empty_s = np.empty((0, 10)), np.empty((0, 4)), np.empty(0)
    fext = np.zeros(3)
    dae.rk4_run(y0.copy(), p, refs[:10], fext, 0.0, DT, empty_t, empty_l, empty_s)   # warm up

    def kernel() -> None:
        dae.rk4_run(y0.copy(), p, refs, fext, 0.0, DT, empty_t, empty_l, empty_s)

    def driver() -> None:
        integrate.run_fixed(obj, y0, DT, n)

    return seconds / _best(kernel, label="single"), seconds / _best(driver)


def batch(n_obj: int, n_steps: int) -> float:
    rng = np.random.default_rng(0)
    objs = list(PRESETS.values())
    Y = np.empty((n_obj, 10))
    P = np.empty((n_obj, 6))
    R = np.empty((n_obj, 6))
    for i in range(n_obj):
        obj = objs[i % len(objs)]
        y = release_state(obj, math.radians(rng.uniform(15, 30)), math.radians(rng.uniform(5, 30)))
        Y[i] = y
        P[i] = obj.params
        R[i] = integrate.held_ref(obj, y)
    cs = np.zeros(n_obj)
    dae.rk4_batch(Y.copy(), P, R, cs, DT, 2)   # warm up
    wall = _best(lambda: dae.rk4_batch(Y.copy(), P, R, cs, DT, n_steps), label="batch")
    return n_obj * n_steps / wall


def numpy_reference(n_steps: int) -> float:
    """Plain numpy RK4 of (3) via the dense solve; simulated s per wall s."""
    obj = PRESETS["large-steel"]
    y = release_state(obj, math.radians(20), math.radians(20))
    ref = integrate.held_ref(obj, y)

    def f(yy: np.ndarray) -> np.ndarray:
        qdd, _ = dae.solve_dense(yy, obj.params, ref)
        return np.concatenate([yy[5:], qdd])

    def run() -> None:
        yy = y.copy()
        for _ in range(n_steps):
            k1 = f(yy)
            k2 = f(yy + 0.5 * DT * k1)
            k3 = f(yy + 0.5 * DT * k2)
            k4 = f(yy + DT * k3)
            yy = yy + DT / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    return n_steps * DT / _best(run, repeats=2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (single)")
    ap.add_argument("--batch", type=int, default=1000, help="objects in the batch")
    ap.add_argument("--batch-steps", type=int, default=1000, help="steps of the batch")
    ap.add_argument("--numpy-steps", type=int, default=300, help="steps of the numpy baseline")
    a = ap.parse_args()
    if a.seconds <= 0 or a.batch <= 0 or a.batch_steps <= 0 or a.numpy_steps <= 0:
        print("bench/bench_dae.py: error: --seconds, --batch, --batch-steps and --numpy-steps "
              "must be > 0", file=sys.stderr)
        return 2
    rt, rt_driver = single(a.seconds)
    bsteps = batch(a.batch, a.batch_steps)
    rt_np = numpy_reference(a.numpy_steps)
    out = {
        "realtime_factor_1khz": rt,
        "batch_object_steps_per_s": bsteps,
        "realtime_factor_1khz_driver": rt_driver,
        "numpy_realtime_factor": rt_np,
        "speedup_vs_numpy": rt / rt_np,
        "numba_threads": numba.get_num_threads(),
        # per CPU-second figures: what a dedicated core would give on a loaded, shared machine
        "realtime_factor_1khz_per_cpu_s": a.seconds / CPU["single"],
        "batch_object_steps_per_cpu_s": a.batch * a.batch_steps / CPU["batch"],
        "load_average_1min": os.getloadavg()[0],
        "batch_objects": a.batch,
        "targets": {"realtime_factor_1khz": 100.0, "batch_object_steps_per_s": 1e6},
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
