"""Serve a byte-stream endpoint (a simulated beam) on a pseudo-terminal or a TCP port.

``robomat sim --pty`` uses :class:`PtyBridge` so that every host tool attaches to a
simulated beam exactly as to a real one: it opens the printed ``/dev/pts/N`` with pyserial
like a USB serial adapter. :class:`TcpBridge` does the same on ``socket://127.0.0.1:PORT``.

The endpoint protocol (what the simulator implements; :class:`StreamEndpoint` makes one of
a simulated chain's host end):

``write(data: bytes) -> None``
    bytes the host sent (the node's base-port UART receive line); called as they arrive.
``read_available() -> bytes``
    every byte the node has transmitted since the last call (may be empty); must not block.
``write_room() -> int`` (optional)
    how many bytes the node's receive line takes now (a UART adapter's transmit FIFO less
    what is still being shifted out). The bridge reads no more than that from the host, so
    a host that writes faster than the line rate is held back by the pty as by a real
    serial port, instead of queueing seconds of bytes ahead of its next request.
``advance(dt_s: float) -> None`` (optional)
    move the simulated time forward by ``dt_s`` seconds. The bridge calls it every tick
    with the real time elapsed since the previous call times ``speed``, so the simulation
    runs in real time (``speed=1``) or ``speed`` times faster. A step can be larger than
    one tick when the machine is loaded: an endpoint with a fixed internal step should
    subdivide it. An endpoint without ``advance`` is driven by its own clock.

All endpoint calls come from the bridge's thread and are made holding :attr:`lock`; hold
it too to touch the endpoint from elsewhere (e.g. a test injecting a fault).

Both pty ends are set raw (no echo, no line discipline, no CR/LF mangling: a frame is
binary). The bridge keeps the slave open itself, so a client may close and reopen the path
without the master seeing a hang-up. Bytes the client does not read pile up in the pty
like in a UART's FIFO; beyond :data:`BACKLOG_MAX` the oldest are dropped and counted, as
a real serial line would lose them.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from types import TracebackType
from typing import Any, Protocol

from ..errors import InputError

BACKLOG_MAX = 1 << 16
DEFAULT_TICK_S = 0.001
READ_MAX = 4096  # bytes taken from the host per read


class Endpoint(Protocol):
    def write(self, data: bytes) -> None: ...
    def read_available(self) -> bytes: ...


class StreamEndpoint:
    """An endpoint from a byte stream (``write``, ``read(n)``, ``in_waiting``) and an
    optional ``advance(dt_s)``, e.g. a simulated chain's host end::

        chain = Chain(8, host="raw")
        PtyBridge(StreamEndpoint(chain.host_stream, chain.run), speed=2.0)
    """

    def __init__(self, stream: Any, advance: Callable[[float], None] | None = None) -> None:
        self.stream = stream
        if advance is not None:
            self.advance = advance

    def write(self, data: bytes) -> None:
        self.stream.write(data)

    def write_room(self) -> int:
        room = getattr(self.stream, "write_room", None)
        return READ_MAX if room is None else int(room)

    def read_available(self) -> bytes:
        waiting = int(self.stream.in_waiting)
        return bytes(self.stream.read(waiting)) if waiting else b""


class _Bridge:
    """The pump shared by the pty and TCP bridges: one thread, one endpoint."""

    def __init__(self, endpoint: Any, speed: float = 1.0, tick_s: float = DEFAULT_TICK_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(speed, int | float) and speed > 0):
            raise InputError(f"speed factor {speed!r} must be > 0")
        if not 0 < tick_s <= 1.0:
            raise InputError(f"tick {tick_s} s must be in (0, 1]")
        for method in ("write", "read_available"):
            if not callable(getattr(endpoint, method, None)):
                raise InputError(f"endpoint {type(endpoint).__name__} has no {method}() "
                                 "(see robomat.sim.ptybridge for the endpoint protocol)")
        self.endpoint = endpoint
        self.clock = clock  # seconds; the real-time base of advance()
        self.speed = float(speed)
        self.tick_s = tick_s
        self.lock = threading.RLock()
        self.bytes_in = 0       # host -> endpoint
        self.bytes_out = 0      # endpoint -> host
        self.dropped = 0        # endpoint bytes lost to a full backlog
        self.sim_time_s = 0.0
        self.thread_error: BaseException | None = None
        self._advance = getattr(endpoint, "advance", None)
        self._room = getattr(endpoint, "write_room", None)
        self._pending = bytearray()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- transport hooks (subclasses)
    def _open(self) -> str:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def _readable(self, timeout_s: float) -> bool:
        raise NotImplementedError

    def _recv(self, max_bytes: int = READ_MAX) -> bytes:
        raise NotImplementedError

    def _send(self, data: bytes) -> int:
        raise NotImplementedError

    # -- lifecycle
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> str:
        """Open the transport, start the pump thread and return the address to connect to."""
        if self._thread is not None:
            raise InputError("bridge already started")
        address = self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__,
                                        daemon=True)
        self._thread.start()
        return address

    def stop(self) -> None:
        """Stop the pump and close the transport (clients see the port vanish). Raises
        RuntimeError if the endpoint raised in the pump thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close()
        if self.thread_error is not None:
            error, self.thread_error = self.thread_error, None
            raise RuntimeError(f"the endpoint failed in the bridge thread: {error!r}") from error

    def serve_forever(self) -> None:
        """Block until :meth:`stop` is called (from another thread) or Ctrl-C; then stop."""
        if self._thread is None:
            self.start()
        try:
            while not self._stop.wait(0.2):
                if not self.running:
                    break
        finally:
            self.stop()

    def __enter__(self) -> _Bridge:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- pump
    def _run(self) -> None:
        try:
            self._pump()
        except BaseException as exc:  # surfaced by stop(): a dead endpoint is a bug
            self.thread_error = exc

    def _pump(self) -> None:
        last = self.clock()
        while not self._stop.is_set():
            with self.lock:
                room = READ_MAX if self._room is None else min(READ_MAX, self._room())
            if room <= 0:
                time.sleep(self.tick_s)  # the line is full: the host's bytes wait in the pty
            elif self._readable(self.tick_s):
                data = self._recv(room)
                if data:
                    self.bytes_in += len(data)
                    with self.lock:
                        self.endpoint.write(data)
            now = self.clock()
            dt = (now - last) * self.speed
            last = now
            with self.lock:
                if self._advance is not None:
                    self._advance(dt)
                    self.sim_time_s += dt
                out = self.endpoint.read_available()
            if out:
                self._pending += out
                excess = len(self._pending) - BACKLOG_MAX
                if excess > 0:
                    del self._pending[:excess]
                    self.dropped += excess
            if self._pending:
                sent = self._send(bytes(self._pending))
                del self._pending[:sent]
                self.bytes_out += sent


