"""A client of the live server (services/viz.py) speaking Foxglove's WebSocket protocol as the
Foxglove app does (subprotocol `foxglove.sdk.v1`, the one foxglove-sdk serves): it reads the
server's info, channel and service advertisements, subscribes to topics, records what arrives
and calls services. Built on `websockets`; used by the tests and bench/bench_viz.py to watch a
SITL walk from outside, as an operator's Foxglove would.

    with LiveClient("ws://127.0.0.1:8765") as c:
        c.subscribe(["/viz/scene", "rw/1/object/state"])
        ...
        c.rate("rw/1/object/state", 5.0)   # messages/s over the last 5 s
        c.call("abort", {})                # the planner's answer
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from collections import defaultdict, deque
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's name for the foxglove.websocket.v1 protocol
OP_MESSAGE_DATA = 0x01
OP_SERVICE_CALL_RESPONSE = 0x03
OP_SERVICE_CALL_REQUEST = 0x02


class LiveError(RuntimeError):
    """The server refused or failed a request (a service call failure, a missing topic)."""


class LiveClient:
    """One WebSocket connection, served by its own thread's asyncio loop; the methods are
    synchronous and thread-safe. `received[topic]` holds (monotonic arrival time, server
    timestamp ns, payload bytes) of the last `keep` messages that arrived on it."""

    def __init__(self, url: str, timeout: float = 20.0, keep: int = 5000) -> None:
        self.url = url
        self.subprotocol: str | None = None  # what the server agreed to
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        # the last `keep` messages of each topic; `counts`, `nbytes`: all that arrived
        self.received: dict[str, deque[tuple[float, int, bytes]]] = defaultdict(
            lambda: deque(maxlen=keep))
        self.counts: dict[str, int] = defaultdict(int)
        self.nbytes = 0
        self.statuses: list[dict[str, Any]] = []
        self._subs: dict[int, str] = {}
        self._calls: dict[int, asyncio.Future] = {}
        self._next_id = 1
        self._lock = threading.Lock()
        self._ws: Any = None
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(timeout,), daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout + 5.0) or self._error is not None:
            self.close()
            raise LiveError(f"cannot connect to {url}: {self._error or 'timed out'}")

    # --- the loop thread -------------------------------------------------------------------------
    def _run(self, timeout: float) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._main(timeout))
        except BaseException as e:  # noqa: BLE001 - reported to the caller
            self._error = e
            self._ready.set()

    async def _main(self, timeout: float) -> None:
        import websockets

        deadline = time.monotonic() + timeout
        while True:  # the server may still be starting: retry until the timeout
            try:
                self._ws = await websockets.connect(self.url, subprotocols=[SUBPROTOCOL],
                                                    max_size=None, open_timeout=5.0)
                self.subprotocol = self._ws.subprotocol
                break
            except (OSError, websockets.exceptions.WebSocketException, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        try:
            async for msg in self._ws:
                if isinstance(msg, str):
                    self._on_text(json.loads(msg))
                else:
                    self._on_binary(msg)
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            for f in self._calls.values():
                if not f.done():
                    f.set_exception(LiveError("the connection closed"))

    def _on_text(self, m: dict[str, Any]) -> None:
        op = m.get("op")
        if op == "serverInfo":
            self.server_info = m
            self._ready.set()
        elif op == "advertise":
            with self._lock:
                for ch in m.get("channels", []):
                    self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            with self._lock:
                gone = set(m.get("channelIds", []))
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
        elif op == "advertiseServices":
            with self._lock:
                for s in m.get("services", []):
                    self.services[s["name"]] = s
        elif op == "serviceCallFailure":
            f = self._calls.pop(int(m.get("callId", -1)), None)
            if f is not None and not f.done():
                f.set_exception(LiveError(str(m.get("message", "service call failed"))))
        elif op == "status":
            self.statuses.append(m)

    def _on_binary(self, data: bytes) -> None:
        op = data[0]
        if op == OP_MESSAGE_DATA:
            sub, t_ns = struct.unpack_from("<IQ", data, 1)
            topic = self._subs.get(sub)
            if topic is not None:
                payload = bytes(data[13:])
                self.received[topic].append((time.monotonic(), t_ns, payload))
                self.counts[topic] += 1
                self.nbytes += len(payload)
        elif op == OP_SERVICE_CALL_RESPONSE:
            _, call_id, n = struct.unpack_from("<III", data, 1)
            f = self._calls.pop(call_id, None)
            if f is not None and not f.done():
                f.set_result(bytes(data[13 + n:]))

    def _submit(self, coro) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self._loop)

    # --- the API ---------------------------------------------------------------------------------
    def wait_for_topics(self, topics: list[str], timeout: float = 20.0) -> None:
        """Until the server has advertised every topic (channels appear with their first
        message on the bus)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if all(t in self.channels for t in topics):
                    return
            time.sleep(0.05)
        with self._lock:
            missing = [t for t in topics if t not in self.channels]
        raise LiveError(f"not advertised within {timeout:.0f} s: {', '.join(missing)}")

    def subscribe(self, topics: list[str], timeout: float = 20.0) -> None:
        """Subscribe to these topics (waiting for their advertisement first)."""
        self.wait_for_topics(topics, timeout)
        subs = []
        with self._lock:
            for t in topics:
                sid = self._next_id
                self._next_id += 1
                self._subs[sid] = t
                subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        self._submit(self._ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                     ).result(5.0)

    def call(self, service: str, request: dict[str, Any] | None = None,
             timeout: float = 10.0) -> dict[str, Any]:
        """Call an advertised service with a JSON request; its JSON response (LiveError for a
        service call failure, with the server's message)."""
        deadline = time.monotonic() + timeout  # the advertisement may follow the server's info
        while service not in self.services and time.monotonic() < deadline:
            time.sleep(0.05)
        with self._lock:
            svc = self.services.get(service)
            call_id = self._next_id
            self._next_id += 1
        if svc is None:
            raise LiveError(f"no service '{service}'; services: {', '.join(self.services)}")
        enc = b"json"
        frame = (struct.pack("<BIII", OP_SERVICE_CALL_REQUEST, svc["id"], call_id, len(enc))
                 + enc + json.dumps(request or {}).encode())

        async def go() -> bytes:
            fut = self._loop.create_future()
            self._calls[call_id] = fut
            await self._ws.send(frame)
            return await asyncio.wait_for(fut, timeout)

        try:
            data = self._submit(go()).result(timeout + 1.0)
        except TimeoutError:
            raise LiveError(f"{service}: no response within {timeout:.0f} s") from None
        return json.loads(data)

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """Every message received on a topic, decoded (JSON)."""
        return [json.loads(p) for _, _, p in list(self.received.get(topic, []))]

    def rate(self, topic: str, window_s: float) -> float:
        """Messages per second that arrived on a topic over the last window_s seconds."""
        now = time.monotonic()
        n = sum(1 for t, _, _ in list(self.received.get(topic, [])) if now - t <= window_s)
        return n / window_s

    def close(self) -> None:
        if self._ws is not None and self._loop.is_running():
            try:
                self._submit(self._ws.close()).result(5.0)
            except Exception:  # noqa: BLE001 - closing: nothing useful to do
                pass
        self._thread.join(5.0)

    def __enter__(self) -> LiveClient:
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()
