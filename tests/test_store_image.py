"""Persisted calibration on the image engine: build/fw/robomat.elf writes its calibration
pages through the FLASH model (unlock keys, page erase, half-word programming, EOP /
PGERR, erased 0xFF) and reads them back at boot; a power cut in any of its flash
operations (the model tears it and halts the chip) keeps the previous table, and running
the store again completes it. A representative subset here; ROBOMAT_FULL_SWEEP=1 (`make
test-long`) runs every cut point, one run each."""

from __future__ import annotations

import os

import pytest

from robomat.errors import LinkError, NodeFault
from robomat.hardware import calibstore
from robomat.sim import flashdir
from robomat.sim.image import ImageChain, ensure_firmware

TABLE_A = {"positive": [(25.0, 0.5), (40.0, 5.0), (55.0, 10.0)],
           "negative": [(25.0, -0.5), (45.0, -8.0)]}
TABLE_B = {"positive": [(21.0, 0.25), (40.5, 1.25), (50.0, 6.5), (64.0, 18.0)],
           "negative": [(30.0, -1.0), (50.0, -4.0), (60.0, -12.0)]}
# a store of TABLE_B: 1 erase + 7 header half-words + 2 per point (7 points) + the CRC + the
# magic's 2 (the host engine counts the same: tests/test_store.py)
OPS_B = 1 + 7 + 14 + 1 + 2


@pytest.fixture(scope="module")
def firmware():
    return ensure_firmware()


def upload(chain: ImageChain, node: int, tables: dict) -> None:
    for direction, points in tables.items():
        chain.beam.calib_upload(node, direction, points)


def active(chain: ImageChain, node: int) -> dict:
    return {d: chain.beam.calib_download(node, d) for d in ("positive", "negative")}


def power_cycle(chain: ImageChain, node: int) -> None:
    chain.reset(node)  # the pin reset: RAM and peripherals start over, flash stays
    chain.run(0.5)
    chain.beam.enumerate()
    chain.run(0.2)


def test_the_image_stores_loads_and_reports_its_table(firmware):
    chain = ImageChain(2, firmware=firmware)
    chain.beam.enumerate()
    base = chain.image.symbol("__rm_calib_page0")
    assert base == 0x08007000
    assert flashdir.read_pages(chain, 1) == b"\xff" * 2048  # the ELF puts nothing there
    assert not chain.beam.calib_info(1).valid
    upload(chain, 1, TABLE_A)
    chain.beam.calib_store(1, 0xA1, 1234)
    flash = chain.mcus[1].flash
    assert flash.ops == 1 + 7 + 10 + 1 + 2  # one erase, half-words only
    assert flash.regs["CR"] & flash.bit("CR", "LOCK")  # the driver locked it again
    info = chain.beam.calib_info(1)
    assert (info.valid, info.page, info.seq, info.id, info.date) == (True, 0, 1, 0xA1, 1234)
    pages = flashdir.read_pages(chain, 1)
    # the image writes exactly the bytes the host engine writes (the layout of facts.json)
    assert pages[:116] == calibstore.encode_record(1, 0xA1, 1234, {
        "positive": [(6400, 512), (10240, 5120), (14080, 10240)],
        "negative": [(6400, -512), (11520, -8192)]})
    power_cycle(chain, 1)
    assert active(chain, 1) == TABLE_A
    upload(chain, 1, TABLE_B)
    chain.beam.calib_store(1, 0xB2, 7)
    assert chain.mcus[1].flash.ops == OPS_B
    info = chain.beam.calib_info(1)
    assert (info.page, info.seq, info.id) == (1, 2, 0xB2)
    assert {d: chain.beam.calib_download(1, d, stored=True) for d in TABLE_B} == TABLE_B


def cut_points() -> list[int]:
    if os.environ.get("ROBOMAT_FULL_SWEEP"):
        return list(range(1, OPS_B + 1))
    return [1, 2, 15, OPS_B - 2, OPS_B - 1, OPS_B]  # erase, body, CRC, both magic halves


@pytest.mark.parametrize("cut", cut_points())
def test_a_power_cut_in_a_store_keeps_the_previous_table(firmware, cut):
    chain = ImageChain(2, firmware=firmware)
    chain.beam.enumerate()
    upload(chain, 1, TABLE_A)
    chain.beam.calib_store(1, 0xA1, 1234)
    upload(chain, 1, TABLE_B)
    flash = chain.mcus[1].flash
    flash.ops = 0
    flash.cut_at = cut
    with pytest.raises((LinkError, NodeFault)):  # the chip died before it answered
        chain.beam.calib_store(1, 0xB2, 7, timeout_s=0.5)
    assert flash.powered_off and chain.mcus[1].halted and flash.ops == cut
    power_cycle(chain, 1)
    torn = flashdir.read_pages(chain, 1)
    assert chain.beam.calib_info(1).id == 0xA1, f"cut at {cut} of {OPS_B}"
    assert active(chain, 1) == TABLE_A
    if cut > 1:  # the page being written is not a valid record (and not erased)
        assert calibstore.decode_page(torn[1024:], 1) is None
        assert torn[1024:1024 + 116] != b"\xff" * 116
    upload(chain, 1, TABLE_B)  # running the upload again completes it
    chain.beam.calib_store(1, 0xB2, 7)
    info = chain.beam.calib_info(1)
    assert (info.id, info.seq, info.page) == (0xB2, 2, 1)
    power_cycle(chain, 1)
    assert active(chain, 1) == TABLE_B


def test_a_chain_update_keeps_the_stored_tables(firmware):
    """robomat flash --chain rewrites the application slot only: after the update the new
    application boots with the table stored before it."""
    import struct

    from robomat import protocol as proto
    from robomat.hardware.chainflash import AppImage, ChainFlasher, load_app_image
    from robomat.paths import build_dir

    app = load_app_image(build_dir() / "fw" / "robomat-app.bin")
    data = bytearray(app.data)  # the same code under another build id: a new image
    struct.pack_into("<I", data, 0xC8, 0x5EED0015)
    struct.pack_into("<I", data, len(data) - 4, proto.crc16(bytes(data[:-4])))
    new = AppImage(app.path, bytes(data), app.version, 0x5EED0015, app.board, app.protocol)
    chain = ImageChain(2, firmware=firmware)
    chain.beam.enumerate()
    upload(chain, 1, TABLE_A)
    chain.beam.calib_store(1, 0xA1, 1234)
    before = flashdir.read_pages(chain, 1)
    report = ChainFlasher(chain.beam, new).flash()
    assert report.ok and [r.updated for r in report.nodes] == [True, True]
    assert flashdir.read_pages(chain, 1) == before
    chain.run(0.2)
    chain.beam.enumerate()
    assert chain.beam.calib_info(1).id == 0xA1
    assert active(chain, 1) == TABLE_A  # loaded by the new application at its boot
