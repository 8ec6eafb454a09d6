"""N emulated STM32F042s running the firmware image, wired as the host engine wires nodes.

:class:`ImageChain` is a :class:`robomat.sim.chain.Chain` whose nodes are :class:`Mcu`
instances instead of the host-compiled core: the same wires (``links.Wire``: 115200 baud,
latency, seeded faults, names ``"host>0"``, ``"i>i+1"``...), the same host stream and its
``Beam``, counters and ``on_tick`` coupling, so :func:`robomat.sim.chain.solve`, the plant,
tendons, sequencing, JSON and plots of ``robomat sim`` run on either engine.

Bytes: a node's USART shifts each byte out in 10 bit times (BRR); the chain cuts the stream
into frames by their length byte and puts each frame on its wire when its last byte is out,
as one chunk started when its first byte was (the host engine's chunks are whole frames too,
``uart_write`` being all or nothing). The receiver's USART gets the chunk's bytes one byte
time apart from the chunk's arrival on (so a frame reaches the receiving core one frame time
later than in the host engine, where a chunk is handed over at once).

Time: every chip runs from its own instruction-derived clock (``mcu.py``); the chain
advances all of them in lock step to the next global event (a wire arrival, an action, the
coupling tick every ``tick_us``), never further than ``latency_us`` past the earliest
moment a chip may be awake: a frame written in that window cannot arrive before its end,
so no chip ever sees a byte late. Sleeping chips cost nothing until their next event.

Node state (``kappa()``, ``tau()``, ``temps_c()``, link and node counters) is read from each
chip's SRAM at the address of main's ``node`` with the field offsets from the image's DWARF,
as a debugger would over SWD; ``set_state`` writes it there.
"""

from __future__ import annotations

import ctypes
import functools
import heapq
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import InputError
from ...paths import build_dir
from ...reference import ik
from ...reference.thermistor import load as load_thermistor
from ..chain import LINK_STAT_FIELDS, Chain
from ..links import LinkFaults, byte_time_us
from .elf import Image, Member, load_image
from .mcu import Mcu

_NO_EVENT = (1 << 64) - 1
#: Upper bound of the chain bootloader's CRC check of a 24 KiB application at reset
#: (rm_crc16 bitwise: about 30 cycles a byte at 48 MHz, 15 ms; measured 17,476 B in 9 ms).
BOOT_CHECK_S = 0.02

__all__ = ["ImageChain", "default_bootloader", "default_firmware", "cached_image"]

Q16 = float(1 << 16)


def default_firmware() -> Path:
    return build_dir() / "fw" / "robomat.elf"


def default_bootloader(firmware: Path | str | None = None) -> Path:
    """The chain bootloader: ``boot.elf`` beside ``firmware`` if there is one, else the one
    ``make firmware`` builds (a test's modified application copy runs behind it)."""
    if firmware is not None and (Path(firmware).parent / "boot.elf").exists():
        return Path(firmware).parent / "boot.elf"
    return build_dir() / "fw" / "boot.elf"


@functools.lru_cache(maxsize=4)
def _cached(path: str, mtime_ns: int) -> Image:
    return load_image(path)


def cached_image(path: Path | str | None = None) -> Image:
    """The image at ``path`` (default ``build/fw/robomat.elf``), parsed once per version."""
    p = Path(path) if path is not None else default_firmware()
    if not p.exists():
        raise InputError(f"firmware image {p} does not exist (make firmware builds it)")
    return _cached(str(p.resolve()), p.stat().st_mtime_ns)


class _Framer:
    """Cuts one USART's byte stream into link frames by their length byte."""

    def __init__(self, emit: Callable[[bytes, int], None]) -> None:
        self.buf = bytearray()
        self.start_cycle = 0
        self.emit = emit

    def byte(self, value: int, start_cycle: int) -> None:
        if not self.buf:
            self.start_cycle = start_cycle
        self.buf.append(value)
        length = self.buf[0]
        if length < 5 or len(self.buf) >= length:  # a malformed length goes out alone
            data, self.buf = bytes(self.buf), bytearray()
            self.emit(data, self.start_cycle)

    def flush(self) -> None:
        """The chip reset mid-frame: what left the pin is on the wire, cut short (the
        receiver's link drops it and resyncs), and the next byte starts a new frame."""
        if self.buf:
            data, self.buf = bytes(self.buf), bytearray()
            self.emit(data, self.start_cycle)


