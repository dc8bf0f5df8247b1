"""CAN throughput of the IMU bridge through the real cross-process transports.

The IMU node emulator runs in another process at `--rate` samples/s (5 classic frames each) and
sends through socketcand on 127.0.0.1 and through slcan on a pty; the bridge reads with
python-can's `socketcand` / `slcan` interfaces and decodes (cantools on the DBC, CRCs, group
check, reassembly). frames_per_s = valid IMU frames decoded per second of wall time between the
first and the last decoded sample (the smaller of the two transports); printed beside the
required rate (200 samples/s x 5 frames = 1000 frames/s) and the offered rate; a second run at
the required rate reports loss and latency there. Also: transport
latency (emulator send -> bridge decode, both on CLOCK_MONOTONIC) and the decode-only capacity of
the codec + reassembly in this process (no transport).

    python bench/bench_can.py --json [--rate 1000] [--duration 4]
                              [--transport both|socketcand|slcan]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_bridge.can_codec import FRAMES_PER_SAMPLE, ImuCodec, raw_from_si  # noqa: E402
from firmware_bridge.imu_can import BridgeConfig, ImuBridge, SampleAssembler  # noqa: E402

REQUIRED_SAMPLES_PER_S = 200.0


def through_transport(transport: str, rate: float, duration: float, tmp: Path) -> dict:
    rec = tmp / f"{transport}.jsonl"
    args = [sys.executable, "-m", "sim.imu_node_emulator", "--transport", transport,
            "--rate", str(rate), "--duration", str(duration), "--record", str(rec)]
    args += ["--port", "0"] if transport == "socketcand" else ["--link", str(tmp / "ttyIMU")]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    info = json.loads(proc.stdout.readline())
    opts = dict(info["bus"])
    iface, channel = opts.pop("interface"), opts.pop("channel")
    samples: list = []
    br = ImuBridge(BridgeConfig(interface=iface, channel=channel, options=opts, rate_hz=rate,
                                time_base="node"), samples.append)
    stop = threading.Event()
    th = threading.Thread(target=br.run, args=(stop,), daemon=True)
    th.start()
    out, _ = proc.communicate(timeout=duration * 4 + 60)
    emu = json.loads(out.strip().splitlines()[-1])
    sent = [json.loads(x) for x in rec.read_text().splitlines()]
    t_end = time.monotonic() + 5.0
    while len(samples) < len(sent) and time.monotonic() < t_end:
        time.sleep(0.05)
    stop.set()
    th.join(timeout=10)
    h = br.health()
    mono = {(r["seq"], r["t_us"]): r["mono"] for r in sent}
    lat = np.array([s.t_rx - mono[(s.seq, s.t_us)] for s in samples
                    if (s.seq, s.t_us) in mono]) * 1e3
    rx = np.array([s.t_rx for s in samples])
    span = float(rx[-1] - rx[0]) if len(rx) > 1 else float("nan")
    fps = (len(samples) - 1) * FRAMES_PER_SAMPLE / span if len(rx) > 1 else 0.0
    return {"frames_per_s": fps, "samples_per_s": fps / FRAMES_PER_SAMPLE,
            "offered_frames_per_s": rate * FRAMES_PER_SAMPLE,
            "samples_sent": len(sent), "samples_decoded": len(samples),
            "frames_dropped_by_link": emu["transport"]["frames_dropped"],
            "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
            "bridge_errors": {k: h[k] for k in ("crc", "group_crc", "bad_length",
                                                "incomplete", "gaps", "bus_errors")}}


def decode_only(n_samples: int = 4000) -> float:
    """Frames/s the codec + reassembly decode in this process (CPU bound, one core)."""
    codec = ImuCodec()
    frames = []
    for k in range(n_samples):
        raw = raw_from_si(k & 0xFF, k * 5000, [1, 0, 0, 0], [0.1, 0.2, 0.3], [0, 0, 9.8], 25, 7)
        frames += codec.encode(raw)
    asm = SampleAssembler(BridgeConfig(interface="virtual", channel="x", time_base="node"), codec)
    t0 = time.perf_counter()
    for i, (arb, data) in enumerate(frames):
        asm.push_frame(arb, data, i * 1e-3)
    dt = time.perf_counter() - t0
    assert asm.counters["samples"] == n_samples
    return len(frames) / dt


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--rate", type=float, default=1000.0, help="emulated samples/s (<= 1000)")
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--transport", choices=("both", "socketcand", "slcan"), default="both")
    a = p.parse_args(argv)
    kinds = ("socketcand", "slcan") if a.transport == "both" else (a.transport,)
    with tempfile.TemporaryDirectory(prefix="rw-bench-can-") as tmp:
        per = {k: through_transport(k, a.rate, a.duration, Path(tmp)) for k in kinds}
        nominal = {k: through_transport(k, REQUIRED_SAMPLES_PER_S, a.duration, Path(tmp))
                   for k in kinds}
    fps = min(r["frames_per_s"] for r in per.values())
    required = REQUIRED_SAMPLES_PER_S * FRAMES_PER_SAMPLE
    out = {"frames_per_s": fps, "required_frames_per_s": required,
           "required": f"{REQUIRED_SAMPLES_PER_S:.0f} samples/s x {FRAMES_PER_SAMPLE} frames",
           "meets_required": fps >= required, "offered_frames_per_s": a.rate * FRAMES_PER_SAMPLE,
           "decode_only_frames_per_s": decode_only(), "transports": per,
           "at_required_rate": {k: {f: r[f] for f in ("frames_per_s", "samples_sent",
                                                     "samples_decoded", "latency_ms_p50",
                                                     "latency_ms_p99")}
                                for k, r in nominal.items()}}
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    return 0 if out["meets_required"] else 1


if __name__ == "__main__":
    sys.exit(main())
