"""The bridge core on python-can frames: reassembly, gaps, garbage, wrong IDs, truncation,
sender resets, stale data, bus-off, reopening; decoded samples equal what was sent."""

from __future__ import annotations

import math
import threading
import time

import can
import numpy as np
import pytest

from firmware_bridge.can_codec import (
    BOOT_SAMPLES,
    ST_ACCEL_OK,
    ST_BOOT,
    ST_FUSION_OK,
    ST_GYRO_OK,
    ImuCodec,
    RawSample,
    raw_from_si,
)
from firmware_bridge.imu_can import BridgeConfig, ImuBridge, ImuSample

OK = ST_GYRO_OK | ST_ACCEL_OK | ST_FUSION_OK
RATE = 200.0


class Node:
    """A test-side node: a stream of physically varying samples and their frames."""

    def __init__(self, node_id: int = 0, fd: bool = False, t0_us: int = 1_000_000) -> None:
        self.codec = ImuCodec()
        self.node_id, self.fd, self.t0_us = node_id, fd, t0_us
        self.k = 0
        self.seq = 0
        self.boot = BOOT_SAMPLES

    def reset(self, t0_us: int = 50_000) -> None:
        self.seq, self.boot, self.t0_us, self.k = 0, BOOT_SAMPLES, t0_us, 0

    def next(self) -> tuple[RawSample, list[tuple[int, bytes]]]:
        t = self.k / RATE
        a = 0.3 * math.sin(2 * math.pi * 0.7 * t)
        quat = [math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]
        st = OK | (ST_BOOT if self.boot else 0)
        self.boot = max(0, self.boot - 1)
        raw = raw_from_si(self.seq, self.t0_us + int(self.k * 1e6 / RATE), quat,
                          [0.3 * math.cos(t), 0.01, -0.02], [0.1, 9.5 * math.cos(a), 1.0],
                          24.0, st)
        self.k += 1
        self.seq = (self.seq + 1) & 0xFF
        frames = [self.codec.encode_fd(raw, self.node_id)] if self.fd else \
            self.codec.encode(raw, self.node_id)
        return raw, frames


def msg(arb: int, data: bytes, fd: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=fd)


def same(s: ImuSample, raw: RawSample) -> bool:
    si = raw.si()
    return (s.seq == raw.seq and s.t_us == raw.t_us and s.status == raw.status
            and np.array_equal(s.quat, si["quat"]) and np.array_equal(s.gyro, si["gyro"])
            and np.array_equal(s.accel, si["accel"]) and s.temp == raw.temp)


def make_bridge(**kw) -> tuple[ImuBridge, list[ImuSample]]:
    got: list[ImuSample] = []
    cfg = BridgeConfig(interface="virtual", channel="t", time_base="node", **kw)
    return ImuBridge(cfg, got.append), got


@pytest.mark.parametrize("fd", [False, True])
def test_clean_stream_decodes_every_sample(fd: bool) -> None:
    br, got = make_bridge()
    node = Node(fd=fd)
    sent = []
    for k in range(600):
        raw, frames = node.next()
        sent.append(raw)
        for arb, data in frames:
            br.process(msg(arb, data, fd), 10.0 + k / RATE)
    assert len(got) == 600 and all(same(s, r) for s, r in zip(got, sent, strict=True))
    h = br.health()
    assert h["gaps"] == 0 and h["samples_missed"] == 0 and h["crc"] == 0
    assert h["sender_resets"] == 0      # the seq wrapped twice (600 > 256) without a gap
    # node clock unwrapped: t_node = t_us in s
    assert got[-1].t_node == pytest.approx(1.0 + 599 / RATE, abs=1e-9)


def test_frame_loss_counts_the_missed_samples_exactly() -> None:
    rng = np.random.default_rng(3)
    br, got = make_bridge()
    node = Node()
    sent = []
    for k in range(2000):
        raw, frames = node.next()
        sent.append(raw)
        for arb, data in frames:
            if rng.random() >= 0.2:
                br.process(msg(arb, data), k / RATE)
    by_key = {(r.seq, r.t_us): r for r in sent}
    assert all(same(s, by_key[(s.seq, s.t_us)]) for s in got)
    h = br.health()
    # a sample survives when all 5 frames do: 0.8^5 = 33 %
    assert 0.27 * 2000 < len(got) < 0.39 * 2000
    first = sent.index(by_key[(got[0].seq, got[0].t_us)])
    last = sent.index(by_key[(got[-1].seq, got[-1].t_us)])
    assert h["samples_missed"] + h["samples"] == last - first + 1
    assert h["incomplete"] > 0 and h["crc"] == 0


