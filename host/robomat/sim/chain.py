"""N copies of the element firmware on a simulated UART chain, and the host at its base.

The nodes are the C of ``firmware/core/rm_node.c`` (through cffi, ``robomat._native``), each
with an ``rm_host_board_t`` as its hardware. Node i's tip port is wired to node i+1's base
port; node 0's base port is wired to the host, which speaks the protocol through
:class:`robomat.firmware.HostLink` exactly as it would to a real board over a serial port.
The tip's tip port is connected to nothing (its bytes are counted and dropped).

Time and the scheduler
    Simulated time ``now_us`` is an integer. All nodes tick together every ``tick_us``
    (``rm_host_chain_tick``); between ticks the scheduler jumps from one wire arrival to
    the next (``links.Wire``: baud rate, latency, order kept), delivers each chunk to the
    receiver's ``rm_node_rx`` (or to the host) with the receiver's clock set to the
    arrival time, then moves what the receiver wrote into its outgoing wires. Nothing
    depends on the wall clock or on dict order: the same arguments and seed give the same
    run, byte for byte (:meth:`Chain.digest`).

Two engines, one model
    The C engine (``firmware/board/host/rm_host_sim.c``) runs that loop for every node and
    wire until the next event Python must see: a chunk for the host, a scheduled stop or
    reset, a tick at or after ``on_tick_wake_us`` (the plant's coupling) or the host
    client's retransmission deadline, or the end of ``run``. The Python loop below stays
    for what only Python models: injected link faults (their draws are Python's
    ``random.Random``), the CAN bus (``sim.can``) and the image engine's subclass, and for
    ``native=False``. Both give the same digest and counters for the same run
    (tests/test_chain_engine.py); the engine is chosen when the chain first runs.

API (the lead's plant / shape-change code builds on this)
    ``Chain(n, seed=0, baud=115200, latency_us=50, tick_us=10_000, link_faults=None,
    temp_c=22.0, host="beam", length_m=None, native=True)``; ``temp_c`` sets every ADC to that
    temperature at start (ADC 0 would read as a shorted sensor); ``link_faults`` is a
    :class:`LinkFaults` for every wire or a dict {wire name: LinkFaults}; wire names are
    ``"host>0"``, ``"0>host"``, ``"i>i+1"``, ``"i+1>i"``.

    running: ``step()`` (to the next event), ``run(dt_s)``, ``run_until(pred, timeout_s)``,
    ``now_s``; ``on_tick``: a callable(chain) run after every node tick at or after
    ``on_tick_wake_us`` (couple a plant here: read ``duties()``, write
    ``set_adc_all(counts)``, and set ``on_tick_wake_us`` to the next coupling time).

    host side: ``host_stream`` is the host's end of the UART to node 0 (``write`` puts
    bytes on the wire at ``now_us``, ``read`` / ``in_waiting`` return what node 0 sent).
    ``beam`` is a :class:`robomat.hardware.beam.Beam` on it whose clock is the simulated time
    (its waits run the chain), the one host API, the same as for a real beam; it keeps a
    ``journal`` of every message. :func:`solve` composes ``Beam.goal`` with the chain's
    wire counters into a :class:`SolveResult`. With ``host="raw"`` there is no ``beam``:
    an outside program owns the stream (``robomat sim --pty``: the bridge paces
    ``run(dt_s)`` against the wall clock).

    hardware: ``set_adc(i, counts)``, ``set_adc_all(counts)``, ``duties()`` (fractions,
    0 for a stopped node: its board's heater deadline cuts the MOSFET), ``temps_c()``
    (each node's last control sample), ``kappa()``/``tau()`` (committed values),
    ``set_state(kappa, tau)`` (test hook: writes the committed values directly).

    faults: ``stop(i, at_s=None)`` (stops ticking and answering), ``reset(i, at_s=None)``
    (rm_node_init again; bytes in flight to it are lost), counters ``link_stats()``,
    ``wire_stats()``, ``node_stats()``.
"""