class _StructView:
    """``chain.nodes[i].phase``, ``.link[0].stats.tx_frames``: a node's rm_node_t in its
    chip's SRAM, read (and written) field by field through the image's DWARF layout, so
    code written against the host engine's cffi structs reads the image's the same way."""

    def __init__(self, chain: ImageChain, i: int, path: tuple[Any, ...] = ()) -> None:
        object.__setattr__(self, "_c", (chain, i, path))

    def _sub(self, key: Any) -> Any:
        chain, i, path = self._c
        full = path + (key,)
        m = chain._node_layout.get(full)
        if m is not None:
            if m.count > 1:
                raw = bytes(chain.mcus[i].uc.mem_read(chain._node_addr + m.offset,
                                                      m.size * m.count))
                return [int.from_bytes(raw[k * m.size:(k + 1) * m.size], "little",
                                       signed=m.signed) for k in range(m.count)]
            return chain._read(i, m)
        if any(k[:len(full)] == full for k in chain._node_layout):
            return _StructView(chain, i, full)
        raise AttributeError(f"rm_node_t has no field {'.'.join(map(str, full))}")

    def __getattr__(self, name: str) -> Any:
        return self._sub(name)

    def __getitem__(self, k: int) -> Any:
        return self._sub(k)

    def __setattr__(self, name: str, value: int) -> None:
        chain, i, path = self._c
        m = chain._node_layout.get(path + (name,))
        if m is None or m.count > 1:
            raise AttributeError(f"cannot write rm_node_t field {name}")
        chain.mcus[i].uc.mem_write(chain._node_addr + m.offset,
                                   int(value).to_bytes(m.size, "little", signed=m.signed))


