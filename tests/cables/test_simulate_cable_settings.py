"""`rockwalk simulate` walks the cable settings with cable-derived robot targets: the paper's
dual-quad V (Fig. 13: nutation 55 deg, amplitude 34 deg) and the obtuse dual-arm V (Fig. 12)."""

from __future__ import annotations

import json

import pytest

from cli.main import main


@pytest.mark.parametrize("setting,nutation,amplitude", [
    ("dual-quad-cable", 55.0, 34.0),
    ("dual-arm-cable", 29.8, 40.0),
])
def test_cable_setting_walks(capsys, setting: str, nutation: float, amplitude: float):
    rc = main(["simulate", "--setting", setting, "--nutation", str(nutation), "--amplitude",
               str(amplitude), "--steps", "15", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fell"] is False, out.get("reasons")
    assert out["robots"] == 2
    assert out["phases"] == ["IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE", "IDLE"]
    assert abs(out["amplitude_deg_mean"] - amplitude) < 2.0
    assert out["forward_per_step_m"] > 0.003
    # the cables carry a real load, inside the robots' limits (quad 9 N, arm 98 N)
    assert 0.1 < out["tension_max_n"] < (9.0 if "quad" in setting else 98.0)
    assert out["slack_fraction"] < 0.25