def test_garbage_wrong_ids_and_truncated_frames_are_dropped_and_counted() -> None:
    rng = np.random.default_rng(5)
    br, got = make_bridge(node_id=2)
    node = Node(node_id=2)
    other = Node(node_id=3)
    sent = []
    n_trunc = 0
    for k in range(500):
        raw, frames = node.next()
        _, foreign = other.next()
        sent.append(raw)
        t = k / RATE
        for arb, data in frames:
            br.process(msg(arb, data), t)
            j = int(rng.integers(0, 4))
            if j == 0:   # garbage: random ID and bytes, including our own ID range
                arb_g = int(rng.integers(0x120, 0x130)) if rng.random() < 0.5 else \
                    int(rng.integers(0, 0x800))
                br.process(msg(arb_g, rng.integers(0, 256, int(rng.integers(0, 9)),
                                                   dtype=np.uint8).tobytes()), t)
            elif j == 1:  # another node's valid frames and unrelated traffic
                br.process(msg(*foreign[int(rng.integers(0, 5))]), t)
                br.process(msg(0x7DF, b"\x02\x01\x0c"), t)
            elif j == 2:  # a truncated copy
                br.process(msg(arb, data[:int(rng.integers(0, 8))]), t)
                n_trunc += 1
        br.process(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=8), t)
    assert len(got) == 500 and all(same(s, r) for s, r in zip(got, sent, strict=True))
    h = br.health()
    assert h["bad_length"] >= n_trunc and h["wrong_node"] > 0 and h["foreign_id"] > 0
    assert h["remote"] == 500 and h["gaps"] == 0 and h["crc"] > 0


def test_sender_reset_resynchronises_without_a_false_gap() -> None:
    br, got = make_bridge()
    node = Node(t0_us=7_000_000)
    for k in range(300):
        for arb, data in node.next()[1]:
            br.process(msg(arb, data), k / RATE)
    node.reset()
    after = []
    for k in range(300, 400):
        raw, frames = node.next()
        after.append(raw)
        for arb, data in frames:
            br.process(msg(arb, data), k / RATE)
    h = br.health()
    assert h["sender_resets"] == 1 and h["gaps"] == 0 and h["samples"] == 400
    assert all(same(s, r) for s, r in zip(got[300:], after, strict=True))
    assert got[300].seq == 0 and got[300].status & ST_BOOT
    assert got[300].t_node == pytest.approx(0.05)


def test_reset_detected_by_boot_flag_even_if_the_clock_did_not_go_back() -> None:
    br, _ = make_bridge()
    node = Node(t0_us=0)
    for k in range(40):
        for arb, data in node.next()[1]:
            br.process(msg(arb, data), k / RATE)
    node.reset(t0_us=node.t0_us + 10_000_000)    # clock reads later than before
    for k in range(40, 60):
        for arb, data in node.next()[1]:
            br.process(msg(arb, data), k / RATE)
    assert br.health()["sender_resets"] == 1


def test_host_time_base_maps_the_node_clock_onto_the_receive_clock() -> None:
    """t = t_node + min(t_rx - t_node): with latency 2..12 ms and 100 ppm drift, t stays
    within the latency jitter of the true measurement time."""
    rng = np.random.default_rng(1)
    got: list[ImuSample] = []
    br = ImuBridge(BridgeConfig(interface="virtual", channel="t", time_base="host"), got.append)
    node = Node(t0_us=123_000_000)
    t_meas = []
    for k in range(4000):
        tm = 500.0 + k / RATE * (1 + 100e-6)         # host time of the measurement
        t_meas.append(tm)
        for arb, data in node.next()[1]:
            br.process(msg(arb, data), tm + 0.002 + 0.010 * rng.random())
    err = np.array([s.t for s in got]) - np.array(t_meas)
    assert np.all(err[200:] >= 0.0) and np.all(err[200:] < 0.004)
    assert br.counters["late"] == 0
    # a burst that sat 200 ms in a queue is counted late, and does not drag the time base
    for k in range(4000, 4010):
        tm = 500.0 + k / RATE * (1 + 100e-6)
        for arb, data in node.next()[1]:
            br.process(msg(arb, data), tm + 0.2)
    assert br.counters["late"] == 10
    assert got[-1].t - tm < 0.004


