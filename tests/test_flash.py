"""Flashing end to end: `make flash PORT=<pty>` against the simulated STM32F042 ROM
bootloader (robomat.sim.stm32_rom), its failures, the dry runs, and the protocol model."""

from __future__ import annotations

import io
import json
import os
import select
import struct
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat import cli
from robomat.errors import InputError
from robomat.hardware.flashing import (
    Bootloader,
    BootloaderNack,
    BootloaderTimeout,
    Image,
    Progress,
    flash_image,
    load_image,
    parse_gpio,
    run_gpio,
)
from robomat.sim.ptybridge import PtyBridge
from robomat.sim.stm32_rom import RomFaults, Stm32RomBootloader, parse_fault

ROOT = Path(__file__).resolve().parents[1]
FW_BIN = ROOT / "build" / "fw" / "robomat.bin"
ACK, NACK = b"\x79", b"\x1f"
FLASH_BYTES = 32 * 1024


def make(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "--no-print-directory", *args], cwd=ROOT,
                          capture_output=True, text=True, env=env)


def make_flash(*args: str) -> subprocess.CompletedProcess:
    """make flash without remaking the image (-o firmware): the failure tests run the
    recipe only; the success test below goes through the full target."""
    return make("-o", "firmware", "flash", *args)


def our_stderr_lines(result: subprocess.CompletedProcess) -> list[str]:
    """stderr without make's own 'make: *** [...] Error N' line."""
    return [line for line in result.stderr.splitlines() if not line.startswith("make: ***")]


@pytest.fixture(scope="session")
def firmware_bin() -> bytes:
    if not FW_BIN.exists():
        result = make("firmware")
        if result.returncode != 0:
            pytest.skip(f"make firmware failed: {result.stderr.strip().splitlines()[-1:]}")
    return FW_BIN.read_bytes()


@pytest.fixture
def rom() -> Iterator[tuple[Stm32RomBootloader, str]]:
    """A blank F042 in its bootloader on a pty: (model, /dev/pts/N)."""
    model = Stm32RomBootloader()
    bridge = PtyBridge(model)
    port = bridge.start()
    try:
        yield model, port
    finally:
        bridge.stop()


def commands(model: Stm32RomBootloader) -> list[str]:
    return [e.command for e in model.events]


# ---- make flash against the simulated bootloader ----

