"""SITL end to end: the services as separate processes over a real zenoh router walk the
object; the report from the log agrees with the closed-loop simulation; SIGKILL of any one
service leaves the robots holding, the launcher restarts it, the run stops safely or goes on,
and the log stays readable."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from analysis.report import KEYS
from cli.commands.sitl import run_sitl
from services.config import load_deployment
from services.mcaplog import is_complete, iter_messages, log_files
from services.sitl import field_file


def _amplitude(setting: str) -> float:
    """The gait's amplitude setpoint in the setting's field deployment (deg)."""
    return float(load_deployment(field_file(setting)).gait_config().amplitude)


def _check_log(out) -> None:
    """Every file of the run reads and every channel has a schema: complete files with mcap's
    seeking reader, a torn one (a killed logger's) with the streaming reader."""
    for f in log_files(out / "run.mcap"):
        if is_complete(f):
            with open(f, "rb") as fh:
                summary = make_reader(fh).get_summary()
            assert all(c.schema_id != 0 for c in summary.channels.values())
        else:
            msgs = list(iter_messages(f))
            assert msgs and all(x.schema for x in msgs)


@pytest.mark.sitl
def test_short_sitl_walk_end_to_end(tmp_path):
    # 30 s of walking: the first WALK steps may drift back while the heading is acquired
    # (one 20 s CI run ended 4 cm behind its start; 79 steps in 75 s walk 1.05 m)
    rep = run_sitl("single-arm-caging", "sim", 30.0, tmp_path)
    assert set(KEYS) <= set(rep)
    assert rep["steps"] >= 5, rep["phases"]
    assert not rep["fell"] and rep["abort_reasons"] == []
    assert "WALK" in rep["phases"] and rep["phases"][-1] in ("STOP", "RAISE", "IDLE")
    assert rep["amplitude_deg_mean"] == pytest.approx(_amplitude("single-arm-caging"), abs=3.0)
    assert rep["net_forward_m"] > 0.02
    assert rep["decode_errors"] == 0 and rep["log_complete"]
    assert rep["latency_ms_p50"] is not None and rep["latency_ms_p50"] < 20.0
    assert list(rep["robots"]) == ["arm0"] and rep["robots"]["arm0"]["rejected"] == 0
    for f in ("run.mcap", "report.json", "report.md", "fig9a_path.png",
              "fig9b_spin_nutation.png"):
        assert (tmp_path / f).is_file(), f
    assert json.loads((tmp_path / "report.json").read_text())["steps"] == rep["steps"]
    _check_log(tmp_path)
    # the report command reads the same log to the same figures
    r = subprocess.run([sys.executable, "-m", "cli.main", "report", str(tmp_path / "run.mcap"),
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    again = json.loads(r.stdout)
    assert again["steps"] == rep["steps"]
    assert again["net_forward_m"] == pytest.approx(rep["net_forward_m"])


@pytest.mark.sitl
@pytest.mark.slow
def test_make_sitl_walks_30_steps_and_agrees_with_simulate(tmp_path):
    rep = run_sitl("single-arm-caging", "sim", 60.0, tmp_path)
    assert rep["steps"] >= 30 and not rep["fell"]
    r = subprocess.run([sys.executable, "-m", "cli.main", "simulate", "--setting",
                        "single-arm-caging", "--steps", str(rep["steps"]), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    sim = json.loads(r.stdout)
    assert sim["steps"] == rep["steps"]
    assert rep["amplitude_deg_mean"] == pytest.approx(sim["amplitude_deg_mean"], abs=1.0)
    assert rep["amplitude_deg_std"] < 1.0
    assert rep["forward_per_step_m"] == pytest.approx(sim["forward_per_step_m"], rel=0.3)
    assert rep["net_forward_m"] == pytest.approx(sim["net_forward_m"], rel=0.3)


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.parametrize("victim", ["estimator", "planner", "robot-arm0", "sim", "logger",
                                    "router"])
def test_sigkill_of_any_service_mid_walk_is_survived(tmp_path, victim):
    rep = run_sitl("single-arm-caging", "sim", 24.0, tmp_path, kill=[(14.0, victim)])
    assert rep["restarts"][victim] >= 1  # the launcher brought it back
    assert not rep["fell"]
    assert rep["decode_errors"] == 0
    _check_log(tmp_path)
    holds = rep["health"].get("robot-arm0", {}).get("counters", {}).get("holds", 0)
    if victim == "logger":  # not on the control path: the walk goes on through the restart
        assert rep["abort_reasons"] == [] and rep["steps"] >= 10
        assert len(rep["log_files"]) == 2
    elif victim == "robot-arm0":  # the world holds C where the robot was (its firmware would);
        # back within the planner's staleness limit the walk recovers, later the gait aborts
        assert "ABORT" in rep["phases"] or (rep["abort_reasons"] == [] and rep["steps"] >= 10)
    else:  # the control path broke: the robot held and the gait stopped safely
        assert "ABORT" in rep["phases"] or holds >= 1, (rep["phases"], rep["health"])


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.parametrize("setting", ["single-quad-caging", "dual-arm-cable", "dual-quad-cable"])
def test_every_setting_walks_in_sitl(tmp_path, setting):
    """Every setting walks with sim robots (the cables as rods, the formation oriented by the
    slowly followed lean heading); 30 s: about 25 steps at the deployment's amplitude, then STOP
    and RAISE."""
    rep = run_sitl(setting, "sim", 30.0, tmp_path)
    assert not rep["fell"] and rep["abort_reasons"] == [], rep["abort_reasons"]
    assert rep["steps"] >= 15, rep["phases"]
    assert rep["amplitude_deg_mean"] == pytest.approx(_amplitude(setting), abs=2.0)
    assert rep["amplitude_deg_std"] < 1.5
    assert rep["net_forward_m"] > 0.1
    assert "RAISE" in rep["phases"]


def _warm_ups(launch_log) -> dict[str, str]:
    """Each service's warm-up line in the run's launch.log (services/base.py)."""
    out = {}
    for line in launch_log.read_text().splitlines():
        if "warm-up: " in line and line.startswith("["):
            out[line[1:line.index("]")].strip()] = line.split("warm-up: ", 1)[1]
    return out


@pytest.mark.sitl
def test_the_first_run_with_an_empty_kernel_cache_walks(tmp_path, monkeypatch):
    """A fresh machine's first run: no compiled kernel cached (a fresh NUMBA_CACHE_DIR for the
    launched services). Every service compiles its kernels in its warm-up, before it says
    ready, so once the gait starts the planner's setpoints never pause longer than the
    robot's hold time (a kernel first compiled at TIP_FORWARD once held them back for 3 s)
    and no service compiles or loads a kernel after ready."""
    from analysis.report import RunLog
    from services.config import load_deployment

    cache = tmp_path / "numba-cache"
    cache.mkdir()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    out = tmp_path / "run"
    rep = run_sitl("single-arm-caging", "sim", 20.0, out)
    warm = _warm_ups(out / "launch.log")
    # the cache was empty: the warm-ups compiled the kernels, into it
    assert "compiled, " in warm.get("planner", "") and " 0 compiled" not in warm["planner"], warm
    assert any(cache.rglob("*.nbi")), "nothing was compiled into the fresh cache"
    assert not rep["fell"] and rep["abort_reasons"] == [], rep["abort_reasons"]
    assert "WALK" in rep["phases"] and rep["steps"] >= 3, rep["phases"]
    hold = load_deployment(out / "deployment.toml").service("robot-arm0").params.hold_after_s
    log = RunLog(out / "run.mcap")
    sps = sorted(log.setpoint_rows["arm0"], key=lambda s: s["t_pub"])
    i0 = next(i for i, s in enumerate(sps) if s["phase"] == "TIP_FORWARD")
    t = [s["t_pub"] for s in sps[i0:]]  # from the gait's start to the end of the run
    assert len(t) > 100
    gap = max(b - a for a, b in zip(t[:-1], t[1:], strict=True))
    assert gap < hold, f"the setpoints paused {gap:.2f} s after the gait started"
    # the robot never held while the gait moved (the launcher stops the planner before the
    # robots, so a hold at shutdown is by design and not judged here)
    from services.messages import Keys

    sp_times, held = [], []
    for m in (x for f in log.files for x in iter_messages(f)):
        if m.topic == Keys.setpoint("arm0"):
            sp_times.append((m.log_time_ns, json.loads(m.data)["phase"]))
        elif m.topic == Keys.robot_state("arm0") and json.loads(m.data)["holding"]:
            held.append(m.log_time_ns)
    t_gait = next(t for t, ph in sp_times if ph == "TIP_FORWARD")
    moving = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")
    t_last = max(t for t, ph in sp_times if ph in moving)
    during = [t for t in held if t_gait <= t <= t_last]
    assert not during, f"arm0 held {len(during)} times while the gait moved"
    for name, h in rep["health"].items():
        assert h["counters"].get("late_kernels", 0) == 0, (name, h["counters"])
