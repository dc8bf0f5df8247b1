"""MCAP files of the bus: self-describing (every channel has its message encoding and schema),
zstd chunks, rotation by size, crash-safe, and the readers analysis/ and replay use.

Crash safety: the writer ends a chunk and flushes the file at least every `flush_s` seconds and
whenever a chunk is full, so after a SIGKILL at most the chunk in progress is lost; the file then
lacks its summary and footer, which the seeking reader needs, so `iter_messages` falls back to
the streaming reader (that stops at the torn tail) and `recover` rewrites such a file into a
complete one.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services.messages import json_schema, schema_name, type_for_key

RAW_SCHEMA = json.dumps({"title": "rw.Raw", "type": "object",
                         "description": "a key without a declared schema"}).encode()


class LogMessage(NamedTuple):
    topic: str
    schema: str
    log_time_ns: int
    data: bytes


class McapLog:
    """Append bus messages to MCAP, one channel per key, rotating at `rotate_bytes`."""

    def __init__(self, path: str | Path, chunk_bytes: int = 256 * 1024,
                 rotate_bytes: int = 1 << 30, flush_s: float = 0.5) -> None:
        self.base = Path(path)
        self.base.parent.mkdir(parents=True, exist_ok=True)
        self.chunk_bytes = chunk_bytes
        self.rotate_bytes = rotate_bytes
        self.flush_s = flush_s
        self.index = 0
        self.files: list[Path] = []
        self.count = 0
        while self._path().exists():  # a restarted logger never overwrites a file
            self.index += 1
        self._open()

    def _path(self) -> Path:
        if self.index == 0:
            return self.base
        return self.base.with_name(f"{self.base.stem}.{self.index:03d}{self.base.suffix}")

    def _open(self) -> None:
        path = self._path()
        self.files.append(path)
        self._f = open(path, "wb")  # noqa: SIM115 - kept open for the writer's life
        self._w = Writer(self._f, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="rockwalk")
        self._fast = _fast_adder(self._w, self.chunk_bytes)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._t_flush = time.monotonic()

    def _channel(self, topic: str, schema: str, schema_data: bytes, encoding: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._w.register_schema(
                    schema, "jsonschema", schema_data)
            cid = self._channels[topic] = self._w.register_channel(topic, encoding, sid)
        return cid

    def write_bus(self, key: str, data: bytes, log_time_ns: int) -> None:
        """A wire message of the bus, untouched, on the channel of its key."""
        cid = self._channels.get(key)
        if cid is not None:
            self._add(cid, data, log_time_ns)
            return
        t = type_for_key(key)
        if t is None:
            cid = self._channel(key, "rw.Raw", RAW_SCHEMA, "json")
        else:
            cid = self._channel(key, schema_name(t), json_schema(t), "json")
        self._add(cid, data, log_time_ns)

    def write(self, topic: str, schema: str, schema_data: bytes, data: bytes,
              log_time_ns: int) -> None:
        """A message of a given JSON schema (the Foxglove visual topics)."""
        self._add(self._channel(topic, schema, schema_data, "json"), data, log_time_ns)

    def _add(self, cid: int, data: bytes, log_time_ns: int) -> None:
        if self._fast is not None:
            self._fast(cid, log_time_ns, data, self.count & 0xFFFFFFFF)
        else:
            self._w.add_message(cid, log_time=log_time_ns, data=data,
                                publish_time=log_time_ns, sequence=self.count & 0xFFFFFFFF)
        self.count += 1
        if self.count % 512 == 0:
            self.maybe_flush()

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._t_flush >= self.flush_s:
            self._w.flush()
            self._t_flush = now
            if self._f.tell() >= self.rotate_bytes:
                self._w.finish()
                self._f.close()
                self.index += 1
                self._open()

    def close(self) -> None:
        self._w.finish()
        self._f.close()


_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish time


def _fast_adder(w: Writer, chunk_bytes: int):
    """The Writer's add_message without its per-field Python record builder: the same bytes,
    statistics, message index and chunking, ~5x faster (the logger's hot path). Relies on the
    internals of mcap 1.6 (pinned); returns None, and the public path is used, if they differ."""
    try:
        stats = w._Writer__statistics
        cb = w._Writer__chunk_builder
        finalize = w._Writer__finalize_chunk
        buf_of = lambda: cb.record_writer._buffer  # noqa: E731 - replaced on every chunk
        buf_of().tell()
        from mcap.records import MessageIndex
    except AttributeError:
        return None
    counts = stats.channel_message_counts
    pack = _MSG.pack

    def add(cid: int, log_time: int, data: bytes, seq: int) -> None:
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        counts[cid] += 1
        stats.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        buf = buf_of()
        idx = cb.message_indices.get(cid)
        if idx is None:
            idx = cb.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
        idx.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(pack(5, 22 + len(data), cid, seq, log_time, log_time))
        buf.write(data)
        if buf.tell() > chunk_bytes:
            finalize()

    return add


def _stream(path: Path) -> Iterator[tuple[str, Schema | None, Channel, Message]]:
    """Records of a possibly torn file, in file order, until the tail that cannot be read."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is not None:
                        yield "ok", schemas.get(ch.schema_id), ch, rec
        except (McapError, EOFError, ValueError, KeyError, OSError) as e:  # the torn tail
            yield f"truncated: {type(e).__name__}: {e}", None, None, None  # type: ignore[misc]
        except Exception as e:  # noqa: BLE001 - zstd errors of a torn chunk
            yield f"truncated: {type(e).__name__}: {e}", None, None, None  # type: ignore[misc]


def log_files(path: str | Path) -> list[Path]:
    """A log and its rotations / continuations (run.mcap, run.001.mcap, ...), in order."""
    p = Path(path)
    out = [p] if p.exists() else []
    out += sorted(p.parent.glob(f"{p.stem}.[0-9][0-9][0-9]{p.suffix}"))
    return out


def is_complete(path: str | Path) -> bool:
    """Whether the file ends with the MCAP magic (finished, with summary and footer)."""
    p = Path(path)
    with open(p, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 16:
            return False
        f.seek(-8, 2)
        return f.read(8) == MAGIC


MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str | Path) -> None:
    """ValueError unless the file starts with the MCAP magic."""
    with open(path, "rb") as f:
        if f.read(8) != MAGIC:
            raise ValueError(f"{path} is not an MCAP file (no MCAP magic at its start)")


def iter_messages(path: str | Path) -> Iterator[LogMessage]:
    """Every message of a log, complete or torn, in file order."""
    check_mcap(path)
    for status, schema, ch, msg in _stream(Path(path)):
        if status != "ok":
            return
        yield LogMessage(ch.topic, schema.name if schema else "", msg.log_time, msg.data)


def recover(path: str | Path, out: str | Path) -> dict:
    """Rewrite a (torn) MCAP file into a complete one; returns what was kept."""
    path, out = Path(path), Path(out)
    check_mcap(path)
    n = 0
    tail = "complete"
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="rockwalk recover")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for status, schema, ch, msg in _stream(path):
            if status != "ok":
                tail = status
                break
            if ch.id not in cids:
                sid = 0
                if schema is not None:
                    if schema.id not in sids:
                        sids[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                            schema.data)
                    sid = sids[schema.id]
                cids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                 dict(ch.metadata))
            w.add_message(cids[ch.id], log_time=msg.log_time, data=msg.data,
                          publish_time=msg.publish_time, sequence=msg.sequence)
            n += 1
        w.finish()
    return {"messages": n, "channels": len(cids), "tail": tail, "out": str(out)}