from __future__ import annotations

import hashlib
import heapq
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import facts
from .. import protocol as P
from .._native import load
from ..errors import InputError, LinkError
from ..firmware import timing
from ..hardware.beam import HOST, NODE_FAULTS, Beam, ChainFault
from ..reference import ik
from .engine import IK_MESSAGES, NO_EVENT, NativeEngine
from .links import LinkFaults, Wire, split_frames
from .plant import BoardIO

__all__ = ["HOST", "NODE_FAULTS", "Chain", "ChainFault", "SimClock", "SolveResult",
           "SimTimeout", "solve"]

Q16 = float(1 << 16)
#: rm_link's counters (shared/facts.json, which rm_link_stats_t is generated from).
LINK_STAT_FIELDS = facts.LINK_STAT_FIELDS
_TX_MAX = 512
#: The transmit FIFO of the host's USB-UART adapter (an FT232R's is 256 bytes): what the
#: host can have queued toward node 0 beyond the line rate (robomat sim --pty).
HOST_TX_FIFO_BYTES = 256
_IK_IDS = frozenset(P.layout(name).id for name in IK_MESSAGES)


class SimTimeout(LinkError):
    """The awaited message did not come within the simulated time limit."""


@dataclass
class SolveResult:
    """One IK solve on the simulated MCUs."""

    kappa: np.ndarray
    tau: np.ndarray
    status: str
    sweeps: int
    error: float                 # scaled tip error norm node 0 reported (Q8.24 as float)
    sim_time_s: float
    wall_time_s: float
    messages_per_node: np.ndarray   # IK frames (goal, prefix, suffix) each node put on a wire
    bytes_per_node: np.ndarray      # their bytes (whole frames, retransmissions included)
    wire_bytes_per_node: np.ndarray  # every byte each node put on its wires meanwhile
    payload_messages_per_node: np.ndarray  # IK payloads each node's links accepted
    faults: list[P.Message] = field(default_factory=list)  # FAULT_REPORTs meanwhile
    reason: str = ""   # why, when status is "aborted" (never empty then)
    fault: ChainFault | None = None  # the lost or restarted node that aborted it, if one did

    @property
    def converged(self) -> bool:
        return self.status == "converged"


class SimClock:
    """The simulated time as a :class:`robomat.hardware.beam.Clock`: sleeping runs the chain,
    and ends early when bytes reach the host (the client has something to read)."""

    def __init__(self, chain: Chain) -> None:
        self.chain = chain

    def now_us(self) -> int:
        return self.chain.now_us

    def sleep(self, dt_s: float) -> None:
        # At least one node tick: the client's polling interval is for a real port; here
        # nothing reaches the host between events, and a delivery ends the sleep at once.
        chain = self.chain
        seen = chain.host_deliveries
        chain.sleep_for_host(max(dt_s, chain.tick_us / 1e6),
                             lambda: chain.host_deliveries != seen)


class _HostStream:
    """The host's end of the base UART: ``write`` puts bytes on the wire to node 0,
    ``read`` returns what has arrived from node 0 (never blocks)."""

    def __init__(self, chain: Chain) -> None:
        self._chain = chain
        self._rx = bytearray()

    def write(self, data: bytes) -> int:
        self._chain._wire_send(self._chain._host_wire, bytes(data))
        return len(data)

    @property
    def write_room(self) -> int:
        """Bytes the line to node 0 takes now: a USB-UART adapter's transmit FIFO
        (HOST_TX_FIFO_BYTES) less what it is still shifting out at the baud rate."""
        chain = self._chain
        wire = chain._wires[chain._host_wire]
        queued = max(0.0, chain._free_at(chain._host_wire) - chain.now_us) / wire.byte_us
        return max(0, HOST_TX_FIFO_BYTES - int(queued + 0.999))

    def read(self, size: int = 1) -> bytes:
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)


