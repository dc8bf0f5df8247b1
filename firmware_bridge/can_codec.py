"""The IMU node's CAN frame format (firmware_bridge/imu_node/imu_node.dbc), encoded and decoded
with cantools on that DBC, plus the CRCs and the fixed-point quantisation the firmware uses.

One sample = 5 classic frames (IMU_TIME, IMU_GYRO, IMU_ACCEL, IMU_QUAT_WX, IMU_QUAT_YZ, in
ascending ID order so a controller that sends its mailboxes by priority keeps the order), or one
32-byte IMU_FD_SAMPLE on CAN-FD. Classic frames: byte 0 = SEQ, byte 7 = CRC-8/SAE-J1850 over
(ID lo, ID hi, bytes 0..6); the last frame carries GROUP_CRC16 over the whole sample. The C
library in imu_node/ packs the same bytes (checked on the shared vectors in imu_node/vectors.json).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cantools
import numpy as np

DBC_PATH = Path(__file__).resolve().parent / "imu_node" / "imu_node.dbc"
BASE_ID = 0x100
NODE_STRIDE = 16
N_NODES = 16
MSG_TIME, MSG_GYRO, MSG_ACCEL, MSG_QUAT_WX, MSG_QUAT_YZ, MSG_FD = 0, 1, 2, 3, 4, 8
CLASSIC_MSGS = (MSG_TIME, MSG_GYRO, MSG_ACCEL, MSG_QUAT_WX, MSG_QUAT_YZ)
FRAMES_PER_SAMPLE = len(CLASSIC_MSGS)
FD_LENGTH = 32
MSG_NAMES = {MSG_TIME: "IMU_TIME", MSG_GYRO: "IMU_GYRO", MSG_ACCEL: "IMU_ACCEL",
             MSG_QUAT_WX: "IMU_QUAT_WX", MSG_QUAT_YZ: "IMU_QUAT_YZ", MSG_FD: "IMU_FD_SAMPLE"}

# LSB per SI unit (BNO055 output units): quaternion Q14, gyro 900 LSB = 1 rad/s, accel 100 LSB
# = 1 m/s^2, temperature 1 degC.
Q14 = 16384.0
GYRO_LSB = 900.0
ACCEL_LSB = 100.0

ST_GYRO_OK, ST_ACCEL_OK, ST_FUSION_OK, ST_SATURATED, ST_BOOT = 1, 2, 4, 8, 16
STATUS_BITS = (("ST_GYRO_OK", ST_GYRO_OK), ("ST_ACCEL_OK", ST_ACCEL_OK),
               ("ST_FUSION_OK", ST_FUSION_OK), ("ST_SATURATED", ST_SATURATED),
               ("ST_BOOT", ST_BOOT))
BOOT_SAMPLES = 16  # ST_BOOT is set in this many samples after a node reset


class FrameError(ValueError):
    """A frame that is not a valid IMU-node frame; `reason` is the counter it goes to."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def crc8_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF (check 0x4B)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (check 0x29B1)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def quantize(x: float, lsb_per_unit: float, lo: int = -32768, hi: int = 32767
             ) -> tuple[int, bool]:
    """(raw, clipped): round_half_away(float32(x) * float32(lsb)) saturated to [lo, hi], as the
    firmware computes it in single precision; NaN gives (0, True)."""
    v = float(np.float32(x) * np.float32(lsb_per_unit))
    if math.isnan(v):
        return 0, True
    if math.isinf(v):
        return (hi, True) if v > 0 else (lo, True)
    r = math.floor(abs(v) + 0.5)
    r = int(r if v >= 0 else -r)
    if r > hi:
        return hi, True
    if r < lo:
        return lo, True
    return r, False


@dataclass(frozen=True)
class RawSample:
    """One IMU sample as the node sends it: integers in the DBC's raw units."""

    seq: int                              # 0..255
    t_us: int                             # node clock, 0..2^32-1
    quat: tuple[int, int, int, int]       # w, x, y, z, Q14
    gyro: tuple[int, int, int]            # 1/900 rad/s
    accel: tuple[int, int, int]           # 1/100 m/s^2
    temp: int                             # degC, int8
    status: int                           # ST_* bits
    calib: int = 0xFF                     # BNO055 CALIB_STAT: sys<<6 | gyr<<4 | acc<<2 | mag

    def si(self) -> dict[str, object]:
        """Physical values: quat, gyro (rad/s), accel (m/s^2), temp (degC) as float64 arrays."""
        return {"quat": np.array(self.quat, dtype=float) / Q14,
                "gyro": np.array(self.gyro, dtype=float) / GYRO_LSB,
                "accel": np.array(self.accel, dtype=float) / ACCEL_LSB,
                "temp": float(self.temp)}


