"""The foundation subcommands: --json round trips in-process, bad input exits 2 with one line."""

from __future__ import annotations

import json
import math

import pytest

from cli.main import main
from dynamics import period
from dynamics.object import PRESETS


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _json(capsys, *argv):
    rc, out, err = _run(capsys, *argv, "--json")
    assert rc == 0, err
    assert out.count("\n") == 1
    return json.loads(out)


def test_period(capsys):
    d = _json(capsys, "period", "--object", "moai", "--nutation", "15", "--amplitude", "15")
    q = _json(capsys, "period", "--object", "moai", "--nutation", "15", "--amplitude", "15",
              "--method", "quadrature")
    assert d["period_s"] == pytest.approx(q["period_s"], rel=1e-4)
    assert q["period_s"] == pytest.approx(
        period.period_quadrature(PRESETS["moai"], math.radians(15), math.radians(15)))


def test_step(capsys):
    d = _json(capsys, "step", "--object", "large-steel", "--nutation", "20", "--amplitude", "30")
    assert set(d) >= {"arc_length_m", "chord_m", "heading_change_deg", "annulus_inner_m",
                      "annulus_outer_m"}
    assert d["arc_length_m"] == pytest.approx(2 * 0.35 * math.radians(30), rel=1e-9)
    assert d["annulus_inner_m"] < d["annulus_outer_m"]


def test_check_and_predict(capsys, tmp_path):
    d = _json(capsys, "check", "--object", "small-steel", "--nutation", "25")
    assert d["oscillates"] is True and d["reason"]
    p = tmp_path / "tall.toml"
    p.write_text('name = "tall"\nmass = 1.0\nradius = 0.1\napex_height = 1.5\n'
                 "x_cm = 0.05\nz_cm = 1.2\n")
    d = _json(capsys, "check", "--object", str(p), "--nutation", "30")
    assert d["oscillates"] is False and "V''(0)" in d["reason"]
    d = _json(capsys, "predict", "--object", "moai", "--nutation", "15", "--amplitude", "20",
              "--loss", "0.15")
    assert set(d) >= {"forward_per_step_m", "speed_m_s", "period_s", "tilt_m"}
    assert d["speed_m_s"] == pytest.approx(d["forward_per_step_m"] / (d["period_s"] / 2))


def test_passive(capsys, tmp_path):
    d = _json(capsys, "passive", "--object", "small-steel", "--nutation", "20", "--amplitude",
              "15", "--periods", "2", "--plots", str(tmp_path / "plots"))
    for fig in (d, d["fixed_step"]):
        assert set(fig) >= {"period_s", "energy_drift_rel", "constraint_residual_max",
                            "c_drift_m", "realtime_factor"}
        assert fig["energy_drift_rel"] < 1e-6 and fig["c_drift_m"] < 1e-10
    assert d["period_s"] == pytest.approx(d["fixed_step"]["period_s"], rel=1e-5)
    for f in d["plots"]:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_tables_without_json(capsys):
    rc, out, _ = _run(capsys, "step", "--object", "moai", "--nutation", "15", "--amplitude", "10")
    assert rc == 0 and "chord_m" in out and not out.lstrip().startswith("{")


@pytest.mark.parametrize("argv,msg", [
    (["period", "--object", "nope", "--nutation", "15", "--amplitude", "10"], "presets"),
    (["period", "--object", "moai", "--nutation", "95", "--amplitude", "10"], "(0, 90)"),
    (["step", "--object", "moai", "--nutation", "15", "--amplitude", "0"], "(0, 180)"),
    (["period", "--object", "large-steel", "--nutation", "80", "--amplitude", "90"],
     "past vertical"),
    (["predict", "--object", "moai", "--nutation", "15", "--amplitude", "20", "--loss", "2"],
     "--loss"),
    (["passive", "--object", "moai", "--nutation", "15", "--amplitude", "20", "--periods",
      "-1"], "--periods"),
    (["check", "--object", "/no/such.toml", "--nutation", "15"], "does not exist"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, msg):
    rc, out, err = _run(capsys, *argv, "--json")
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1 and msg in err and "Traceback" not in err
