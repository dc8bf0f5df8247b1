"""The far ends of the two cross-process CAN transports python-can speaks and a field user also
has (docs/adr/0001-can-transport.md): the adapter side of an slcan (Lawicel ASCII) serial link
on a pseudo-terminal, as a CANable / USB-slcan adapter presents it, and a socketcand server
(rawmode) on TCP, as socketcand on a Linux CAN box presents it. The IMU node emulator sends its
frames through one of these; the bridge reads them with python-can's `slcan` or `socketcand`
interface unchanged, exactly as in the field.

Both drop frames instead of blocking when the reader is slow (a real adapter overruns the same
way) and count the drops.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import selectors
import socket
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

RxCallback = Callable[[int, bytes, bool], None]   # (arbitration_id, data, is_extended)
_FD_LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _fd_dlc(n: int) -> int:
    for code, length in enumerate(_FD_LEN):
        if length >= n:
            return code
    raise ValueError(f"a CAN-FD frame carries at most 64 bytes, got {n}")


class SlcanPtyAdapter:
    """An slcan adapter on a pty: the bridge opens the slave (python-can `slcan`, channel =
    `link` or `path`), this side answers the Lawicel commands (S/Y bitrate, O open, C close, V,
    N, F) and writes received frames as `tIIILDD..` (classic) or `dIIIL..` / `bIIIL..` (FD)."""

    def __init__(self, link: str | Path | None = None, max_buffer: int = 65536) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # not held: the master then sees EIO when the host closes its side
        fl = fcntl.fcntl(self.master, fcntl.F_GETFL)
        fcntl.fcntl(self.master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self.link = Path(link) if link else None
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
            self.link.symlink_to(self.path)
        self.channel = str(self.link or self.path)
        self.is_open = False
        self.bitrate_cmd = ""
        self.on_rx: RxCallback | None = None
        self.stats = {"frames_sent": 0, "frames_dropped": 0, "commands": 0, "host_closed": 0}
        self._out = bytearray()
        self._max = max_buffer
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="slcan-pty", daemon=True)
        self._thread.start()

    def send(self, arbitration_id: int, data: bytes, is_fd: bool = False,
             is_extended: bool = False) -> bool:
        """Queue one frame to the host; False if the channel is closed or the link overran."""
        if is_fd:
            head = ("D%08X" if is_extended else "d%03X") % arbitration_id
            line = f"{head}{_fd_dlc(len(data)):X}{bytes(data).hex().upper()}\r"
        else:
            head = ("T%08X" if is_extended else "t%03X") % arbitration_id
            line = f"{head}{len(data):d}{bytes(data).hex().upper()}\r"
        with self._lock:
            if not self.is_open or len(self._out) + len(line) > self._max:
                self.stats["frames_dropped"] += 1
                return False
            self._out += line.encode()
            self._flush_locked()
        self.stats["frames_sent"] += 1
        return True

    def pending(self) -> int:
        """Bytes not yet read by the host: ours plus those in the pty's input queue."""
        with self._lock:
            n = len(self._out)
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return n
        try:
            buf = fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0")
            return n + int.from_bytes(buf, sys.byteorder)
        except OSError:
            return n
        finally:
            os.close(fd)

    def _flush_locked(self) -> None:
        while self._out:
            try:
                n = os.write(self.master, self._out)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno == errno.EIO:   # host side not open
                    self._out.clear()
                    return
                raise
            del self._out[:n]

    def _reply(self, s: str) -> None:
        with self._lock:
            self._out += s.encode()
            self._flush_locked()

    def _command(self, cmd: str) -> None:
        self.stats["commands"] += 1
        c = cmd[:1]
        if c == "O" or c == "L":
            self.is_open = True
            self._reply("\r")
        elif c == "C":
            self.is_open = False
            self._reply("\r")
        elif c in ("S", "s", "Y"):
            self.bitrate_cmd = cmd
            self._reply("\r")
        elif c == "V":
            self._reply("V1013\r")
        elif c == "N":
            self._reply("NRW01\r")
        elif c == "F":
            self._reply("F00\r")
        elif c in ("t", "T", "d", "D", "b", "B") and self.on_rx is not None:
            try:
                ext = c in ("T", "D", "B")
                n_id = 8 if ext else 3
                arb = int(cmd[1:1 + n_id], 16)
                code = int(cmd[1 + n_id], 16)
                n = code if c in ("t", "T") else _FD_LEN[code]
                data = bytes.fromhex(cmd[2 + n_id:2 + n_id + 2 * n])
                self.on_rx(arb, data, ext)
                self._reply("z\r" if c in ("t", "d", "b") else "Z\r")
            except (ValueError, IndexError):
                self._reply("\a")
        else:
            self._reply("\a")

    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                chunk = os.read(self.master, 4096)
            except BlockingIOError:
                with self._lock:
                    self._flush_locked()
                time.sleep(0.002)
                continue
            except OSError as e:
                if e.errno != errno.EIO:
                    log.warning("slcan pty: %s", e)
                if self.is_open:
                    self.stats["host_closed"] += 1
                self.is_open = False   # host side closed: like an unplugged adapter
                buf.clear()
                time.sleep(0.02)
                continue
            buf += chunk
            while b"\r" in buf:
                i = buf.index(b"\r")
                cmd = buf[:i].decode(errors="replace")
                del buf[:i + 1]
                if cmd:
                    self._command(cmd)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        with contextlib.suppress(OSError):
            os.close(self.master)
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink() and os.readlink(self.link) == self.path:
                    self.link.unlink()


