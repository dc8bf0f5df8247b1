"""The SITL world's motion-capture system: frames of rigid bodies served on loopback.

A field deployment's mocap service reads Vicon, OptiTrack, Qualisys or VRPN through
firmware_bridge.mocap; in SITL the same service reads this emulator instead (system `sitl`,
hostname `127.0.0.1:PORT`), so the bridge's own handling of frames, lost bodies, gaps and
capture timestamps is what the run exercises. The wire: TCP, one JSON line per frame,
`{"frame": n, "bodies": {name: [x, y, z, qw, qx, qy, qz]}}` (world frame, m); a body that is
not seen is absent from its frame.

`MocapFrames` assembles the frames from the world: the object's pose as the sensor model
delivers it (sim.sensors.MocapModel: noise, latency, lost frames) and the other bodies (the
vehicles) at the same capture time from their recent truth; a frame goes out when the system
would deliver it (capture time + latency), as a real system does.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import threading
from collections import deque
from collections.abc import Sequence

import numpy as np


class MocapServer:
    """Frames to every connected client (a slow client loses frames, never blocks the world)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, max_buffer: int = 65536) -> None:
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((host, port))
        self._lsock.listen(4)
        self._lsock.settimeout(0.2)
        self.host, self.port = self._lsock.getsockname()[:2]
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._max = max_buffer
        self._stop = threading.Event()
        self.frames = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._accept, name="mocap-emulator", daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._lsock.accept()
            except (TimeoutError, OSError):
                continue
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(c)

    def send(self, frame: int, bodies: dict[str, Sequence[float]]) -> int:
        """One frame to every client; returns how many took it."""
        line = (json.dumps({"frame": frame, "bodies": bodies}, separators=(",", ":"))
                + "\n").encode()
        took = 0
        with self._lock:
            for c in list(self._clients):
                try:
                    c.send(line)
                    took += 1
                except BlockingIOError:
                    self.dropped += 1
                except OSError:
                    self._clients.remove(c)
                    c.close()
        self.frames += 1
        return took

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        with self._lock:
            for c in self._clients:
                with contextlib.suppress(OSError):
                    c.close()
            self._clients.clear()
        self._lsock.close()


class MocapFrames:
    """The frames of a mocap system tracking the object (body `object_body`) and other rigid
    bodies (their truth given with `track`), delivered with the object model's latency."""

    def __init__(self, object_model, object_body: str, bodies: Sequence[str],
                 history_s: float = 0.5) -> None:
        self.model = object_model
        self.object_body = object_body
        self.bodies = list(bodies)
        self.history_s = history_s
        self._tracks: dict[str, deque[tuple[float, np.ndarray, np.ndarray]]] = {}
        self.frame = 0

    def track(self, body: str, t: float, position: np.ndarray, quat: np.ndarray) -> None:
        """The truth of a body other than the object at time t (world frame, quat w, x, y, z)."""
        d = self._tracks.setdefault(body, deque())
        d.append((t, np.asarray(position, float), np.asarray(quat, float)))
        while d and d[0][0] < t - self.history_s:
            d.popleft()

    def _pose_at(self, body: str, t: float) -> list[float] | None:
        d = self._tracks.get(body)
        if not d:
            return None
        best = min(d, key=lambda r: abs(r[0] - t))
        if abs(best[0] - t) > 0.05:   # no truth near the capture time: not seen
            return None
        p, q = best[1], best[2]
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return None
        return [float(v) for v in (*p, *q)]

    def sample(self, t: float, y: np.ndarray) -> list[tuple[int, float, dict[str, list[float]]]]:
        """The frames delivered by world time t: (frame number, capture time, bodies)."""
        out = []
        for pose in self.model.sample(t, y):
            bodies: dict[str, list[float]] = {}
            if self.object_body in self.bodies:
                pq = [float(v) for v in (*pose.position, *pose.quat)]
                if all(math.isfinite(v) for v in pq):
                    bodies[self.object_body] = pq
            for b in self.bodies:
                if b != self.object_body:
                    pq = self._pose_at(b, float(pose.t))
                    if pq is not None:
                        bodies[b] = pq
            self.frame += 1
            out.append((self.frame, float(pose.t), bodies))
        return out
