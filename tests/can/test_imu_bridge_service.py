"""The IMU bridge service publishes the emulator's samples (another process, socketcand) as
ImuMsg on rw/1/sensor/imu/<id> over a real zenoh router, and reports the CAN counters."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np

from services.bus import Bus, BusConfig, open_session
from services.launcher import free_port
from services.messages import HealthMsg, ImuMsg, Keys

from .test_cross_process import Run


def test_service_publishes_imu_messages_from_can() -> None:
    from services.imu_bridge import ImuBridgeService

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", connect=[], listen=[ep]))
    sub = Bus(open_session(BusConfig(mode="client", connect=[ep])), "test")
    got: list[ImuMsg] = []
    health: list[HealthMsg] = []
    sub.subscribe(Keys.imu("object"), lambda k, m: got.append(m))
    sub.subscribe(Keys.health("imu_bridge"), lambda k, m: health.append(m))
    # the emulator first (it prints its port), the service reads it like a field socketcand box
    emu = Run(["--transport", "socketcand", "--port", "0", "--duration", "3", "--loss", "0.1"],
              bridge=object())
    bus = emu.info["bus"]
    svc = SimpleNamespace(name="imu_bridge", backend="can", robot_type="", params={
        "sensor_id": "object", "interface": "socketcand", "channel": bus["channel"],
        "options": {"host": bus["host"], "port": bus["port"]}})
    service = ImuBridgeService(None, svc, BusConfig(mode="client", connect=[ep]))
    th = threading.Thread(target=service.run, daemon=True)
    th.start()
    try:
        emu.wait()
        time.sleep(1.2)
    finally:
        service.request_stop()
        th.join(timeout=10)
        sub.close()
        router.close()
    assert len(got) > 200
    q = np.array([m.quat for m in got])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=2e-4)
    t = np.array([m.t_meas for m in got])
    assert np.all(np.diff(t) > 0) and abs(t[-1] - time.monotonic()) < 5.0
    c = health[-1].counters
    # the bus drops rather than blocks under load (CongestionControl.DROP), and samples still
    # queued at the stop are not published
    assert 0.8 * c["can_samples"] <= len(got) <= c["can_samples"]
    assert c["can_gaps"] > 0 and c["can_crc"] == 0