class PtyBridge(_Bridge):
    """``endpoint`` on a pseudo-terminal. :meth:`start` returns the slave path (also in
    :attr:`port`), e.g. ``/dev/pts/7``, which pyserial opens like any serial device."""

    def __init__(self, endpoint: Any, speed: float = 1.0, tick_s: float = DEFAULT_TICK_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(endpoint, speed, tick_s, clock)
        self._master = -1
        self._slave = -1
        self.port = ""

    def _open(self) -> str:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        return self.port

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def _readable(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self._master], [], [], timeout_s)
        return bool(ready)

    def _recv(self, max_bytes: int = READ_MAX) -> bytes:
        try:
            return os.read(self._master, max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no slave open (we hold one, so only while closing)
            time.sleep(self.tick_s)
            return b""

    def _send(self, data: bytes) -> int:
        try:
            return os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            return 0  # the pty is full: keep the bytes until the client reads


class TcpBridge(_Bridge):
    """``endpoint`` on a TCP port (one client at a time; the simulation keeps running
    between clients). :meth:`start` returns ``socket://HOST:PORT`` for pyserial."""

    def __init__(self, endpoint: Any, host: str = "127.0.0.1", port: int = 0,
                 speed: float = 1.0, tick_s: float = DEFAULT_TICK_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(endpoint, speed, tick_s, clock)
        self.host = host
        self.requested_port = port
        self.port = 0
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def _open(self) -> str:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, self.requested_port))
        server.listen(1)
        server.setblocking(False)
        self._server = server
        self.port = server.getsockname()[1]
        return self.url

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        self._pending.clear()

    def _close(self) -> None:
        self._drop_client()
        if self._server is not None:
            self._server.close()
            self._server = None

    def _readable(self, timeout_s: float) -> bool:
        assert self._server is not None
        watch = [self._client] if self._client is not None else [self._server]
        ready, _, _ = select.select(watch, [], [], timeout_s)
        if ready and self._client is None:
            client, _ = self._server.accept()
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client
            return False
        return bool(ready)

    def _recv(self, max_bytes: int = READ_MAX) -> bytes:
        if self._client is None:
            return b""
        try:
            data = self._client.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self._drop_client()  # the client hung up
        return data

    def _send(self, data: bytes) -> int:
        if self._client is None:
            return len(data)  # nobody listening: the line's bytes go nowhere
        try:
            return self._client.send(data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            self._drop_client()
            return len(data)


__all__ = ["BACKLOG_MAX", "Endpoint", "PtyBridge", "StreamEndpoint", "TcpBridge"]
