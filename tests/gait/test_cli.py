"""`rockwalk simulate` and `rockwalk table` from the command line: one JSON object with the
documented keys, one-line errors with exit status 2."""

from __future__ import annotations

import json

import pytest

from cli.main import main

KEYS = {"steps", "net_forward_m", "forward_per_step_m", "travel_heading_deg",
        "heading_error_deg", "path_turn_deg", "speed_m_s", "amplitude_deg_mean",
        "amplitude_deg_std", "energy_error_rel_rms", "heading_error_deg_max", "fell", "phases",
        "realtime_factor"}


def test_simulate_json_round_trip(capsys, tmp_path):
    rc = main(["simulate", "--object", "large-steel", "--nutation", "20", "--amplitude", "40",
               "--steps", "4", "--heading", "90", "--plots", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out)
    assert out["steps"] == 4 and out["fell"] is False
    # four WALK steps: one step between the swing pairs, measured along the commanded heading
    assert out["heading_error_deg"] == pytest.approx(out["travel_heading_deg"] - 90.0)
    assert out["phases"] == ["IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE", "IDLE"]
    assert abs(out["amplitude_deg_mean"] - 40.0) < 2.0
    assert out["realtime_factor"] > 1.0
    assert sorted(p.split("/")[-1] for p in out["plots"]) == ["path.png", "steps.png",
                                                              "time.png"]
    assert all((tmp_path / n).stat().st_size > 1000 for n in ("path.png", "time.png"))


@pytest.mark.parametrize("argv,msg", [
    (["--steps", "0"], "--steps"),
    (["--nutation", "95"], "--nutation"),
    (["--loss", "1.5"], "--loss"),
    (["--object", "granite-moai"], "unknown object"),
    (["--waypoint", "1;2"], "X,Y"),
    (["--circle", "-0.6"], "--circle"),
    (["--latency-ms", "-5"], "--latency-ms"),
])
def test_simulate_bad_input_is_a_one_line_error(capsys, argv, msg):
    rc = main(["simulate", *argv, "--json"])
    err = capsys.readouterr().err
    assert rc == 2
    assert msg in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_table_json_rows_next_to_paper(capsys):
    rc = main(["table", "--steps", "6", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert len(rows) == 10
    large20 = next(r for r in rows if r["object"] == "large-steel" and r["nutation_deg"] == 20)
    assert large20["paper_forward_per_step_cm"] == 1.07
    assert not any(r["fell"] for r in rows)
    assert large20["sim_forward_per_step_cm"] > 0.5


def test_simulate_a_deployment_walks_its_own_gait(capsys):
    """`simulate --config FILE`: the deployment's setting, object, [gait] and team (here the
    single-arm field file: 25 deg along y_g) in closed loop, as SITL runs it with the world."""
    from services.config import load_deployment
    from services.sitl import field_file

    cfg = field_file("single-arm-caging")
    gait = load_deployment(cfg).gait_config()
    assert main(["simulate", "--config", str(cfg), "--steps", "6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 6 and not out["fell"]
    assert out["amplitude_deg_mean"] == pytest.approx(gait.amplitude, abs=2.0)
    assert out["slip_ratio"] == pytest.approx(1.0, abs=1e-6)
    # an option the file decides is refused, not silently overridden
    assert main(["simulate", "--config", str(cfg), "--amplitude", "40"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--amplitude from the deployment file" in err
