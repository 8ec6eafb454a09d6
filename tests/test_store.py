"""rm_store (firmware/core/rm_store.c) on the host board's emulated flash: records, the
alternating pages, and a power cut at every flash operation of a write (the whole sweep:
each cut point is a few C calls)."""

from __future__ import annotations

import pytest

from robomat import _native, facts
from robomat.hardware import calibstore

ERR_CRC = facts.Err.CRC
ERR_TIMEOUT = facts.Err.TIMEOUT

# (temp_c_q8, kappa_q10): 25 .. 60 C, the shape of a real table (calibration.py's sweep)
TABLE_A = {"positive": [(6400, 0), (11264, 512), (12800, 2048), (14336, 5120)],
           "negative": [(6400, 0), (11264, -600), (12800, -2500), (14336, -6000),
                        (15360, -9000)]}
TABLE_B = {"positive": [(5120, 10), (7680, 300), (10240, 900), (12800, 3000), (15360, 9000),
                        (16000, 12000)],
           "negative": [(5120, -20), (16640, -15000)]}


@pytest.fixture(scope="module")
def fw():
    return _native.load()


def new_board(fw):
    board = fw.ffi.new("rm_host_board_t *")  # zeroed: erased flash
    fw.lib.rm_host_board_init(board)
    return board


def make_calib(fw, tables):
    calib = fw.ffi.new("rm_calib_t *")
    fw.lib.rm_calib_init(calib)
    for d, name in enumerate(("positive", "negative")):
        pts = tables.get(name, [])
        if not pts:
            continue
        temps = fw.ffi.new("int16_t[]", [t for t, _ in pts])
        kappas = fw.ffi.new("int16_t[]", [k for _, k in pts])
        assert fw.lib.rm_calib_load(calib, d, temps, kappas, len(pts)) == 0
    return calib


def loaded(fw, board):
    """What a node booting on this board would hold: rm_store_load into a fresh table."""
    calib = fw.ffi.new("rm_calib_t *")
    fw.lib.rm_calib_init(calib)
    err = fw.lib.rm_store_load(fw.lib.rm_host_board_hal(board), calib)
    out = {}
    for d, name in enumerate(("positive", "negative")):
        c = calib.dir[d]
        out[name] = [(c.temp_c_q8[i], c.kappa_q10[i]) for i in range(c.count)]
    return err, out


def find(fw, board):
    info = fw.ffi.new("rm_store_info_t *")
    page = fw.lib.rm_store_find(fw.lib.rm_host_board_hal(board), info)
    return page, info


def write(fw, board, tables, table_id, date=1_766_361_600):
    return fw.lib.rm_store_write(fw.lib.rm_host_board_hal(board), make_calib(fw, tables),
                                 table_id, date)


def flash(fw, board) -> bytes:
    out = fw.ffi.new("uint8_t[]", calibstore.FLASH_BYTES)
    assert fw.lib.rm_host_board_flash_dump(board, out, calibstore.FLASH_BYTES) == 0
    return bytes(fw.ffi.buffer(out))


def test_a_fresh_board_is_erased_and_holds_no_record(fw):
    board = new_board(fw)
    assert flash(fw, board) == b"\xff" * 2048
    page, info = find(fw, board)
    assert page == ERR_CRC and info.seq == 0 and info.id == 0
    assert loaded(fw, board) == (ERR_CRC, {"positive": [], "negative": []})


def test_records_alternate_pages_and_the_newest_wins(fw):
    board = new_board(fw)
    assert write(fw, board, TABLE_A, 0xA) == 0
    page, info = find(fw, board)
    assert (page, info.seq, info.id, info.date) == (0, 1, 0xA, 1_766_361_600)
    assert (info.count[0], info.count[1]) == (4, 5)
    assert loaded(fw, board) == (0, TABLE_A)
    assert write(fw, board, TABLE_B, 0xB, date=7) == 0
    page, info = find(fw, board)
    assert (page, info.seq, info.id, info.date) == (1, 2, 0xB, 7)
    assert loaded(fw, board) == (0, TABLE_B)
    assert write(fw, board, TABLE_A, 0xC) == 0
    page, info = find(fw, board)
    assert (page, info.seq, info.id) == (0, 3, 0xC)
    # the older record is still whole on the other page
    assert calibstore.decode_page(flash(fw, board)[1024:], 1).id == 0xB


def test_the_firmware_writes_exactly_the_documented_layout(fw):
    board = new_board(fw)
    assert write(fw, board, TABLE_A, 0xDEADBEEF, date=1234) == 0
    image = flash(fw, board)
    assert image[:facts.STORE_RECORD_BYTES] == calibstore.encode_record(1, 0xDEADBEEF, 1234,
                                                                        TABLE_A)
    assert image[facts.STORE_RECORD_BYTES:] == b"\xff" * (2048 - facts.STORE_RECORD_BYTES)
    rec = calibstore.newest(image)
    assert (rec.page, rec.seq, rec.id, rec.date) == (0, 1, 0xDEADBEEF, 1234)
    assert rec.tables_q == TABLE_A


def test_the_node_loads_its_record_at_boot(fw):
    board = new_board(fw)
    assert write(fw, board, TABLE_B, 0xB) == 0
    fw.lib.rm_host_board_init(board)  # a power cycle: the flash stays
    node = fw.ffi.new("rm_node_t *")
    assert fw.lib.rm_node_init(node, fw.lib.rm_host_board_hal(board)) == 0
    pos = node.calib.dir[0]
    assert [(pos.temp_c_q8[i], pos.kappa_q10[i]) for i in range(pos.count)] == \
        TABLE_B["positive"]
    kappa = fw.ffi.new("int16_t *")
    # 40 C = 10240: exactly the third point's curvature
    assert fw.lib.rm_calib_kappa_at(fw.ffi.addressof(node.calib), 0, 10240, kappa) == 0
    assert kappa[0] == 900


