"""A simulated STM32F042 ROM USART bootloader (ST AN3155), for flashing without hardware.

:class:`Stm32RomBootloader` is a byte-stream endpoint (see :mod:`robomat.sim.ptybridge`): put
it on a pty and ``make flash PORT=/dev/pts/N`` (or ``robomat flash``) talks to it exactly
as to a board held in its bootloader. Run it by hand::

    python -m robomat.sim.stm32_rom            # prints /dev/pts/N; Ctrl-C stops
    make flash PORT=/dev/pts/N

What it models (STM32F04x, product id 0x445, bootloader version 3.1, RM0091 / AN2606):

- **Autobaud**: until the first 0x7F every byte is ignored (the ROM measures the baud rate
  on 0x7F, anything else is noise); 0x7F is answered with ACK 0x79. After that a 0x7F is
  an ordinary command byte: a second 0x7F is its wrong complement and gets NACK 0x1F,
  which is how a host recognises a bootloader that is already synchronised.
- **Commands**: a command byte and its complement (XOR 0xFF), else NACK. Supported and
  listed by GET: GET 0x00, GET VERSION 0x01, GET ID 0x02, READ MEMORY 0x11, GO 0x21,
  WRITE MEMORY 0x31, EXTENDED ERASE 0x44. The F04x has no legacy ERASE 0x43 (NACK). The
  real v3.1 ROM also lists the protection commands 0x63 0x73 0x82 0x92; they are not
  modelled, so this model neither lists nor accepts them.
- **Addresses**: 4 bytes MSB first plus their XOR; a wrong checksum or an address outside
  the region the command may touch is NACKed. Flash is 32 KiB at 0x08000000 (32 pages of
  1 KiB, erased = 0xFF); SRAM 6 KiB at 0x20000000 is all in use by the F04x's ROM, so it
  reads but is not writable (stm32flash's table agrees: no user RAM for the 0x445);
  system memory 0x1FFFC400-0x1FFFF7FF reads (with the flash-size word 0x0020 at
  0x1FFFF7CC and a unique id at 0x1FFFF7AC); option bytes 0x1FFFF800-0x1FFFF80F read.
  Writing option bytes (which on the chip programs them and resets it) is NACKed here.
  A read or write must lie within one region (the model is stricter than the ROM, which
  checks the start address, so that a host reading past the end shows up).
- **READ MEMORY**: N-1 (at most 255, i.e. 256 bytes) with its complement, then N bytes.
- **WRITE MEMORY**: N-1, N data bytes (at most 256), XOR of N-1 and the data. Address and
  length must be multiples of 4 (the ROM writes words; stm32flash requires the same).
  Flash is programmed in half-words as the F0's flash interface does: a half-word that
  is not erased (0xFFFF) can only be overwritten with 0x0000; any other value leaves it
  unchanged and sets PGERR, which the model reports as NACK (stopping at that
  half-word). So writing without erasing first fails, as on the hardware.
- **EXTENDED ERASE**: a 2-byte count N-1 (MSB first), N page numbers of 2 bytes, XOR of
  all of them; or the special count 0xFFFF (mass erase) with checksum 0x00. 0xFFFE /
  0xFFFD (bank erase) and the reserved 0xFFF0-0xFFFC are NACKed: the F042 has one bank.
  A page number >= 32 NACKs the whole command before anything is erased. Erasing is
  instantaneous here (20-40 ms per page on the chip).
- **GO**: a flash or SRAM address; after the ACK the application runs and the bootloader
  is gone: the model ignores every byte until :meth:`reset`.

Not modelled: readout protection (RDP level 0 assumed), the 0x63/0x73/0x82/0x92
commands, the USB DFU and I2C/SPI bootloader interfaces, timing.

Fault injection for tests (:class:`RomFaults`): NACK a given command, answer a wrong chip
id, never answer (a board not in its bootloader), go silent at a given command (a cable
pulled mid-flash), corrupt one byte of every read-back at a given address.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path

from ..hardware.flashing import (
    ACK,
    CMD_EXTENDED_ERASE,
    CMD_GET,
    CMD_GET_ID,
    CMD_GET_VERSION,
    CMD_GO,
    CMD_READ_MEMORY,
    CMD_WRITE_MEMORY,
    COMMAND_NAMES,
    ERASED,
    FLASH_BASE,
    FLASH_BYTES,
    NACK,
    PAGE_BYTES,
    PID_STM32F04X,
    SYNC,
    xor,
)

BOOTLOADER_VERSION = 0x31
SRAM_BASE = 0x20000000
SRAM_BYTES = 6 * 1024
SYSTEM_BASE = 0x1FFFC400
SYSTEM_END = 0x1FFFF800  # exclusive
OPTION_BASE = 0x1FFFF800
OPTION_BYTES = 16
FLASH_SIZE_REG = 0x1FFFF7CC
UID_REG = 0x1FFFF7AC

#: What GET lists, in the order the ROM lists them.
SUPPORTED_COMMANDS = (CMD_GET, CMD_GET_VERSION, CMD_GET_ID, CMD_READ_MEMORY, CMD_GO,
                      CMD_WRITE_MEMORY, CMD_EXTENDED_ERASE)


@dataclass
class RomFaults:
    """Faults to inject (all off by default); change them at any time under the bridge lock."""

    nack_command: int | None = None       # NACK this command byte, as if unsupported
    silent: bool = False                  # never answer anything (not in the bootloader)
    silent_on_command: int | None = None  # go silent when this command arrives
    corrupt_read_at: int | None = None    # flip bits of this address in every read-back


@dataclass
class RomEvent:
    """One completed command, for tests and the runnable server's log."""

    command: str
    ok: bool
    address: int | None = None
    length: int = 0
    pages: tuple[int, ...] = ()


