"""The IMU node protocol: the DBC, the Python codec and the C library agree on every shared
vector bit-exactly, and the integrity checks catch what they are there to catch."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import cantools
import numpy as np
import pytest

from firmware_bridge.can_codec import (
    DBC_PATH,
    FRAMES_PER_SAMPLE,
    MSG_FD,
    FrameError,
    ImuCodec,
    RawSample,
    crc8_j1850,
    crc16_ccitt,
    quantize,
    raw_from_si,
)

NODE_DIR = DBC_PATH.parent
VECTORS = json.loads((NODE_DIR / "vectors.json").read_text())["vectors"]


@pytest.fixture(scope="module")
def codec() -> ImuCodec:
    return ImuCodec()


def _raw(v: dict) -> RawSample:
    r = v["raw"]
    return RawSample(seq=r["seq"], t_us=r["t_us"], quat=tuple(r["quat"]), gyro=tuple(r["gyro"]),
                     accel=tuple(r["accel"]), temp=r["temp"], status=r["status"],
                     calib=r["calib"])


def test_crc_check_values() -> None:
    # the catalogue check values of the two CRCs over "123456789"
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc16_ccitt(b"123456789") == 0x29B1


@pytest.mark.parametrize("v", VECTORS, ids=[v["name"] for v in VECTORS])
def test_python_decodes_every_vector_bit_exactly(codec: ImuCodec, v: dict) -> None:
    frames = {}
    for f in v["frames"]:
        d = codec.decode_frame(f["id"], bytes.fromhex(f["data"]))
        assert d.node_id == v["node_id"]
        frames[d.msg] = d
    assert codec.sample_from_frames(frames) == _raw(v)
    fd = codec.decode_frame(v["fd"]["id"], bytes.fromhex(v["fd"]["data"]))
    assert codec.sample_from_frames({MSG_FD: fd}) == _raw(v)


@pytest.mark.parametrize("v", VECTORS, ids=[v["name"] for v in VECTORS])
def test_python_encodes_every_vector_bit_exactly(codec: ImuCodec, v: dict) -> None:
    i = v["input"]
    raw = raw_from_si(i["seq"], i["t_us"], i["quat"], i["gyro"], i["accel"], i["temp_c"],
                      i["status"], i["calib"])
    assert raw == _raw(v)
    assert [(fid, d.hex()) for fid, d in codec.encode(raw, v["node_id"])] == \
        [(f["id"], f["data"]) for f in v["frames"]]
    fid, d = codec.encode_fd(raw, v["node_id"])
    assert (fid, d.hex()) == (v["fd"]["id"], v["fd"]["data"])


def test_plain_cantools_reads_the_physical_values() -> None:
    """A user with only the DBC and cantools gets the SI values (node 0 IDs)."""
    db = cantools.database.load_file(str(DBC_PATH))
    assert {m.name: (m.frame_id, m.length, m.is_fd) for m in db.messages} == {
        "IMU_TIME": (0x100, 8, False), "IMU_GYRO": (0x101, 8, False),
        "IMU_ACCEL": (0x102, 8, False), "IMU_QUAT_WX": (0x103, 8, False),
        "IMU_QUAT_YZ": (0x104, 8, False), "IMU_FD_SAMPLE": (0x108, 32, True)}
    n = 0
    for v in VECTORS:
        if v["node_id"] != 0:
            continue
        sig: dict = {}
        for f in v["frames"]:
            sig.update(db.decode_message(f["id"], bytes.fromhex(f["data"])))
        r = v["raw"]
        assert sig["T_US"] == r["t_us"] and sig["SEQ"] == r["seq"]
        assert np.allclose([sig[k] for k in ("QW", "QX", "QY", "QZ")],
                           np.array(r["quat"]) / 16384.0, atol=1e-12)
        assert np.allclose([sig[k] for k in ("GX", "GY", "GZ")],
                           np.array(r["gyro"]) / 900.0, atol=1e-9)
        assert np.allclose([sig[k] for k in ("AX", "AY", "AZ")],
                           np.array(r["accel"]) / 100.0, atol=1e-9)
        fd = db.decode_message(v["fd"]["id"], bytes.fromhex(v["fd"]["data"]))
        assert all(fd[k] == sig[k] for k in ("QW", "GX", "AZ", "T_US", "TEMP"))
        n += 1
    assert n >= 3


def test_every_single_bit_flip_is_caught(codec: ImuCodec) -> None:
    v = VECTORS[2]
    for k, f in enumerate(v["frames"]):
        data = bytes.fromhex(f["data"])
        for bit in range(64):
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            with pytest.raises(FrameError) as e:
                codec.decode_frame(f["id"], bytes(bad))
            assert e.value.reason == "crc", (k, bit)
    # a frame moved to another ID (another node, another message) fails its CRC too
    f = v["frames"][1]
    with pytest.raises(FrameError, match="crc"):
        codec.decode_frame(f["id"] + 16, bytes.fromhex(f["data"]))


def test_group_check_catches_frames_of_two_samples(codec: ImuCodec) -> None:
    a = raw_from_si(9, 1000, [1, 0, 0, 0], [0, 0, 0], [0, 0, 9.8], 20, 7)
    b = raw_from_si(9, 901000, [0.9, 0.1, 0, 0], [0.1, 0, 0], [0, 0, 9.8], 20, 7)
    fa = [codec.decode_frame(i, d) for i, d in codec.encode(a)]
    fb = [codec.decode_frame(i, d) for i, d in codec.encode(b)]
    mixed = {f.msg: f for f in fa}
    mixed[fb[1].msg] = fb[1]         # same seq (256 samples apart): only the group CRC sees it
    with pytest.raises(FrameError, match="group_crc"):
        codec.sample_from_frames(mixed)


def test_length_and_id_checks(codec: ImuCodec) -> None:
    fid, data = codec.encode(raw_from_si(1, 2, [1, 0, 0, 0], [0] * 3, [0] * 3, 0, 7))[0]
    for n in range(8):
        with pytest.raises(FrameError, match="bad_length"):
            codec.decode_frame(fid, data[:n])
    for other in (0x0FF, 0x105, 0x200, 0x7FF):
        with pytest.raises(FrameError, match="foreign_id"):
            codec.decode_frame(other, data)
    with pytest.raises(FrameError, match="foreign_id"):
        codec.decode_frame(fid, data, is_extended=True)


def test_quantisation_rounds_half_away_and_saturates() -> None:
    assert quantize(0.5, 1.0) == (1, False) and quantize(-0.5, 1.0) == (-1, False)
    assert quantize(1.0, 16384.0) == (16384, False)
    assert quantize(40.0, 900.0) == (32767, True)
    assert quantize(float("nan"), 100.0) == (0, True)
    assert quantize(float("-inf"), 100.0) == (-32768, True)
    s = raw_from_si(0, 0, [float("nan"), 0, 0, 0], [50, 0, 0], [0, 0, 0], 20, 7)
    assert s.status & 8 and not s.status & 4     # SATURATED set, FUSION_OK cleared


def classic_frame_bits(n_data: int) -> int:
    """Bits on the wire of a classic base frame with worst-case bit stuffing, incl. IFS."""
    stuffed = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n_data + 15      # SOF .. CRC
    return stuffed + (stuffed - 1) // 4 + 1 + 2 + 7 + 3     # + CRC delim, ACK, EOF, IFS


def test_bus_load_at_200_samples_per_s_from_the_dbc() -> None:
    """The classic frames of one sample, as the DBC declares them, fit 200 samples/s on a
    1 Mbit/s bus with room to spare (docs/adr/0001: 135 bits/frame, 13.5 %)."""
    db = cantools.database.load_file(str(DBC_PATH))
    classic = [m for m in db.messages if not m.is_fd]
    assert len(classic) == FRAMES_PER_SAMPLE
    bits_per_sample = sum(classic_frame_bits(m.length) for m in classic)
    assert classic_frame_bits(8) == 135
    load = 200 * bits_per_sample / 1e6
    assert load < 0.15, f"{load:.1%} of 1 Mbit/s"
    fd = db.get_message_by_name("IMU_FD_SAMPLE")
    assert fd.is_fd and fd.length == 32     # the CAN-FD option carries a sample in one frame


def test_c_library_passes_its_tests_on_the_shared_vectors() -> None:
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("gcc/make not installed: the C library cannot be built on this machine")
    r = subprocess.run(["make", "-C", str(NODE_DIR), "test"], capture_output=True, text=True,
                       timeout=120)
    out = r.stdout + r.stderr
    m = re.search(r"(\d+) vectors, (\d+) passed, (\d+) failed", out)
    assert m, out
    n_vec, passed, failed = (int(x) for x in m.groups())
    assert r.returncode == 0 and failed == 0, out
    assert n_vec == len(VECTORS) and passed > 10 * n_vec


def test_vectors_are_the_committed_generator_output() -> None:
    """vectors.json is what gen_vectors.py writes (no hand edits drifting from the DBC)."""
    from firmware_bridge.imu_node import gen_vectors

    doc = json.loads((NODE_DIR / "vectors.json").read_text())
    assert doc["vectors"] == gen_vectors.cases(ImuCodec())
    assert doc["crc"] == gen_vectors.crc_checks()
    assert Path(NODE_DIR / "imu_node.dbc").read_text().count("BO_ ") >= 6


def test_emulator_constants_match_the_protocol() -> None:
    import firmware_bridge.can_codec as codec
    import sim.imu_node_emulator as emu

    assert emu.BOOT_SAMPLES == codec.BOOT_SAMPLES
    assert emu.FRAMES_PER_SAMPLE == codec.FRAMES_PER_SAMPLE
