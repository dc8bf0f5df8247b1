"""Property: whatever happens to the frames on the wire (loss, duplication, corruption,
truncation, reordering of neighbours, foreign traffic), the bridge never raises and never
delivers a sample that was not sent, bit for bit."""

from __future__ import annotations

import math

import can
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from firmware_bridge.can_codec import ImuCodec, RawSample, raw_from_si
from firmware_bridge.imu_can import BridgeConfig, ImuBridge, ImuSample

CODEC = ImuCodec()
SENT: list[RawSample] = []
FRAMES: list[tuple[int, bytes]] = []
for k in range(60):
    a = 0.2 * math.sin(k / 7)
    raw = raw_from_si(k & 0xFF, 10_000 + 5000 * k, [math.cos(a), math.sin(a), 0, 0],
                      [0.1 * k, -0.2, 0.3], [0.0, 1.0, 9.7], 22.0, 7 | (16 if k < 16 else 0))
    SENT.append(raw)
    FRAMES += CODEC.encode(raw)
SENT_KEYS = {(r.seq, r.t_us): r for r in SENT}

op = st.one_of(
    st.tuples(st.just("drop"), st.integers(0, len(FRAMES) - 1)),
    st.tuples(st.just("dup"), st.integers(0, len(FRAMES) - 1)),
    st.tuples(st.just("flip"), st.integers(0, len(FRAMES) - 1), st.integers(0, 63)),
    st.tuples(st.just("cut"), st.integers(0, len(FRAMES) - 1), st.integers(0, 7)),
    st.tuples(st.just("swap"), st.integers(0, len(FRAMES) - 2)),
    st.tuples(st.just("dup_sample"), st.integers(0, len(SENT) - 1)),
    st.tuples(st.just("swap_samples"), st.integers(0, len(SENT) - 2)),
    st.tuples(st.just("noise"), st.integers(0, len(FRAMES) - 1), st.integers(0, 0x7FF),
              st.binary(min_size=0, max_size=8)),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(op, max_size=40))
@example(ops=[("swap_samples", 15)])  # the last ST_BOOT sample late: no sender reset
def test_no_crash_and_no_invented_sample(ops: list[tuple]) -> None:
    frames = list(FRAMES)
    for o in ops:
        i = min(o[1], len(frames) - 1)
        if i < 0:
            break
        j = 5 * o[1]
        if o[0] == "dup_sample":          # a gateway repeating a whole sample
            frames[j:j] = FRAMES[j:j + 5]
        elif o[0] == "swap_samples":      # two whole samples in the wrong order
            frames[j:j + 10] = FRAMES[j + 5:j + 10] + FRAMES[j:j + 5]
        elif o[0] == "drop":
            del frames[i]
        elif o[0] == "dup":
            frames.insert(i, frames[i])
        elif o[0] == "flip":
            arb, d = frames[i]
            b = bytearray(d)
            if b:
                b[(o[2] // 8) % len(b)] ^= 1 << (o[2] % 8)
            frames[i] = (arb, bytes(b))
        elif o[0] == "cut":
            frames[i] = (frames[i][0], frames[i][1][:o[2]])
        elif o[0] == "swap" and i + 1 < len(frames):
            frames[i], frames[i + 1] = frames[i + 1], frames[i]
        elif o[0] == "noise":
            frames.insert(i, (o[2], o[3]))
    got: list[ImuSample] = []
    br = ImuBridge(BridgeConfig(interface="virtual", channel="p", time_base="node"), got.append)
    for k, (arb, d) in enumerate(frames):
        br.process(can.Message(arbitration_id=arb, data=d, is_extended_id=False), k * 1e-3)
    for s in got:
        r = SENT_KEYS[(s.seq, s.t_us)]
        si = r.si()
        assert (s.quat == si["quat"]).all() and (s.gyro == si["gyro"]).all()
        assert (s.accel == si["accel"]).all() and s.status == r.status
    assert len({(s.seq, s.t_us) for s in got}) == len(got)      # never twice
    assert br.counters["frames"] == len(frames)
    assert br.counters["sender_resets"] == 0 and br.counters["samples_missed"] < len(SENT)
