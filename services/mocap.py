"""The mocap bridge service: Vicon / OptiTrack / Qualisys / VRPN rigid bodies ->
`rw/1/sensor/mocap/<body>` (MocapMsg), with their capture timestamps.

Thin wiring of firmware_bridge.mocap.MocapBridge to the bus. The bridge reads frames on its own
thread; each pose is queued and published with t_meas = its capture time. Lost bodies, frame
gaps, reconnects and errors are counted in the 1 Hz health (the service is 'degraded' while a
configured body is lost). params: firmware_bridge.mocap.MocapConfig fields (system, hostname,
bodies, latency_s, gap_s, reconnect_initial_s, reconnect_max_s, extra).
"""

from __future__ import annotations

import time
from typing import Any

from firmware_bridge.mocap import MocapBridge, MocapConfig, MocapPose
from services.base import ServiceBase
from services.messages import Keys, MocapMsg


def mocap_config(params: Any) -> MocapConfig:
    """MocapConfig from a service's params (a dict or a msgspec Struct)."""
    if not isinstance(params, dict):
        import msgspec

        params = msgspec.structs.asdict(params)
    return MocapConfig.from_mapping(params)


class MocapService(ServiceBase):
    kind = "mocap"
    tick_hz = 10.0

    def __init__(self, dep: Any, svc: Any) -> None:
        super().__init__(dep, svc)
        self.config = mocap_config(svc.params)
        self.lost: set[str] = set()
        self.bridge = MocapBridge(self.config, lambda p: self.enqueue("pose", p),
                                  lambda kind, info: self.enqueue("event", (kind, info)))

    def setup(self) -> None:
        self.bridge.start()

    def handle(self, key: str, msg: Any) -> None:
        if isinstance(msg, MocapPose):
            self.bus.put(Keys.mocap(msg.body),
                         MocapMsg(t_meas=msg.t, body=msg.body,
                                  position=[float(v) for v in msg.position],
                                  quat=[float(v) for v in msg.quat], t_pub=time.monotonic()))
            return
        kind, info = msg
        self.count(f"mocap_{kind}")
        if kind == "lost":
            self.lost.add(info["body"])
        elif kind == "found":
            self.lost.discard(info["body"])

    def tick(self, now: float) -> None:
        for k, v in self.bridge.counters.as_dict().items():
            self.extra_counters[f"mocap_{k}"] = v
        if self.state in ("ready", "degraded"):
            self.state = "degraded" if self.lost else "ready"

    def teardown(self) -> None:
        self.bridge.stop()