def raw_from_si(seq: int, t_us: int, quat, gyro, accel, temp_c: float, status: int,
                calib: int = 0xFF) -> RawSample:
    """Quantise a sample in SI units the way the firmware does (imu_sample_from_si in C):
    ST_SATURATED is set if a gyro/accel channel clipped, ST_FUSION_OK cleared if the
    quaternion did not fit or was not finite."""
    qs = [quantize(v, Q14) for v in quat]
    gs = [quantize(v, GYRO_LSB) for v in gyro]
    acs = [quantize(v, ACCEL_LSB) for v in accel]
    t, _ = quantize(temp_c, 1.0, -128, 127)
    status &= 0xFF
    if any(c for _, c in gs) or any(c for _, c in acs):
        status |= ST_SATURATED
    if any(c for _, c in qs):
        status &= ~ST_FUSION_OK
    return RawSample(seq=seq & 0xFF, t_us=int(t_us) & 0xFFFFFFFF,
                     quat=tuple(r for r, _ in qs), gyro=tuple(r for r, _ in gs),
                     accel=tuple(r for r, _ in acs), temp=t, status=status, calib=calib & 0xFF)


def frame_id(node_id: int, msg: int) -> int:
    """The 11-bit ID of message `msg` of node `node_id` (0..15)."""
    if not 0 <= node_id < N_NODES:
        raise ValueError(f"node_id must be 0..{N_NODES - 1}, got {node_id}")
    return BASE_ID + NODE_STRIDE * node_id + msg


def split_id(arbitration_id: int) -> tuple[int, int] | None:
    """(node_id, msg) for an IMU-node ID, None for any other ID."""
    off = arbitration_id - BASE_ID
    if not 0 <= off < NODE_STRIDE * N_NODES:
        return None
    node, msg = divmod(off, NODE_STRIDE)
    if msg not in MSG_NAMES:
        return None
    return node, msg


@dataclass
class DecodedFrame:
    """A frame that passed its length, ID and CRC checks, with its raw signal values."""

    node_id: int
    msg: int
    seq: int
    signals: dict[str, int]
    data: bytes


def _status_signals(status: int) -> dict[str, int]:
    d = {name: int(bool(status & bit)) for name, bit in STATUS_BITS}
    d["ST_RESERVED"] = (status >> 5) & 0x7
    return d


def _status_from(sig: dict[str, int]) -> int:
    s = sum(bit for name, bit in STATUS_BITS if sig[name])
    return s | (sig["ST_RESERVED"] << 5)


def _calib_signals(calib: int) -> dict[str, int]:
    return {"CAL_SYS": (calib >> 6) & 3, "CAL_GYR": (calib >> 4) & 3,
            "CAL_ACC": (calib >> 2) & 3, "CAL_MAG": calib & 3}


def _calib_from(sig: dict[str, int]) -> int:
    return (sig["CAL_SYS"] << 6) | (sig["CAL_GYR"] << 4) | (sig["CAL_ACC"] << 2) | sig["CAL_MAG"]


def _id_bytes(arb: int) -> bytes:
    return bytes((arb & 0xFF, (arb >> 8) & 0xFF))


