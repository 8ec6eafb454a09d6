"""The chain bootloader on the image engine: update a beam through node 0's port, read the
images back, cut the power mid-update and recover, a crashing application, refusals.

Each node runs the real images (build/fw/boot.elf and robomat.elf): the chain's host
stream is the base node's UART, so this is what `robomat flash PORT --chain` does to a beam.
`make test` runs a 3-node update and two power-cut points; the cut at every page of one
node's update is `make test-long` (ROBOMAT_BOOT_CUTS=all).
"""

from __future__ import annotations

import json
import os
import struct

import pytest

from robomat import protocol as proto
from robomat.errors import InputError
from robomat.hardware.chainflash import (
    FLAG_APP_VALID,
    FLAG_UNCONFIRMED,
    AppImage,
    ChainFlasher,
    ChainRefused,
    load_app_image,
    parse_nodes,
)
from robomat.paths import build_dir
from robomat.sim.image import ImageChain, ensure_firmware
from robomat.sim.image.elf import load_image

APP_BASE = 0x08001000
MAILBOX_STATE = 0x200017FC
CONFIRMED = 0x464E4F43  # "CONF"


@pytest.fixture(scope="module")
def app() -> AppImage:
    ensure_firmware()
    return load_app_image(build_dir() / "fw" / "robomat-app.bin")


def variant(app: AppImage, build_id: int) -> AppImage:
    """The same application with another build id in its version record and its CRC word
    recomputed: a different, valid image (the code reports the compiled-in id)."""
    data = bytearray(app.data)
    struct.pack_into("<I", data, 0xC8, build_id)
    struct.pack_into("<I", data, len(data) - 4, proto.crc16(bytes(data[:-4])))
    return AppImage(app.path, bytes(data), app.version, build_id, app.board, app.protocol)


def slot(chain: ImageChain, i: int, n: int) -> bytes:
    return chain.mcus[i].flash_read(APP_BASE, n)


def in_bootloader(chain: ImageChain, i: int) -> bool:
    from unicorn import arm_const as A

    return chain.mcus[i].uc.reg_read(A.UC_ARM_REG_PC) < APP_BASE


def test_update_five_nodes_reads_every_image_back_bit_for_bit(app):
    n = 5
    chain = ImageChain(n)
    boot = bytes(chain.mcus[0].flash_read(0x08000000, 0x1000))
    new = variant(app, 0x1234ABCD)
    seen: list[dict[int, int]] = []
    report = ChainFlasher(chain.beam, new, progress=lambda p, *_: seen.append(dict(p))).flash()
    assert report.ok and [r.updated for r in report.nodes] == [True] * n
    for i in range(n):
        assert slot(chain, i, len(new.data)) == new.data
        assert chain.mcus[i].flash_read(0x08000000, 0x1000) == boot  # bootloader untouched
        assert chain.mcus[i].read_u32(MAILBOX_STATE) == CONFIRMED   # the new image runs
    # the progress went page by page for every node, up to the whole image
    assert seen[-1] == dict.fromkeys(range(n), new.pages)
    assert any(0 < p[n - 1] < new.pages for p in seen)
    # the running applications answered with their versions
    assert [r.version for r in report.nodes] == [new.version_text] * n
    # again: every node already holds it, nothing is written
    again = ChainFlasher(chain.beam, new).flash()
    assert again.ok and [r.skipped for r in again.nodes] == [True] * n


CUTS = [1, 9] if os.environ.get("ROBOMAT_BOOT_CUTS") != "all" else list(range(0, 18))


class PowerCut(Exception):
    pass


@pytest.mark.parametrize("cut_page", CUTS)
def test_a_power_cut_at_a_page_of_the_update_is_completed_by_running_it_again(app, cut_page):
    """The power goes when node 1 has programmed `cut_page` pages: every node is then on
    its old application, the new one or in its bootloader, and the same update run again
    finishes the job."""
    chain = ImageChain(3)
    new = variant(app, 0x0BAD0000 + cut_page)

    def progress(pages: dict[int, int], *_: int) -> None:
        if pages.get(1, 0) >= cut_page:
            raise PowerCut

    with pytest.raises(PowerCut):
        ChainFlasher(chain.beam, new, progress=progress).flash()
    after = ImageChain(3, flash=[m.flash_contents() for m in chain.mcus])
    after.run(0.7)  # an unconfirmed start would have 0.5 s to hang
    for i in range(3):
        held = slot(after, i, len(new.data))
        assert held in (new.data, app.data) or in_bootloader(after, i), i
        if held not in (new.data, app.data):
            assert in_bootloader(after, i)
    report = ChainFlasher(after.beam, new).flash()
    assert report.ok, report.to_dict()
    for i in range(3):
        assert slot(after, i, len(new.data)) == new.data
        assert after.mcus[i].read_u32(MAILBOX_STATE) == CONFIRMED


