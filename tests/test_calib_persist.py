"""Persisted calibration end to end on the host engine: the C nodes on the simulated chain,
through Beam (CALIB_STORE, CALIB_INFO, CALIB_STORED_READ), a node restarted on the same
board (a power cycle), a power cut in the middle of a store, and the commands that use it
(robomat calibrate --upload --flash-dir, robomat sim --flash-dir)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from robomat import facts
from robomat.cli import main
from robomat.errors import LinkError, NodeFault
from robomat.hardware import calibstore
from robomat.hardware.calibration import Calibration
from robomat.sim import Chain, flashdir
from robomat.sim.shape import BeamSim

# values exact in the nodes' formats (Q8.8 C, Q10 1/m): what goes up comes back equal
TABLE_A = {"positive": [(25.0, 0.5), (40.0, 5.0), (55.0, 10.0)],
           "negative": [(25.0, -0.5), (45.0, -8.0)]}
TABLE_B = {"positive": [(21.0, 0.25), (40.5, 1.25), (50.0, 6.5), (64.0, 18.0)],
           "negative": [(30.0, -1.0), (50.0, -4.0), (60.0, -12.0)]}


def flat(points: list[tuple[float, float]]) -> list[float]:
    return [x for p in points for x in p]


def upload(chain: Chain, node: int, tables: dict, table_id: int, date: int = 1_766_361_600,
           store: bool = True) -> None:
    for direction, points in tables.items():
        chain.beam.calib_upload(node, direction, points)
    if store:
        chain.beam.calib_store(node, table_id, date)


def active(chain: Chain, node: int) -> dict:
    return {d: chain.beam.calib_download(node, d) for d in ("positive", "negative")}


def stored(chain: Chain, node: int) -> dict:
    return {d: chain.beam.calib_download(node, d, stored=True)
            for d in ("positive", "negative")}


def power_cycle(chain: Chain, node: int) -> None:
    """Node restarts on its board (RAM gone, flash kept); the chain is numbered again and
    the neighbours' reports of the restart are let through before the next request."""
    chain.reset(node)
    chain.run(0.5)
    chain.beam.enumerate()
    chain.run(0.2)


@pytest.fixture
def chain() -> Chain:
    c = Chain(3)
    c.beam.enumerate()
    return c


def test_a_stored_table_survives_a_power_cycle_and_is_reported(chain: Chain) -> None:
    fresh = chain.beam.calib_info(1)
    assert not fresh.valid and fresh.to_dict() == {"valid": False}
    upload(chain, 1, TABLE_A, 0xA1)
    info = chain.beam.calib_info(1)
    assert (info.valid, info.page, info.seq, info.id, info.date) == (True, 0, 1, 0xA1,
                                                                     1_766_361_600)
    assert (info.positive, info.negative) == (3, 2)
    assert info.date_utc == "2025-12-22T00:00:00+00:00"
    assert stored(chain, 1) == TABLE_A
    power_cycle(chain, 1)
    assert active(chain, 1) == TABLE_A  # loaded at boot, before any upload
    assert chain.beam.calib_info(1).id == 0xA1
    # node 2 never stored anything: it boots without tables, as before this feature
    power_cycle(chain, 2)
    assert active(chain, 2) == {"positive": [], "negative": []}
    assert stored(chain, 2) == {"positive": [], "negative": []}


def test_an_upload_without_store_is_lost_at_power_off(chain: Chain) -> None:
    upload(chain, 0, TABLE_A, 0xA1)
    upload(chain, 0, TABLE_B, 0, store=False)
    assert active(chain, 0) == TABLE_B and stored(chain, 0) == TABLE_A
    power_cycle(chain, 0)
    assert active(chain, 0) == TABLE_A


def test_the_second_store_goes_to_the_other_page(chain: Chain) -> None:
    upload(chain, 2, TABLE_A, 0xA1)
    upload(chain, 2, TABLE_B, 0xB2, date=5)
    info = chain.beam.calib_info(2)
    assert (info.page, info.seq, info.id, info.date) == (1, 2, 0xB2, 5)
    pages = flashdir.read_pages(chain, 2)
    assert calibstore.decode_page(pages[:1024], 0).id == 0xA1  # the previous one, whole
    assert calibstore.newest(pages).id == 0xB2


def test_a_node_without_tables_refuses_to_store(chain: Chain) -> None:
    with pytest.raises(NodeFault, match="RM_ERR_INVAL"):
        chain.beam.calib_store(1, 1, 1)
    assert not chain.beam.calib_info(1).valid


def ops_of_a_store(tables: dict) -> int:
    c = Chain(1)
    c.beam.enumerate()
    upload(c, 0, tables, 1)
    return int(c.boards[0].flash_ops)


