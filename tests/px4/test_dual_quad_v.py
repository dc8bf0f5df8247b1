"""The dual-quad V of the field file at the paper's widest angle (Fig. 13(c), cables 120 deg
apart), walked by the offline harness (bench/bench_px4_walk.py: the world, the vehicles' PX4
loops, the planner, without processes): its WALK tilts must not carry C toward G.

With the model's WALK direction at nutation 55 (58 deg off y_g toward G) every tilt moved C
~15 cm toward G and the nutation sagged to 44 deg within 20 WALK steps in this harness; in SITL
the V then lost the object in 6 of 9 runs. The field file tilts along y_g."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT / "docker" / "config" / "field-dual-quad-cable.toml"


def test_the_120_deg_v_walks_with_its_nutation_held(tmp_path: Path) -> None:
    dep = tomllib.loads(FIELD.read_text())
    dep["deployment"].setdefault("team", {})["angle_deg"] = 120.0
    cfg = tmp_path / "v120.toml"
    cfg.write_text(tomli_w.dumps(dep))
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_px4_walk.py"), "--config",
                        str(cfg), "--duration", "60", "--json"], cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert not res["fell"] and res["abort_reason"] is None, res["abort_reason"]
    assert res["slip_ratio"] == pytest.approx(1.0, abs=1e-4)
    assert res["steps"] >= 30, res["steps"]
    assert abs(res["amplitude_deg_mean"] - 34.0) < 2.0, res["amplitude_deg_mean"]
    lo, hi = res["nutation_walk_deg"]
    target = dep["gait"]["nutation"]
    assert target - 3.0 < lo and hi < target + 5.0, (lo, hi)  # the model's tilts: 43.6 deg
    assert res["forward_per_step_m"] > 0.004, res["forward_per_step_m"]
