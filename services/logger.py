"""The logger: every `rw/**` message into MCAP, wire bytes untouched, with its schema, plus the
Foxglove visual topics (services/viz.py's scene: object, robots, cables, C's target, G path)
derived from the state messages.

The zenoh callback only enqueues (key, bytes, arrival time); the main thread writes. The file
is flushed chunk by chunk (see services.mcaplog), so a SIGKILL loses at most the last chunk.
"""

from __future__ import annotations

import time

from services.base import ServiceBase
from services.mcaplog import McapLog
from services.messages import DecodeError
from services.viz import FRAME_TRANSFORM_SCHEMA, SCENE_TOPIC, SCENE_UPDATE_SCHEMA, TF_TOPIC, Scene


class LoggerService(ServiceBase):
    kind = "logger"
    tick_hz = 20.0

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        out = self.p.out
        self.path = out if out.startswith("/") else str(self.dep.run_dir / out)
        self.log_file: McapLog | None = None
        self.scene: Scene | None = None
        self.t_viz = 0.0

    def setup(self) -> None:
        self.log_file = McapLog(self.path, chunk_bytes=self.p.chunk_kb * 1024,
                                rotate_bytes=int(self.p.rotate_mb * 1e6), flush_s=self.p.flush_s)
        try:
            self.scene = Scene(self.dep.load_object())
        except Exception as e:  # noqa: BLE001 - no object: log without visual topics
            self.log.warning("no visual topics: %s", e)
        self.bus.subscribe_raw("rw/**", self._on_raw)
        self.log.info("logging rw/** to %s", self.path)

    def _on_raw(self, key: str, data: bytes) -> None:
        self.queue.put((key, (data, time.time_ns())))

    def handle(self, key: str, item) -> None:
        data, t_ns = item
        self.log_file.write_bus(key, data, t_ns)
        if self.scene is None:
            return
        try:
            self.scene.feed(key, data)
        except DecodeError:
            self.count("decode_errors_seen")

    def tick(self, now: float) -> None:
        self.log_file.maybe_flush()
        if self.scene is not None and self.p.viz_hz > 0 and now - self.t_viz >= 1 / self.p.viz_hz:
            self.t_viz = now
            t_ns = time.time_ns()
            r = self.scene.render(t_ns)
            if r is not None:
                self.log_file.write(SCENE_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA,
                                    r[0], t_ns)
                self.log_file.write(TF_TOPIC, "foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA,
                                    r[1], t_ns)
        self.extra_counters["logged"] = self.log_file.count

    def teardown(self) -> None:
        self.bus.undeclare_all()  # nothing new arrives, then write what is still queued
        time.sleep(0.05)
        while True:
            try:
                key, item = self.queue.get_nowait()
            except Exception:  # noqa: BLE001 - queue.Empty
                break
            self.handle(key, item)
        if self.log_file is not None:
            self.log_file.close()
            self.log.info("wrote %d messages to %s", self.log_file.count,
                          ", ".join(map(str, self.log_file.files)))
