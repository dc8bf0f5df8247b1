"""The IMU node emulator: samples the simulated object like a BNO055-class IMU node and sends its
CAN frames through a real cross-process transport (firmware_bridge/can_transport.py: slcan on a
pty or a socketcand server on 127.0.0.1), which the bridge reads with python-can in another
process, as in the field.

Truth: the 3D DAE (`dynamics.dae.rk4_run` at 1 kHz): free rocking with C held (`rock`, endless)
or the scripted rock-and-walk of `sim.sensors.scripted_walk` (`walk`). Sensor: the shared
BNO055-class `sim.sensors.ImuModel` (noise, bias and bias walk, orientation error, rate,
latency). Node firmware: a sequence counter, ST_BOOT after a reset, a node clock with offset and
drift, quantisation and packing exactly as firmware_bridge/imu_node: the Python encoder on the
DBC, or (`--firmware c`) the node's C library itself through ctypes. Faults injected on the wire:
frame loss, random garbage frames, wrong IDs, truncated frames, sender resets, bus-off (error
frames, socketcand only).

Run standalone: `rockwalk emulate-imu --transport socketcand` (or
`python -m sim.imu_node_emulator`); it prints one JSON line with the python-can settings to use.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

if TYPE_CHECKING:   # the heavy modules load when the emulator runs, not with the CLI parser
    from dynamics.object import ObjectModel
    from firmware_bridge.can_codec import ImuCodec, RawSample

BOOT_SAMPLES = 16         # = firmware_bridge.can_codec.BOOT_SAMPLES (checked in the tests)
FRAMES_PER_SAMPLE = 5
Send = Callable[[int, bytes, bool], bool]     # (arbitration_id, data, is_fd) -> taken


@dataclass
class Faults:
    """Faults on the wire. Probabilities are per frame (loss, truncate) or per sample (garbage,
    wrong_id); resets and bus-off at given sim times or every `reset_every_s`."""

    loss: float = 0.0
    garbage: float = 0.0
    wrong_id: float = 0.0
    truncate: float = 0.0
    reset_every_s: float = 0.0
    reset_at_s: list[float] = field(default_factory=list)
    bus_off_at_s: list[float] = field(default_factory=list)
    bus_off_len_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("loss", "garbage", "wrong_id", "truncate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"fault probability {name} must be in [0, 1], got {v}")


@dataclass
class EmulatorConfig:
    object: str = "medium-steel"
    truth: str = "rock"              # rock (endless) | walk (scripted_walk, needs duration_s)
    nutation_deg: float = 20.0
    amplitude_deg: float = 20.0
    rate_hz: float = 200.0
    node_id: int = 0
    fd: bool = False
    seed: int = 0
    clock_offset_s: float = 0.0      # node clock = (t_sim + offset) * (1 + drift)
    drift_ppm: float = 0.0
    duration_s: float | None = None
    realtime: bool = True
    ideal_sensor: bool = False       # no noise/bias/latency (protocol tests)
    firmware: str = "python"         # python (encoder on the DBC) | c (imu_node.c via ctypes)
    faults: Faults = field(default_factory=Faults)

    def __post_init__(self) -> None:
        if self.truth not in ("rock", "walk"):
            raise ValueError(f"truth must be 'rock' or 'walk', got {self.truth!r}")
        if self.truth == "walk" and not self.duration_s:
            raise ValueError("truth 'walk' is precomputed: give duration_s")
        if not 0 < self.rate_hz <= 1000:
            raise ValueError(f"rate_hz must be in (0, 1000] (the truth runs at 1 kHz), "
                             f"got {self.rate_hz}")
        if not 0 <= self.node_id < 16:
            raise ValueError(f"node_id must be 0..15, got {self.node_id}")
        if self.firmware not in ("python", "c"):
            raise ValueError(f"firmware must be 'python' or 'c', got {self.firmware!r}")


DT = 0.001


def truth_stream(obj: ObjectModel, cfg: EmulatorConfig) -> Iterator[tuple[float, np.ndarray]]:
    """(t, y) at 1 kHz from the DAE: free rocking with C held, or the scripted walk."""
    from dynamics import dae

    if cfg.truth == "walk":
        from sim.sensors import scripted_walk

        tr = scripted_walk(obj, float(cfg.duration_s) + 0.1,
                           nutation=math.radians(cfg.nutation_deg),
                           amplitude=math.radians(cfg.amplitude_deg))
        yield from zip(tr.t, tr.y, strict=True)
        return
    from dynamics.period import release_state

    y = release_state(obj, math.radians(cfg.nutation_deg), math.radians(cfg.amplitude_deg))
    p = np.array(obj.params)
    c = dae.c_position(y[:5], obj.params)
    refs = np.zeros((100, 3, 6))
    refs[:, :, 0], refs[:, :, 1] = c[0], c[1]
    traj = np.empty((100, 10))
    lam = np.empty((0, 4))
    t = 0.0
    yield t, y.copy()
    while True:
        dae.rk4_run(y, p, refs, np.zeros(3), 0.0, DT, traj, lam, np.empty(0))
        for k in range(len(traj)):
            t += DT
            yield t, traj[k].copy()


def make_sensor(obj: ObjectModel, cfg: EmulatorConfig) -> Any:
    """The BNO055-class sensor model (sim.sensors.ImuModel) at the node rate; `ideal_sensor`:
    exact samples of the truth (no noise, no latency, the reference frame's yaw 0)."""
    from sim.sensors import ImuModel, ImuSpec

    if cfg.ideal_sensor:
        return ImuModel(obj, ImuSpec(rate=cfg.rate_hz, yaw_offset=0.0).noise_free())
    return ImuModel(obj, ImuSpec(rate=cfg.rate_hz), seed=cfg.seed)


class NodeFirmware:
    """What runs on the node: counter, boot flag, clock, quantisation, packing."""

    def __init__(self, codec: ImuCodec, cfg: EmulatorConfig) -> None:
        self.codec = codec
        self.cfg = cfg
        self.epoch = 0
        self.seq = 0
        self.boot_left = BOOT_SAMPLES
        self.t_boot = -cfg.clock_offset_s   # sim time at which the node clock read 0
        self.c_lib = None
        if cfg.firmware == "c":
            from firmware_bridge.can_cfirmware import CFirmware

            self.c_lib = CFirmware()

    def reset(self, t_sim: float) -> None:
        """A sender reset: counter restarts at 0, clock restarts, ST_BOOT for 16 samples."""
        self.epoch += 1
        self.seq = 0
        self.boot_left = BOOT_SAMPLES
        self.t_boot = t_sim - 0.05      # the node booted 50 ms before its first sample

    def t_us(self, t_meas: float) -> int:
        return int(round((t_meas - self.t_boot) * (1.0 + self.cfg.drift_ppm * 1e-6) * 1e6))

    def pack(self, sample: Any, temp_c: float) -> tuple[RawSample, list[tuple[int, bytes]]]:
        from firmware_bridge.can_codec import (
            ST_ACCEL_OK,
            ST_BOOT,
            ST_FUSION_OK,
            ST_GYRO_OK,
            raw_from_si,
        )

        status = ST_GYRO_OK | ST_ACCEL_OK | ST_FUSION_OK
        if self.boot_left:
            status |= ST_BOOT
            self.boot_left -= 1
        args = (self.seq, self.t_us(float(sample.t)), [float(v) for v in sample.quat],
                [float(v) for v in sample.gyro], [float(v) for v in sample.accel], temp_c,
                status, 0xFF)
        self.seq = (self.seq + 1) & 0xFF
        if self.c_lib is not None:      # the node's own C code packs the frames
            cs, raw = self.c_lib.sample(*args)
            if self.cfg.fd:
                return raw, [self.c_lib.pack_fd(cs, self.cfg.node_id)]
            return raw, self.c_lib.pack(cs, self.cfg.node_id)
        raw = raw_from_si(*args)
        if self.cfg.fd:
            frames = [self.codec.encode_fd(raw, self.cfg.node_id)]
        else:
            frames = self.codec.encode(raw, self.cfg.node_id)
        return raw, frames


class Emulator:
    """Truth -> sensor -> node firmware -> faults -> transport, paced in real time."""

    def __init__(self, cfg: EmulatorConfig, send: Send,
                 send_error: Callable[[int], None] | None = None,
                 record: TextIO | None = None) -> None:
        from dynamics.object import load_object
        from firmware_bridge.can_codec import ImuCodec

        self.cfg = cfg
        self.obj = load_object(cfg.object)
        self.codec = ImuCodec()
        self.node = NodeFirmware(self.codec, cfg)
        self.sensor = make_sensor(self.obj, cfg)
        self.send = send
        self.send_error = send_error
        self.record = record
        self.rng = np.random.default_rng(cfg.seed + 101)
        self.stats = {"samples": 0, "frames": 0, "frames_taken": 0, "lost": 0, "garbage": 0,
                      "wrong_id": 0, "truncated": 0, "resets": 0, "bus_off": 0}
        self._resets = sorted(cfg.faults.reset_at_s)
        self._bus_offs = sorted(cfg.faults.bus_off_at_s)
        self._next_periodic_reset = cfg.faults.reset_every_s or math.inf
        self._silent_until = -math.inf
        self._truth = truth_stream(self.obj, cfg)
        self._first = next(self._truth)
        make_sensor(self.obj, cfg).sample(0.0, self._first[1])   # compile the kernels now

    def _tx(self, arb: int, data: bytes, is_fd: bool) -> None:
        self.stats["frames"] += 1
        if self.send(arb, data, is_fd):
            self.stats["frames_taken"] += 1

    def _inject(self, frames: list[tuple[int, bytes]]) -> None:
        from firmware_bridge.can_codec import frame_id

        f, rng = self.cfg.faults, self.rng
        for arb, data in frames:
            if f.loss and rng.random() < f.loss:
                self.stats["lost"] += 1
                continue
            if f.truncate and rng.random() < f.truncate:
                self.stats["truncated"] += 1
                data = data[:int(rng.integers(0, len(data)))]
            self._tx(arb, data, self.cfg.fd and len(data) > 8)
        if f.garbage and rng.random() < f.garbage:
            self.stats["garbage"] += 1
            n = int(rng.integers(0, 9))
            base = frame_id(self.cfg.node_id, 0)
            arb = (base + int(rng.integers(0, 16)) if rng.random() < 0.5
                   else int(rng.integers(0, 0x800)))
            self._tx(arb, rng.integers(0, 256, n, dtype=np.uint8).tobytes(), False)
        if f.wrong_id and rng.random() < f.wrong_id:
            self.stats["wrong_id"] += 1
            arb, data = frames[int(rng.integers(0, len(frames)))]
            other = (self.cfg.node_id + 1) % 16
            arb = (frame_id(other, arb - frame_id(self.cfg.node_id, 0)) if rng.random() < 0.5
                   else int(rng.choice([0x080, 0x0FF, 0x200, 0x7FF])))
            self._tx(arb, data, self.cfg.fd)

    def _faults_at(self, t: float) -> None:
        if self._resets and t >= self._resets[0]:
            self._resets.pop(0)
            self._do_reset(t)
        if t >= self._next_periodic_reset:
            self._next_periodic_reset += self.cfg.faults.reset_every_s
            self._do_reset(t)
        if self._bus_offs and t >= self._bus_offs[0]:
            self._bus_offs.pop(0)
            self.stats["bus_off"] += 1
            if self.send_error is not None:
                self.send_error(0x40)
            self._silent_until = t + self.cfg.faults.bus_off_len_s

    def _do_reset(self, t: float) -> None:
        self.stats["resets"] += 1
        self.node.reset(t)

    def handle(self, t: float, y: np.ndarray) -> None:
        """One truth step: sample, pack, send whatever the sensor delivers by t."""
        self._faults_at(t)
        silent = t < self._silent_until
        if not silent and self._silent_until > -math.inf:
            self._silent_until = -math.inf
            if self.send_error is not None:
                self.send_error(0x100)      # controller restarted after bus-off
        for s in self.sensor.sample(t, y):
            raw, frames = self.node.pack(s, 25.0 + 0.01 * t)
            self.stats["samples"] += 1
            if self.record is not None:
                self.record.write(json.dumps({"epoch": self.node.epoch, "t": float(s.t),
                                              "t_sent": t, "mono": time.monotonic(),
                                              **asdict(raw)}) + "\n")
            if not silent:
                self._inject(frames)

    def run(self, stop: threading.Event) -> dict[str, int]:
        t_end = self.cfg.duration_s if self.cfg.duration_s is not None else math.inf
        wall0 = time.monotonic()
        for t, y in itertools.chain([self._first], self._truth):
            if stop.is_set() or t > t_end:
                break
            self.handle(t, y)
            if self.cfg.realtime:
                lag = wall0 + t - time.monotonic()
                if lag > 0.002:
                    time.sleep(lag)
        if self.record is not None:
            self.record.flush()
        return dict(self.stats)


def open_transport(kind: str, port: int = 0, link: str | None = None, channel: str = "can0"
                   ) -> tuple[Any, dict[str, Any]]:
    """Start the far end of a transport; returns it and the bridge's python-can settings."""
    from firmware_bridge.can_transport import SlcanPtyAdapter, SocketcandServer

    if kind == "socketcand":
        srv = SocketcandServer(port=port, channel=channel)
        return srv, {"interface": "socketcand", "channel": channel, "host": srv.host,
                     "port": srv.port}
    if kind == "slcan":
        ad = SlcanPtyAdapter(link=link)
        return ad, {"interface": "slcan", "channel": ad.channel, "bitrate": 1_000_000,
                    "sleep_after_open": 0.0}
    raise ValueError(f"transport must be 'slcan' or 'socketcand', got {kind!r}")


def wait_reader(transport: Any, timeout: float) -> bool:
    """Wait until the bridge has opened the link (rawmode client / slcan 'O')."""
    from firmware_bridge.can_transport import SocketcandServer

    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if (transport.n_raw_clients if isinstance(transport, SocketcandServer)
                else transport.is_open):
            return True
        time.sleep(0.01)
    return False


def build_parser(p: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = p or argparse.ArgumentParser(prog="imu_node_emulator", description=__doc__.split("\n")[0])
    p.add_argument("--transport", choices=("slcan", "socketcand"), default="socketcand",
                   help="slcan: a serial CAN adapter on a pty; socketcand: CAN over TCP on "
                   "127.0.0.1")
    p.add_argument("--port", type=int, default=29536, metavar="PORT",
                   help="socketcand TCP port on 127.0.0.1, 0: any free port; [0, 65535]")
    p.add_argument("--link", default=None, metavar="PATH",
                   help="slcan: a symlink to make to the pty, e.g. /tmp/ttyIMU0")
    p.add_argument("--channel", default="can0", help="socketcand bus name")
    p.add_argument("--object", default="medium-steel", metavar="OBJECT",
                   help="the object the node sits on: a preset or a TOML file")
    p.add_argument("--truth", choices=("rock", "walk"), default="rock",
                   help="rock: free rocking with C fixed; walk: a precomputed walk (needs "
                   "--duration)")
    p.add_argument("--nutation", type=float, default=20.0, metavar="DEG",
                   help="nutation theta of the object; (0, 90) deg")
    p.add_argument("--amplitude", type=float, default=20.0, metavar="DEG",
                   help="spin amplitude of the rocking; (0, 180) deg")
    p.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                   help="samples per second; (0, 1000] Hz")
    p.add_argument("--node-id", type=int, default=0, metavar="N", help="node id; [0, 15]")
    p.add_argument("--fd", action="store_true", help="CAN-FD: one 32-byte frame per sample "
                   "(slcan only)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of sim time; > 0 s (default: until interrupted)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the sensor noise")
    p.add_argument("--clock-offset", type=float, default=0.0, metavar="S",
                   help="offset of the node's clock (s)")
    p.add_argument("--drift-ppm", type=float, default=0.0, metavar="PPM",
                   help="drift of the node's clock (ppm)")
    p.add_argument("--ideal", action="store_true", help="no sensor noise, bias or latency")
    p.add_argument("--firmware", choices=("python", "c"), default="python", help="who packs "
                   "the frames: the Python encoder on the DBC or the node's C library (ctypes)")
    p.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="probability that a frame is lost; [0, 1]")
    p.add_argument("--garbage", type=float, default=0.0, metavar="P",
                   help="probability per sample of a random frame; [0, 1]")
    p.add_argument("--wrong-id", type=float, default=0.0, metavar="P",
                   help="probability per sample of a frame with a wrong id; [0, 1]")
    p.add_argument("--truncate", type=float, default=0.0, metavar="P",
                   help="probability that a frame is truncated; [0, 1]")
    p.add_argument("--reset-every", type=float, default=0.0, metavar="S",
                   help="the sender resets every S seconds, 0: never; >= 0 s")
    p.add_argument("--reset-at", type=float, action="append", default=[], metavar="S",
                   help="the sender resets at t = S s (repeatable)")
    p.add_argument("--bus-off-at", type=float, action="append", default=[], metavar="S",
                   help="bus-off at t = S s (socketcand; repeatable)")
    p.add_argument("--wait-reader", type=float, default=30.0, metavar="S",
                   help="seconds to wait for the bridge to open the bus before sending, 0: "
                   "start at once; >= 0 s")
    p.add_argument("--record", default=None, metavar="FILE",
                   help="write every sample sent (raw) to this JSONL file")
    return p


