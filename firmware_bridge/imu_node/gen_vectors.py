"""Generate vectors.json once (committed): SI sample values -> raw integers -> expected frame
bytes, from the DBC via cantools (firmware_bridge.can_codec). The C tests encode every vector
bit-exactly and the Python decoder decodes every vector bit-exactly; regenerate only when the
protocol version changes: `python -m firmware_bridge.imu_node.gen_vectors`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from firmware_bridge.can_codec import (
    ST_ACCEL_OK,
    ST_BOOT,
    ST_FUSION_OK,
    ST_GYRO_OK,
    ImuCodec,
    crc8_j1850,
    crc16_ccitt,
    raw_from_si,
)

OUT = Path(__file__).resolve().parent / "vectors.json"
OK = ST_GYRO_OK | ST_ACCEL_OK | ST_FUSION_OK


def _case(codec: ImuCodec, name: str, node_id: int, seq: int, t_us: int, quat, gyro, accel,
          temp_c: float, status: int, calib: int) -> dict:
    raw = raw_from_si(seq, t_us, quat, gyro, accel, temp_c, status, calib)
    fd_id, fd_data = codec.encode_fd(raw, node_id)
    return {
        "name": name, "node_id": node_id,
        "input": {"seq": seq, "t_us": t_us, "quat": [float(v) for v in quat],
                  "gyro": [float(v) for v in gyro], "accel": [float(v) for v in accel],
                  "temp_c": float(temp_c), "status": status, "calib": calib},
        "raw": {"seq": raw.seq, "t_us": raw.t_us, "quat": list(raw.quat), "gyro": list(raw.gyro),
                "accel": list(raw.accel), "temp": raw.temp, "status": raw.status,
                "calib": raw.calib},
        "frames": [{"id": i, "data": d.hex()} for i, d in codec.encode(raw, node_id)],
        "fd": {"id": fd_id, "data": fd_data.hex()},
    }


def cases(codec: ImuCodec) -> list[dict]:
    h = math.sqrt(0.5)
    out = [
        _case(codec, "zeros", 0, 0, 0, [0, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0, 0, 0),
        _case(codec, "identity_at_rest", 0, 1, 5000, [1, 0, 0, 0], [0, 0, 0],
              [0, 0, 9.80665], 24.6, OK, 0xFF),
        _case(codec, "rocking", 2, 77, 123456789, [0.9659, 0.0, 0.2588, 0.0],
              [0.12, -1.5, 0.031], [-2.54, 0.4, 9.3], 31.2, OK, 0xFC),
        _case(codec, "negative_halfway", 5, 200, 2**31 + 17, [-h, h, -0.0001, 0.00005],
              [-0.00055, 0.00056, -36.0], [-0.005, 0.005, -0.015], -12.5, OK, 0x3F),
        _case(codec, "saturated_gyro_accel", 1, 3, 1000, [1, 0, 0, 0], [50.0, -40.0, 36.41],
              [400.0, -327.69, 327.67], 130.0, OK, 0xFF),
        _case(codec, "quat_out_of_range", 0, 4, 2000, [2.5, 0, 0, 0], [0, 0, 0], [0, 0, 9.8],
              -140.0, OK | ST_BOOT, 0x00),
        _case(codec, "wrap_and_last_node", 15, 255, 2**32 - 1, [0.5, 0.5, 0.5, 0.5],
              [1.0, 2.0, 3.0], [-1.0, -2.0, -3.0], 25.0, OK | ST_BOOT, 0x55),
        _case(codec, "reserved_status_bits", 7, 128, 99, [0, 0, 0, 1], [0, 0, 0], [0, 0, 0],
              0.49, 0xE7, 0xAA),
    ]
    rng = np.random.default_rng(20261212)
    for k in range(40):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        out.append(_case(codec, f"random_{k:02d}", int(rng.integers(0, 16)),
                         int(rng.integers(0, 256)), int(rng.integers(0, 2**32)),
                         [round(float(v), 6) for v in q],
                         [round(float(v), 5) for v in rng.normal(scale=3.0, size=3)],
                         [round(float(v), 4) for v in rng.normal(scale=6.0, size=3)],
                         round(float(rng.uniform(-20, 60)), 2), OK | int(rng.integers(0, 2)) * 16,
                         int(rng.integers(0, 256))))
    return out


def crc_checks() -> dict:
    blobs = [b"", b"123456789", bytes(range(32)), b"\xff" * 9, b"\x00\x01\x34\x12"]
    return {"crc8_j1850": [{"data": b.hex(), "crc": crc8_j1850(b)} for b in blobs],
            "crc16_ccitt_false": [{"data": b.hex(), "crc": crc16_ccitt(b)} for b in blobs]}


def main() -> int:
    codec = ImuCodec()
    doc = {"protocol": "rockwalk-imu-node 1", "dbc": "imu_node.dbc",
           "quantisation": "raw = saturate(round_half_away(float32(x) * float32(lsb)))",
           "lsb": {"quat": 16384, "gyro": 900, "accel": 100, "temp": 1},
           "crc": crc_checks(), "vectors": cases(codec)}
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {len(doc['vectors'])} vectors to {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
