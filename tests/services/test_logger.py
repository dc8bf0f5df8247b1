"""The logger over a real router: every rw/** message into MCAP with its schema, read back by
mcap's own reader; a SIGKILL mid-write leaves a file that reads up to its last chunk and that
`recover` turns into a complete one."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader

from services import messages as m
from services.mcaplog import McapLog, is_complete, iter_messages, recover

LOGGER = """
[services.logger]
kind = "logger"
params = {{ out = "{out}", chunk_kb = {chunk_kb}, flush_s = 0.2, viz_hz = 20.0 }}
"""


def _state(t: float) -> m.ObjectStateMsg:
    return m.ObjectStateMsg(t_meas=t, q=[0.0, 0.0, 0.0, 0.35, 0.1 * t], qd=[0.0] * 5,
                            G=[0.35, 0.0, 0.0], D=[0.0, 0.0, 0.1], C=[0.3, 0.0, 1.4])


def _robot(t: float) -> m.RobotStateMsg:
    return m.RobotStateMsg(t_meas=t, robot_id="arm0", position=[0.3, 0.0, 1.4],
                           velocity=[0.0, 0.0, 0.0])


def _ready(proc, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "ready" in line:
            return
        if proc.poll() is not None:
            raise AssertionError(f"service exited: {proc.stdout.read()}")
    raise AssertionError("service not ready in time")


def test_logger_records_every_key_with_its_schema_and_foxglove_topics(
        router, client, deployment, service_proc, tmp_path, wait_for):
    out = tmp_path / "run.mcap"
    cfg = deployment(router, LOGGER.format(out=out, chunk_kb=64))
    proc = service_proc("logger", cfg)
    _ready(proc)
    pub = client("pub")
    time.sleep(0.3)
    n = 300
    for _ in range(n):
        t = time.monotonic()
        pub.put(m.Keys.OBJECT_STATE, _state(t), block=True)  # reliable: exact counts
        pub.put(m.Keys.robot_state("arm0"), _robot(t), block=True)
        time.sleep(0.002)
    pub.put_raw("rw/1/unknown/thing", b'{"x": 1}')
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert is_complete(out)
    # mcap's own seeking reader (summary, index) and its decoded view of the schemas
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        for ch in channels.values():
            assert ch.schema_id != 0, f"channel {ch.topic} has no schema"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema" and json.loads(schema.data)
            assert ch.message_encoding == "json"
        counts = {}
        for _schema, ch, msg in reader.iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            json.loads(msg.data)  # every message is JSON of its channel
    assert (counts["rw/1/object/state"], counts["rw/1/robot/arm0/state"]) == (n, n)
    assert summary.schemas[channels["rw/1/object/state"].schema_id].name == "rw.ObjectStateMsg"
    assert summary.schemas[channels["/viz/scene"].schema_id].name == "foxglove.SceneUpdate"
    assert summary.schemas[channels["/viz/tf"].schema_id].name == "foxglove.FrameTransform"
    assert counts["/viz/scene"] >= 5
    assert "rw/1/unknown/thing" in channels  # kept, with the raw schema
    assert any(t.startswith("rw/1/health/logger") for t in channels)
    scene = next(json.loads(x.data) for x in iter_messages(out) if x.topic == "/viz/scene")
    ids = {e["id"] for e in scene["entities"]}
    assert ids == {"object", "points", "cables", "labels", "path"}  # the log: every frame whole
    cone = scene["entities"][0]["cylinders"][0]
    assert cone["top_scale"] == 0.0 and cone["size"]["z"] == pytest.approx(1.5)
    if shutil.which("pymcap-cli"):  # an independent CLI, only if already installed
        r = subprocess.run(["pymcap-cli", "info", str(out)], capture_output=True, text=True)
        assert r.returncode == 0


def test_sigkill_mid_write_loses_at_most_the_last_chunk_and_recovers(
        router, client, deployment, service_proc, tmp_path):
    out = tmp_path / "run.mcap"
    cfg = deployment(router, LOGGER.format(out=out, chunk_kb=16))
    proc = service_proc("logger", cfg)
    _ready(proc)
    pub = client("pub")
    time.sleep(0.3)
    sent = 0
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        pub.put(m.Keys.OBJECT_STATE, _state(time.monotonic()), block=True)
        sent += 1
        time.sleep(0.0005)
    time.sleep(0.5)  # more than flush_s: everything sent is in flushed chunks
    proc.kill()  # SIGKILL: no footer, no summary
    proc.wait()
    assert not is_complete(out)
    got = sum(1 for x in iter_messages(out) if x.topic == "rw/1/object/state")
    assert got == sent  # the streaming reader reads every flushed chunk
    rec = recover(out, tmp_path / "recovered.mcap")
    assert rec["messages"] >= got and is_complete(tmp_path / "recovered.mcap")
    with open(tmp_path / "recovered.mcap", "rb") as f:
        reader = make_reader(f)
        n = sum(1 for _s, ch, _m in reader.iter_messages(topics=["rw/1/object/state"]))
        assert all(c.schema_id for c in reader.get_summary().channels.values())
    assert n == got


def test_torn_tail_is_cut_at_the_last_whole_chunk(tmp_path):
    path = tmp_path / "a.mcap"
    log = McapLog(path, chunk_bytes=4096, flush_s=0.0)
    data = m.encode(_state(1.0))
    for k in range(2000):
        log.write_bus(m.Keys.OBJECT_STATE, data, k)
        if k % 100 == 99:
            log.maybe_flush()
    log._w.flush()
    log._f.flush()
    size = path.stat().st_size
    whole = sum(1 for _ in iter_messages(path))
    with open(path, "r+b") as f:  # tear the file in the middle of its last chunk
        f.truncate(size - 700)
    torn = sum(1 for _ in iter_messages(path))
    assert 0 < torn < whole and whole - torn <= 200
    assert recover(path, tmp_path / "b.mcap")["messages"] == torn


def test_rotation_by_size_keeps_every_file_readable(tmp_path):
    path = tmp_path / "run.mcap"
    log = McapLog(path, chunk_bytes=8192, rotate_bytes=50_000, flush_s=0.0)
    data = m.encode(_state(1.0))
    for k in range(6000):
        log.write_bus(m.Keys.OBJECT_STATE, data, k)
    log.close()
    assert len(log.files) >= 3
    total = 0
    for f in log.files:
        assert is_complete(f)
        with open(f, "rb") as fh:
            total += sum(1 for _ in make_reader(fh).iter_messages())
    assert total == 6000


def test_fast_message_path_writes_what_the_public_writer_writes(tmp_path):
    data = m.encode(_robot(1.0))
    out = {}
    for fast in (True, False):
        p = tmp_path / f"{fast}.mcap"
        log = McapLog(p, chunk_bytes=1 << 14)
        if not fast:
            log._fast = None
        for k in range(5000):
            log.write_bus(f"rw/1/robot/r{k & 3}/state", data, 1000 + k)
        log.close()
        with open(p, "rb") as f:
            r = make_reader(f)
            st = r.get_summary().statistics
            out[fast] = ([(c.topic, x.log_time, x.sequence, x.data)
                          for _s, c, x in r.iter_messages()],
                         st.message_count, dict(st.channel_message_counts))
    assert out[True] == out[False]
    assert out[True][1] == 5000