def test_stale_and_bus_off_states() -> None:
    br, _ = make_bridge(stale_after_s=0.1)
    br.bus = object()                # a bus is "open" for health()
    node = Node()
    for arb, data in node.next()[1]:
        br.process(msg(arb, data), 1.0)
    br.check_stale(1.05)
    assert br.health()["state"] == "ok"
    br.check_stale(1.2)
    assert br.health()["state"] == "stale" and br.counters["stale"] == 1
    err = can.Message(arbitration_id=0x40, is_error_frame=True, data=b"\x00")
    br.process(err, 1.3)
    assert br.health()["state"] == "bus_off" and br.counters["bus_off"] == 1
    for arb, data in node.next()[1]:      # frames flow again: recovered
        br.process(msg(arb, data), 1.4)
    br.check_stale(1.41)
    assert br.health()["state"] == "ok" and br.counters["error_frames"] == 1


def test_bridge_reads_a_python_can_bus_and_reopens_after_errors() -> None:
    """Through python-can's `virtual` interface (in process); a bus whose recv raises is closed
    and reopened, an interface that cannot open is retried with backoff."""
    channel = f"imu-test-{time.monotonic_ns()}"
    fails = {"open": 2, "recv": 1}
    opened = []

    def factory(cfg: BridgeConfig):
        if fails["open"] > 0:
            fails["open"] -= 1
            raise can.CanInitializationError("adapter not plugged in")
        bus = can.Bus(interface="virtual", channel=cfg.channel)
        opened.append(bus)
        if len(opened) == 1:
            real = bus.recv

            def recv(timeout=None):
                if fails["recv"] > 0 and len(got) >= 5:
                    fails["recv"] -= 1
                    raise can.CanOperationError("device reports an error")
                return real(timeout)
            bus.recv = recv
        return bus

    got: list[ImuSample] = []
    br = ImuBridge(BridgeConfig(interface="virtual", channel=channel, time_base="node"),
                   got.append, bus_factory=factory)
    stop = threading.Event()
    th = threading.Thread(target=br.run, args=(stop,), daemon=True)
    th.start()
    tx = can.Bus(interface="virtual", channel=channel)
    node = Node()
    t_end = time.monotonic() + 10
    while len(got) < 40 and time.monotonic() < t_end:
        for arb, data in node.next()[1]:
            tx.send(msg(arb, data))
        time.sleep(0.005)
    stop.set()
    th.join(timeout=5)
    tx.shutdown()
    h = br.health()
    assert len(got) >= 40
    assert h["open_failures"] == 2 and h["bus_errors"] == 1 and h["reopens"] >= 1
    assert len(opened) >= 2


def test_config_from_a_dict_and_clear_errors() -> None:
    cfg = BridgeConfig.from_dict({"interface": "socketcand", "channel": "can0",
                                  "host": "127.0.0.1", "port": 29536, "node_id": 3})
    assert cfg.interface == "socketcand" and cfg.node_id == 3
    assert cfg.options == {"host": "127.0.0.1", "port": 29536}
    with pytest.raises(ValueError, match="node_id must be 0..15"):
        BridgeConfig(node_id=16)
    with pytest.raises(ValueError, match="time_base must be"):
        BridgeConfig(time_base="wall")


def test_drops_are_logged_once_per_period(caplog: pytest.LogCaptureFixture) -> None:
    br, _ = make_bridge()
    for k in range(50):
        br.process(msg(0x100, b"\x00" * 8), k * 0.01)     # CRC failures
        br.log_drops(k * 0.01, every_s=1.0)
    warnings = [r for r in caplog.records if "dropped" in r.getMessage()]
    assert len(warnings) == 1 and "crc 1" in warnings[0].getMessage()
    assert br.counters["crc"] == 50
