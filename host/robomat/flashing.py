"""Flash an element's STM32F042 through its ROM USART bootloader (ST AN3155), in Python.

``robomat flash PORT`` and ``make flash PORT=...`` use this module; it needs nothing but
pyserial, so flashing works as soon as ``.venv`` exists. Pieces:

- :class:`Bootloader`: the AN3155 client over any pyserial-like port (``read(n)``,
  ``write``, ``timeout``; open it with ``serial.serial_for_url`` so ``/dev/ttyUSB0``,
  ``/dev/pts/N``, ``socket://`` and ``spy://`` all work). One method per command; each
  raises :class:`BootloaderNack` or :class:`BootloaderTimeout` with one line naming the
  command, the address and what to do.
- :func:`flash_image`: the whole job on one open bootloader: check the chip id and that
  EXTENDED ERASE is offered, erase the pages the image covers (and only those), write it
  in 256-byte blocks, read every block back, GO. It only needs a :class:`Bootloader`, so
  a later ``--chain`` (boards behind a beam's base node) can hand it a bootloader whose
  bytes travel through the chain.
- :func:`load_image`: the ``.bin`` with its version record checked and its size
  against the part's flash. ``make firmware``'s ``robomat.bin`` is the whole flash: the
  chain bootloader (4 KiB, padded with 0xFF) and the application behind it, so one write
  at 0x08000000 puts both on the board (``robomat flash --chain`` sends the application
  alone, ``robomat-app.bin``, through a beam: robomat.chainflash).
- :func:`parse_gpio` / :func:`run_gpio`: BOOT0/NRST from the adapter's RTS/DTR, in
  stm32flash's ``-i`` syntax (so existing ``FLASH_GPIO`` settings keep working).

Why our own client and not stm32loader: see ``docs/board.md`` (flashing).
"""

from __future__ import annotations

import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from .errors import InputError, LinkError

# ST AN3155 (the USART bootloader protocol) and the STM32F04x (RM0091, AN2606). The
# simulated ROM (robomat.sim.stm32_rom) uses the same names; the tests use the numbers.
ACK = 0x79
NACK = 0x1F
SYNC = 0x7F  # the autobaud byte
CMD_GET = 0x00
CMD_GET_VERSION = 0x01
CMD_GET_ID = 0x02
CMD_READ_MEMORY = 0x11
CMD_GO = 0x21
CMD_WRITE_MEMORY = 0x31
CMD_ERASE = 0x43  # legacy erase: not on the F04x
CMD_EXTENDED_ERASE = 0x44
COMMAND_NAMES = {CMD_GET: "GET", CMD_GET_VERSION: "GET VERSION", CMD_GET_ID: "GET ID",
                 CMD_READ_MEMORY: "READ MEMORY", CMD_GO: "GO",
                 CMD_WRITE_MEMORY: "WRITE MEMORY", CMD_ERASE: "ERASE",
                 CMD_EXTENDED_ERASE: "EXTENDED ERASE"}
MAX_TRANSFER_BYTES = 256  # READ MEMORY and WRITE MEMORY, per command
PID_STM32F04X = 0x445
FLASH_BASE = 0x08000000
FLASH_BYTES = 32 * 1024  # the STM32F042F6
PAGE_BYTES = 1024
ERASED = 0xFF


def xor(data: bytes | bytearray, start: int = 0) -> int:
    """XOR of ``start`` and every byte: AN3155's checksum."""
    for byte in data:
        start ^= byte
    return start


#: The ROM autobauds on 0x7F between these rates (AN2606 for the F04x).
BAUD_MIN = 1200
BAUD_MAX = 115200
DEFAULT_BAUD = 115200
DEFAULT_TIMEOUT_S = 1.0
#: Page erase time on the F04x (datasheet t_ERASE, 40 ms max), added per page to the
#: timeout of EXTENDED ERASE's final ACK.
ERASE_S_PER_PAGE = 0.04
VERSION_RECORD_OFFSET = 0xC0
#: The chain bootloader's slot at FLASH_BASE; the application follows (docs/board.md).
BOOTLOADER_BYTES = 0x1000
VERSION_RECORD_MAGIC = b"RMFW"
STOPPED_HINT = "the board stopped answering: check the cable and the supply, then flash again"
COMMAND_NACK_HINT = ("reset the board into its bootloader and flash again (if it repeats, "
                     "readout protection may be on: openocd's 'stm32f0x unlock 0' over SWD "
                     "clears it, erasing the flash)")
GARBLED_HINT = "a byte was garbled on the line? flash again"
#: stm32flash's -i: ',' waits this long between steps.
GPIO_STEP_S = 0.1