def test_an_application_that_crashes_at_start_leaves_the_node_in_its_bootloader(app):
    """main() replaced by a branch to itself (a valid CRC: the bootloader starts it): the
    watchdog the bootloader started resets the chip before the application confirms, and
    the bootloader keeps it; the chain update then repairs it."""
    main = load_image(build_dir() / "fw" / "robomat.elf").symbol("main") & ~1
    data = bytearray(app.data)
    struct.pack_into("<H", data, main - APP_BASE, 0xE7FE)  # b .
    struct.pack_into("<I", data, len(data) - 4, proto.crc16(bytes(data[:-4])))
    boot = (build_dir() / "fw" / "boot.bin").read_bytes()
    flash = boot + b"\xff" * (0x1000 - len(boot)) + bytes(data)
    chain = ImageChain(2, flash=[flash + b"\xff" * (32768 - len(flash))] * 2, boot=False)
    chain.run(1.2)
    for i in range(2):
        assert chain.mcus[i].watchdog_resets == 1 and in_bootloader(chain, i)
    flasher = ChainFlasher(chain.beam, app)
    states = flasher.gather()
    assert [s.flags & (FLAG_APP_VALID | FLAG_UNCONFIRMED) for s in states.values()] == [
        FLAG_APP_VALID | FLAG_UNCONFIRMED] * 2
    report = ChainFlasher(chain.beam, app).flash()
    assert report.ok and [r.updated for r in report.nodes] == [True, True]
    assert chain.beam.enumerate() == 2


def test_an_image_for_another_board_is_refused_in_one_line_and_nothing_written(app):
    chain = ImageChain(2)
    other = AppImage(app.path, app.data, app.version, app.build_id, 0x31313046, app.protocol)
    with pytest.raises(ChainRefused) as exc:
        ChainFlasher(chain.beam, other).flash()
    assert "\n" not in str(exc.value) and "board 0x31313046" in str(exc.value)
    chain.run(0.3)
    assert chain.beam.enumerate() == 2  # back in their applications
    for i in range(2):
        assert slot(chain, i, len(app.data)) == app.data


def test_cli_flash_chain_json_updates_the_named_nodes(app, monkeypatch, capsys, tmp_path):
    from robomat import cli
    from robomat.commands import flash as flash_cmd

    chain = ImageChain(3)
    new = variant(app, 0x5EED0001)
    path = tmp_path / "robomat-app.bin"
    path.write_bytes(new.data)

    class Kept:  # the simulated beam stays open for the checks below
        def __init__(self, beam):
            self.__dict__["_b"] = beam

        def __getattr__(self, name):
            return getattr(self._b, name)

        def close(self):
            pass

    monkeypatch.setattr(flash_cmd, "_open_beam", lambda port, baud: Kept(chain.beam))
    status = cli.main(["flash", "sim", "--chain", "--image", str(path), "--nodes", "0,2",
                       "--json"])
    out = json.loads(capsys.readouterr().out)
    assert status == 0 and out["ok"]
    assert [(n["node"], n["selected"], n["updated"]) for n in out["nodes"]] == [
        (0, True, True), (1, False, False), (2, True, True)]
    assert slot(chain, 0, len(new.data)) == new.data == slot(chain, 2, len(new.data))
    assert slot(chain, 1, len(app.data)) == app.data


def test_node_lists_and_images_are_checked_in_one_line(tmp_path):
    assert parse_nodes("0,3-5") == [0, 3, 4, 5]
    for bad in ("3-1", "x", "-2"):
        with pytest.raises(InputError):
            parse_nodes(bad)
    full = build_dir() / "fw" / "robomat.bin"
    with pytest.raises(InputError, match="robomat-app.bin"):
        load_app_image(full)
    broken = tmp_path / "bad.bin"
    data = bytearray((build_dir() / "fw" / "robomat-app.bin").read_bytes())
    data[0x400] ^= 0xFF
    broken.write_bytes(bytes(data))
    with pytest.raises(InputError, match="CRC"):
        load_app_image(broken)