class ImageChain(Chain):
    """See the module docstring; the constructor takes Chain's arguments, ``firmware`` (an
    ELF path, default ``build/fw/robomat.elf``) and ``bootloader`` (default ``boot.elf``
    beside it): every chip's flash holds both, as ``make flash`` writes them, and starts
    in the bootloader, which starts the application. ``flash``: each chip's whole flash
    instead (after a power cut: ``[m.flash_contents() for m in old.mcus]``)."""

    engine = "image"

    def __init__(self, n: int, seed: int = 0, baud: int = 115200, latency_us: int = 50,
                 tick_us: int = 10_000,
                 link_faults: LinkFaults | dict[str, LinkFaults] | None = None,
                 temp_c: float = 22.0, host: str = "beam",
                 length_m: float | None = None, firmware: Path | str | None = None,
                 boot: bool = True, bootloader: Path | str | None = None,
                 flash: list[bytes] | None = None) -> None:
        if host not in ("beam", "raw"):
            raise InputError(f"host must be 'beam' or 'raw', got {host!r}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError(f"n must be an integer >= 1 node, got {n!r}")
        if tick_us <= 0:
            raise InputError(f"tick_us must be > 0, got {tick_us}")
        self.host_mode = host
        self.length_m = length_m
        self.n = int(n)
        self.seed = int(seed)
        self.tick_us = int(tick_us)
        app = cached_image(firmware)
        self.bootloader = cached_image(bootloader if bootloader is not None
                                       else default_bootloader(app.path))
        self.image = app.with_bootloader(self.bootloader)
        self.build_id = app.build_id
        if flash is not None and len(flash) != self.n:
            raise InputError(f"flash: need {self.n} flash contents, got {len(flash)}")
        self.now_us = 0
        self._seq = 0
        self._arrivals: list[tuple[int, int, int]] = []
        self._actions: list[tuple[int, int, str, int]] = []
        self._next_tick = 0
        self.on_tick: Callable[[Chain], None] | None = None
        self._quantum_us = max(1, int(latency_us))
        self._byte_us = byte_time_us(baud)
        self._make_wires(baud, latency_us, link_faults)
        self.unconnected_bytes = 0
        self._counts = [[0, 0, 0, 0] for _ in range(self.n)]
        self._node_addr = self.image.symbol("node.0")
        self._node_layout = self.image.layout("rm_node_t")
        self._room_adc = load_thermistor().adc_from_temperature(temp_c)
        self.mcus: list[Mcu] = []
        self.first_frame_us: list[int | None] = [None] * self.n
        for i in range(self.n):
            mcu = Mcu(self.image, f"node {i}", None if flash is None else flash[i])
            mcu.adc.counts = self._room_adc
            for port, usart in ((0, mcu.usart1), (1, mcu.usart2)):
                framer = _Framer(functools.partial(self._emit, i, port))
                usart.on_tx_byte = framer.byte
                mcu.reset_listeners.append(framer.flush)
            self.mcus.append(mcu)
        self.running = np.ones(self.n, dtype=np.uint8)
        self._init_host()
        if boot:
            # every chip through the bootloader's image check, its startup and first tick:
            # bytes sent to a USART that is not enabled yet would be lost (the link would
            # recover, later)
            self.run(2 * self.tick_us / 1e6 + BOOT_CHECK_S)

    # ------------------------------------------------------------------ bytes out
    def _emit(self, i: int, port: int, data: bytes, start_cycle: int) -> None:
        start_us = start_cycle * 1_000_000 // Mcu.CLOCK_HZ
        if self.first_frame_us[i] is None:
            self.first_frame_us[i] = start_us
        self._count_frames(i, data)
        wid = self._out.get((i, port))
        if wid is None:
            self.unconnected_bytes += len(data)
            return
        t = self._wires[wid].send(start_us, data)
        if t is not None:
            self._seq += 1
            heapq.heappush(self._arrivals, (max(t, self.now_us), self._seq, wid))

    def _node_receive(self, node: int, port: int, data: bytes, now: int) -> None:
        mcu = self.mcus[node]
        (mcu.usart1 if port == 0 else mcu.usart2).receive(data, now * 48)

    # ------------------------------------------------------------------ the scheduler
    def _native_chips(self) -> tuple[Any, Any] | None:
        """The chips' C structs and the running flags for uc_clock.c's lock step (None on
        the Python wake)."""
        cache = getattr(self, "_native_cache", None)
        if cache is None or cache[0] is not self.running:
            if not self.mcus[0].native:
                return None
            chips = (ctypes.c_void_p * self.n)(*(m._ref for m in self.mcus))
            cache = self._native_cache = (self.running, chips, self.running.ctypes.data,
                                          self.mcus[0]._lib, ctypes.c_int())
        return cache

    def _advance(self, t_us: int) -> None:
        end = t_us * (Mcu.CLOCK_HZ // 1_000_000)
        native = self._native_chips()
        if native is not None:
            # every chip's run in one C call; back here only for what needs Python (a
            # USART byte's event, a reset, an error), then on from that chip
            _, chips, running, lib, code = native
            i = 0
            while True:
                i = lib.rm_advance(chips, running, self.n, i, end, ctypes.byref(code))
                if i < 0:
                    return
                if not self.mcus[i]._after_native(code.value):
                    i += 1
        for i, mcu in enumerate(self.mcus):
            if self.running[i]:
                mcu.run_until(end)
            else:
                mcu.cycles = max(mcu.cycles, end)

    def _earliest_awake_us(self) -> int | None:
        native = self._native_chips()
        if native is not None:
            _, chips, running, lib, _ = native
            t = lib.rm_earliest_awake(chips, running, self.n, self.now_us)
            return None if t == _NO_EVENT else t
        best: int | None = None
        for i, mcu in enumerate(self.mcus):
            if not self.running[i] or mcu.halted:
                continue
            if not mcu.sleeping:
                return self.now_us
            # a chip asleep (WFI or `b .`) writes nothing before its next event
            c = mcu.next_event_cycle()
            if c is not None:
                t = c // (Mcu.CLOCK_HZ // 1_000_000)
                best = t if best is None or t < best else best
        return best

    def _tick(self) -> None:
        self._next_tick += self.tick_us
        if self.on_tick is not None:
            self.on_tick(self)

    def step(self) -> None:
        """Advance every chip to the next event (an arrival, an action, the coupling tick,
        or ``latency_us`` past the earliest awake chip) and handle it."""
        t = self._next_tick
        if self._arrivals and self._arrivals[0][0] < t:
            t = self._arrivals[0][0]
        if self._actions and self._actions[0][0] < t:
            t = self._actions[0][0]
        awake = self._earliest_awake_us()
        if awake is not None:
            t = min(t, max(awake, self.now_us) + self._quantum_us)
        t = max(t, self.now_us)
        if t > self.now_us:
            self._advance(t)
            self.now_us = t
        self._run_due()

    def run(self, dt_s: float, until: Callable[[], bool] | None = None) -> None:
        end = self.now_us + int(round(dt_s * 1e6))
        while self.now_us < end:
            if until is not None and until():
                return
            t = min([self._next_tick] + [a[0] for a in self._arrivals[:1]]
                    + [a[0] for a in self._actions[:1]])
            if t > end:
                # nothing global before the end: the chips still run up to it
                awake = self._earliest_awake_us()
                step_to = end if awake is None else min(end, max(awake, self.now_us)
                                                        + self._quantum_us)
                self._advance(step_to)
                self.now_us = step_to
                continue
            self.step()

    def _do_action(self, kind: str, i: int) -> None:
        mcu = self.mcus[i]
        if kind == "stop":
            self.running[i] = 0
            mcu.halted = True
        elif kind == "reset":
            for wid, (node, _) in enumerate(self._dest):
                if node == i:
                    self._wires[wid].clear()
            self.running[i] = 1
            mcu.cycles = max(mcu.cycles, self.now_us * 48)
            mcu.pin_reset()
        elif kind == "hang":
            self._hang(i)

    # ------------------------------------------------------------------ image-only faults
    def hang(self, i: int, at_s: float | None = None) -> None:
        """Node i's main loop hangs (a branch to itself; interrupts still run): its SysTick
        deadline must cut the heater, then its IWDG must reset the chip. The branch is
        written over the far end of the painted stack area, so that chip's stack
        high-water mark means nothing afterwards."""
        self._schedule("hang", i, at_s)

    def _hang(self, i: int) -> None:
        from unicorn import arm_const as A

        mcu = self.mcus[i]
        # `b .` at the bottom of the stack region, which the stack never reaches (the
        # static bound is 1 KiB of 4 KiB free): the thread continues there, handlers run.
        spin = mcu.stack_bottom
        mcu.uc.mem_write(spin, b"\xfe\xe7")
        if mcu.active:  # in a handler: the thread resumes at the spin on return
            sp = mcu.uc.reg_read(A.UC_ARM_REG_SP)
            # the thread's frame is the outermost one; with nesting it sits above others
            depth = len(mcu.active) - 1
            frame = sp + 32 * depth
            mcu.uc.mem_write(frame + 24, spin.to_bytes(4, "little"))
        else:
            mcu.uc.reg_write(A.UC_ARM_REG_PC, spin)
            mcu.uc.reg_write(A.UC_ARM_REG_PRIMASK, 0)
        mcu.sleeping = False

    def solve_limit_s(self, max_sweeps: int) -> float:
        """5 s + 3 s per node: here the nodes compute at 48 MHz, about 500,000 cycles
        (10 ms) per node and sweep at n = 10, one node after the other, so configuration
        e's 40 sweeps take about 11 s of simulated time instead of the host engine's 3.6 s."""
        return 5.0 + 3.0 * self.n

    # ------------------------------------------------------------------ node state in SRAM
    def _member(self, *path: Any) -> Member:
        m = self._node_layout.get(tuple(path))
        if m is None:
            raise KeyError(f"rm_node_t has no field {'.'.join(map(str, path))}")
        return m

    def _read(self, i: int, m: Member, base: int | None = None) -> int:
        addr = (self._node_addr if base is None else base) + m.offset
        raw = bytes(self.mcus[i].uc.mem_read(addr, m.size))
        return int.from_bytes(raw, "little", signed=m.signed)

    @property
    def nodes(self) -> list[_StructView]:
        """Every node's rm_node_t as it is in its chip's SRAM (see _StructView)."""
        return [_StructView(self, i) for i in range(self.n)]

    def node_value(self, i: int, *path: Any) -> int:
        """One scalar field of node i's rm_node_t, read from its SRAM."""
        return self._read(i, self._member(*path))

    def _node_field(self, name: str) -> np.ndarray:
        m = self._member("stats", name)
        return np.array([self._read(i, m) for i in range(self.n)], dtype=np.int64)

    def kappa(self) -> np.ndarray:
        m = self._member("kappa_q16")
        return np.array([self._read(i, m) / Q16 for i in range(self.n)])

    def tau(self) -> np.ndarray:
        m = self._member("tau_q16")
        return np.array([self._read(i, m) / Q16 for i in range(self.n)])

    def temps_c(self) -> np.ndarray:
        m = self._member("heater", "temp_c_q8")
        return np.array([self._read(i, m) / 256.0 for i in range(self.n)])

    def set_state(self, kappa: Iterable[float], tau: Iterable[float]) -> None:
        k, t = list(kappa), [float(ik.wrap_angle(v)) for v in tau]
        if len(k) != self.n or len(t) != self.n:
            raise InputError(f"need {self.n} curvatures and twists")
        mk, mt = self._member("kappa_q16"), self._member("tau_q16")
        for i in range(self.n):
            uc = self.mcus[i].uc
            uc.mem_write(self._node_addr + mk.offset,
                         int(round(k[i] * Q16)).to_bytes(4, "little", signed=True))
            uc.mem_write(self._node_addr + mt.offset,
                         int(round(t[i] * Q16)).to_bytes(4, "little", signed=True))

    def link_stats(self) -> list[dict[str, dict[str, int]]]:
        return [{name: {f: self.node_value(i, "link", p, "stats", f) for f in LINK_STAT_FIELDS}
                 for p, name in ((0, "base"), (1, "tip"))} for i in range(self.n)]

    def node_stats(self) -> list[dict[str, int]]:
        names = ("rx_messages", "tx_messages", "rx_bytes", "tx_bytes", "ik_messages",
                 "ik_bytes", "forwarded", "dropped")
        return [{k: self.node_value(i, "stats", k) for k in names} for i in range(self.n)]

    # ------------------------------------------------------------------ the plant's side
    def set_adc(self, i: int, counts: int) -> None:
        if not 0 <= int(counts) <= 4095:
            raise InputError(f"ADC counts {counts} outside 0..4095")
        self.mcus[i].adc.counts = int(counts)

    def set_adc_all(self, counts: Iterable[int] | np.ndarray) -> None:
        c = np.clip(np.asarray(counts, dtype=np.int64), 0, 4095)
        if c.shape != (self.n,):
            raise InputError(f"need {self.n} ADC values, got shape {c.shape}")
        for mcu, v in zip(self.mcus, c.tolist(), strict=True):
            mcu.adc.counts = v

    def duties(self) -> np.ndarray:
        """Each chip's heater gate duty, from its TIM3 and GPIOA registers."""
        return np.array([m.heater_duty() for m in self.mcus])

    def adc_for_temp(self, temp_c: float) -> int:
        return load_thermistor().adc_from_temperature(temp_c)

    # ------------------------------------------------------------------ image figures
    def executed_cycles(self) -> np.ndarray:
        """Cycles every chip spent executing since power-on (its clock minus its sleep;
        one cycle per executed half-word of code, see mcu.py)."""
        return np.array([m.executed_cycles for m in self.mcus], dtype=np.int64)

    def stack_high_water_bytes(self) -> list[int]:
        return [m.stack_high_water_bytes() for m in self.mcus]
