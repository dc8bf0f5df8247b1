"""`rockwalk cables`: one JSON object with the issue's keys, clean one-line errors."""

from __future__ import annotations

import json
import math

import numpy as np

from cli.main import main


def run(capsys, *argv):
    rc = main(["cables", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_dual_quad_json_balances_the_force(capsys):
    rc, out, _ = run(capsys, "--setting", "dual-quad-cable", "--object", "large-steel",
                     "--nutation", "55", "--angle", "120", "--lengths", "1.05,1.10", "--json")
    assert rc == 0
    d = json.loads(out)
    assert set(d) >= {"c", "robots", "min_tension_n", "internal_force_n", "residual_n"}
    assert d["c"][2] == math.cos(math.radians(55)) * 1.5 or abs(
        d["c"][2] - 1.5 * math.cos(math.radians(55))) < 1e-12
    assert [r["id"] for r in d["robots"]] == ["quad0", "quad1"]
    c = np.array(d["c"])
    for r, length in zip(d["robots"], (1.05, 1.10), strict=True):
        assert abs(np.linalg.norm(np.array(r["position"]) - c) - length) < 1e-12
        assert 0.1 <= r["tension_n"] <= 9.0
    assert d["residual_n"] < 1e-12 and d["min_tension_n"] > 0.1
    assert abs(d["angles_between_cables_deg"][0] - 120.0) < 1e-9


def test_tetrahedron_and_table(capsys):
    rc, out, _ = run(capsys, "--nutation", "55", "--angle", "100", "--lengths", "1.0",
                     "--robots", "3", "--json")
    assert rc == 0
    d = json.loads(out)
    assert len(d["robots"]) == 3 and d["residual_n"] < 1e-10
    assert np.ptp(d["angles_between_cables_deg"]) < 1e-9
    rc, out, _ = run(capsys, "--setting", "dual-arm-cable", "--nutation", "46.4", "--angle",
                     "76.8")
    assert rc == 0 and "arm0" in out and "internal_force_n" in out


def test_errors_are_one_line(capsys):
    for argv, msg in [(["--robots", "0"], "--robots: must be in [1, 16]"),
                      (["--robots", "3", "--lengths", "1.0,1.1"], "give 1 or 3"),
                      (["--lengths=1.0,-2"], "--lengths: expected numbers > 0"),
                      (["--angle", "178"], "too flat"),
                      (["--setting", "single-arm-caging", "--nutation", "95"], "nutation"),
                      (["--object", "nonesuch"], "unknown object")]:
        rc, out, err = run(capsys, *argv, "--json")
        assert rc == 2 and out == ""
        assert msg in err and err.count("\n") == 1, (argv, err)
