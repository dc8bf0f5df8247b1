"""The IMU bridge core: reads the IMU node's frames through python-can (interface and channel from
config: `socketcan`/`can0` in the field, `slcan` or `socketcand` here), reassembles samples,
and hands each one to `on_sample(ImuSample)`.

It never stops on bad input. Every frame that is not usable is dropped and counted by reason
(foreign_id, bad_length, crc, group_crc, incomplete, duplicate); sequence gaps count the missed
samples; a sender reset (node clock going back or ST_BOOT reappearing, but for a late sample of
the boot phase) resynchronises; no
sample for `stale_after_s` marks the data stale (and a sample arriving `late_after_s` later
than the best-case latency is counted late); error frames with the bus-off class mark
bus-off until the controller restarts or frames flow again; an interface that raises or stays
silent for `reopen_after_s` is closed and reopened with backoff. `health()` reports all of it.

Time: `t_node` is the node clock (unwrapped, s); `t` maps it onto the host monotonic clock by a
lower-envelope offset estimate (min of t_rx - t_node, allowed to rise by `drift_ppm` so it
tracks clock drift), so `t` is when the sample was measured plus the minimum transport
latency; `time_base="node"` gives `t = t_node` (simulation runs sharing the node's clock).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.can_codec import (
    CLASSIC_MSGS,
    MSG_FD,
    ST_BOOT,
    ST_FUSION_OK,
    DecodedFrame,
    FrameError,
    ImuCodec,
    RawSample,
    default_codec,
)

log = logging.getLogger(__name__)

CAN_ERR_CRTL = 0x004       # SocketCAN error classes (linux/can/error.h)
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100


@dataclass
class ImuSample:
    """One decoded IMU sample: orientation of the object (w, x, y, z) in the world frame, body
    angular velocity (rad/s), specific force in the body frame (m/s^2), temperature (degC)."""

    t: float
    quat: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    temp: float
    status: int
    seq: int
    calib: int = 0
    node_id: int = 0
    t_node: float = 0.0
    t_rx: float = 0.0
    t_us: int = 0

    @property
    def fusion_ok(self) -> bool:
        return bool(self.status & ST_FUSION_OK)

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "quat": self.quat.tolist(), "gyro": self.gyro.tolist(),
                "accel": self.accel.tolist(), "temp": self.temp, "status": self.status,
                "seq": self.seq, "calib": self.calib, "node_id": self.node_id,
                "t_node": self.t_node, "t_rx": self.t_rx, "t_us": self.t_us}


@dataclass
class BridgeConfig:
    """Where and how to read. `options` go to `can.Bus` as they are (host/port for socketcand,
    sleep_after_open/tty_baudrate for slcan, ...)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int | None = 1_000_000
    fd: bool = False
    node_id: int = 0
    rate_hz: float = 200.0             # nominal sample rate (gap estimation by time)
    stale_after_s: float = 0.1
    reopen_after_s: float = 2.0        # silence after which the interface is reopened
    drift_ppm: float = 500.0
    late_after_s: float = 0.05         # host time base: arrival later than the best case by this
    time_base: str = "host"            # "host" (monotonic) or "node"
    poll_s: float = 0.02
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        import can.interfaces

        if self.interface not in can.interfaces.VALID_INTERFACES:
            raise ValueError(f"interface {self.interface!r} is not a python-can interface; "
                             f"valid: {', '.join(sorted(can.interfaces.VALID_INTERFACES))}")
        if self.time_base not in ("host", "node"):
            raise ValueError(f"time_base must be 'host' or 'node', got {self.time_base!r}")
        if not 0 <= self.node_id < 16:
            raise ValueError(f"node_id must be 0..15, got {self.node_id}")
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BridgeConfig:
        known = {f for f in cls.__dataclass_fields__}
        extra = {k: v for k, v in d.items() if k not in known}
        base = {k: v for k, v in d.items() if k in known}
        opts = dict(base.pop("options", {}) or {})
        opts.update(extra)
        return cls(**base, options=opts)


COUNTERS = ("frames", "samples", "foreign_id", "bad_length", "crc", "group_crc", "incomplete",
            "duplicate", "wrong_node", "remote", "gaps", "samples_missed", "sender_resets",
            "stale", "bus_off", "error_frames", "bus_errors", "reopens", "open_failures",
            "bad_quat", "late", "out_of_order")


