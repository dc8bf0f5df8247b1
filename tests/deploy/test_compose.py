"""The docker-compose files: each validates, and each rockwalk service in it is a real
`rockwalk service NAME --config FILE` of a deployment file that validates (or the SITL of a
setting's field deployment)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from cli.main import build_parser
from services.config import load_deployment

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
COMPOSE = sorted(DOCKER.glob("compose.*.yml"))
# where the Dockerfile puts the deployment files inside the image
IMAGE_PATHS = {"/etc/rockwalk/": DOCKER / "config"}
ENV_DEFAULT = re.compile(r"\$\{(\w+):-([^}]*)\}")


def _expand(s: str) -> str:
    """Compose's ${VAR:-default} with the defaults (the files' documented configuration)."""
    return ENV_DEFAULT.sub(lambda m: os.environ.get(m.group(1)) or m.group(2), s)


def _host_path(p: str) -> Path:
    for prefix, folder in IMAGE_PATHS.items():
        if p.startswith(prefix):
            return folder / p[len(prefix):]
    raise AssertionError(f"config path {p} is not one the Dockerfile provides")


def test_there_is_a_compose_file_per_host():
    names = {p.name for p in COMPOSE}
    assert {"compose.ground.yml", "compose.quad.yml", "compose.arm.yml", "compose.imu.yml",
            "compose.sitl.yml"} <= names


@pytest.mark.parametrize("path", COMPOSE, ids=lambda p: p.name)
def test_compose_file_validates(path: Path):
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose is not installed (make test installs Debian's when run as "
                    "root; or `apt-get install docker-compose`)")
    r = subprocess.run([exe, "-f", str(path), "config", "-q"], capture_output=True, text=True,
                       cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("path", COMPOSE, ids=lambda p: p.name)
def test_every_service_is_a_rockwalk_service_of_a_valid_deployment(path: Path):
    doc = yaml.safe_load(path.read_text())
    parser = build_parser()
    seen = 0
    for name, svc in doc["services"].items():
        if str(svc.get("image", "")).startswith("eclipse/zenoh"):
            cfg = svc["volumes"][0].split(":")[0]
            assert (path.parent / cfg).resolve() == DOCKER / "zenoh" / "zenohd.json5"
            continue
        cmd = [_expand(c) for c in svc["command"]]
        args = parser.parse_args(cmd)
        if args.command == "sitl":  # the SITL of a setting's field deployment
            from services.sitl import field_file

            load_deployment(field_file(args.setting))
            seen += 1
            continue
        assert args.command == "service", f"{name}: {cmd}"
        dep = load_deployment(_host_path(args.config))
        assert args.name in dep.services, f"{name}: no service {args.name} in {args.config}"
        seen += 1
    assert seen >= 1


def test_every_field_deployment_file_validates():
    for p in sorted((DOCKER / "config").glob("*.toml")):
        dep = load_deployment(p)
        kinds = {s.kind for s in dep.services.values()}
        assert "planner" in kinds and "estimator" in kinds and "sim" not in kinds, p.name
        assert all(s.robot_type in ("px4", "ur") for s in dep.robots()), p.name


def test_service_check_validates_without_starting(capsys):
    from cli.main import main

    cfg = str(DOCKER / "config" / "field-dual-arm-cable.toml")
    assert main(["service", "robot-arm1", "--config", cfg, "--check"]) == 0
    assert "is valid" in capsys.readouterr().out
    assert main(["service", "robot-arm9", "--config", cfg, "--check"]) == 2
    assert "no service 'robot-arm9'" in capsys.readouterr().err
