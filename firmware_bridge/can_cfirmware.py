"""The node's C library (firmware_bridge/imu_node/imu_node.c) called through ctypes, so the
emulator can send frames packed by the very code the node runs (`--firmware c`). Builds
build/libimu_node.so with `make -C firmware_bridge/imu_node shared` when it is missing or
older than the sources."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from firmware_bridge.can_codec import FRAMES_PER_SAMPLE, RawSample

NODE_DIR = Path(__file__).resolve().parent / "imu_node"
LIB = NODE_DIR / "build" / "libimu_node.so"


class _Sample(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint8), ("t_us", ctypes.c_uint32),
                ("quat", ctypes.c_int16 * 4), ("gyro", ctypes.c_int16 * 3),
                ("accel", ctypes.c_int16 * 3), ("temp", ctypes.c_int8),
                ("status", ctypes.c_uint8), ("calib", ctypes.c_uint8)]


class _Frame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint16), ("len", ctypes.c_uint8), ("data", ctypes.c_uint8 * 8)]


class _FdFrame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint16), ("len", ctypes.c_uint8), ("data", ctypes.c_uint8 * 32)]


def build_library() -> Path:
    """Build the shared library if needed; raises RuntimeError with what to install."""
    srcs = [NODE_DIR / "imu_node.c", NODE_DIR / "imu_node.h"]
    if LIB.exists() and LIB.stat().st_mtime >= max(s.stat().st_mtime for s in srcs):
        return LIB
    if shutil.which("make") is None or shutil.which("gcc") is None:
        raise RuntimeError("the C firmware needs gcc and make (apt-get install gcc make), or "
                           "use the Python encoder (--firmware python)")
    r = subprocess.run(["make", "-C", str(NODE_DIR), "shared"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"building {LIB.name} failed:\n{r.stdout}{r.stderr}")
    return LIB


class CFirmware:
    """imu_sample_from_si + imu_pack / imu_pack_fd of the C library."""

    def __init__(self) -> None:
        self.lib = ctypes.CDLL(str(build_library()))
        f = ctypes.c_float
        self.lib.imu_sample_from_si.argtypes = [
            ctypes.POINTER(_Sample), ctypes.c_uint8, ctypes.c_uint32, f * 4, f * 3, f * 3, f,
            ctypes.c_uint8, ctypes.c_uint8]
        self.lib.imu_sample_from_si.restype = None
        self.lib.imu_pack.argtypes = [ctypes.POINTER(_Sample), ctypes.c_uint8,
                                      _Frame * FRAMES_PER_SAMPLE]
        self.lib.imu_pack_fd.argtypes = [ctypes.POINTER(_Sample), ctypes.c_uint8,
                                         ctypes.POINTER(_FdFrame)]

    def sample(self, seq: int, t_us: int, quat: Sequence[float], gyro: Sequence[float],
               accel: Sequence[float], temp_c: float, status: int, calib: int = 0xFF
               ) -> tuple[_Sample, RawSample]:
        s = _Sample()
        self.lib.imu_sample_from_si(ctypes.byref(s), seq & 0xFF, t_us & 0xFFFFFFFF,
                                    (ctypes.c_float * 4)(*quat), (ctypes.c_float * 3)(*gyro),
                                    (ctypes.c_float * 3)(*accel), temp_c, status & 0xFF,
                                    calib & 0xFF)
        raw = RawSample(seq=s.seq, t_us=s.t_us, quat=tuple(s.quat), gyro=tuple(s.gyro),
                        accel=tuple(s.accel), temp=s.temp, status=s.status, calib=s.calib)
        return s, raw

    def pack(self, s: _Sample, node_id: int) -> list[tuple[int, bytes]]:
        out = (_Frame * FRAMES_PER_SAMPLE)()
        if self.lib.imu_pack(ctypes.byref(s), node_id, out) != 0:
            raise ValueError(f"imu_pack refused node_id {node_id}")
        return [(fr.id, bytes(fr.data[:fr.len])) for fr in out]

    def pack_fd(self, s: _Sample, node_id: int) -> tuple[int, bytes]:
        fr = _FdFrame()
        if self.lib.imu_pack_fd(ctypes.byref(s), node_id, ctypes.byref(fr)) != 0:
            raise ValueError(f"imu_pack_fd refused node_id {node_id}")
        return fr.id, bytes(fr.data[:fr.len])
