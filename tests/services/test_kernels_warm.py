"""Every service has compiled or loaded every kernel it will use before it says ready: after its
warm-up (ServiceBase.warm_up, as `run` calls it before ready), the service's real per-message
path, run for a while, compiles nothing (numba's "numba:compile" events) and loads nothing from
the cache (the kernels' signature tables). Each case runs in a fresh process
(kernel_paths.py): kernels loaded earlier in the same process would hide a miss.

The planner for the four settings, each as `rockwalk sitl --setting S` flies or drives it (the
UR and PX4 deployments: flight plan, workspace), fed object states from IDLE through TIP_FORWARD,
SWING_UP, WALK, STOP and RAISE back to IDLE (and the flight plan to DONE); the estimator fed
the SITL's sensor models and robot states; the sim world stepped; a sim robot fed setpoints.
The rest of the deployments x services are marked slow, as are the cold-cache runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HARNESS = Path(__file__).resolve().parent / "kernel_paths.py"


def sitl_file(name: str, folder: Path) -> Path:
    """The SITL deployment a case runs: `<setting>-ur` / `<setting>-px4` the setting's field
    file as configured (its UR arms or PX4 vehicles), `<setting>` with sim robots."""
    from cli.commands.sitl import sitl_config

    setting, _, kind = name.rpartition("-")
    if kind not in ("ur", "px4"):
        setting, kind = name, "sim"
    p = folder / f"{name}.toml"
    p.write_text(sitl_config(setting, robot_type="sim" if kind == "sim" else None)[0])
    return p

DEFAULT = [
    ("planner", "single-arm-caging-ur"),
    ("planner", "single-quad-caging-px4"),
    ("planner", "dual-arm-cable-ur"),
    ("planner", "dual-quad-cable-px4"),
    ("estimator", "single-arm-caging"),
    ("estimator", "dual-quad-cable"),
    ("sim", "dual-arm-cable"),
    ("robot", "single-quad-caging"),
]
SETTINGS = ("single-arm-caging", "single-quad-caging", "dual-arm-cable", "dual-quad-cable")
EVERY = [(k, s) for s in SETTINGS for k in ("planner", "estimator", "sim", "robot")] + [
    ("planner", s + v) for s, v in zip(SETTINGS, ("-ur", "-px4", "-ur", "-px4"), strict=True)]
SLOW = [c for c in EVERY if c not in DEFAULT]


def check(kind: str, config: str, tmp_path: Path, cold: bool = False, **env: str) -> dict:
    e = {**os.environ, "RW_RUN_DIR": str(tmp_path), **env}
    if cold:
        e["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="numba-", dir=tmp_path)
    r = subprocess.run([sys.executable, str(HARNESS), kind, str(sitl_file(config, tmp_path))],
                       capture_output=True, text=True, timeout=600, env=e, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def assert_nothing_late(out: dict) -> None:
    assert out["late"] == [], f"{out['kind']} of {out['config']}: kernels after the warm-up"
    assert out["compiles"] == [], out["compiles"]
    # the warm-up itself brought the kernels in (a fresh process starts with none)
    assert out["warmup"]["signatures"] > 0, out["warmup"]
    run = out["run"]
    if out["kind"] == "planner":  # the real path went through the whole gait
        for ph in ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE"):
            assert ph in run["phases"], run
        assert run["phases"][-1] == "IDLE" and run["reasons"] == [], run
        assert run["flight"] in (None, "DONE"), run
        assert out["warmup"]["detail"]["phases"] == run["phases"]
    elif out["kind"] == "estimator":
        assert run["valid"] and run["counters"]["imu"] > 500, run
    elif out["kind"] == "sim":
        assert run["world_t"] > 3.9 and not run["fell"], run
    else:
        assert run["state"] and run["setpoints"] > 100, run


@pytest.mark.parametrize(("kind", "config"), DEFAULT)
def test_nothing_is_compiled_or_loaded_after_the_warm_up(kind, config, tmp_path):
    assert_nothing_late(check(kind, config, tmp_path))


def test_the_check_catches_the_planners_old_warm_up(tmp_path):
    """The warm-up the planner had (only its Gait made): the shaping of C's moves and the
    contact-force check are first met on the real path (at TIP_FORWARD: the 3 s without
    setpoints of a first run on a fresh machine)."""
    out = check("planner", "dual-quad-cable-px4", tmp_path, KERNEL_PATHS_WARMUP="gait")
    late = " ".join(out["late"])
    for k in ("planner.wrench._contact_force", "planner.trajectory._eval_moves"):
        assert k in late, out["late"]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "config"), SLOW)
def test_every_deployment_and_service(kind, config, tmp_path):
    assert_nothing_late(check(kind, config, tmp_path))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["planner", "estimator", "sim"])
def test_cold_cache_nothing_compiles_after_the_warm_up(kind, tmp_path):
    """With an empty kernel cache the warm-up compiles them all (numba's compile events)."""
    config = "dual-quad-cable-px4" if kind == "planner" else "dual-quad-cable"
    out = check(kind, config, tmp_path, cold=True)
    assert out["warmup"]["compiled"] > 0, out["warmup"]
    assert_nothing_late(out)


@pytest.mark.slow
def test_cold_cache_the_old_warm_up_compiles_on_the_real_path(tmp_path):
    out = check("planner", "dual-quad-cable-px4", tmp_path, cold=True,
                KERNEL_PATHS_WARMUP="gait")
    compiled = " ".join(out["compiles"])
    assert "planner.wrench._contact_force" in compiled, out["compiles"]