def cut_points() -> list[int]:
    """A representative subset in `make test` (the erase, the first and last half-word of
    the body, the CRC, each half of the magic); tests/test_store.py sweeps every point on
    rm_store itself, and ROBOMAT_FULL_SWEEP=1 (`make test-long`) every point here too."""
    total = ops_of_a_store(TABLE_B)
    if os.environ.get("ROBOMAT_FULL_SWEEP"):
        return list(range(1, total + 1))
    return [1, 2, 9, total - 3, total - 2, total - 1, total]


@pytest.mark.parametrize("cut", cut_points())
def test_a_power_cut_during_a_store_keeps_the_previous_table(chain: Chain, cut: int) -> None:
    upload(chain, 1, TABLE_A, 0xA1)
    for direction, points in TABLE_B.items():
        chain.beam.calib_upload(1, direction, points)
    board = chain.boards[1]
    board.flash_ops = 0
    board.flash_cut_at = cut
    with pytest.raises((LinkError, NodeFault)):  # the node died before it could answer
        chain.beam.calib_store(1, 0xB2, 7, timeout_s=0.5)
    assert board.powered_off == 1
    power_cycle(chain, 1)  # the power comes back (rm_host_board_init, then the node)
    assert chain.beam.calib_info(1).id == 0xA1
    assert active(chain, 1) == TABLE_A
    upload(chain, 1, TABLE_B, 0xB2, date=7)  # running the upload again completes it
    info = chain.beam.calib_info(1)
    assert (info.id, info.seq, info.page) == (0xB2, 2, 1)
    power_cycle(chain, 1)
    assert active(chain, 1) == TABLE_B


def test_calibrate_upload_keeps_flash_that_sim_boots_with(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    out, flash = tmp_path / "cal.json", tmp_path / "flash"
    assert main(["calibrate", "--nodes", "3", "--upload", "--flash-dir", str(flash),
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["uploaded"] == {"nodes": 3, "accepted": 6, "rejected": 0, "stored": 3,
                                   "mismatched": 0}
    cal = Calibration.load(out)
    files = sorted(p.name for p in flash.iterdir())
    assert files == ["node-0000.flash", "node-0001.flash", "node-0002.flash"]
    records = [calibstore.newest((flash / f).read_bytes()) for f in files]
    assert {r.id for r in records} == {calibstore.table_id(cal)}
    assert flat(records[2].tables("negative")) == pytest.approx(
        flat(cal.table(2, "negative")), abs=1 / 512)
    # a simulated beam on those files boots with the tables and uses them
    sim = BeamSim(3)
    assert [r.id for r in flashdir.load(sim.chain, flash)] == [records[0].id] * 3
    sim.enumerate()
    got = sim.stored_calibration()
    assert got is not None
    for i in range(3):
        for d in ("positive", "negative"):
            assert flat(got.table(i, d)) == pytest.approx(flat(cal.table(i, d)), abs=1 / 512)
            assert sim.beam.calib_download(i, d) == got.table(i, d)  # the active ones


def test_sim_without_stored_tables_calibrates_as_before(tmp_path: Path) -> None:
    sim = BeamSim(2)
    assert flashdir.load(sim.chain, tmp_path / "empty") == [None, None]
    sim.enumerate()
    assert sim.stored_calibration() is None


def test_flash_dir_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "--nodes", "2", "--flash-dir", str(tmp_path)]) == 2
    assert "add --upload" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(["sim", "--nodes", "2", "--flash-dir", str(tmp_path / "file")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "node-0000.flash").write_bytes(b"\xff" * 10)
    with pytest.raises(Exception, match="10 bytes"):
        flashdir.load(Chain(1), bad)
    assert facts.STORE_PAGE_BYTES * facts.STORE_PAGES == calibstore.FLASH_BYTES == 2048


def test_robomat_sim_uses_the_stored_tables(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    flash = tmp_path / "flash"
    args = ["sim", "--nodes", "2", "--config", "a", "--hold-s", "0", "--json"]
    main([*args, "--flash-dir", str(flash)])  # first run: calibrates, uploads, stores
    first = json.loads(capsys.readouterr().out)
    assert first["calibration"] == "calibrated" and "error" not in first
    ids = {calibstore.newest(p.read_bytes()).id for p in flash.iterdir()}
    assert len(ids) == 1
    main([*args, "--flash-dir", str(flash)])  # second run: the nodes boot with them
    second = json.loads(capsys.readouterr().out)
    assert second["calibration"] == "stored" and "error" not in second
    # the same tables (the twin's), so the same physical result as the calibrated run
    assert second["physical"]["kappa"] == pytest.approx(first["physical"]["kappa"], abs=1e-3)
    assert {calibstore.newest(p.read_bytes()).id for p in flash.iterdir()} == ids