class SampleAssembler:
    """Frames -> samples for one node, with the per-frame and per-sample checks, gap, reset and
    clock handling. Pure: frames and their receive times come in as arguments."""

    def __init__(self, config: BridgeConfig, codec: ImuCodec | None = None) -> None:
        self.cfg = config
        self.codec = codec or default_codec()
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._pending: dict[int, dict[int, DecodedFrame]] = {}
        self._last_seq: int | None = None
        self._last_t_us: int | None = None
        self._t_node_base = 0.0        # unwrapped node time of _last_t_us
        self._last_boot = False
        self._offset: float | None = None
        self._offset_t = 0.0
        self.last_sample_rx: float | None = None
        self.epoch = 0                 # increments at every sender reset

    def push_frame(self, arbitration_id: int, data: bytes, t_rx: float, is_extended: bool = False,
                   is_remote: bool = False) -> ImuSample | None:
        """Feed one frame; returns a sample when this frame completes one."""
        self.counters["frames"] += 1
        if is_remote:
            self.counters["remote"] += 1
            return None
        try:
            f = self.codec.decode_frame(arbitration_id, data, is_extended)
        except FrameError as e:
            self.counters[e.reason] += 1
            return None
        if f.node_id != self.cfg.node_id:
            self.counters["wrong_node"] += 1
            return None
        if f.msg == MSG_FD:
            return self._complete({MSG_FD: f}, t_rx)
        frames = self._pending.get(f.seq)
        if frames is None:
            if len(self._pending) >= 2:     # keep at most two samples in flight
                oldest = next(iter(self._pending))
                del self._pending[oldest]
                self.counters["incomplete"] += 1
            frames = self._pending[f.seq] = {}
        if f.msg in frames:
            if frames[f.msg].data == f.data:
                self.counters["duplicate"] += 1
                return None
            # same seq, other content: an old sample 256 samples ago or a reset; start over
            self.counters["incomplete"] += 1
            frames.clear()
        frames[f.msg] = f
        if len(frames) < len(CLASSIC_MSGS):
            return None
        del self._pending[f.seq]
        # a sample that completes drops the older one still waiting (its frames were lost)
        for s in [s for s in self._pending if ((f.seq - s) & 0xFF) < 128]:
            del self._pending[s]
            self.counters["incomplete"] += 1
        try:
            return self._complete(frames, t_rx)
        except FrameError as e:
            self.counters[e.reason] += 1
            return None

    def _complete(self, frames: dict[int, DecodedFrame], t_rx: float) -> ImuSample | None:
        raw: RawSample = self.codec.sample_from_frames(frames)
        if not self._track(raw):
            return None
        si = raw.si()
        q = si["quat"]
        n = float(np.linalg.norm(q))
        if raw.status & ST_FUSION_OK and not (0.9 < n < 1.1):
            self.counters["bad_quat"] += 1
        t_node = self._t_node_base
        if self.cfg.time_base == "node":
            t = t_node
        else:
            t = t_node + self._offset_update(t_node, t_rx)
            if t_rx - t > self.cfg.late_after_s:    # queued somewhere: stale on arrival
                self.counters["late"] += 1
        self.counters["samples"] += 1
        self.last_sample_rx = t_rx
        return ImuSample(t=t, quat=q, gyro=si["gyro"], accel=si["accel"], temp=si["temp"],
                         status=raw.status, seq=raw.seq, calib=raw.calib,
                         node_id=self.cfg.node_id, t_node=t_node, t_rx=t_rx, t_us=raw.t_us)

    def _track(self, raw: RawSample) -> bool:
        """Unwrap the node clock, count gaps, detect a sender reset; False for a sample to drop
        (the same sample again, or an older one arriving late without a reset)."""
        boot = bool(raw.status & ST_BOOT)
        if self._last_t_us is None:
            self._last_t_us, self._last_seq, self._last_boot = raw.t_us, raw.seq, boot
            self._t_node_base = raw.t_us * 1e-6
            return True
        d_us = (raw.t_us - self._last_t_us) & 0xFFFFFFFF
        if d_us == 0 and raw.seq == self._last_seq:
            self.counters["duplicate"] += 1
            return False
        backwards = d_us >= 0x80000000
        boot_edge = boot and not self._last_boot
        back_us = 0x100000000 - d_us
        # a late sample: < 1 s back, and its seq behind the last by as many periods (one of
        # the node's first BOOT_SAMPLES, late, brings ST_BOOT back without any reset)
        periods_back = round(back_us * 1e-6 * self.cfg.rate_hz)
        late = backwards and back_us < 1_000_000 and (
            abs(((self._last_seq - raw.seq) & 0xFF) - periods_back) <= 1)
        if backwards and back_us < 1_000_000 and (late or not boot_edge):
            self.counters["out_of_order"] += 1    # < 1 s back and no new boot: not a reset
            return False
        if backwards or boot_edge:
            self.counters["sender_resets"] += 1
            self.epoch += 1
            self._offset = None
            self._t_node_base = raw.t_us * 1e-6
        else:
            self._t_node_base += d_us * 1e-6
            period = 1.0 / self.cfg.rate_hz
            by_seq = (raw.seq - self._last_seq - 1) & 0xFF
            by_time = max(0, int(round(d_us * 1e-6 / period)) - 1)
            missed = by_time if by_time > 255 else by_seq
            if missed:
                self.counters["gaps"] += 1
                self.counters["samples_missed"] += missed
        self._last_t_us, self._last_seq, self._last_boot = raw.t_us, raw.seq, boot
        return True

    def _offset_update(self, t_node: float, t_rx: float) -> float:
        o = t_rx - t_node
        if self._offset is None or o < self._offset:
            self._offset = o
        else:
            self._offset = min(o, self._offset + self.cfg.drift_ppm * 1e-6
                               * max(0.0, t_node - self._offset_t))
        self._offset_t = t_node
        return self._offset