def test_make_flash_writes_exactly_the_image_verifies_it_and_starts_it(rom, firmware_bin):
    model, port = rom
    result = make("flash", f"PORT={port}")
    assert result.returncode == 0, result.stderr
    assert bytes(model.flash) == firmware_bin + b"\xff" * (FLASH_BYTES - len(firmware_bin))
    pages = -(-len(firmware_bin) // 1024)
    blocks = -(-len(firmware_bin) // 256)
    assert commands(model) == (["GET ID", "GET", "EXTENDED ERASE"] + ["WRITE MEMORY"] * blocks
                               + ["READ MEMORY"] * blocks + ["GO"])
    assert model.events[2].pages == tuple(range(pages))
    reads = [e for e in model.events if e.command == "READ MEMORY"]
    assert [(e.address, e.length) for e in reads] == [
        (0x08000000 + i, min(256, len(firmware_bin) - i)) for i in range(0, len(firmware_bin), 256)]
    assert model.app_started_at == 0x08000000
    assert result.stdout.splitlines()[-1] == (
        f"flash {port}: {len(firmware_bin)} B written at 0x08000000 and verified, pages "
        f"0-{pages - 1} erased, started at 0x08000000 (chip 0x445, bootloader 3.1)")
    assert result.stderr == ""  # not a terminal: no progress
    # both images, as make firmware built them: the chain bootloader, erased flash up to the
    # application's slot, the application; and that flash boots into the application
    boot = (FW_BIN.parent / "boot.bin").read_bytes()
    app = (FW_BIN.parent / "robomat-app.bin").read_bytes()
    assert bytes(model.flash[:0x1000]) == boot + b"\xff" * (0x1000 - len(boot))
    assert bytes(model.flash[0x1000:0x1000 + len(app)]) == app
    from robomat.sim.image import ImageChain
    chain = ImageChain(1, flash=[bytes(model.flash)])
    assert chain.beam.enumerate() == 1
    assert chain.mcus[0].read_u32(0x200017FC) == 0x464E4F43  # "CONF": the app confirmed


# (model arguments, the line expected). Only the silent cases wait out FLASH_TIMEOUT, so
# only they get a short one; the others answer and keep the default 1 s, so a loaded
# machine cannot turn a slow reply into a false timeout.
FAILURES = {
    "nack": (dict(faults=RomFaults(nack_command=0x31)),
             "the bootloader refused WRITE MEMORY 0x31 of 256 B at 0x08000000 (NACK 0x1f): "
             "reset the board into its bootloader and flash again"),
    "wrong chip": (dict(chip_id=0x440),
                   "chip id 0x440 is not the STM32F04x (0x445) this image is built for"),
    "timeout": (dict(faults=RomFaults(silent=True)),
                "no answer from the bootloader within 0.2 s (autobaud 0x7f, sent twice)"),
    "timeout mid-write": (dict(faults=RomFaults(silent_on_command=0x31)),
                          "no answer from the bootloader within 0.2 s (WRITE MEMORY 0x31 of "
                          "256 B at 0x08000000; got 0 of 1 B): the board stopped answering"),
    "verify": (dict(faults=RomFaults(corrupt_read_at=0x08001234)),
               "verify failed at 0x08001234: read 0x{:02x}, wrote 0x{:02x} (1 of 256 B differ "
               "in that block); flash again, and check the supply and the wiring"),
}


@pytest.mark.parametrize("case", FAILURES)
def test_make_flash_failure_is_one_clear_line(case, firmware_bin):
    kwargs, expected = FAILURES[case]
    wrote = firmware_bin[0x1234]
    expected = expected.format(wrote ^ 0x5A, wrote)  # the model flips bits 0x5a
    model = Stm32RomBootloader(**kwargs)
    timeout = ["FLASH_TIMEOUT=0.2"] if case.startswith("timeout") else []
    with PtyBridge(model) as bridge:
        result = make_flash(f"PORT={bridge.port}", *timeout)
    assert result.returncode != 0
    lines = our_stderr_lines(result)
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"robomat flash: {bridge.port}: {expected}"), lines[0]
    assert "Traceback" not in result.stderr + result.stdout
    assert model.app_started_at is None  # never started a half-written or wrong image
    if case == "wrong chip":
        assert commands(model) == ["GET ID"] and set(model.flash) == {0xFF}


def test_image_too_large_for_flash_is_refused_before_the_port_is_touched(rom, tmp_path):
    model, port = rom
    big = tmp_path / "big.bin"
    data = bytearray(32 * 1024 + 4)
    data[0xC0:0xC4] = b"RMFW"
    big.write_bytes(bytes(data))
    result = make_flash(f"PORT={port}", f"FW_BIN={big}")
    assert result.returncode != 0
    assert our_stderr_lines(result) == [
        f"robomat flash: error: image {big} is 32772 B, larger than the STM32F042's 32768 B "
        "of flash; check FW_FLASH_BUDGET in mk/firmware.mk"]
    assert model.events == []


def test_flash_beam_goes_on_past_a_failed_board_and_names_it(firmware_bin):
    missing = "/dev/robomat-no-such-port"  # fails at once, unlike a timeout
    good, other = Stm32RomBootloader(), Stm32RomBootloader()
    with PtyBridge(good) as a, PtyBridge(other) as c:
        result = make("-o", "firmware", "flash-beam", f"PORTS={a.port} {missing} {c.port}")
    assert result.returncode != 0
    assert result.stdout.splitlines()[-1] == f"flash: 2/3 boards flashed; failed: {missing}"
    lines = our_stderr_lines(result)
    assert len(lines) == 1 and lines[0].startswith(f"robomat flash: {missing}: cannot open it")
    for model in (good, other):
        assert bytes(model.flash[:len(firmware_bin)]) == firmware_bin
        assert model.app_started_at == 0x08000000


def test_json_report(rom, firmware_bin, capsys):
    model, port = rom
    assert cli.main(["flash", port, "--image", str(FW_BIN), "--json", "--no-go"]) == 0
    report = json.loads(capsys.readouterr().out)
    board = report["boards"][0]
    assert (report["flashed"], report["total"], report["image_bytes"]) == (1, 1, len(firmware_bin))
    assert (board["ok"], board["chip_id"], board["bootloader_version"]) == (True, 0x445, "3.1")
    assert board["bytes_verified"] == len(firmware_bin) and board["started_at"] is None
    assert model.app_started_at is None


# ---- dry runs and arguments ----

def test_dry_run_prints_the_plan_and_touches_nothing(rom, firmware_bin):
    model, port = rom
    result = make("flash", "DRY_RUN=1", f"PORT={port}")
    assert result.returncode == 0, result.stderr
    pages = -(-len(firmware_bin) // 1024)
    assert result.stdout.splitlines() == [
        f"flash {port}: would open it at 115200 Bd 8N1, check chip 0x445, erase pages "
        f"0-{pages - 1}, write build/fw/robomat.bin ({len(firmware_bin)} B) at 0x08000000, "
        "read it back, go 0x08000000"]
    assert model.events == [] and set(model.flash) == {0xFF}


def test_dry_run_beam_lists_every_board_in_order_with_gpio_and_baud():
    result = make("flash-beam", "DRY_RUN=1", "PORTS=/dev/ttyUSB0 /dev/ttyUSB1 /dev/ttyACM0",
                  "FLASH_GPIO=-dtr&rts,dtr:-dtr&-rts,dtr", "FLASH_BAUD=57600")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == [
        "flash /dev/ttyUSB0", "flash /dev/ttyUSB1", "flash /dev/ttyACM0"]
    for line in lines:
        assert ": would open it at 57600 Bd 8E1, BOOT0/NRST by RTS/DTR " \
               "'-dtr&rts,dtr:-dtr&-rts,dtr', check chip 0x445, erase " in line


def test_dry_run_swd_writes_the_whole_flash_image_with_openocd():
    result = make("flash-swd", "DRY_RUN=1", "SERIAL=066DFF485457")
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [
        "openocd -f interface/stlink.cfg -c 'adapter serial 066DFF485457' "
        "-f target/stm32f0x.cfg -c 'program build/fw/robomat.bin 0x08000000 verify reset exit'"]


def test_missing_or_plural_port_is_a_clear_error():
    result = make("flash", "DRY_RUN=1")
    assert result.returncode != 0
    assert "PORT is not set" in result.stderr and "make flash PORT=/dev/ttyUSB0" in result.stderr
    result = make("flash", "DRY_RUN=1", "PORT=/dev/ttyUSB0 /dev/ttyUSB1")
    assert result.returncode != 0 and "flash-beam" in result.stderr
    result = make("flash-beam", "DRY_RUN=1")
    assert result.returncode != 0 and "PORTS is not set" in result.stderr


def test_bad_arguments_are_one_line_and_exit_2(capsys, tmp_path):
    assert cli.main(["flash", "--dry-run", "--baud", "921600", "/dev/ttyUSB0"]) == 2
    assert capsys.readouterr().err == (
        "robomat flash: error: --baud 921600: the ROM bootloader autobauds 1200..115200\n")
    assert cli.main(["flash", "--image", str(tmp_path / "nope.bin"), "/dev/ttyUSB0"]) == 2
    assert "does not exist; build it with `make firmware`" in capsys.readouterr().err
    assert cli.main(["flash", "--gpio", "rts&boot0", "/dev/ttyUSB0"]) == 2
    assert "signal 'boot0' is not rts, dtr, -rts or -dtr" in capsys.readouterr().err


# ---- the host side: image, progress, BOOT0/NRST ----

def fake_image(path: Path, size: int = 0x200, magic: bytes = b"RMFW") -> Path:
    data = bytearray(size)
    data[0xC0:0xC4] = magic
    struct.pack_into("<2I", data, 0xC4, 0x000102, 0xDEADBEEF)
    path.write_bytes(bytes(data))
    return path


def test_load_image_reads_the_version_record_and_refuses_foreign_or_empty(tmp_path):
    assert load_image(fake_image(tmp_path / "a.bin")).version == "robomat 0.1.2 build 0xdeadbeef"
    with pytest.raises(InputError, match="no robomat version record at 0xc0"):
        load_image(fake_image(tmp_path / "b.bin", magic=b"\0\0\0\0"))
    (tmp_path / "c.bin").write_bytes(b"")
    with pytest.raises(InputError, match="is empty"):
        load_image(tmp_path / "c.bin")
    assert len(load_image(fake_image(tmp_path / "d.bin", size=32 * 1024)).data) == 32768


def test_parse_gpio_follows_stm32flash_syntax():
    entry, leave = parse_gpio("-dtr&rts,dtr:-dtr&-rts,dtr")
    assert entry == [[("dtr", False), ("rts", True)], [("dtr", True)]]
    assert leave == [[("dtr", False), ("rts", False)], [("dtr", True)]]
    assert parse_gpio("rts") == ([[("rts", True)]], [])


def test_run_gpio_sets_the_lines_step_by_step():
    class Lines:
        def __init__(self) -> None:
            self.log: list[object] = []

        def __setattr__(self, name: str, value: object) -> None:
            if name == "log":
                object.__setattr__(self, name, value)
            else:
                self.log.append((name, value))

    lines = Lines()
    entry, _ = parse_gpio("-dtr&rts,dtr")
    run_gpio(lines, entry, sleep=lambda s: lines.log.append(s))
    assert lines.log == [("dtr", False), ("rts", True), 0.1, ("dtr", True), 0.1]


def test_progress_shows_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        progress = Progress("flash /dev/pts/1", stream)
        progress("write", 128, 512)
        progress("write", 512, 512)
        progress.clear()
    assert "\rflash /dev/pts/1: write  25%" in tty.getvalue()
    assert "write 100%" in tty.getvalue() and tty.getvalue().endswith("\r")
    assert pipe.getvalue() == ""


# ---- the client against the model, without a pty ----

class ModelPort:
    """The model as a pyserial-like port: replies are there at once; a short read is what
    a timeout looks like, so no test waits on a clock."""

    def __init__(self, model: Stm32RomBootloader) -> None:
        self.model = model
        self.timeout: float | None = 1.0
        self._rx = bytearray()

    def write(self, data: bytes) -> int:
        self.model.write(data)
        self._rx += self.model.read_available()
        return len(data)

    def read(self, size: int = 1) -> bytes:
        data, self._rx = bytes(self._rx[:size]), self._rx[size:]
        return data


def test_flash_erases_only_the_pages_the_image_covers_and_pads_with_erased_bytes():
    model = Stm32RomBootloader()
    model.flash[:] = b"\xa5" * FLASH_BYTES  # an older, longer image
    data = bytes(range(256)) * 11 + b"\x01\x02"  # 2818 B: 3 pages, not whole words
    report = flash_image(Bootloader(ModelPort(model)), Image(Path("x.bin"), data, "x"), "sim")
    assert report.pages_erased == [0, 1, 2]
    assert (report.bytes_written, report.bytes_verified) == (2818, 2818)
    assert bytes(model.flash[:2818]) == data
    assert set(model.flash[2818:3072]) == {0xFF} and set(model.flash[3072:]) == {0xA5}


@settings(max_examples=examples(30))
@given(st.binary(min_size=1, max_size=5000).map(lambda b: b"\x00" * 0xD0 + b))
def test_any_image_reads_back_as_written(data):
    model = Stm32RomBootloader()
    report = flash_image(Bootloader(ModelPort(model)), Image(Path("x.bin"), data, "x"), "sim")
    assert bytes(model.flash) == data + b"\xff" * (FLASH_BYTES - len(data))
    assert report.pages_erased == list(range(-(-len(data) // 1024)))
    assert model.app_started_at == 0x08000000


def test_sync_accepts_a_bootloader_that_is_already_synchronised():
    model = Stm32RomBootloader()
    boot = Bootloader(ModelPort(model))
    boot.sync()
    boot.sync()  # 0x7F now reads as a command: silence, then NACK for the second 0x7F
    assert boot.get_id() == 0x445


def test_client_errors_name_command_and_address():
    model = Stm32RomBootloader()
    boot = Bootloader(ModelPort(model))
    boot.sync()
    with pytest.raises(BootloaderNack, match=r"WRITE MEMORY 0x31 at 0x20000000 \(NACK 0x1f\): "
                       "the STM32F042 does not allow that address"):
        boot.write_memory(0x20000000, b"\0" * 4)  # SRAM belongs to the F04x's ROM
    with pytest.raises(InputError, match="allows 1..256"):
        boot.read_memory(0x08000000, 257)
    model.faults.silent = True
    with pytest.raises(BootloaderTimeout, match=r"within 1 s \(GET ID 0x02; got 0 of 1 B\)"):
        boot.get_id()


# ---- the ROM model (AN3155 for the STM32F042) ----

def talk(model: Stm32RomBootloader, data: bytes) -> bytes:
    model.write(data)
    return model.read_available()


def synced() -> Stm32RomBootloader:
    model = Stm32RomBootloader()
    assert talk(model, b"\x00\x55\x7f") == ACK  # noise before the autobaud byte is ignored
    return model


def address(value: int) -> bytes:
    raw = value.to_bytes(4, "big")
    return raw + bytes([raw[0] ^ raw[1] ^ raw[2] ^ raw[3]])


def xor_all(data: bytes) -> int:
    out = 0
    for byte in data:
        out ^= byte
    return out


def write_cmd(addr: int, data: bytes, checksum: int | None = None) -> bytes:
    n = len(data) - 1
    checksum = xor_all(bytes([n]) + data) if checksum is None else checksum
    return b"\x31\xce" + address(addr) + bytes([n]) + data + bytes([checksum])


def read_cmd(addr: int, length: int) -> bytes:
    return b"\x11\xee" + address(addr) + bytes([length - 1, (length - 1) ^ 0xFF])


def test_rom_get_get_version_and_get_id():
    model = synced()
    assert talk(model, b"\x00\xff") == bytes.fromhex("79 07 31 00 01 02 11 21 31 44 79")
    assert talk(model, b"\x01\xfe") == bytes.fromhex("79 31 00 00 79")
    assert talk(model, b"\x02\xfd") == bytes.fromhex("79 01 04 45 79")
    assert talk(Stm32RomBootloader(chip_id=0x440), b"\x7f\x02\xfd")[-3:-1] == b"\x04\x40"


def test_rom_nacks_bad_complements_unknown_commands_and_the_legacy_erase():
    model = synced()
    assert talk(model, b"\x02\xfe") == NACK           # complement off by one
    assert talk(model, b"\x43\xbc") == NACK           # ERASE: not on the F04x
    assert talk(model, b"\x63\x9c") == NACK           # write protect: not modelled
    assert talk(model, b"\x7f\x7f") == NACK           # a second autobaud byte
    assert talk(model, b"\x02\xfd") == bytes.fromhex("79 01 04 45 79")  # still in step


def test_rom_read_memory_rules():
    model = synced()
    model.flash[0:4] = b"\x00\x18\x00\x20"
    assert talk(model, read_cmd(0x08000000, 4)) == ACK * 3 + b"\x00\x18\x00\x20"
    full = talk(model, read_cmd(0x08000000, 256))     # N-1 = 255: the 256-byte maximum
    assert len(full) == 3 + 256
    assert talk(model, read_cmd(0x1FFFF7CC, 2)) == ACK * 3 + b"\x20\x00"  # 32 KiB
    bad_sum = b"\x11\xee" + address(0x08000000)[:4] + b"\x00"
    assert talk(model, bad_sum) == ACK + NACK
    assert talk(model, b"\x11\xee" + address(0x08000000) + b"\x03\xfb") == ACK + ACK + NACK
    assert talk(model, read_cmd(0x08007F80, 256)) == ACK + ACK + NACK  # past the end of flash
    # An address NACK ends the command: the host sends no count after it.
    assert talk(model, read_cmd(0x40000000, 4)[:7]) == ACK + NACK      # not memory


def test_rom_write_memory_checksum_alignment_and_256_byte_limit():
    model = synced()
    block = bytes(range(256))
    assert talk(model, write_cmd(0x08000400, block)) == ACK + ACK + ACK
    assert bytes(model.flash[0x400:0x500]) == block
    assert talk(model, write_cmd(0x08000000, b"\x12\x34\x56\x78", checksum=0)) == ACK + ACK + NACK
    assert talk(model, write_cmd(0x08000000, b"\x12\x34\x56")) == ACK + ACK + NACK  # 3 B
    assert talk(model, write_cmd(0x08000002, b"\x12\x34\x56\x78")) == ACK + ACK + NACK
    assert set(model.flash[:0x400]) == {0xFF}
    assert talk(model, write_cmd(0x20001000, b"\0" * 4)[:7]) == ACK + NACK  # SRAM: the ROM's
    assert talk(model, write_cmd(0x1FFFF800, b"\0" * 4)[:7]) == ACK + NACK  # option bytes
    assert talk(model, b"\x02\xfd") == bytes.fromhex("79 01 04 45 79")  # still in step


@settings(max_examples=examples(60))
@given(st.binary(min_size=1, max_size=64).map(lambda b: b * 4), st.data())
def test_rom_write_with_any_single_bit_error_is_nacked_and_changes_nothing(block, data):
    """A flipped bit in the address, its checksum, the data or their checksum (not in the
    count, which changes how many bytes the ROM waits for) is caught by the XOR."""
    frame = bytearray(write_cmd(0x08000100, block))
    count_at = 7
    index = data.draw(st.integers(2, len(frame) - 1).filter(lambda i: i != count_at))
    frame[index] ^= 1 << data.draw(st.integers(0, 7))
    model = synced()
    if index < count_at:  # the address is NACKed: a host sends no more of this command
        assert talk(model, bytes(frame[:count_at])) == ACK + NACK
    else:
        assert talk(model, bytes(frame)) == ACK + ACK + NACK
    assert set(model.flash) == {0xFF}


def test_rom_flash_takes_only_zeros_over_programmed_half_words():
    model = synced()
    assert talk(model, write_cmd(0x08000000, b"\x12\x34\x56\x78")) == ACK * 3
    assert talk(model, write_cmd(0x08000000, b"\x12\x34\x56\x79")) == ACK + ACK + NACK
    assert bytes(model.flash[:4]) == b"\x12\x34\x56\x78"
    assert talk(model, write_cmd(0x08000000, b"\x00\x00\x00\x00")) == ACK * 3
    assert bytes(model.flash[:4]) == b"\0\0\0\0"


def test_rom_extended_erase_page_list_checksum_limits_and_mass_erase():
    model = synced()
    model.flash[:] = b"\0" * FLASH_BYTES
    pages = b"\x00\x01" + b"\x00\x00\x00\x01"     # N-1 = 1: pages 0 and 1
    assert talk(model, b"\x44\xbb" + pages + bytes([xor_all(pages)])) == ACK + ACK
    assert set(model.flash[:2048]) == {0xFF} and set(model.flash[2048:]) == {0}
    assert xor_all(pages) == 0x00
    assert talk(model, b"\x44\xbb" + pages + b"\xff") == ACK + NACK  # bad checksum
    out_of_range = b"\x00\x01\x00\x02\x00\x20"     # pages 2 and 32 (the F042 has 0..31)
    assert talk(model, b"\x44\xbb" + out_of_range + bytes([xor_all(out_of_range)])) == ACK + NACK
    assert set(model.flash[2048:3072]) == {0}      # nothing erased
    assert talk(model, b"\x44\xbb\xff\xfe\x01") == ACK + NACK  # bank erase: one bank only
    assert talk(model, b"\x44\xbb\xff\xff\x00") == ACK + ACK   # mass erase
    assert set(model.flash) == {0xFF}


def test_rom_go_starts_the_application_and_the_bootloader_goes_quiet():
    model = synced()
    assert talk(model, b"\x21\xde" + address(0x1FFFF800)) == ACK + NACK  # not code
    assert talk(model, b"\x21\xde" + address(0x08000000)) == ACK + ACK
    assert model.app_started_at == 0x08000000
    assert talk(model, b"\x7f\x02\xfd") == b""
    model.reset()
    assert talk(model, b"\x7f") == ACK


def test_rom_faults():
    model = synced()
    model.faults.corrupt_read_at = 0x08000001
    assert talk(model, read_cmd(0x08000000, 4)) == ACK * 3 + b"\xff\xa5\xff\xff"
    model.faults.nack_command = 0x02
    assert talk(model, b"\x02\xfd") == NACK
    faults = RomFaults()
    for text in ("nack=0x31", "silent-on=0x44", "corrupt=0x08000100", "silent"):
        parse_fault(text, faults)
    assert faults == RomFaults(nack_command=0x31, silent=True, silent_on_command=0x44,
                               corrupt_read_at=0x08000100)
    with pytest.raises(ValueError, match="expected nack=CMD"):
        parse_fault("loud", faults)


def test_rom_server_prints_its_pty(tmp_path):
    """python -m robomat.sim.stm32_rom: the path on stdout, flash content saved on exit."""
    out = tmp_path / "flash.bin"
    proc = subprocess.Popen([str(ROOT / ".venv" / "bin" / "python"), "-m",
                             "robomat.sim.stm32_rom", "--quiet", "--flash-out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        os.write(fd, b"\x7f")
        assert select.select([fd], [], [], 10.0)[0], "no ACK from the served bootloader"
        assert os.read(fd, 1) == ACK
        os.close(fd)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert out.read_bytes() == b"\xff" * FLASH_BYTES