class _Client:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.inbuf = bytearray()
        self.out = bytearray()
        self.state = "hello"   # hello -> opened -> raw
        self.dropped = 0


class SocketcandServer:
    """A minimal socketcand server in rawmode on 127.0.0.1 (by default): a virtual CAN segment.
    Frames given to `send` go to every client in rawmode as `< frame ID SEC.USEC HEX >`; frames a
    client sends (`< send ID LEN B .. >`, python-can's socketcand `send`) go to the other clients
    and to `on_rx`, so a second python-can client can inject traffic. `send_error` emits an
    error frame (`< error ID SEC.USEC >`, python-can gives is_error_frame with that ID). Classic
    frames only: python-can's socketcand interface has no CAN-FD."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, channel: str = "can0",
                 max_buffer: int = 262144) -> None:
        self.channel = channel
        self.on_rx: RxCallback | None = None
        self.stats = {"frames_sent": 0, "frames_dropped": 0, "clients": 0, "frames_received": 0}
        self._max = max_buffer
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((host, port))
        self._lsock.listen(8)
        self._lsock.setblocking(False)
        self.host, self.port = self._lsock.getsockname()[:2]
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._lsock, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="socketcand", daemon=True)
        self._thread.start()

    def pending(self) -> int:
        """Bytes queued for clients and not yet handed to their sockets."""
        with self._lock:
            return sum(len(c.out) for c in self._clients if c.state == "raw")

    @property
    def n_raw_clients(self) -> int:
        with self._lock:
            return sum(c.state == "raw" for c in self._clients)

    def _queue(self, c: _Client, line: bytes) -> bool:
        if len(c.out) + len(line) > self._max:
            c.dropped += 1
            return False
        c.out += line
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            c.state = "dead"
        return True

    def _broadcast(self, line: bytes, skip: _Client | None = None) -> int:
        sent = 0
        with self._lock:
            for c in self._clients:
                if c is not skip and c.state == "raw":
                    if self._queue(c, line):
                        sent += 1
                    else:
                        self.stats["frames_dropped"] += 1
        if sent:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")
        return sent

    def send(self, arbitration_id: int, data: bytes, is_fd: bool = False,
             is_extended: bool = False, timestamp: float | None = None) -> bool:
        """Put one classic frame on the segment; False if no reader took it."""
        if is_fd:
            raise ValueError("socketcand (as python-can speaks it) carries classic CAN only; "
                             "use the slcan transport for CAN-FD")
        ts = time.time() if timestamp is None else timestamp
        ident = f"{arbitration_id:08X}" if is_extended else f"{arbitration_id:03X}"
        line = f"< frame {ident} {ts:.6f} {bytes(data).hex().upper()} >".encode()
        ok = self._broadcast(line) > 0
        if ok:
            self.stats["frames_sent"] += 1
        return ok

    def send_error(self, error_id: int, timestamp: float | None = None) -> None:
        """An error frame with SocketCAN's error class bits in `error_id` (0x40 = bus-off,
        0x100 = controller restarted)."""
        ts = time.time() if timestamp is None else timestamp
        self._broadcast(f"< error {error_id:08X} {ts:.6f} >".encode())

    def _handle(self, c: _Client, cmd: str) -> None:
        words = cmd.split()
        if not words:
            return
        with self._lock:
            if c.state == "hello" and words[0] == "open" and len(words) >= 2:
                if words[1] == self.channel:
                    c.state = "opened"
                    self._queue(c, b"< ok >")
                else:
                    self._queue(c, f"< error could not open bus '{words[1]}' >".encode())
                return
            if c.state == "opened" and words[0] == "rawmode":
                self._queue(c, b"< ok >")
                c.state = "raw_pending"
                return
        if c.state == "raw" and words[0] == "send" and len(words) >= 3:
            try:
                arb = int(words[1], 16)
                n = int(words[2], 16)
                data = bytes(int(b, 16) for b in words[3:3 + n])
            except ValueError:
                return
            self.stats["frames_received"] += 1
            ident = words[1]
            line = f"< frame {ident} {time.time():.6f} {data.hex().upper()} >".encode()
            self._broadcast(line, skip=c)
            if self.on_rx is not None:
                self.on_rx(arb, data, len(ident) != 3)

    def _serve(self) -> None:
        raw_pending_since: dict[int, float] = {}
        while not self._stop.is_set():
            with self._lock:
                for c in self._clients:
                    mask = selectors.EVENT_READ | (selectors.EVENT_WRITE if c.out else 0)
                    with contextlib.suppress(KeyError, ValueError):
                        self._sel.modify(c.sock, mask, c)
            for key, mask in self._sel.select(timeout=0.01):
                if key.data is None:
                    with contextlib.suppress(BlockingIOError):
                        s, _ = self._lsock.accept()
                        s.setblocking(False)
                        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        c = _Client(s)
                        with self._lock:
                            self._clients.append(c)
                            self.stats["clients"] += 1
                            self._queue(c, b"< hi >")
                        self._sel.register(s, selectors.EVENT_READ, c)
                    continue
                if key.data == "wake":
                    with contextlib.suppress(BlockingIOError):
                        self._wake_r.recv(4096)
                    continue
                c = key.data
                if mask & selectors.EVENT_READ:
                    try:
                        chunk = c.sock.recv(4096)
                    except (BlockingIOError, InterruptedError):
                        chunk = None
                    except OSError:
                        chunk = b""
                    if chunk == b"":
                        c.state = "dead"
                    elif chunk:
                        c.inbuf += chunk
                        while b">" in c.inbuf:
                            i = c.inbuf.index(b">")
                            msg = c.inbuf[:i].decode(errors="replace")
                            del c.inbuf[:i + 1]
                            j = msg.find("<")
                            if j >= 0:
                                self._handle(c, msg[j + 1:])
                if mask & selectors.EVENT_WRITE and c.state != "dead":
                    with self._lock:
                        self._queue(c, b"")
            now = time.monotonic()
            with self._lock:
                for c in self._clients:
                    # python-can reads "< ok >" of rawmode with one recv(): let it arrive alone
                    if c.state == "raw_pending":
                        t0 = raw_pending_since.setdefault(id(c), now)
                        if now - t0 > 0.05 and not c.out:
                            c.state = "raw"
                            raw_pending_since.pop(id(c), None)
                dead = [c for c in self._clients if c.state == "dead"]
                for c in dead:
                    self._clients.remove(c)
                    with contextlib.suppress(KeyError, ValueError):
                        self._sel.unregister(c.sock)
                    with contextlib.suppress(OSError):
                        c.sock.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        with self._lock:
            for c in self._clients:
                with contextlib.suppress(OSError):
                    c.sock.close()
            self._clients.clear()
        for s in (self._lsock, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                s.close()