class Port(Protocol):
    timeout: float | None

    def read(self, size: int = 1) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...


class BootloaderNack(LinkError):
    """The bootloader answered NACK 0x1F."""


class BootloaderTimeout(LinkError):
    """The bootloader did not answer in time."""


class ChipMismatch(LinkError):
    """GET ID named another part than the STM32F04x."""


class VerifyMismatch(LinkError):
    """The flash read back differs from the image."""


@dataclass
class Image:
    """A firmware image to flash (``data``) and what its version record says."""

    path: Path
    data: bytes
    version: str  # "robomat 0.1.0 build 0x1234abcd"

    @property
    def pages(self) -> range:
        """The 1 KiB flash pages the image covers (at FLASH_BASE)."""
        return range(0, (len(self.data) + PAGE_BYTES - 1) // PAGE_BYTES)


@dataclass
class FlashReport:
    """What :func:`flash_image` did on one board (the fields of ``--json``)."""

    port: str
    chip_id: int = 0
    bootloader_version: str = ""
    pages_erased: list[int] = field(default_factory=list)
    bytes_written: int = 0
    bytes_verified: int = 0
    started_at: int | None = None


def load_image(path: Path) -> Image:
    """Read a ``make firmware`` .bin; InputError if missing, too large or not ours."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"image {path} does not exist; build it with `make firmware`") from None
    if not data:
        raise InputError(f"image {path} is empty; rebuild it with `make firmware`")
    if len(data) > FLASH_BYTES:
        raise InputError(f"image {path} is {len(data)} B, larger than the STM32F042's "
                         f"{FLASH_BYTES} B of flash; check FW_FLASH_BUDGET in mk/firmware.mk")
    # the application's record: behind the chain bootloader in make firmware's robomat.bin
    # (the whole flash), at the start of an image linked at 0x08000000
    for offset in (BOOTLOADER_BYTES + VERSION_RECORD_OFFSET, VERSION_RECORD_OFFSET):
        if data[offset:offset + 4] == VERSION_RECORD_MAGIC and len(data) >= offset + 12:
            break
    else:
        raise InputError(f"image {path} has no robomat version record at "
                         f"0x{VERSION_RECORD_OFFSET:x} (not built by make firmware?)")
    _, version, build_id = struct.unpack_from("<3I", data, offset)
    return Image(path, data, f"robomat {version >> 16}.{(version >> 8) & 0xFF}."
                             f"{version & 0xFF} build 0x{build_id:08x}")


def _name(command: int) -> str:
    return f"{COMMAND_NAMES.get(command, 'command')} 0x{command:02x}"


class Bootloader:
    """AN3155 client on an open port (8 data bits, even parity, 1 stop bit).

    ``timeout_s`` bounds every wait for a reply byte. Messages do not name the port: the
    caller prefixes it.
    """

    def __init__(self, port: Port, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        if not timeout_s > 0:
            raise InputError(f"timeout {timeout_s} s must be > 0")
        self.port = port
        self.timeout_s = timeout_s
        self.port.timeout = timeout_s

    # -- bytes
    def _read(self, count: int, what: str, hint: str = STOPPED_HINT) -> bytes:
        data = bytes(self.port.read(count))
        if len(data) < count:
            raise BootloaderTimeout(
                f"no answer from the bootloader within {self.port.timeout:g} s ({what}; got "
                f"{len(data)} of {count} B): {hint}")
        return data

    def _ack(self, what: str, hint: str) -> None:
        reply = self._read(1, what)[0]
        if reply == NACK:
            raise BootloaderNack(f"the bootloader refused {what} (NACK 0x{NACK:02x}): {hint}")
        if reply != ACK:
            raise LinkError(f"the bootloader answered 0x{reply:02x} to {what}, expected ACK "
                            f"0x{ACK:02x} or NACK 0x{NACK:02x}: wrong baud rate or parity?")

    def _command(self, command: int, context: str = "") -> None:
        self.port.write(bytes((command, command ^ 0xFF)))
        self._ack(_name(command) + context, COMMAND_NACK_HINT)

    def _address(self, command: int, address: int) -> None:
        raw = address.to_bytes(4, "big")
        self.port.write(raw + bytes((xor(raw),)))
        self._ack(f"{_name(command)} at 0x{address:08x}",
                  "the STM32F042 does not allow that address for it")

    # -- commands
    def sync(self) -> None:
        """The autobaud 0x7F. A bootloader synchronised by an earlier session takes 0x7F as
        a command byte and says nothing, then NACKs the second 0x7F: also fine."""
        reset_input = getattr(self.port, "reset_input_buffer", None)
        if reset_input is not None:
            reset_input()
        for _ in range(2):
            self.port.write(bytes((SYNC,)))
            reply = bytes(self.port.read(1))
            if reply in (bytes((ACK,)), bytes((NACK,))):
                return
            if reply:
                raise LinkError(f"the bootloader answered 0x{reply[0]:02x} to the autobaud "
                                f"0x{SYNC:02x}: wrong baud rate or parity, or not a bootloader")
        raise BootloaderTimeout(
            f"no answer from the bootloader within {self.port.timeout:g} s (autobaud "
            f"0x{SYNC:02x}, sent twice): set BOOT0 high and reset the board (or pass --gpio), "
            "check TX->PA10, RX->PA9, GND")

    def get(self) -> tuple[int, bytes]:
        """(bootloader version byte, the command bytes it supports)."""
        self._command(CMD_GET)
        count = self._read(1, "GET length")[0]
        data = self._read(count + 1, "GET reply")
        self._ack("GET end", GARBLED_HINT)
        return data[0], data[1:]

    def get_id(self) -> int:
        """The product id (0x445 for the STM32F04x)."""
        self._command(CMD_GET_ID)
        count = self._read(1, "GET ID length")[0]
        data = self._read(count + 1, "GET ID reply")
        self._ack("GET ID end", GARBLED_HINT)
        return int.from_bytes(data, "big")

    def read_memory(self, address: int, length: int) -> bytes:
        if not 1 <= length <= MAX_TRANSFER_BYTES:
            raise InputError(f"READ MEMORY of {length} B: AN3155 allows 1..{MAX_TRANSFER_BYTES}")
        self._command(CMD_READ_MEMORY, f" of {length} B at 0x{address:08x}")
        self._address(CMD_READ_MEMORY, address)
        self.port.write(bytes((length - 1, (length - 1) ^ 0xFF)))
        self._ack(f"READ MEMORY 0x11 of {length} B at 0x{address:08x}", GARBLED_HINT)
        return self._read(length, f"READ MEMORY data at 0x{address:08x}")

    def write_memory(self, address: int, data: bytes) -> None:
        if not 1 <= len(data) <= MAX_TRANSFER_BYTES or len(data) % 4 or address % 4:
            raise InputError(f"WRITE MEMORY of {len(data)} B at 0x{address:08x}: AN3155 "
                             f"allows 4..{MAX_TRANSFER_BYTES} B in whole words, word-aligned")
        self._command(CMD_WRITE_MEMORY, f" of {len(data)} B at 0x{address:08x}")
        self._address(CMD_WRITE_MEMORY, address)
        count_minus_1 = len(data) - 1
        self.port.write(bytes((count_minus_1,)) + data + bytes((xor(data, count_minus_1),)))
        self._ack(f"WRITE MEMORY 0x31 of {len(data)} B at 0x{address:08x}",
                  "the flash there was not erased, or a byte was garbled on the line; "
                  "flash again")

    def extended_erase(self, pages: list[int]) -> None:
        """Erase these 1 KiB pages (EXTENDED ERASE 0x44 with a page list)."""
        if not 1 <= len(pages) <= 0xFFF0 or not all(0 <= p <= 0xFFFF for p in pages):
            raise InputError(f"EXTENDED ERASE of {len(pages)} pages: 1..65520 page numbers")
        span = f" of pages {pages[0]}-{pages[-1]}" if len(pages) > 1 else f" of page {pages[0]}"
        self._command(CMD_EXTENDED_ERASE, span)
        payload = (len(pages) - 1).to_bytes(2, "big") + b"".join(
            p.to_bytes(2, "big") for p in pages)
        self.port.write(payload + bytes((xor(payload),)))
        self.port.timeout = self.timeout_s + ERASE_S_PER_PAGE * len(pages)
        try:
            self._ack(f"EXTENDED ERASE 0x44{span}",
                      "a page beyond the part's 32, or a byte garbled on the line; flash again")
        finally:
            self.port.timeout = self.timeout_s

    def go(self, address: int) -> None:
        self._command(CMD_GO, f" to 0x{address:08x}")
        self._address(CMD_GO, address)


def flash_image(boot: Bootloader, image: Image, port: str = "",
                progress: Callable[[str, int, int], None] | None = None,
                start: bool = True) -> FlashReport:
    """Sync, check the chip, erase, write, verify and (``start``) GO; the report says what
    was done. ``progress(stage, done, total)`` is called before the erase (pages) and after
    every block written or verified (bytes)."""
    report = FlashReport(port)
    boot.sync()
    report.chip_id = boot.get_id()
    if report.chip_id != PID_STM32F04X:
        raise ChipMismatch(f"chip id 0x{report.chip_id:03x} is not the STM32F04x "
                           f"(0x{PID_STM32F04X:03x}) this image is built for: wrong board "
                           "or wrong port?")
    version, commands = boot.get()
    report.bootloader_version = f"{version >> 4}.{version & 0xF}"
    if CMD_EXTENDED_ERASE not in commands:
        raise LinkError(f"bootloader {report.bootloader_version} does not offer EXTENDED "
                        f"ERASE 0x44 (it offers {commands.hex(' ')}): not an STM32F04x ROM?")

    pages = list(image.pages)
    if progress is not None:  # up to 40 ms a page on the chip: say what it is waiting for
        progress("erase", 0, len(pages))
    boot.extended_erase(pages)
    report.pages_erased = pages
    # Pad to whole words with the erased value, so the padding leaves flash as erased.
    padded = image.data + bytes([ERASED]) * (-len(image.data) % 4)
    total = len(padded)
    for offset in range(0, total, MAX_TRANSFER_BYTES):
        boot.write_memory(FLASH_BASE + offset, padded[offset:offset + MAX_TRANSFER_BYTES])
        report.bytes_written = min(offset + MAX_TRANSFER_BYTES, total)
        if progress is not None:
            progress("write", report.bytes_written, total)
    report.bytes_written = len(image.data)

    for offset in range(0, len(image.data), MAX_TRANSFER_BYTES):
        want = image.data[offset:offset + MAX_TRANSFER_BYTES]
        got = boot.read_memory(FLASH_BASE + offset, len(want))
        if got != want:
            first = next(i for i in range(len(want)) if got[i] != want[i])
            differ = sum(a != b for a, b in zip(got, want, strict=True))
            raise VerifyMismatch(
                f"verify failed at 0x{FLASH_BASE + offset + first:08x}: read "
                f"0x{got[first]:02x}, wrote 0x{want[first]:02x} ({differ} of {len(want)} B "
                f"differ in that block); flash again, and check the supply and the wiring")
        report.bytes_verified = offset + len(want)
        if progress is not None:
            progress("verify", report.bytes_verified, len(image.data))

    if start:
        boot.go(FLASH_BASE)
        report.started_at = FLASH_BASE
    return report


# -- BOOT0 / NRST from RTS / DTR
GpioStep = list[tuple[str, bool]]  # [("rts", True), ("dtr", False)] set together


def parse_gpio(text: str) -> tuple[list[GpioStep], list[GpioStep]]:
    """stm32flash's ``-i`` string: ``ENTRY[:EXIT]``; a sequence is steps joined by ``,``
    (GPIO_STEP_S apart), a step signals joined by ``&``; ``rts`` asserts RTS, ``-rts``
    releases it (likewise ``dtr``). E.g. ``-dtr&rts,dtr:-dtr&-rts,dtr``."""
    entry_text, _, exit_text = text.partition(":")

    def sequence(part: str) -> list[GpioStep]:
        steps: list[GpioStep] = []
        for step_text in filter(None, part.split(",")):
            step: GpioStep = []
            for signal in step_text.split("&"):
                name = signal.removeprefix("-")
                if name not in ("rts", "dtr"):
                    raise InputError(f"--gpio {text!r}: signal {signal!r} is not rts, dtr, "
                                     "-rts or -dtr")
                step.append((name, not signal.startswith("-")))
            steps.append(step)
        return steps

    return sequence(entry_text), sequence(exit_text)


def run_gpio(port: Any, steps: list[GpioStep],
             sleep: Callable[[float], None] = time.sleep) -> None:
    """Drive the signals, GPIO_STEP_S between steps (the board's reset needs time)."""
    for i, step in enumerate(steps):
        if i:
            sleep(GPIO_STEP_S)
        for name, level in step:
            try:
                setattr(port, name, level)
            except (OSError, ValueError) as exc:
                raise LinkError(f"cannot set {name.upper()} on this port ({exc}); "
                                "drop --gpio and set BOOT0/reset by hand") from None
    if steps:
        sleep(GPIO_STEP_S)


class Progress:
    """``[write 63%]`` on stderr, rewritten in place, only when stderr is a terminal."""

    def __init__(self, label: str, stream: Any = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label = label
        self._shown = ""

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        text = f"\r{self.label}: {stage} {100 * done // max(total, 1):3d}%"
        if text != self._shown:
            self.stream.write(text)
            self.stream.flush()
            self._shown = text

    def clear(self) -> None:
        if self.enabled and self._shown:
            self.stream.write("\r" + " " * len(self._shown) + "\r")
            self.stream.flush()
            self._shown = ""