class Chain(NativeEngine):
    """See the module docstring."""

    _board_io: BoardIO | None = None

    def __init__(self, n: int, seed: int = 0, baud: int = 115200, latency_us: int = 50,
                 tick_us: int = 10_000,
                 link_faults: LinkFaults | dict[str, LinkFaults] | None = None,
                 temp_c: float = 22.0, host: str = "beam",
                 length_m: float | None = None, native: bool = True) -> None:
        self.native = bool(native)
        if host not in ("beam", "raw"):
            raise InputError(f"host must be 'beam' or 'raw', got {host!r}")
        self.host_mode = host
        self.length_m = length_m  # default element length for solve()
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError(f"n must be an integer >= 1 node, got {n!r}")
        if n > 65533:
            raise InputError(f"n must be <= 65533 (16-bit node index), got {n}")
        if tick_us <= 0:
            raise InputError(f"tick_us must be > 0, got {tick_us}")
        self.n = int(n)
        self.seed = int(seed)
        self.tick_us = int(tick_us)
        mod = load()
        self.ffi, self.lib = mod.ffi, mod.lib
        ffi, lib = self.ffi, self.lib
        assert lib.RM_HOST_TX_BYTES <= _TX_MAX  # _drain empties a ring in one call
        self.boards = ffi.new("rm_host_board_t[]", self.n)
        self.nodes = ffi.new("rm_node_t[]", self.n)
        self.running = ffi.new("uint8_t[]", self.n)
        self._pending = ffi.new("uint32_t[]", self.n)
        self._txbuf = ffi.new("uint8_t[]", _TX_MAX)
        self._room_adc = self.adc_for_temp(temp_c)
        self.now_us = 0
        self._seq = 0
        self._arrivals: list[tuple[int, int, int]] = []   # (time, seq, wire id)
        self._actions: list[tuple[int, int, str, int]] = []
        self._next_tick = 0
        self.on_tick: Callable[[Chain], None] | None = None
        self._make_wires(baud, latency_us, link_faults)
        self.unconnected_bytes = 0
        # what each node put on its wires, counted from the frames themselves
        self._counts = [[0, 0, 0, 0] for _ in range(self.n)]
        for i in range(self.n):
            lib.rm_host_board_init(self.boards + i)
            lib.rm_host_board_set_adc(self.boards + i, self._room_adc)
            self._init_node(i)
        self._adc_view = self._view(self.boards, "rm_host_board_t", np.uint16, "adc_counts")
        self._pwm_view = self._view(self.boards, "rm_host_board_t", np.int16, "pwm_duty_q15")
        self._running_view = np.frombuffer(self.ffi.buffer(self.running, self.n),
                                           dtype=np.uint8)
        self._temp_view = self._view(self.nodes, "rm_node_t", np.int16, "heater", "temp_c_q8")
        self._init_host()

    def _make_wires(self, baud: int, latency_us: int,
                    link_faults: LinkFaults | dict[str, LinkFaults] | None) -> None:
        """The UART chain's wires, each direction its own (every engine wires the same):
        ``_wires`` by id, ``_dest`` id -> (node index or -1 for the host, port), ``_out``
        (node, port) -> id of the wire it transmits on, ``_host_wire`` the host's."""
        self._wires: list[Wire] = []
        self._dest: list[tuple[int, int]] = []
        self._out: dict[tuple[int, int], int] = {}

        def make(name: str, dest: tuple[int, int]) -> int:
            f = link_faults.get(name) if isinstance(link_faults, dict) else link_faults
            self._wires.append(Wire(name, baud, latency_us, self.seed, f))
            self._dest.append(dest)
            return len(self._wires) - 1

        self._host_wire = make("host>0", (0, 0))
        self._out[(0, 0)] = make("0>host", (-1, 0))
        for i in range(self.n - 1):
            self._out[(i, 1)] = make(f"{i}>{i + 1}", (i + 1, 0))
            self._out[(i + 1, 0)] = make(f"{i + 1}>{i}", (i, 1))

    def _init_host(self) -> None:
        """The host's end of the base UART (every engine's chain has the same one), and
        the client on it unless an outside program owns it (``host="raw"``)."""
        self.host_stream = _HostStream(self)
        self.host_deliveries = 0
        self._digest = hashlib.sha256()
        self.beam: Beam | None = None
        if self.host_mode == "beam":
            self.beam = Beam(self.host_stream, clock=SimClock(self), journal=True,
                             timeout_s=max(self.request_limit_s(),
                                           timing.enumeration_limit_us(self.n) / 1e6))

    def request_limit_s(self) -> float:
        """Backstop of a request's round trip: a lost node is reported within the
        silence, and a request crosses at most as many hops as a pass pair."""
        return (timing.lost_after_us() + timing.ik_watchdog_us(self.n)) / 1e6

    def solve_limit_s(self, max_sweeps: int) -> float:
        """Backstop of a whole solve: node 0 ends every pass pair within its watchdog."""
        return (max_sweeps + 1) * timing.ik_watchdog_us(self.n) / 1e6

    # ------------------------------------------------------------------ helpers
    def adc_for_temp(self, temp_c: float) -> int:
        """ADC counts at which the firmware's NTC table reads ``temp_c`` (nearest)."""
        lib = self.lib
        target = int(round(temp_c * 256))
        lo, hi = 0, 4095
        while lo < hi:  # counts rise as the temperature falls
            mid = (lo + hi) // 2
            if lib.rm_ntc_temp_c_q8(mid) > target:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def _init_node(self, i: int) -> None:
        hal = self.lib.rm_host_board_hal(self.boards + i)
        self.lib.rm_host_board_set_now(self.boards + i, self.now_us & 0xFFFFFFFF)
        if self.lib.rm_node_init(self.nodes + i, hal) != 0:
            raise RuntimeError(f"rm_node_init failed for node {i}")
        self.running[i] = 1

    @property
    def now_s(self) -> float:
        return self.now_us / 1e6

    def digest(self) -> str:
        """SHA-256 of every chunk delivered so far (time, wire, bytes): the run's identity."""
        if self._sim is not None:
            out = self.ffi.new("uint8_t[32]")
            self.lib.rm_host_sim_digest(self._sim, out)
            return bytes(out).hex()
        return self._digest.hexdigest()

    # ------------------------------------------------------------------ the wires
    def _wire_send(self, wid: int, data: bytes) -> None:
        if self._sim is not None:
            if self.lib.rm_host_sim_send(self._sim, wid, self.now_us, data, len(data)) != 0:
                raise MemoryError("the simulator's wire queue")
            return
        t = self._wires[wid].send(self.now_us, data)
        if t is not None:
            self._seq += 1
            heapq.heappush(self._arrivals, (t, self._seq, wid))

    def _drain(self, i: int) -> None:
        lib, board = self.lib, self.boards + i
        for port in (0, 1):
            # one call empties the ring: it holds at most _TX_MAX bytes
            k = lib.rm_host_board_drain(board, port, self._txbuf, _TX_MAX)
            if k == 0:
                continue
            data = self.ffi.buffer(self._txbuf, k)[:]
            self._count_frames(i, data)
            wid = self._out.get((i, port))
            if wid is None:
                self.unconnected_bytes += k
                continue
            # Frame by frame: the next node acts on a frame when its last byte is in, not
            # when the last of the frames written with it is (an IK_GOAL forwarded with the
            # first IK_PREFIX behind it would otherwise wait for the prefix at every hop).
            for frame in split_frames(data):
                self._wire_send(wid, frame)

    def _count_frames(self, i: int, data: bytes) -> None:
        c = self._counts[i]  # [bytes, frames, IK frames, IK bytes]
        c[0] += len(data)
        for frame in split_frames(data):
            c[1] += 1
            if len(frame) > 5 and frame[1] & 0xF0 == P.DATA and frame[2] in _IK_IDS:
                c[2] += 1
                c[3] += len(frame)

    def _free_at(self, wid: int) -> float:
        if self._sim is not None:
            return float(self.lib.rm_host_sim_free_at(self._sim, wid))
        return self._wires[wid].free_at

    def _count_column(self, k: int) -> np.ndarray:
        if self._sim is not None:
            out = np.zeros(4 * self.n, dtype=np.uint64)
            self.lib.rm_host_sim_counts(self._sim, self.ffi.from_buffer("uint64_t[]", out))
            return out.reshape(self.n, 4)[:, k].astype(np.int64)
        return np.array([c[k] for c in self._counts], dtype=np.int64)

    @property
    def wire_tx_bytes(self) -> np.ndarray:
        """Bytes each node put on its wires (every frame, retransmissions included)."""
        return self._count_column(0)

    @property
    def wire_tx_frames(self) -> np.ndarray:
        return self._count_column(1)

    @property
    def wire_ik_frames(self) -> np.ndarray:
        """The IK messages' DATA frames each node put on its wires (engine.IK_MESSAGES)."""
        return self._count_column(2)

    @property
    def wire_ik_bytes(self) -> np.ndarray:
        return self._count_column(3)

    def _deliver(self, wid: int, now: int) -> None:
        data = self._wires[wid].take(now)
        if not data:
            return
        self._digest.update(f"{now}:{wid}:".encode() + data)
        node, port = self._dest[wid]
        if node < 0:
            self.host_stream._rx += data
            self.host_deliveries += 1
            self._pump_host()
            return
        if self.running[node]:
            self._node_receive(node, port, data, now)

    def _node_receive(self, node: int, port: int, data: bytes, now: int) -> None:
        """Bytes arriving at a node's UART (the image engine's chain hands them to the
        emulated USART instead)."""
        self.lib.rm_host_board_set_now(self.boards + node, now & 0xFFFFFFFF)
        self.lib.rm_node_rx(self.nodes + node, port, data, len(data))
        self._drain(node)

    def _pump_host(self) -> None:
        """The host reads as bytes arrive and keeps its retransmission timer, as a host
        with a reader thread would (an outside program does its own: host="raw")."""
        if self.beam is not None:
            self.beam.poll()

    # ------------------------------------------------------------------ the scheduler
    def _tick(self) -> None:
        now = self.now_us
        k = self.lib.rm_host_chain_tick(self.nodes, self.boards, self.running, self.n,
                                        now & 0xFFFFFFFF, self._pending)
        for j in range(k):
            self._drain(self._pending[j])
        self._after_tick()
        self._next_tick = now + self.tick_us

    def _after_tick(self) -> None:
        # The host client's poll only when it has something to do (HostLink.poll_due_us):
        # skipping the others changes nothing, and they were most coupling ticks' Python.
        beam = self.beam
        if beam is not None and beam.link.needs_poll(self.now_us):
            beam.poll()
        if self.on_tick is not None and self.now_us >= self.on_tick_wake_us:
            self.on_tick(self)

    def _do_action(self, kind: str, i: int) -> None:
        if kind == "stop":
            self.running[i] = 0
        elif kind == "reset":
            for wid, (node, _) in enumerate(self._dest):
                if node == i:
                    if self._sim is not None:
                        self.lib.rm_host_sim_clear(self._sim, wid)
                    else:
                        self._wires[wid].clear()
            self.lib.rm_host_board_init(self.boards + i)
            self.lib.rm_host_board_set_adc(self.boards + i, self._room_adc)
            self._init_node(i)

    def _native_eligible(self) -> bool:
        return (self.native and type(self) is Chain
                and all(type(w) is Wire and w.faults is None for w in self._wires))

    def step(self) -> None:
        """Advance to the next event (an arrival, an action or a tick) and run it."""
        if self._engine() is not None:
            self._native_run(NO_EVENT - 1, single=True)
            return
        t = self._next_tick
        if self._arrivals and self._arrivals[0][0] < t:
            t = self._arrivals[0][0]
        if self._actions and self._actions[0][0] < t:
            t = self._actions[0][0]
        self.now_us = max(t, self.now_us)
        self._run_due()

    def _run_due(self) -> None:
        """Everything due at ``now_us``, in the one order every engine keeps: scheduled
        stops and resets, then wire arrivals, then the nodes' tick."""
        now = self.now_us
        while self._actions and self._actions[0][0] <= now:
            _, _, kind, i = heapq.heappop(self._actions)
            self._do_action(kind, i)
        while self._arrivals and self._arrivals[0][0] <= now:
            _, _, wid = heapq.heappop(self._arrivals)
            self._deliver(wid, now)
        if self._next_tick <= now:
            self._tick()

    def run(self, dt_s: float, until: Callable[[], bool] | None = None,
            until_host: bool = False) -> None:
        """Run for ``dt_s`` simulated seconds (less, as soon as ``until()`` holds, looked
        at after every step; ``until_host``: only a delivery to the host can change it)."""
        end = self.now_us + int(round(dt_s * 1e6))
        if self._engine() is not None:
            if until is None or until_host:
                if self._native_run(end, single=False, until=until):
                    return
            else:
                while True:
                    t = min(self._next_tick, self.lib.rm_host_sim_next_arrival(self._sim),
                            self._actions[0][0] if self._actions else NO_EVENT)
                    if t > end:
                        break
                    self.step()
                    if until():
                        return
            self.now_us = max(self.now_us, end)
            self.lib.rm_host_sim_set_now(self._sim, self.now_us)
            return
        while True:
            t = min([self._next_tick] + [a[0] for a in self._arrivals[:1]]
                    + [a[0] for a in self._actions[:1]])
            if t > end:
                break
            self.step()
            if until is not None and until():
                return
        self.now_us = max(self.now_us, end)

    def sleep_for_host(self, dt_s: float, until: Callable[[], bool]) -> None:
        """:meth:`run` with an ``until`` that only a delivery to the host can change (the
        C engine then returns to Python at those deliveries only)."""
        if type(self) is Chain:
            self.run(dt_s, until=until, until_host=True)
        else:
            self.run(dt_s, until=until)

    def run_until(self, pred: Callable[[], bool], timeout_s: float, what: str = "") -> None:
        """Step until ``pred()`` holds; :class:`SimTimeout` after ``timeout_s`` sim seconds."""
        end = self.now_us + int(round(timeout_s * 1e6))
        while not pred():
            if self.now_us > end:
                raise SimTimeout(f"{what or 'condition'} not met within {timeout_s} s of "
                                 f"simulated time (t = {self.now_s:.3f} s)")
            self.step()

    def _schedule(self, kind: str, i: int, at_s: float | None) -> None:
        if not 0 <= i < self.n:
            raise InputError(f"node index {i} outside 0..{self.n - 1}")
        at = self.now_us if at_s is None else int(round(at_s * 1e6))
        if at <= self.now_us:
            self._do_action(kind, i)
            return
        self._seq += 1
        heapq.heappush(self._actions, (at, self._seq, kind, i))

    def stop(self, i: int, at_s: float | None = None) -> None:
        """Node i stops ticking and answering (now, or at simulated time ``at_s``)."""
        self._schedule("stop", i, at_s)

    def reset(self, i: int, at_s: float | None = None) -> None:
        """Node i restarts (rm_node_init) now or at ``at_s``; bytes in flight to it are lost."""
        self._schedule("reset", i, at_s)

    # ------------------------------------------------------------------ hardware & state
    def _node_field(self, name: str) -> np.ndarray:
        return np.array([getattr(self.nodes[i].stats, name) for i in range(self.n)],
                        dtype=np.int64)

    def set_adc(self, i: int, counts: int) -> None:
        if not 0 <= int(counts) <= 4095:
            raise InputError(f"ADC counts {counts} outside 0..4095")
        self.lib.rm_host_board_set_adc(self.boards + i, int(counts))

    def _view(self, array: Any, ctype: str, dtype: Any, *path: str) -> np.ndarray:
        """A numpy view of one field in every element of a cffi struct array (no copy), so
        a plant can read and write all n nodes per tick without a Python loop."""
        ffi = self.ffi
        size = ffi.sizeof(ctype)
        raw = np.frombuffer(ffi.buffer(array, size * self.n), dtype=np.uint8)
        off = ffi.offsetof(ctype, *path)
        item = np.dtype(dtype).itemsize
        return np.lib.stride_tricks.as_strided(raw[off:off + item].view(dtype), (self.n,),
                                               (size,))

    def set_adc_all(self, counts: Iterable[int] | np.ndarray) -> None:
        """Every node's ADC counts at once (clamped to the 12-bit range)."""
        c = np.asarray(counts, dtype=np.int64)
        if c.shape != (self.n,):
            raise InputError(f"need {self.n} ADC values, got shape {c.shape}")
        self._adc_view[:] = np.minimum(np.maximum(c, 0), 4095)

    def board_io(self) -> BoardIO | None:
        """The boards' duty, running flag and ADC fields as a :class:`BoardIO` for
        :meth:`BeamPlant.couple` (one C call per coupling step), or None for a chain whose
        :meth:`duties` and :meth:`set_adc_all` are not those fields (the image engine's)."""
        cls = type(self)
        if cls.duties is not Chain.duties or cls.set_adc_all is not Chain.set_adc_all:
            return None
        if self._board_io is None:
            self._board_io = BoardIO(self._pwm_view, self._running_view, self._adc_view)
        return self._board_io

    def duties(self) -> np.ndarray:
        """Heater PWM duty of every node as a fraction (0 for a stopped node: its board's
        heater deadline switches the MOSFET off)."""
        return np.where(self._running_view != 0, self._pwm_view / 32768.0, 0.0)

    def temps_c(self) -> np.ndarray:
        """Each node's temperature from its last control sample [C]."""
        return self._temp_view / 256.0

    def kappa(self) -> np.ndarray:
        return np.array([self.nodes[i].kappa_q16 / Q16 for i in range(self.n)])

    def tau(self) -> np.ndarray:
        return np.array([self.nodes[i].tau_q16 / Q16 for i in range(self.n)])

    def set_state(self, kappa: Iterable[float], tau: Iterable[float]) -> None:
        """Test hook: write every node's committed curvature and twist (Q16.16)."""
        k, t = list(kappa), [float(ik.wrap_angle(v)) for v in tau]
        if len(k) != self.n or len(t) != self.n:
            raise InputError(f"need {self.n} curvatures and twists")
        for i in range(self.n):
            self.nodes[i].kappa_q16 = int(round(k[i] * Q16))
            self.nodes[i].tau_q16 = int(round(t[i] * Q16))

    # ------------------------------------------------------------------ counters
    def link_stats(self) -> list[dict[str, dict[str, int]]]:
        """rm_link counters of every node, per port ('base', 'tip')."""
        out = []
        for i in range(self.n):
            node = self.nodes[i]
            out.append({name: {f: int(getattr(node.link[p].stats, f)) for f in LINK_STAT_FIELDS}
                        for p, name in ((0, "base"), (1, "tip"))})
        return out

    def link_totals(self) -> dict[str, int]:
        """Sum of every node's link counters and of the host client's link."""
        tot = dict.fromkeys(LINK_STAT_FIELDS, 0)
        for per in self.link_stats():
            for port in per.values():
                for k, v in port.items():
                    tot[k] += v
        if self.beam is not None:
            for k, v in self.beam.link.stats.items():
                if k in tot:
                    tot[k] += v
        return tot

    def wire_stats(self) -> dict[str, dict[str, Any]]:
        """Per wire: bytes written, chunks, and the faults injected."""
        if self._sim is None:
            return {w.name: {"bytes": w.bytes, "chunks": w.chunks, **w.injected}
                    for w in self._wires}
        out = self.ffi.new("uint64_t[2]")
        stats = {}
        for wid, w in enumerate(self._wires):
            self.lib.rm_host_sim_wire_counts(self._sim, wid, out)
            stats[w.name] = {"bytes": int(out[0]), "chunks": int(out[1]), **w.injected}
        return stats

    def injected_totals(self) -> dict[str, int]:
        tot: dict[str, int] = {}
        for w in self._wires:
            for k, v in w.injected.items():
                tot[k] = tot.get(k, 0) + v
        return tot

    def node_stats(self) -> list[dict[str, int]]:
        names = ("rx_messages", "tx_messages", "rx_bytes", "tx_bytes", "ik_messages",
                 "ik_bytes", "forwarded", "dropped")
        return [{k: int(getattr(self.nodes[i].stats, k)) for k in names}
                for i in range(self.n)]