@dataclass
class _Region:
    base: int
    data: bytearray
    writable: bool

    def contains(self, address: int, length: int) -> bool:
        return self.base <= address and address + length <= self.base + len(self.data)


@dataclass
class Stm32RomBootloader:
    """The STM32F042's ROM bootloader behind its USART1 (a :mod:`robomat.sim.ptybridge` endpoint).

    ``flash`` is the 32 KiB main flash (bytearray, erased = 0xFF); ``events`` lists the
    completed commands; ``app_started_at`` is the GO address once the application runs.
    """

    chip_id: int = PID_STM32F04X
    faults: RomFaults = field(default_factory=RomFaults)
    flash: bytearray = field(default_factory=lambda: bytearray([ERASED]) * FLASH_BYTES)
    events: list[RomEvent] = field(default_factory=list)
    app_started_at: int | None = None

    def __post_init__(self) -> None:
        if len(self.flash) != FLASH_BYTES:
            raise ValueError(f"flash image of {len(self.flash)} B, the F042 has {FLASH_BYTES} B")
        system = bytearray(SYSTEM_END - SYSTEM_BASE)
        size_kib = FLASH_BYTES // 1024
        system[FLASH_SIZE_REG - SYSTEM_BASE:FLASH_SIZE_REG - SYSTEM_BASE + 2] = \
            size_kib.to_bytes(2, "little")
        system[UID_REG - SYSTEM_BASE:UID_REG - SYSTEM_BASE + 12] = bytes(range(0x30, 0x3C))
        # RDP level 0 (0xAA and its complement), user byte and data bytes at their defaults.
        option = bytearray(bytes.fromhex("aa55ff00ff00ff00ff00ff00ff00ff00"))
        self._regions = (_Region(FLASH_BASE, self.flash, True),
                         _Region(SRAM_BASE, bytearray(SRAM_BYTES), False),
                         _Region(SYSTEM_BASE, system, False),
                         _Region(OPTION_BASE, option, False))
        self._out = bytearray()
        self.reset()

    # -- endpoint protocol
    def write(self, data: bytes) -> None:
        for byte in data:
            if self.faults.silent:
                return
            self._session.send(byte)

    def read_available(self) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out

    # -- the chip
    def reset(self) -> None:
        """A reset with BOOT0 high: back to waiting for the autobaud 0x7F (flash kept)."""
        self.app_started_at = None
        self._out.clear()
        self._session = self._run()
        next(self._session)

    def region(self, address: int, length: int) -> _Region | None:
        for region in self._regions:
            if region.contains(address, length):
                return region
        return None

    # -- the protocol, one byte per `yield`
    def _reply(self, *data: int) -> None:
        if not self.faults.silent:
            self._out += bytes(data)

    def _run(self) -> Generator[None, int, None]:
        while (yield) != SYNC:
            pass
        self._reply(ACK)
        handlers = {CMD_GET: self._get, CMD_GET_VERSION: self._get_version,
                    CMD_GET_ID: self._get_id, CMD_READ_MEMORY: self._read_memory,
                    CMD_GO: self._go, CMD_WRITE_MEMORY: self._write_memory,
                    CMD_EXTENDED_ERASE: self._extended_erase}
        while True:
            command = yield
            complement = yield
            if command == self.faults.silent_on_command:
                self.faults.silent = True
            handler = handlers.get(command)
            if command ^ complement != 0xFF or handler is None \
                    or command == self.faults.nack_command:
                self._reply(NACK)
                continue
            self._reply(ACK)
            yield from handler()
            if self.app_started_at is not None:
                while True:  # the application owns the UART now
                    yield

    def _event(self, command: int, ok: bool, **fields: object) -> None:
        self.events.append(RomEvent(COMMAND_NAMES[command], ok, **fields))  # type: ignore[arg-type]

    def _get(self) -> Generator[None, int, None]:
        self._reply(len(SUPPORTED_COMMANDS), BOOTLOADER_VERSION, *SUPPORTED_COMMANDS, ACK)
        self._event(CMD_GET, True)
        yield from ()

    def _get_version(self) -> Generator[None, int, None]:
        # The two bytes after the version are kept for compatibility and read 0.
        self._reply(BOOTLOADER_VERSION, 0x00, 0x00, ACK)
        self._event(CMD_GET_VERSION, True)
        yield from ()

    def _get_id(self) -> Generator[None, int, None]:
        self._reply(1, self.chip_id >> 8, self.chip_id & 0xFF, ACK)
        self._event(CMD_GET_ID, True)
        yield from ()

    def _address(self) -> Generator[None, int, int | None]:
        raw = bytearray()
        for _ in range(4):
            raw.append((yield))
        checksum = yield
        if xor(raw) != checksum:
            return None
        return int.from_bytes(raw, "big")

    def _read_memory(self) -> Generator[None, int, None]:
        address = yield from self._address()
        if address is None or self.region(address, 1) is None:
            self._reply(NACK)
            self._event(CMD_READ_MEMORY, False, address=address)
            return
        self._reply(ACK)
        count_minus_1 = yield
        complement = yield
        length = count_minus_1 + 1
        region = self.region(address, length)
        if count_minus_1 ^ complement != 0xFF or region is None:
            self._reply(NACK)
            self._event(CMD_READ_MEMORY, False, address=address, length=length)
            return
        self._reply(ACK)
        offset = address - region.base
        data = bytearray(region.data[offset:offset + length])
        bad = self.faults.corrupt_read_at
        if bad is not None and address <= bad < address + length:
            data[bad - address] ^= 0x5A
        self._reply(*data)
        self._event(CMD_READ_MEMORY, True, address=address, length=length)

    def _go(self) -> Generator[None, int, None]:
        address = yield from self._address()
        region = None if address is None else self.region(address, 4)
        valid = any(region is code for code in self._regions[:2])  # flash or SRAM
        self._reply(ACK if valid else NACK)
        self._event(CMD_GO, valid, address=address)
        if valid:
            self.app_started_at = address

    def _write_memory(self) -> Generator[None, int, None]:
        address = yield from self._address()
        region = None if address is None else self.region(address, 1)
        if address is None or region is None or not region.writable:
            self._reply(NACK)
            self._event(CMD_WRITE_MEMORY, False, address=address)
            return
        self._reply(ACK)
        count_minus_1 = yield
        data = bytearray()
        for _ in range(count_minus_1 + 1):
            data.append((yield))
        checksum = yield
        ok = (xor(data, count_minus_1) == checksum and address % 4 == 0
              and len(data) % 4 == 0 and region.contains(address, len(data))
              and self._program(region, address - region.base, data))
        self._reply(ACK if ok else NACK)
        self._event(CMD_WRITE_MEMORY, ok, address=address, length=len(data))

    @staticmethod
    def _program(region: _Region, offset: int, data: bytearray) -> bool:
        """Program half-words as the F0 flash interface does; False at the first PGERR."""
        for i in range(0, len(data), 2):
            old = int.from_bytes(region.data[offset + i:offset + i + 2], "little")
            new = int.from_bytes(data[i:i + 2], "little")
            if old != 0xFFFF and new != 0x0000:
                return False
            region.data[offset + i:offset + i + 2] = data[i:i + 2]
        return True

    def _extended_erase(self) -> Generator[None, int, None]:
        high = yield
        low = yield
        count_minus_1 = (high << 8) | low
        if count_minus_1 >= 0xFFF0:
            checksum = yield
            ok = count_minus_1 == 0xFFFF and checksum == high ^ low
            if ok:
                self.flash[:] = bytes([ERASED]) * FLASH_BYTES
            self._reply(ACK if ok else NACK)
            self._event(CMD_EXTENDED_ERASE, ok, pages=tuple(range(FLASH_BYTES // PAGE_BYTES))
                        if ok else ())
            return
        raw = bytearray()
        for _ in range(2 * (count_minus_1 + 1)):
            raw.append((yield))
        checksum = yield
        pages = tuple(int.from_bytes(raw[i:i + 2], "big") for i in range(0, len(raw), 2))
        ok = (xor(raw, high ^ low) == checksum
              and all(page < FLASH_BYTES // PAGE_BYTES for page in pages))
        if ok:
            for page in pages:
                self.flash[page * PAGE_BYTES:(page + 1) * PAGE_BYTES] = \
                    bytes([ERASED]) * PAGE_BYTES
        self._reply(ACK if ok else NACK)
        self._event(CMD_EXTENDED_ERASE, ok, pages=pages if ok else ())


def parse_fault(text: str, faults: RomFaults) -> None:
    """``nack=0x31``, ``silent``, ``silent-on=0x31``, ``corrupt=0x08000100`` into ``faults``."""
    name, _, value = text.partition("=")
    try:
        number = int(value, 0) if value else None
    except ValueError:
        raise ValueError(f"fault {text!r}: {value!r} is not a number (e.g. 0x31)") from None
    if name == "silent" and number is None:
        faults.silent = True
    elif name == "nack" and number is not None:
        faults.nack_command = number
    elif name == "silent-on" and number is not None:
        faults.silent_on_command = number
    elif name == "corrupt" and number is not None:
        faults.corrupt_read_at = number
    else:
        raise ValueError(f"fault {text!r}: expected nack=CMD, silent, silent-on=CMD or "
                         "corrupt=ADDRESS")


class _ResetAfterGo:
    """The endpoint the runnable server puts on the pty: after GO the board is 'reset with
    BOOT0 still high' once the host has read the ACK, so one can flash again and again."""

    def __init__(self, rom: Stm32RomBootloader, log: bool) -> None:
        self.rom = rom
        self.log = log
        self._seen = 0
        self._run: list[RomEvent] = []  # consecutive block reads or writes, logged as one

    def _log(self, event: RomEvent) -> None:
        blocks = ("READ MEMORY", "WRITE MEMORY")
        if self._run and (event.command != self._run[0].command or not event.ok):
            first, last = self._run[0], self._run[-1]
            total = sum(e.length for e in self._run)
            print(f"stm32 rom: {first.command} x{len(self._run)}: {total} B at "
                  f"0x{first.address or 0:08x}-0x{(last.address or 0) + last.length - 1:08x}",
                  file=sys.stderr, flush=True)
            self._run = []
        if event.command in blocks and event.ok:
            self._run.append(event)
            return
        where = "" if event.address is None else f" 0x{event.address:08x}"
        pages = f" pages {event.pages[0]}-{event.pages[-1]}" if event.pages else ""
        print(f"stm32 rom: {event.command}{where}{pages}{'' if event.ok else ' NACK'}",
              file=sys.stderr, flush=True)

    def write(self, data: bytes) -> None:
        self.rom.write(data)

    def read_available(self) -> bytes:
        out = self.rom.read_available()
        if self.log:
            for event in self.rom.events[self._seen:]:
                self._log(event)
            self._seen = len(self.rom.events)
        if self.rom.app_started_at is not None:
            print(f"stm32 rom: application started at 0x{self.rom.app_started_at:08x}; "
                  "back in the bootloader (BOOT0 high)", file=sys.stderr, flush=True)
            self.rom.reset()
        return out


def main(argv: list[str] | None = None) -> int:
    from .ptybridge import PtyBridge

    parser = argparse.ArgumentParser(
        prog="python -m robomat.sim.stm32_rom",
        description="Serve a simulated STM32F042 ROM bootloader (AN3155) on a pty; prints "
                    "its path. Then: make flash PORT=/dev/pts/N")
    parser.add_argument("--chip-id", type=lambda s: int(s, 0), default=PID_STM32F04X,
                        help="product id GET ID answers (default 0x445, the STM32F04x)")
    parser.add_argument("--fault", action="append", default=[],
                        help="nack=CMD, silent, silent-on=CMD or corrupt=ADDRESS (repeatable)")
    parser.add_argument("--flash-in", type=Path, help="initial flash content (a .bin)")
    parser.add_argument("--flash-out", type=Path,
                        help="write the flash content (32 KiB) here on exit")
    parser.add_argument("--quiet", action="store_true", help="do not log commands on stderr")
    args = parser.parse_args(argv)
    rom = Stm32RomBootloader(chip_id=args.chip_id)
    try:
        for text in args.fault:
            parse_fault(text, rom.faults)
    except ValueError as exc:
        parser.error(str(exc))
    if args.flash_in is not None:
        data = args.flash_in.read_bytes()
        if len(data) > FLASH_BYTES:
            parser.error(f"--flash-in {args.flash_in}: {len(data)} B > {FLASH_BYTES} B")
        rom.flash[:len(data)] = data
    # The handler goes in before the path is printed: a caller that has read the path may
    # terminate us at once, and the flash content must still be written on the way out.
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    bridge = PtyBridge(_ResetAfterGo(rom, log=not args.quiet))
    path = bridge.start()
    print(path, flush=True)
    print(f"stm32 rom: STM32F042 bootloader (id 0x{args.chip_id:03x}) on {path}; Ctrl-C stops",
          file=sys.stderr, flush=True)
    try:
        while not done.wait(0.2) and bridge.running:
            pass
    except KeyboardInterrupt:
        pass
    finally:
        bridge.stop()
        if args.flash_out is not None:
            args.flash_out.write_bytes(bytes(rom.flash))
    return 0


if __name__ == "__main__":
    sys.exit(main())