def config_from_args(a: argparse.Namespace) -> EmulatorConfig:
    if a.fd and a.transport == "socketcand":
        raise ValueError("--fd needs --transport slcan (python-can's socketcand is classic only)")
    return EmulatorConfig(
        object=a.object, truth=a.truth, nutation_deg=a.nutation, amplitude_deg=a.amplitude,
        rate_hz=a.rate, node_id=a.node_id, fd=a.fd, seed=a.seed, clock_offset_s=a.clock_offset,
        drift_ppm=a.drift_ppm, duration_s=a.duration, ideal_sensor=a.ideal,
        firmware=a.firmware,
        faults=Faults(loss=a.loss, garbage=a.garbage, wrong_id=a.wrong_id, truncate=a.truncate,
                      reset_every_s=a.reset_every, reset_at_s=a.reset_at,
                      bus_off_at_s=a.bus_off_at))


def run_from_args(a: argparse.Namespace, out: TextIO = sys.stdout,
                  stop: threading.Event | None = None) -> dict[str, Any]:
    """Start the transport, print its settings (one JSON line), emulate, return the stats."""
    cfg = config_from_args(a)
    stop = stop or threading.Event()
    transport, settings = open_transport(a.transport, a.port, a.link, a.channel)
    record = open(a.record, "w") if a.record else None  # noqa: SIM115
    try:
        err = getattr(transport, "send_error", None)
        emu = Emulator(cfg, lambda i, d, fd: transport.send(i, d, is_fd=fd), err, record)
        out.write(json.dumps({"ready": True, "bus": settings, "rate_hz": cfg.rate_hz,
                              "frames_per_sample": 1 if cfg.fd else FRAMES_PER_SAMPLE,
                              "node_id": cfg.node_id}) + "\n")
        out.flush()
        if a.wait_reader > 0 and not wait_reader(transport, a.wait_reader):
            raise TimeoutError(f"no bridge opened {settings['channel']} within "
                               f"{a.wait_reader:.0f} s")
        stats = emu.run(stop)
        t_end = time.monotonic() + 10.0      # let the reader drain the link before closing it
        while transport.pending() and time.monotonic() < t_end:
            time.sleep(0.02)
        time.sleep(0.1)
        stats["transport"] = dict(transport.stats)
        return stats
    finally:
        if record is not None:
            record.close()
        transport.close()


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        stats = run_from_args(a)
    except (ValueError, TimeoutError) as e:
        print(f"imu_node_emulator: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps({"done": True, **stats}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

