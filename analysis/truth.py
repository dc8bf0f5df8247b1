"""What a SITL log's ground truth says about a run: the world's rolling invariants and how far
the estimator was from the truth.

Both need the world's truth (`rw/1/sim/truth`), so a field log has neither (None). The
invariants are the world's own accumulators (sim.world.World.invariants): a figure that rests on
a world that slid (slip ratio off 1) or drifted off its constraints does not count.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

SLIP_TOLERANCE = 0.02          # |slip_ratio - 1| beyond this: the world slid
RESIDUAL_TOLERANCE_M = 0.005   # a constraint residual beyond this: its input jumped
STRETCH_TOLERANCE_M = 0.03     # C beyond a held cable's length by more: the world left the cables
LEANING_DEG = 8.0              # the estimator is judged while the true nutation is this or more


def world_invariants(truth: list[dict]) -> dict[str, Any] | None:
    """slip_ratio (the contact point's path on the floor over the arc its rim rolled, since the
    world started), constraint_residual_max (m), velocity_residual_max (m/s), slide_m,
    cable_stretch_max_m (the most the object's C was beyond a held cable's length; 0 without
    cables), and whether they hold (`invariants_ok`); None without truth or from a world that
    predates the invariants."""
    rows = [r for r in truth if "rim_arc_m" in r]
    if not rows:
        return None
    last = max(rows, key=lambda r: r["t_meas"])
    arc = float(last["rim_arc_m"])
    path = float(last["contact_path_m"])
    ratio = path / arc if arc > 0 else math.nan
    res_c = max(float(r.get("constraint_residual_max", 0.0)) for r in rows)
    res_v = max(float(r.get("velocity_residual_max", 0.0)) for r in rows)
    stretch = max(float(r.get("cable_stretch_max_m", 0.0)) for r in rows)
    ok = (not math.isfinite(ratio) or abs(ratio - 1.0) <= SLIP_TOLERANCE) and (
        res_c <= RESIDUAL_TOLERANCE_M) and stretch <= STRETCH_TOLERANCE_M
    return {"slip_ratio": ratio, "contact_path_m": path, "rim_arc_m": arc,
            "constraint_residual_max": res_c, "velocity_residual_max": res_v,
            "slide_m": float(last.get("slide_m", 0.0)), "cable_stretch_max_m": stretch,
            "invariants_ok": bool(ok)}


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def estimator_accuracy(truth: list[dict], states: list[dict]) -> dict[str, Any] | None:
    """The estimator's valid states against the world's truth at the same times, while the
    object leans on its rim (true nutation >= LEANING_DEG): rms error of the spin, nutation and
    precession (deg) and of the contact point G (m, horizontal); None without truth or states.
    Near upright the spin and the precession are one angle and G is anywhere on the base's
    edge, so no estimator can be judged on them there."""
    tr = sorted((r for r in truth if "q" in r), key=lambda r: r["t_meas"])
    st = [r for r in states if r.get("valid", True) and "q" in r]
    if len(tr) < 2 or not st:
        return None
    tt = np.array([r["t_meas"] for r in tr])
    qt = np.array([r["q"] for r in tr], float)
    gt = np.array([r["G"] for r in tr], float)
    ts = np.array([r["t_meas"] for r in st])
    inside = (ts >= tt[0]) & (ts <= tt[-1])
    if not inside.any():
        return None
    ts = ts[inside]
    qs = np.array([r["q"] for r in st], float)[inside]
    gs = np.array([r["G"] for r in st], float)[inside]
    qi = np.column_stack([np.interp(ts, tt, np.unwrap(qt[:, k]) if k == 2 else qt[:, k])
                          for k in range(5)])
    gi = np.column_stack([np.interp(ts, tt, gt[:, k]) for k in range(2)])
    leaning = qi[:, 3] >= math.radians(LEANING_DEG)
    if not leaning.any():
        return None
    qs, qi, gs, gi = qs[leaning], qi[leaning], gs[leaning], gi[leaning]
    e = qs - qi
    e[:, 2] = _wrap(e[:, 2])
    e[:, 4] = _wrap(e[:, 4])

    def rms_deg(k: int) -> float:
        return float(np.degrees(np.sqrt(np.mean(e[:, k] ** 2))))

    return {"samples": int(len(qs)), "rms_phi_deg": rms_deg(4), "rms_theta_deg": rms_deg(3),
            "rms_psi_deg": rms_deg(2),
            "rms_G_m": float(np.sqrt(np.mean(np.sum((gs[:, :2] - gi) ** 2, axis=1))))}