class ImuBridge:
    """Reads a python-can bus and calls `on_sample` for every good sample (see module doc)."""

    def __init__(self, config: BridgeConfig, on_sample: Callable[[ImuSample], None],
                 clock: Callable[[], float] = time.monotonic,
                 bus_factory: Callable[[BridgeConfig], Any] | None = None) -> None:
        self.cfg = config
        self.on_sample = on_sample
        self.clock = clock
        self.assembler = SampleAssembler(config)
        self.counters = self.assembler.counters
        self._bus_factory = bus_factory or _open_bus
        self.bus: Any = None
        self.bus_off = False
        self.stale = True
        self.state = "starting"
        self.last_error = ""
        self._last_frame_rx: float | None = None
        self._opened_at = 0.0
        self._backoff = 0.1
        self._next_open = 0.0
        self._logged: dict[str, int] = {}
        self._next_log = 0.0

    # ---- frame path (usable without a bus) -------------------------------------------------
    def process(self, msg: Any, t_rx: float) -> ImuSample | None:
        """Handle one python-can Message (or anything with its attributes)."""
        self._last_frame_rx = t_rx
        if getattr(msg, "is_error_frame", False):
            self.counters["error_frames"] += 1
            cls = int(msg.arbitration_id)
            if cls & CAN_ERR_BUSOFF and not self.bus_off:
                self.bus_off = True
                self.counters["bus_off"] += 1
                log.warning("IMU bus: bus-off")
            if cls & CAN_ERR_RESTARTED:
                self.bus_off = False
            return None
        s = self.assembler.push_frame(int(msg.arbitration_id), bytes(msg.data), t_rx,
                                      bool(msg.is_extended_id),
                                      bool(getattr(msg, "is_remote_frame", False)))
        if s is None:
            return None
        self.bus_off = False       # frames flow again: the controller recovered
        if self.stale:
            self.stale = False
        try:
            self.on_sample(s)
        except Exception:          # a consumer bug must not stop the bridge
            log.exception("on_sample failed")
        return s

    def log_drops(self, now: float, every_s: float = 5.0) -> None:
        """One warning per `every_s` with the frames dropped since the last one, by reason."""
        if now < self._next_log:
            return
        self._next_log = now + every_s
        keys = ("foreign_id", "bad_length", "crc", "group_crc", "incomplete", "duplicate",
                "wrong_node", "out_of_order", "samples_missed")
        delta = {k: self.counters[k] - self._logged.get(k, 0) for k in keys}
        delta = {k: v for k, v in delta.items() if v}
        if delta:
            log.warning("IMU frames dropped in the last %.0f s: %s", every_s,
                        ", ".join(f"{k} {v}" for k, v in delta.items()))
            self._logged.update({k: self.counters[k] for k in keys})

    def check_stale(self, now: float) -> None:
        last = self.assembler.last_sample_rx
        stale = last is None or now - last > self.cfg.stale_after_s
        if stale and not self.stale and last is not None:
            self.counters["stale"] += 1
            log.warning("IMU data stale (no sample for %.3f s)", now - last)
        self.stale = stale

    def health(self) -> dict[str, Any]:
        if self.bus is None:
            state = "no_bus"
        elif self.bus_off:
            state = "bus_off"
        elif self.stale:
            state = "stale"
        else:
            state = "ok"
        self.state = state
        return {"state": state, "ok": state == "ok", "interface": self.cfg.interface,
                "channel": self.cfg.channel, "node_id": self.cfg.node_id,
                "epoch": self.assembler.epoch, "last_error": self.last_error,
                **self.counters}

    # ---- bus loop --------------------------------------------------------------------------
    def _close(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as e:   # closing a broken interface may raise anything
                log.debug("bus shutdown: %s", e)
        self.bus = None

    def _try_open(self, now: float) -> None:
        if now < self._next_open:
            return
        try:
            self.bus = self._bus_factory(self.cfg)
            self._opened_at = self.clock()
            self._last_frame_rx = None
            self._backoff = 0.1
            log.info("IMU bus open: %s %s", self.cfg.interface, self.cfg.channel)
        except Exception as e:       # python-can raises many types for a missing device
            self.counters["open_failures"] += 1
            self.last_error = f"open {self.cfg.interface} {self.cfg.channel}: {e}"
            log.warning("%s (retry in %.1f s)", self.last_error, self._backoff)
            self._next_open = now + self._backoff
            self._backoff = min(2.0, self._backoff * 2)

    def step(self) -> None:
        """One iteration: open if needed, receive one frame (or time out), check health."""
        now = self.clock()
        if self.bus is None:
            self._try_open(now)
            if self.bus is None:
                time.sleep(min(self.cfg.poll_s, max(0.0, self._next_open - now)))
                return
        try:
            msg = self.bus.recv(timeout=self.cfg.poll_s)
        except Exception as e:       # can.CanError, OSError, serial errors: reopen
            self.counters["bus_errors"] += 1
            self.last_error = f"recv: {e}"
            log.warning("IMU bus error: %s; reopening", e)
            self._close()
            self.counters["reopens"] += 1
            return
        now = self.clock()
        if msg is not None:
            self.process(msg, now)
        self.check_stale(now)
        self.log_drops(now)
        last = self._last_frame_rx if self._last_frame_rx is not None else self._opened_at
        if now - last > self.cfg.reopen_after_s:
            self.last_error = f"no frames for {now - last:.1f} s"
            log.warning("IMU bus silent for %.1f s; reopening", now - last)
            self._close()
            self.counters["reopens"] += 1

    def run(self, stop: threading.Event, duration: float | None = None) -> dict[str, Any]:
        """Loop until `stop` is set (or `duration` s passed); returns the final health."""
        t_end = math.inf if duration is None else self.clock() + duration
        try:
            while not stop.is_set() and self.clock() < t_end:
                self.step()
            return self.health()
        finally:
            self._close()


def _open_bus(cfg: BridgeConfig) -> Any:
    import can

    kw: dict[str, Any] = dict(cfg.options)
    if cfg.interface in ("socketcan",):
        kw.setdefault("fd", cfg.fd)
    elif cfg.interface == "slcan":
        if cfg.bitrate is not None:
            kw.setdefault("bitrate", cfg.bitrate)
    elif cfg.interface == "socketcand":
        # python-can retries a refused connection for 10 s without a way out: probe first
        import socket

        host, port = kw.get("host", "127.0.0.1"), int(kw.get("port", 29536))
        with socket.create_connection((host, port), timeout=0.5):
            pass
        # python-can logs a warning for every TCP read that splits a frame: normal under load
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    elif cfg.bitrate is not None:
        kw.setdefault("bitrate", cfg.bitrate)
    return can.Bus(interface=cfg.interface, channel=cfg.channel, **kw)
