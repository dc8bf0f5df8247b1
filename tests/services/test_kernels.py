"""services/kernels.py (which kernels a process has, numba's compile events) and the
`rockwalk warmup` command the install step runs."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import numba
import pytest

from cli.commands.sitl import sitl_config
from services import kernels

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def probe_module():
    """A module of the project's packages with one fresh (uncached) kernel."""
    mod = types.ModuleType("services._kernel_probe")

    def twice(x):
        return 2 * x

    twice.__module__, twice.__qualname__ = mod.__name__, "twice"
    mod.twice = numba.njit(cache=False)(twice)
    sys.modules[mod.__name__] = mod
    yield mod
    del sys.modules[mod.__name__]


def test_a_new_signature_and_its_compile_event_name_the_kernel(probe_module):
    assert "services._kernel_probe.twice" in kernels.dispatchers()
    before = kernels.signatures()
    assert before["services._kernel_probe.twice"] == frozenset()
    with kernels.CompileWatch() as watch:
        assert probe_module.twice(1.5) == 3.0
        probe_module.twice(2.5)  # the same types: nothing new
        assert probe_module.twice(3) == 6  # an int: a second signature
    late = kernels.new_signatures(before, kernels.signatures())
    assert late == ["services._kernel_probe.twice(float64,)",
                    "services._kernel_probe.twice(int64,)"]
    assert [c.kernel for c in watch.compiles] == ["services._kernel_probe.twice"] * 2
    assert all(c.seconds > 0 for c in watch.compiles)
    probe_module.twice(4.5)  # after the watch: no longer recorded
    assert len(watch.compiles) == 2


def test_timed_warm_up_counts_what_it_compiled(probe_module):
    w = kernels.timed_warm_up(lambda: {"ran": probe_module.twice(1.0)})
    assert w.signatures == ["services._kernel_probe.twice(float64,)"]
    assert (w.compiled, w.loaded) == (1, 0) and w.detail == {"ran": 2.0}
    assert "1 kernel signatures ready" in w.summary()
    again = kernels.timed_warm_up(lambda: probe_module.twice(1.0))
    assert again.signatures == [] and again.compiled == 0


def _warmup(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", "warmup", *args],
                          capture_output=True, text=True, timeout=300, cwd=str(ROOT))


def test_warmup_command_runs_every_services_warm_up(tmp_path):
    bad = tmp_path / "bad.toml"  # a deployment whose robots are not its setting's team
    good = tmp_path / "sitl.toml"  # the SITL deployment of the single-arm field file
    good.write_text(sitl_config("single-arm-caging", robot_type="sim")[0])
    bad.write_text(good.read_text().replace('robot_id = "arm0"', 'robot_id = "arm7"'))
    r = _warmup(str(good), str(bad), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    ran = {w["service"] for w in out["warm_ups"] if w["config"].endswith("sitl.toml")}
    assert ran == {"sim", "estimator", "planner", "robot-arm0"}  # the logger has no kernels
    assert all(w["seconds"] >= 0 and w["compiled"] + w["loaded"] >= 0 for w in out["warm_ups"])
    assert out["deployments"] == 2 and out["seconds"] > 0
    skipped = {s["service"] for s in out["skipped"]}
    assert "planner" in skipped and all("arm7" in s["skipped"] for s in out["skipped"])
    r = _warmup(str(good), str(bad), "--quiet")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()  # the skipped, and the summary with its time
    assert all("skipped: " in ln for ln in lines[:-1]) and len(lines) == 3, lines
    assert "service warm-ups of 2 deployments in" in lines[-1] and "2 skipped" in lines[-1]


def test_warmup_command_bad_input_is_one_line(tmp_path):
    r = _warmup(str(tmp_path / "missing.toml"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "no such deployment file" in r.stderr