def solve(chain: Chain, goal: Any, length: float | None = None, window: int = 3,
          planar: bool = False, position_only: bool = False,
          timeout_s: float | None = None, symmetric: bool = True,
          **options: Any) -> SolveResult:
    """Solve the IK on the simulated nodes for a 4x4 goal pose, from their committed
    values: ``chain.beam``'s IK_CONFIG and :meth:`~robomat.hardware.beam.Beam.goal` (the one
    request path), with what the chain counted on its wires meanwhile.

    ``length`` defaults to ``chain.length_m``; status "aborted" when a node broke the
    solve (the reason and the :class:`ChainFault`, if one, are in the result);
    ``timeout_s`` (simulated) defaults to :meth:`Chain.solve_limit_s`, a backstop;
    ``symmetric`` picks the schedule (:meth:`~robomat.hardware.beam.Beam.goal`).
    """
    beam = chain.beam
    if beam is None or beam.journal is None:
        raise InputError("solve needs the chain's own host client (Chain(host='beam'))")
    if length is None:
        length = chain.length_m
    if length is None:
        raise InputError("solve needs the element length (length=, or Chain(length_m=))")
    g = np.asarray(goal, dtype=float)
    if g.shape != (4, 4) or not np.all(np.isfinite(g)):
        raise InputError("goal must be a finite 4x4 pose")
    from ..hardware.beam import ik_config_fields

    max_sweeps = ik_config_fields(length, min(window, chain.n), **options)["max_sweeps"]
    quat, pos = ik.pose_to_wire(g)
    if np.max(np.abs(pos)) >= 32767.0:
        raise InputError("goal position outside the Q16.16 range")
    beam.configure_ik(length, window, **options)
    wall = time.perf_counter()
    t0 = chain.now_us
    before = (chain.wire_ik_frames, chain.wire_ik_bytes, chain.wire_tx_bytes,
              chain._node_field("ik_messages"))
    start = len(beam.journal)
    limit = chain.solve_limit_s(max_sweeps) if timeout_s is None else timeout_s
    # The host of a simulated beam knows what its nodes hold, as a host that has just
    # powered its beam up (or set it straight) does.
    straight = ik.starts_straight(chain.kappa(), chain.tau())
    status = beam.goal(quat, pos, planar=planar, position_only=position_only,
                       straight_start=straight, symmetric=symmetric, timeout_s=limit)
    return SolveResult(
        kappa=chain.kappa(), tau=chain.tau(), status=status.status,
        sweeps=status.sweeps, error=status.error, sim_time_s=(chain.now_us - t0) / 1e6,
        wall_time_s=time.perf_counter() - wall,
        messages_per_node=chain.wire_ik_frames - before[0],
        bytes_per_node=chain.wire_ik_bytes - before[1],
        wire_bytes_per_node=chain.wire_tx_bytes - before[2],
        payload_messages_per_node=chain._node_field("ik_messages") - before[3],
        faults=[m for m in beam.journal[start:] if m.name == "FAULT_REPORT"],
        reason=status.reason, fault=status.fault)
