"""`rockwalk simulate --estimator` closes the gait through the estimator on emulated sensors."""

from __future__ import annotations

import json

from cli.main import main


def test_simulate_walks_through_the_estimator(capsys):
    rc = main(["simulate", "--steps", "12", "--estimator", "--seed", "3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fell"] is False
    assert out["steps"] == 12
    assert "WALK" in out["phases"] and out["phases"][-1] == "IDLE"
    assert abs(out["amplitude_deg_mean"] - 40.0) < 3.0
    assert out["forward_per_step_m"] > 0.003


def test_simulate_rejects_an_unknown_estimator_mode(capsys):
    try:
        main(["simulate", "--estimator", "kalman"])
    except SystemExit as e:
        assert e.code == 2
    assert "invalid choice" in capsys.readouterr().err
