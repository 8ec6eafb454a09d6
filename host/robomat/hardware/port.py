"""A beam's byte stream on the host: any pyserial port or URL (:func:`open_port`), wrapped so
that a port that vanishes is a :class:`~robomat.errors.LinkError` (:class:`PortStream`), and
the clock :class:`~robomat.hardware.beam.Beam` waits on (wall time here; the simulator passes
its own)."""

from __future__ import annotations

import socket
import time
from typing import Any, Protocol

import serial

from ..errors import LinkError

DEFAULT_BAUD = 115200


class Clock(Protocol):
    """The client's time: the wall clock for a real beam, the simulated time of a
    :class:`robomat.sim.chain.Chain` (whose ``sleep`` runs the simulation), so that every
    timeout of a simulated run is simulated time and the run is the same for a seed."""

    def now_us(self) -> int: ...
    def sleep(self, dt_s: float) -> None: ...


class WallClock:
    def now_us(self) -> int:
        return time.monotonic_ns() // 1000

    def sleep(self, dt_s: float) -> None:
        time.sleep(dt_s)


WALL_CLOCK = WallClock()


def open_port(url: str, baudrate: int = DEFAULT_BAUD, *, dtr: bool | None = None,
              rts: bool | None = None) -> serial.SerialBase:
    """Open ``url`` (a device path or any pyserial URL) non-blocking; LinkError if it fails.

    ``dtr`` / ``rts`` set the modem lines as the port opens (None: pyserial's default,
    asserted). They matter on an adapter wired DTR -> NRST, RTS -> BOOT0 for flashing
    (docs/board.md): choose the levels that leave the board running."""
    try:
        port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=2.0,
                                     do_not_open=True)
        if dtr is not None:
            port.dtr = dtr
        if rts is not None:
            port.rts = rts
        port.open()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(f"cannot open port {url}: {exc} (check the path or URL, that the "
                        "device is plugged in, or that `robomat sim --pty` is running)") from None
    sock = getattr(port, "_socket", None)  # socket://: pyserial leaves Nagle on, and the
    if sock is not None:                   # link's small frames then wait ~40 ms for ACKs
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass
    return port


class PortStream:
    """The pyserial port as the Link's byte stream, turning OS-level failures of a port
    that vanished (pty closed, adapter unplugged, socket reset) into LinkError."""

    def __init__(self, port: Any, name: str) -> None:
        self.port = port
        self.name = name
        self.lost: str | None = None

    def _fail(self, what: str, exc: BaseException) -> LinkError:
        self.lost = f"port {self.name} lost while {what}: {exc}"
        return LinkError(f"{self.lost} (is the device still connected / the simulator "
                         "still running?)")

    @property
    def in_waiting(self) -> int:
        if self.lost:
            raise LinkError(self.lost)
        try:
            n = int(self.port.in_waiting)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._fail("reading", exc) from None
        if n and getattr(self.port, "timeout", None) == 0:
            # a non-blocking read takes all there is (socket:// reports just 1): the link
            # sees a flood's whole backlog and can skip it (protocol.RX_BACKLOG_MAX)
            return max(n, 4096)
        return n

    def read(self, size: int = 1) -> bytes:
        try:
            data = self.port.read(size)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._fail("reading", exc) from None
        return bytes(data)

    def write(self, data: bytes) -> int | None:
        if self.lost:
            raise LinkError(self.lost)
        try:
            return self.port.write(data)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._fail("writing", exc) from None

    def close(self) -> None:
        try:
            self.port.close()
        except (serial.SerialException, OSError):
            pass