def test_a_table_needs_at_least_one_direction(fw):
    board = new_board(fw)
    assert write(fw, board, {}, 1) == facts.Err.INVAL
    assert flash(fw, board) == b"\xff" * 2048  # nothing erased for nothing


def test_a_corrupt_newest_record_falls_back_to_the_older_one(fw):
    board = new_board(fw)
    assert write(fw, board, TABLE_A, 0xA) == 0
    assert write(fw, board, TABLE_B, 0xB) == 0
    image = bytearray(flash(fw, board))
    image[1024 + facts.STORE_POINTS_AT + 3] ^= 0x01  # one bit of page 1's first point
    fw.lib.rm_host_board_flash_load(board, bytes(image), len(image))
    page, info = find(fw, board)
    assert (page, info.id) == (0, 0xA)
    assert loaded(fw, board) == (0, TABLE_A)
    # the next write replaces the corrupt page, not the good one
    assert write(fw, board, TABLE_B, 0xD) == 0
    page, info = find(fw, board)
    assert (page, info.seq, info.id) == (1, 2, 0xD)


def test_the_sequence_number_compares_across_its_wrap(fw):
    image = bytearray(b"\xff" * 2048)
    image[:116] = calibstore.encode_record(0xFFFFFFFF, 0xA, 1, TABLE_A)
    image[1024:1024 + 116] = calibstore.encode_record(0, 0xB, 2, TABLE_B)
    board = new_board(fw)
    fw.lib.rm_host_board_flash_load(board, bytes(image), len(image))
    page, info = find(fw, board)
    assert (page, info.id) == (1, 0xB)
    assert calibstore.newest(bytes(image)).id == 0xB
    # the next store goes to page 0 with seq 1
    assert write(fw, board, TABLE_A, 0xC) == 0
    page, info = find(fw, board)
    assert (page, info.seq) == (0, 1)


def test_a_record_of_other_rules_is_not_loaded(fw):
    """A record whose CRC is right but whose table this firmware rejects (not monotone)."""
    bad = {"positive": [(6400, 2048), (11264, 512)], "negative": TABLE_A["negative"]}
    image = bytearray(b"\xff" * 2048)
    image[:116] = calibstore.encode_record(1, 0xA, 1, bad)
    board = new_board(fw)
    fw.lib.rm_host_board_flash_load(board, bytes(image), len(image))
    err, tables = loaded(fw, board)
    assert err == facts.Err.NOT_MONOTONE
    assert tables == {"positive": [], "negative": []}


def ops_of_a_write(fw, tables) -> int:
    board = new_board(fw)
    assert write(fw, board, tables, 1) == 0
    return board.flash_ops


def test_a_write_is_one_erase_and_one_operation_per_half_word(fw):
    # erase + 7 header half-words + 2 per point + the CRC + 2 for the magic
    assert ops_of_a_write(fw, TABLE_B) == 1 + 7 + 2 * 8 + 1 + 2


@pytest.mark.parametrize("before", [None, "A", "AB"])
def test_a_power_cut_at_every_flash_operation_keeps_the_previous_record(fw, before):
    """One run per cut point k (the k-th erase or half-word is torn, then no power):
    the previous record (or none) survives, and running the write again completes it."""
    history = {"A": (TABLE_A, 0xA), "B": (TABLE_B, 0xB)}
    prior = [history[c] for c in before or ""]
    total = ops_of_a_write(fw, TABLE_B)
    for k in range(1, total + 1):
        board = new_board(fw)
        for tables, tid in prior:
            assert write(fw, board, tables, tid) == 0
        expect = find(fw, board)
        expect = (expect[0], expect[1].seq, expect[1].id)
        board.flash_ops = 0
        board.flash_cut_at = k
        assert write(fw, board, TABLE_B, 0xE) == ERR_TIMEOUT, k
        assert board.powered_off == 1
        fw.lib.rm_host_board_init(board)  # power back
        page, info = find(fw, board)
        assert (page, info.seq, info.id) == expect, f"cut at operation {k} of {total}"
        err, tables = loaded(fw, board)
        assert tables == (prior[-1][0] if prior else {"positive": [], "negative": []}), k
        assert write(fw, board, TABLE_B, 0xE) == 0, k  # the rerun
        page, info = find(fw, board)
        assert (info.id, info.seq) == (0xE, len(prior) + 1), k
        assert loaded(fw, board) == (0, TABLE_B), k


def test_a_powered_off_board_sends_nothing(fw):
    board = new_board(fw)
    board.flash_cut_at = 1
    assert write(fw, board, TABLE_A, 1) == ERR_TIMEOUT
    hal = fw.lib.rm_host_board_hal(board)
    data = fw.ffi.new("uint8_t[]", b"\x7e\x01")
    assert hal.uart_write(hal.context, 0, data, 2) == 2
    assert fw.lib.rm_host_board_tx_pending(board, 0) == 0
    fw.lib.rm_host_board_init(board)
    assert hal.uart_write(hal.context, 0, data, 2) == 2
    assert fw.lib.rm_host_board_tx_pending(board, 0) == 2
