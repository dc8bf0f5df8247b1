"""The emulator in another process sends real frames through slcan-on-a-pty or socketcand-on-TCP;
the bridge reads them with python-can's own `slcan` / `socketcand` interfaces. Every decoded
sample must equal, bit for bit, a sample the emulator recorded as sent; faults on the wire are
counted and decoding goes on."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.imu_can import BridgeConfig, ImuBridge, ImuSample

ROOT = Path(__file__).resolve().parents[2]


class Run:
    """An emulator process and a bridge thread reading from it."""

    def __init__(self, args: list[str], record: Path | None = None,
                 bridge: ImuBridge | None = None, time_base: str = "node",
                 **bridge_kw) -> None:
        cmd = [sys.executable, "-m", "sim.imu_node_emulator", *args]
        if record is not None:
            cmd += ["--record", str(record)]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line, "emulator did not start"
        self.info = json.loads(line)
        opts = dict(self.info["bus"])
        iface, channel = opts.pop("interface"), opts.pop("channel")
        self.samples: list[ImuSample] = []
        if bridge is None:
            cfg = BridgeConfig(interface=iface, channel=channel, options=opts, time_base=time_base,
                               **bridge_kw)
            bridge = ImuBridge(cfg, self.samples.append)
            self.stop = threading.Event()
            self.thread = threading.Thread(target=bridge.run, args=(self.stop,), daemon=True)
            self.thread.start()
        self.bridge = bridge

    def wait(self, timeout: float = 60.0) -> dict:
        out, _ = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, out
        return json.loads(out.strip().splitlines()[-1])

    def close(self) -> dict:
        self.stop.set()
        self.thread.join(timeout=15)
        return self.bridge.health()


def recorded(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def assert_bit_exact(samples: list[ImuSample], sent: list[dict]) -> None:
    by_key = {(r["seq"], r["t_us"]): r for r in sent}
    assert len(by_key) == len(sent)
    for s in samples:
        r = by_key[(s.seq, s.t_us)]
        assert s.status == r["status"] and s.temp == r["temp"] and s.calib == r["calib"]
        assert np.array_equal(np.round(s.quat * 16384.0).astype(int), r["quat"])
        assert np.array_equal(np.round(s.gyro * 900.0).astype(int), r["gyro"])
        assert np.array_equal(np.round(s.accel * 100.0).astype(int), r["accel"])


def test_socketcand_survives_loss_garbage_wrong_ids_truncation_reset_and_bus_off(
        tmp_path: Path) -> None:
    rec = tmp_path / "sent.jsonl"
    run = Run(["--transport", "socketcand", "--port", "0", "--duration", "4", "--loss", "0.2",
               "--garbage", "0.3", "--wrong-id", "0.3", "--truncate", "0.02",
               "--reset-at", "2.0", "--bus-off-at", "3.0", "--seed", "4"], record=rec)
    emu = run.wait()
    h = run.close()
    sent = recorded(rec)
    assert emu["samples"] == len(sent) and emu["resets"] == 1 and emu["bus_off"] == 1
    assert_bit_exact(run.samples, sent)
    # frames reach the bridge unless lost on the wire or silenced by the bus-off (0.2 s)
    n_live = sum(1 for r in sent if not 3.0 <= r["t_sent"] < 3.2)
    p = (0.8 * 0.98) ** 5
    expect = n_live * p
    assert abs(len(run.samples) - expect) < 5 * math.sqrt(expect * (1 - p)) + 5
    assert h["sender_resets"] == 1 and h["bus_off"] == 1 and h["error_frames"] == 2
    assert h["crc"] > 0 and h["bad_length"] > 0 and h["foreign_id"] > 0
    assert h["incomplete"] > 0 and h["gaps"] > 0
    # it kept decoding after the reset and after the bus-off
    by_key = {(r["seq"], r["t_us"]): r for r in sent}
    t_sim = np.array([by_key[(s.seq, s.t_us)]["t"] for s in run.samples])
    epoch = np.array([by_key[(s.seq, s.t_us)]["epoch"] for s in run.samples])
    assert np.sum((epoch == 1) & (t_sim < 3.0)) > 20          # after the reset
    assert np.sum(t_sim > 3.3) > 20                           # after the bus-off
    assert h["bus_errors"] == 0


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_slcan_pty_delivers_every_sample(tmp_path: Path, fd: bool) -> None:
    rec = tmp_path / "sent.jsonl"
    run = Run(["--transport", "slcan", "--link", str(tmp_path / "ttyIMU0"), "--duration", "2",
               "--rate", "200", *(["--fd"] if fd else [])], record=rec)
    emu = run.wait()
    sent = recorded(rec)
    # read until the bridge has drained the pty
    for _ in range(100):
        if len(run.samples) >= len(sent):
            break
        run.stop.wait(0.05)
    h = run.close()
    assert emu["frames_taken"] == emu["frames"] == len(sent) * (1 if fd else 5)
    assert len(run.samples) == len(sent) >= 390
    assert_bit_exact(run.samples, sent)
    assert h["gaps"] == 0 and h["crc"] == 0 and h["incomplete"] == 0
    # the samples are the object's motion: unit quaternions, gravity in the specific force
    q = np.array([s.quat for s in run.samples])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=2e-4)
    assert np.allclose(np.linalg.norm([s.accel for s in run.samples], axis=1), 9.81, atol=1.5)


@pytest.mark.parametrize("transport", ["slcan", "socketcand"])
def test_bridge_rides_through_an_adapter_unplug_and_a_new_node(tmp_path: Path,
                                                               transport: str) -> None:
    """The link goes away (pty closed / socketcand server gone) and comes back on the same
    channel with a node that booted anew: the bridge reopens and decodes on."""
    if transport == "slcan":
        where = ["--link", str(tmp_path / "ttyIMU1")]
    else:
        from services.launcher import free_port

        where = ["--port", str(free_port())]
    common = ["--transport", transport, *where, "--duration", "3", "--rate", "100"]
    a = Run([*common, "--seed", "1"], reopen_after_s=1.0, rate_hz=100.0)
    a.wait()
    n_a = len(a.samples)
    b = Run([*common, "--seed", "2", "--clock-offset", "100"], bridge=a.bridge)
    b.wait()
    for _ in range(40):
        if a.samples and a.samples[-1].t_node > 102.9:
            break
        a.stop.wait(0.05)
    h = a.close()
    assert n_a > 250
    late = [s for s in a.samples if s.t_node >= 100.0]
    assert len(late) > 250, h          # 300 sent
    # closed and reopened on the same channel (slcan: EIO from the pty is an interface error;
    # socketcand: python-can does not see the closed socket, the silence watchdog does); the
    # new node (ST_BOOT, seq from 0) is a sender reset, not a gap of 100 s
    assert h["reopens"] >= 1, h
    if transport == "slcan":
        assert h["bus_errors"] >= 1, h
    # (socketcand: whether a reopen attempt hits the gap before the new server listens is a
    # matter of timing; the reopen itself is asserted above)
    assert h["sender_resets"] == 1 and h["samples_missed"] < 30, h
