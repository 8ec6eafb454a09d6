"""robomat bench wire: its pass counts, frame sizes and output (docs/node.md, "The IK over
the wire")."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robomat import protocol as P
from robomat.bench import wire as study
from robomat.cli import main
from robomat.reference import configurations, ik_symmetric


def test_frames_are_the_protocols() -> None:
    # planar: id, sweep, (flags,) w, y, x, z (4 x 24 bit), 2 bends (24 bit), 2 hints (16 bit)
    assert study.symmetric_frame("forward", planar=True) == 30
    assert study.symmetric_frame("backward", planar=True) == 29
    assert study.symmetric_frame("forward", planar=False) == P.frame_size("IK_FORWARD") == 60
    assert study.symmetric_frame("goal", planar=True) == P.frame_size("IK_GOAL_PLANAR") == 23
    # the forward-only schedule's frames: the planar forms for a planar solve
    assert study.forward_only_frame("forward", planar=False) == P.frame_size("IK_PREFIX", 2) \
        == 53
    assert study.forward_only_frame("backward", planar=True) == \
        P.frame_size("IK_SUFFIX_PLANAR", 2)
    # the reference counts the payloads as the protocol does (without the id byte)
    for kind, name in (("forward", "IK_FORWARD"), ("backward", "IK_BACKWARD"), ("done", "IK_DONE")):
        for planar in (True, False):
            full = name + ("_PLANAR" if planar and kind != "done" else "")
            assert ik_symmetric.pass_message_bytes(kind, 3, planar) == P.body_size(full)
    # a pass of n - 1 frames at 115200 baud 8N1
    assert study.pass_seconds(1153, 100) == pytest.approx(10.0)  # 1,152 frames of 100 B


def test_the_symmetric_passes_are_the_reference_s() -> None:
    # configuration g at n = 10: its first forward pass meets the goal, a done pass says so
    goal = configurations.get("g").goal(10, study.LENGTH_M)
    assert study.symmetric(goal, 10, planar=True, max_sweeps=100) == (
        "converged", ["forward", "done"])
    assert study.symmetric_frame("done", planar=True) == 1 + 5 + 5


def test_quick_cli_writes_table_json_and_plot(tmp_path: Path, capsys) -> None:
    assert main(["bench", "wire", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "symmetric: solving of all passes" in out and "target 6 s" in out
    data = json.loads((tmp_path / "wire.json").read_text())
    rows = {(t["n"], t["config"]): t for t in data["trials"]}
    assert set(rows) == {(n, c) for n in study.QUICK_SIZES for c in study.QUICK_CONFIGS}
    g10 = rows[(10, "g")]
    assert (g10["forward_only_sweeps"], g10["forward_only_passes"],
            g10["symmetric_passes"]) == (1, 3, 1)
    # one forward pass, then the tip's short done frame back
    assert g10["symmetric_wire_s"] == pytest.approx(
        study.pass_seconds(10, 30) + study.pass_seconds(10, 11))
    assert all(r["symmetric_status"] == "converged" for r in rows.values())
    assert (tmp_path / "wire.png").stat().st_size > 10_000


def test_random_goals_join_the_configurations(tmp_path: Path, capsys) -> None:
    """--random K adds K random reachable goals per n (goals.random_goal): the same goal
    for both schedules, and both solve it."""
    assert main(["bench", "wire", "--sizes", "10", "--configs", "g", "--random", "2",
                 "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "wire.json").read_text())
    assert [t["config"] for t in data["trials"]] == ["g", "random 0", "random 1"]
    for t in data["trials"][1:]:
        assert t["forward_only_status"] == t["symmetric_status"] == "converged"
        assert t["firmware_symmetric_status"] == t["firmware_forward_only_status"] == "converged"
        assert t["firmware_symmetric_sweeps"] >= 1
    assert "random 1" in capsys.readouterr().out
