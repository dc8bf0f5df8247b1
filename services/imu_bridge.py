"""The IMU bridge service: the object's IMU node on CAN -> `rw/1/sensor/imu/<id>` (ImuMsg).

A thin wiring of firmware_bridge.imu_can.ImuBridge to the bus: the bridge reads python-can in
its own thread (interface/channel from params: socketcan can0 in the field, socketcand or slcan
from the emulator here) and queues each sample; the service loop publishes it with
t_meas = the sample's measurement time on the monotonic clock, and merges the bridge's counters
(gaps, stale, bus-off, CRC failures, sender resets, reopens) into its 1 Hz health.

params (a dict or an object with these attributes): sensor_id ("object"), interface, channel,
node_id, rate_hz, stale_after_s, options (host/port, ...). Not yet a `kind` of
services/config.py: run it with `python -m services.imu_bridge --router tcp/127.0.0.1:7447
--interface socketcand --port 29536`, or construct it with a Deployment.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from types import SimpleNamespace
from typing import Any

from firmware_bridge.imu_can import BridgeConfig, ImuBridge, ImuSample
from services.base import ServiceBase, setup_logging
from services.bus import Bus, BusConfig, open_session
from services.messages import ImuMsg, Keys

_BRIDGE_KEYS = ("interface", "channel", "bitrate", "fd", "node_id", "rate_hz", "stale_after_s",
                "reopen_after_s", "options")


def _params(p: Any) -> dict[str, Any]:
    if p is None:
        return {}
    if isinstance(p, dict):
        return dict(p)
    return {k: getattr(p, k) for k in ("sensor_id", *_BRIDGE_KEYS) if hasattr(p, k)}


class ImuBridgeService(ServiceBase):
    kind = "imu_bridge"
    tick_hz = 20.0

    def __init__(self, dep: Any, svc: Any, bus_config: BusConfig | None = None) -> None:
        super().__init__(dep, svc)
        p = _params(getattr(svc, "params", None))
        self.sensor_id = str(p.pop("sensor_id", "object"))
        cfg = BridgeConfig(time_base="host", **{k: v for k, v in p.items() if k in _BRIDGE_KEYS})
        self.bridge = ImuBridge(cfg, lambda s: self.enqueue("imu", s))
        self.key = Keys.imu(self.sensor_id)
        self._bus_config = bus_config
        self._thread: threading.Thread | None = None
        self._bridge_stop = threading.Event()

    def open_bus(self) -> Bus:
        if self._bus_config is not None:
            return Bus(open_session(self._bus_config), self.name)
        return super().open_bus()

    def setup(self) -> None:
        self._thread = threading.Thread(target=self.bridge.run, args=(self._bridge_stop,),
                                        name="imu-can", daemon=True)
        self._thread.start()

    def handle(self, key: str, msg: Any) -> None:
        if not isinstance(msg, ImuSample):
            return
        if not msg.fusion_ok:
            self.count("fusion_not_ok")
            return
        self.bus.put(self.key, ImuMsg(t_meas=msg.t, sensor_id=self.sensor_id,
                                      quat=[float(v) for v in msg.quat],
                                      gyro=[float(v) for v in msg.gyro],
                                      accel=[float(v) for v in msg.accel],
                                      t_pub=time.monotonic()))

    def tick(self, now: float) -> None:
        h = self.bridge.health()
        for k, v in h.items():
            if isinstance(v, int) and not isinstance(v, bool):
                self.extra_counters[f"can_{k}"] = v
        if self.state in ("ready", "degraded"):
            self.state = "ready" if h["ok"] else "degraded"

    def teardown(self) -> None:
        self._bridge_stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="imu_bridge", description=__doc__.split("\n")[0])
    ap.add_argument("--router", default="tcp/127.0.0.1:7447", help="zenoh router endpoint")
    ap.add_argument("--name", default="imu_bridge")
    ap.add_argument("--sensor-id", default="object")
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="can0")
    ap.add_argument("--host", default="127.0.0.1", help="socketcand host")
    ap.add_argument("--port", type=int, default=29536, help="socketcand port")
    ap.add_argument("--node-id", type=int, default=0)
    ap.add_argument("--rate", type=float, default=200.0)
    a = ap.parse_args(argv)
    opts: dict[str, Any] = {}
    if a.interface == "socketcand":
        opts = {"host": a.host, "port": a.port}
    elif a.interface == "slcan":
        opts = {"sleep_after_open": 0.0}
    svc = SimpleNamespace(name=a.name, backend="can", robot_type="", params={
        "sensor_id": a.sensor_id, "interface": a.interface, "channel": a.channel,
        "node_id": a.node_id, "rate_hz": a.rate, "options": opts})
    setup_logging(a.name)
    return ImuBridgeService(None, svc, BusConfig(mode="client", connect=[a.router])).run()


if __name__ == "__main__":
    sys.exit(main())