class ImuCodec:
    """Encoder/decoder of the IMU node's frames on the DBC (cantools, raw values)."""

    def __init__(self, dbc_path: str | Path = DBC_PATH) -> None:
        self.db = cantools.database.load_file(str(dbc_path))
        self.messages = {k: self.db.get_message_by_name(n) for k, n in MSG_NAMES.items()}

    # ---- encoding (the emulator's firmware; the C library does the same) -------------------
    def encode(self, s: RawSample, node_id: int = 0) -> list[tuple[int, bytes]]:
        """The 5 classic frames (id, 8 bytes) of a sample, in sending order."""
        st = _status_signals(s.status)
        sigs = {
            MSG_TIME: {"T_US": s.t_us, **st, "TEMP": s.temp},
            MSG_GYRO: dict(zip(("GX", "GY", "GZ"), s.gyro, strict=True)),
            MSG_ACCEL: dict(zip(("AX", "AY", "AZ"), s.accel, strict=True)),
            MSG_QUAT_WX: {"QW": s.quat[0], "QX": s.quat[1], **_calib_signals(s.calib),
                          "RESERVED": 0},
            MSG_QUAT_YZ: {"QY": s.quat[2], "QZ": s.quat[3], "GROUP_CRC16": 0},
        }
        out: list[tuple[int, bytes]] = []
        group = bytearray([s.seq])
        for msg in CLASSIC_MSGS:
            arb = frame_id(node_id, msg)
            m = self.messages[msg]
            data = bytearray(m.encode({"SEQ": s.seq, **sigs[msg], "CRC8": 0}, scaling=False))
            if msg == MSG_QUAT_YZ:
                group += data[1:5]
                sigs[msg]["GROUP_CRC16"] = crc16_ccitt(bytes(group))
                data = bytearray(m.encode({"SEQ": s.seq, **sigs[msg], "CRC8": 0}, scaling=False))
            else:
                group += data[1:7]
            data[7] = crc8_j1850(_id_bytes(arb) + bytes(data[:7]))
            out.append((arb, bytes(data)))
        return out

    def encode_fd(self, s: RawSample, node_id: int = 0) -> tuple[int, bytes]:
        """The CAN-FD option: one 32-byte frame (id, data)."""
        arb = frame_id(node_id, MSG_FD)
        sig = {"SEQ": s.seq, "T_US": s.t_us, **_status_signals(s.status), "TEMP": s.temp,
               **_calib_signals(s.calib), "RESERVED": 0, "CRC16": 0,
               **dict(zip(("QW", "QX", "QY", "QZ"), s.quat, strict=True)),
               **dict(zip(("GX", "GY", "GZ"), s.gyro, strict=True)),
               **dict(zip(("AX", "AY", "AZ"), s.accel, strict=True))}
        m = self.messages[MSG_FD]
        data = bytearray(m.encode(sig, scaling=False))
        crc = crc16_ccitt(_id_bytes(arb) + bytes(data[:30]))
        data[30], data[31] = crc & 0xFF, crc >> 8
        return arb, bytes(data)

    # ---- decoding (the bridge) -------------------------------------------------------------
    def decode_frame(self, arbitration_id: int, data: bytes, is_extended: bool = False
                     ) -> DecodedFrame:
        """Check and decode one frame; raises FrameError(reason) with reason one of
        foreign_id, bad_length, crc (the bridge's counters)."""
        ids = None if is_extended else split_id(arbitration_id)
        if ids is None:
            raise FrameError("foreign_id", f"0x{arbitration_id:X}")
        node, msg = ids
        data = bytes(data)
        if msg == MSG_FD:
            if len(data) != FD_LENGTH:
                raise FrameError("bad_length", f"{MSG_NAMES[msg]} has {len(data)} bytes, "
                                 f"expected {FD_LENGTH}")
            crc = crc16_ccitt(_id_bytes(arbitration_id) + data[:30])
            if crc != data[30] | (data[31] << 8):
                raise FrameError("crc", f"{MSG_NAMES[msg]} seq {data[0]}")
        else:
            if len(data) != 8:
                raise FrameError("bad_length", f"{MSG_NAMES[msg]} has {len(data)} bytes, "
                                 "expected 8")
            if crc8_j1850(_id_bytes(arbitration_id) + data[:7]) != data[7]:
                raise FrameError("crc", f"{MSG_NAMES[msg]} seq {data[0]}")
        sig = self.messages[msg].decode(data, decode_choices=False, scaling=False)
        return DecodedFrame(node_id=node, msg=msg, seq=int(sig["SEQ"]),
                            signals={k: int(v) for k, v in sig.items()}, data=data)

    def sample_from_frames(self, frames: dict[int, DecodedFrame]) -> RawSample:
        """Join the 5 classic frames of one sample (checked GROUP_CRC16), or one FD frame;
        raises FrameError("group_crc") if the frames do not belong together."""
        if MSG_FD in frames:
            s = frames[MSG_FD].signals
            return RawSample(seq=s["SEQ"], t_us=s["T_US"],
                             quat=(s["QW"], s["QX"], s["QY"], s["QZ"]),
                             gyro=(s["GX"], s["GY"], s["GZ"]), accel=(s["AX"], s["AY"], s["AZ"]),
                             temp=s["TEMP"], status=_status_from(s), calib=_calib_from(s))
        f = [frames[m] for m in CLASSIC_MSGS]
        group = bytes([f[0].seq]) + b"".join(x.data[1:7] for x in f[:4]) + f[4].data[1:5]
        if crc16_ccitt(group) != f[4].signals["GROUP_CRC16"]:
            raise FrameError("group_crc", f"seq {f[0].seq}")
        t, g, a, wx, yz = (x.signals for x in f)
        return RawSample(seq=f[0].seq, t_us=t["T_US"],
                         quat=(wx["QW"], wx["QX"], yz["QY"], yz["QZ"]),
                         gyro=(g["GX"], g["GY"], g["GZ"]), accel=(a["AX"], a["AY"], a["AZ"]),
                         temp=t["TEMP"], status=_status_from(t), calib=_calib_from(wx))


@lru_cache(maxsize=4)
def default_codec(dbc_path: str = str(DBC_PATH)) -> ImuCodec:
    """A shared codec on the packaged DBC (loading the DBC takes a few ms)."""
    return ImuCodec(dbc_path)
