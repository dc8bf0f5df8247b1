"""`rockwalk table --sitl` as a user runs it: a row of the paper's experiments through SITL,
printed as one JSON object beside the paper's figures, with its run directory holding the
row's deployment, its log and its report."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from analysis.paper import BY_NAME
from services.config import load_deployment


@pytest.mark.sitl
def test_a_row_of_the_papers_table_runs_through_sitl(tmp_path):
    out = tmp_path / "table"
    r = subprocess.run([sys.executable, "-m", "cli.main", "table", "--sitl", "--rows",
                        "fig9c-25", "--robot-type", "sim", "--duration", "30", "--out",
                        str(out), "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert [x["name"] for x in doc["rows"]] == ["fig9c-25"]
    row = doc["rows"][0]
    assert set(row) >= {"name", "paper", "ours", "ratio", "run"}
    assert row["paper"] == dict(BY_NAME["fig9c-25"].paper)
    assert row["outcome"] == "walked", row["outcome_reason"]
    mine = row["ours"]
    assert mine["amplitude_deg"] == pytest.approx(40.0, abs=3.0)
    assert mine["steps"] >= 10 and mine["forward_per_step_cm"] > 0
    assert row["ratio"]["forward_per_step_cm"] == pytest.approx(
        mine["forward_per_step_cm"] / 0.93)
    assert row["invariants"]["slip_ratio"] == pytest.approx(1.0, abs=0.02)
    run = tmp_path / "table" / "fig9c-25"
    assert row["run"] == str(run)
    dep = load_deployment(run / "experiment.toml")
    g = dep.gait_config()
    assert (g.nutation, g.upright) == (25.0, 15.0) and dep.deployment.setting == "single-arm-caging"
    # the world walked the row's experiment: the object rocked leaning at nutation ~25 (the
    # field file's 20 rocks at ~21 mean)
    from analysis.report import RunLog

    truth = RunLog(run / "run.mcap").truth
    walk = [r for r in truth if abs(r["q"][4]) > 0.5]  # rocking (spin beyond ~29 deg)
    nutation = sum(r["q"][3] for r in walk) / len(walk)
    assert math.degrees(nutation) == pytest.approx(25.0, abs=2.5)
    rep = json.loads((run / "report.json").read_text())
    assert rep["deployment"] == str(run / "experiment.toml") and rep["steps"] == mine["steps"]
    assert (run / "run.mcap").is_file()
    for f in ("table.json", "table.md", "table.png"):
        assert (out / f).is_file(), f
    assert json.loads((out / "table.json").read_text()) == doc
    assert "| fig9c-25 |" in (out / "table.md").read_text()
