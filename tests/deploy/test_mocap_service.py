"""The mocap service from a deployment file: libmotioncapture's mock system -> MocapMsg on
rw/1/sensor/mocap/<body>, over a real router, each service its own process."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import pytest

from services.messages import HealthMsg, MocapMsg

BODIES = "object(0.1,0.2,0.3,1,0,0,0);quad1(1,-1,2,1,0,0,0)"


def test_mocap_service_publishes_poses_with_capture_times(tmp_path: Path, free_port,
                                                         zenoh_client, running_services):
    port = free_port()
    cfg = tmp_path / "mocap.toml"
    cfg.write_text(f"""
[deployment]
setting = "dual-quad-cable"

[bus]
router = "tcp/127.0.0.1:{port}"

[services.router]
kind = "router"

[services.mocap]
kind = "mocap"

[services.mocap.params]
system = "mock"
bodies = ["object", "quad1"]
latency_s = 0.005
extra = {{ rate = "100", rigid_bodies = "{BODIES}" }}
""")
    with running_services(cfg, ["router", "mocap"], tmp_path):
        s = zenoh_client(port)
        poses: list[MocapMsg] = []
        health: list[HealthMsg] = []
        s.declare_subscriber("rw/1/sensor/mocap/*", lambda smp: poses.append(
            msgspec.json.decode(smp.payload.to_bytes(), type=MocapMsg)))
        s.declare_subscriber("rw/1/health/mocap", lambda smp: health.append(
            msgspec.json.decode(smp.payload.to_bytes(), type=HealthMsg)))
        end = time.monotonic() + 60
        while (len(poses) < 100 or not health) and time.monotonic() < end:
            time.sleep(0.1)
        assert len(poses) >= 100, (tmp_path / "mocap.log").read_text()[-2000:]
        by_body = {p.body: p for p in poses}
        assert set(by_body) == {"object", "quad1"}
        assert by_body["object"].position == pytest.approx([0.1, 0.2, 0.3], abs=1e-6)
        now = time.monotonic()
        assert all(now - 60 < p.t_meas < now for p in poses)
        assert health[-1].counters.get("mocap_lost", 0) == 0
        assert health[-1].state == "ready"
        s.close()
