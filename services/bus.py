"""The bus: zenoh sessions with explicit endpoints, typed publish/subscribe, queryables.

Sessions never scout by multicast; they connect to (client) or listen on (router, peer) explicit
endpoints. A subscription decodes every payload against its key's schema on the zenoh thread
(msgspec: microseconds) and hands the typed message to a handler that must only enqueue; a
payload that fails is dropped, counted in `counters["decode_errors"]` and logged with its key
(rate-limited), never raised into zenoh.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from services.messages import DecodeError, Keys, Msg, decode, encode, type_for_key

log = logging.getLogger("rockwalk.bus")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@dataclass
class BusConfig:
    """How a session joins the bus. mode: router | peer | client; `connect` endpoints (the
    router for clients), `listen` endpoints (the router's; peers are pinned to loopback)."""

    mode: str = "client"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = field(default_factory=list)
    # security (services/acl.py): user/password of this session, or the router's dictionary
    # file; the router's access_control section; zenoh's transport/link/tls options
    usrpwd: dict[str, str] | None = None
    access_control: dict[str, Any] | None = None
    tls: dict[str, Any] | None = None

    def zenoh_config(self) -> zenoh.Config:
        if self.mode not in ("router", "peer", "client"):
            raise ValueError(f"bus.mode must be router, peer or client, not '{self.mode}'")
        listen = self.listen
        if self.mode == "peer" and not listen:
            listen = ["tcp/127.0.0.1:0"]
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false" if self.mode == "client" else "true")
        c.insert_json5("listen/endpoints", json.dumps(listen))
        c.insert_json5("connect/endpoints", json.dumps(self.connect if self.mode != "router"
                                                      else []))
        if self.usrpwd:
            c.insert_json5("transport/auth/usrpwd", json.dumps(self.usrpwd))
        if self.access_control:
            c.insert_json5("access_control", json.dumps(self.access_control))
        if self.tls:
            c.insert_json5("transport/link/tls", json.dumps(self.tls))
        return c


def open_session(cfg: BusConfig, timeout: float = 10.0) -> zenoh.Session:
    """Open a session; a client retries until the router is up (zenoh fails at once)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(cfg.zenoh_config())
        except zenoh.ZError as e:
            if cfg.mode == "router" or time.monotonic() > deadline:
                # zenoh's message ends with the Rust source line it came from: not for users
                why = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(e)).strip()
                raise ConnectionError(
                    f"cannot open a zenoh {cfg.mode} session on {cfg.connect or cfg.listen}: "
                    f"{why}") from None
            time.sleep(0.1)


class Bus:
    """One service's view of the bus: typed publishers, validated subscribers, queryables,
    liveliness, and the counters its health reports."""

    def __init__(self, session: zenoh.Session, name: str = "") -> None:
        self.session = session
        self.name = name
        self.counters: dict[str, int] = {"msgs_in": 0, "msgs_out": 0, "decode_errors": 0}
        self._lock = threading.Lock()
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._handles: list[Any] = []
        self._last_warn: dict[str, float] = {}
        self.decode_errors_by_key: dict[str, int] = {}

    # --- counters -------------------------------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def _decode_error(self, key: str, err: str) -> None:
        self.count("decode_errors")
        with self._lock:
            self.decode_errors_by_key[key] = self.decode_errors_by_key.get(key, 0) + 1
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) > 1.0:
            self._last_warn[key] = now
            log.warning("dropped a malformed message on %s: %s", key, err)

    # --- publish ------------------------------------------------------------------------------
    def put(self, key: str, msg: Msg, block: bool = False) -> None:
        """Publish a typed message (encoded once, validated as finite). State streams drop
        under congestion (fresh data beats old data; express: no batching delay); block=True
        for streams that must not lose a message."""
        self.put_raw(key, encode(msg), block)

    def put_raw(self, key: str, data: bytes, block: bool = False) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            pub = self._pubs[key] = self.session.declare_publisher(key, congestion_control=cc,
                                                                   express=not block)
        pub.put(data)
        self.count("msgs_out")

    # --- subscribe ---------------------------------------------------------------------------
    def subscribe(self, pattern: str, handler: Callable[[str, Any], None]) -> None:
        """Decode every sample on `pattern` with its key's type and call handler(key, msg) on
        the zenoh thread (the handler must only enqueue). Keys without a schema are errors."""

        def cb(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            t = type_for_key(key)
            if t is None:
                self._decode_error(key, "no schema for this key")
                return
            try:
                msg = decode(t, sample.payload.to_bytes())
            except DecodeError as e:
                self._decode_error(key, str(e))
                return
            self.count("msgs_in")
            try:
                handler(key, msg)
            except Exception:  # a handler bug must not kill zenoh's thread
                log.exception("handler for %s failed", key)
                self.count("handler_errors")

        self._handles.append(self.session.declare_subscriber(pattern, cb))

    def subscribe_raw(self, pattern: str, handler: Callable[[str, bytes], None]) -> None:
        """Raw bytes with their key (the logger: it writes wire bytes untouched)."""

        def cb(sample: zenoh.Sample) -> None:
            self.count("msgs_in")
            handler(str(sample.key_expr), sample.payload.to_bytes())

        self._handles.append(self.session.declare_subscriber(pattern, cb))

    # --- commands -----------------------------------------------------------------------------
    def queryable(self, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        """Serve queries on `key` (the handler enqueues the query; the service replies)."""
        self._handles.append(self.session.declare_queryable(key, handler))

    def liveliness_token(self, service: str) -> None:
        self._handles.append(self.session.liveliness().declare_token(Keys.alive(service)))

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Names of the services whose liveliness tokens are up."""
        out = []
        for rep in self.session.liveliness().get(f"{Keys.ALL[:-3]}/alive/**", timeout=timeout):
            if rep.ok is not None:
                out.append(str(rep.ok.key_expr).rsplit("/", 1)[-1])
        return sorted(out)

    def undeclare_all(self) -> None:
        """Stop receiving (subscribers, queryables, tokens), keep publishing."""
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # noqa: BLE001 - closing: nothing useful to do
                pass
        self._handles.clear()

    def close(self) -> None:
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # noqa: BLE001 - closing: nothing useful to do
                pass
        self._handles.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


def reply_json(query: zenoh.Query, answer: dict[str, Any]) -> None:
    """Answer a command query with one JSON object."""
    query.reply(query.key_expr, json.dumps(answer, default=_json_default).encode())


def _json_default(v: Any) -> Any:
    try:
        import numpy as np

        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, np.generic):
            return v.item()
    except ImportError:  # pragma: no cover
        pass
    return str(v)


def query_args(query: zenoh.Query) -> dict[str, Any]:
    """The JSON object in a query's payload ({} when empty); ValueError when malformed."""
    payload = query.payload
    if payload is None:
        return {}
    data = payload.to_bytes()
    if not data:
        return {}
    try:
        args = json.loads(data)
    except json.JSONDecodeError as e:
        raise ValueError(f"command payload is not JSON: {e}") from None
    if not isinstance(args, dict):
        raise ValueError("command payload must be a JSON object")
    return args


def call(session: zenoh.Session, key: str, args: dict[str, Any] | None = None,
         timeout: float = 3.0) -> dict[str, Any]:
    """Send a command to a queryable and return its JSON answer; TimeoutError if no one
    answered."""
    payload = json.dumps(args or {}).encode()
    for rep in session.get(key, payload=payload, timeout=timeout):
        if rep.ok is not None:
            return json.loads(rep.ok.payload.to_bytes())
        raise RuntimeError(f"{key}: {rep.err.payload.to_bytes().decode(errors='replace')}")
    raise TimeoutError(f"no answer on {key} within {timeout} s (is the service running?)")
