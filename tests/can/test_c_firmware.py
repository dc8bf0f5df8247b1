"""The node's C library itself (through ctypes) packs what the Python encoder packs, on random
samples beyond the vectors, and its frames decode in the bridge across processes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.can_codec import ImuCodec, raw_from_si

from .test_cross_process import Run, assert_bit_exact, recorded

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="gcc/make not installed: the C library cannot be built")


def test_c_and_python_pack_random_samples_identically() -> None:
    from firmware_bridge.can_cfirmware import CFirmware

    c, py = CFirmware(), ImuCodec()
    rng = np.random.default_rng(11)
    for _ in range(2000):
        q = rng.normal(size=4)
        q *= rng.choice([1.0, 1.0, 2.5]) / np.linalg.norm(q)      # some out of Q14 range
        args = (int(rng.integers(0, 256)), int(rng.integers(0, 2**32)), q.tolist(),
                (rng.normal(size=3) * rng.choice([1.0, 40.0])).tolist(),
                (rng.normal(size=3) * rng.choice([5.0, 400.0])).tolist(),
                float(rng.uniform(-200, 200)), int(rng.integers(0, 256)),
                int(rng.integers(0, 256)))
        node = int(rng.integers(0, 16))
        cs, raw = c.sample(*args)
        ref = raw_from_si(*args)
        assert raw == ref, args
        assert c.pack(cs, node) == py.encode(ref, node)
        assert c.pack_fd(cs, node) == py.encode_fd(ref, node)


def test_frames_packed_by_the_c_library_decode_in_the_bridge(tmp_path: Path) -> None:
    rec = tmp_path / "sent.jsonl"
    run = Run(["--transport", "socketcand", "--port", "0", "--duration", "2", "--firmware", "c",
               "--loss", "0.1"], record=rec)
    run.wait()
    h = run.close()
    sent = recorded(rec)
    assert_bit_exact(run.samples, sent)
    assert len(run.samples) > 0.4 * len(sent) and h["crc"] == 0 and h["group_crc"] == 0
