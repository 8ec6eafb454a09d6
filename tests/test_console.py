"""robomat console against simulated C nodes served on a pseudo-terminal (real serial I/O).

Where a test needs a reply real nodes never send (an older node, a garbled PONG), the
served stream is rewritten on its way to the host (:class:`Rewriting`)."""

from __future__ import annotations

import csv
import io
import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from simpty import sim_pty

from robomat import _native
from robomat import console as console_mod
from robomat import protocol as proto
from robomat.cli import main
from robomat.console import Console, Shell, run_commands
from robomat.console import shell as console_shell
from robomat.firmware import solve_distributed
from robomat.hardware import calibstore
from robomat.hardware.beam import Beam, host_firmware_version
from robomat.hardware.calibration import Calibration
from robomat.reference import configurations
from robomat.sim import Chain
from robomat.sim.ptybridge import PtyBridge, StreamEndpoint

OURS = "{}.{}.{}".format(*host_firmware_version())
PONG = proto.MESSAGE_IDS["PONG"]


class Rewriting(StreamEndpoint):
    """A chain's host end whose DATA payloads toward the host pass through ``rewrite``
    (re-framed with their sequence number: the link sees a valid frame)."""

    def __init__(self, chain: Chain, rewrite: Any) -> None:
        super().__init__(chain.host_stream, chain.run)
        self.rewrite = rewrite
        self._parser = proto.FrameParser()

    def read_available(self) -> bytes:
        out = bytearray()
        for raw in self._parser.feed(super().read_available()):
            frame = proto.Frame.from_raw(raw)
            if frame.kind == proto.DATA and frame.payload:
                raw = proto.encode_frame(self.rewrite(frame.payload), frame.seq)
            out += raw
        return bytes(out)


def node_2_is_older(payload: bytes) -> bytes:
    """Node 2's VERSION_REPORT says 0.0.9."""
    msg = proto.decode_message(payload)
    if msg.name != "VERSION_REPORT" or msg["node"] != 2:
        return payload
    return proto.encode_message("VERSION_REPORT", {**msg.fields, "major": 0, "minor": 0,
                                                   "patch": 9})


@pytest.fixture
def served() -> Iterator[tuple[Chain, PtyBridge]]:
    chain = Chain(4, host="raw")
    bridge = PtyBridge(Rewriting(chain, node_2_is_older), speed=4.0)
    bridge.start()
    yield chain, bridge
    if bridge.running:
        bridge.stop()


@pytest.fixture
def con(served: tuple[Chain, PtyBridge]) -> Iterator[Console]:
    _, bridge = served
    beam = Beam(bridge.port, timeout_s=3.0)
    c = Console(beam, out=io.StringIO(), color=False)
    yield c
    c.close()
    beam.close()


def ok(c: Console, line: str) -> console_mod.Result:
    r = c.execute(line)
    assert r.ok, r.error
    return r


def test_status_lists_nodes_and_marks_old_firmware(con: Console) -> None:
    r = ok(con, "status")
    nodes = r.data["nodes"]
    assert [n["node"] for n in nodes] == [0, 1, 2, 3]
    assert [n["firmware"] for n in nodes] == [OURS, OURS, "0.0.9", OURS]
    assert [n["old_firmware"] for n in nodes] == [False, False, True, False]
    build_id = f"{_native.load().lib.RM_FW_BUILD_ID:08x}"
    assert all(n["build_id"] == build_id and n["protocol"] == proto.VERSION for n in nodes)
    lines = r.text.splitlines()
    assert len(lines) == 1 + 4 + 1  # header, 4 nodes, one warning
    assert "0.0.9 !" in lines[3] and "!" not in lines[1] + lines[2] + lines[4]
    assert lines[-1].startswith("! node 2: firmware 0.0.9")


def test_old_firmware_row_is_coloured(con: Console) -> None:
    con.color = True
    rows = ok(con, "status").text.splitlines()
    assert rows[3].startswith("\x1b[1m\x1b[33m") and "0.0.9" in rows[3]
    assert "\x1b[" not in rows[1] and "\x1b[" not in rows[2]


def test_goal_and_config_complete(con: Console) -> None:
    r = ok(con, "config c")
    assert r.data["status"] == "converged" and r.data["sweeps"] >= 1
    # the nodes report only the verdict (no RUNNING progress); its sweeps are the
    # reference's, since the MCUs agree with solve_distributed bit for bit
    ref = solve_distributed(configurations.get("c").goal(4, console_mod.DEFAULT_LENGTH_M), 4,
                            console_mod.DEFAULT_LENGTH_M)
    assert r.data["sweeps"] == ref.iterations
    assert r.text.startswith("IK converged after")
    r = ok(con, "goal 0.03 0 0.19")
    assert r.data["position_only"] and r.data["position"] == pytest.approx([0.03, 0, 0.19],
                                                                           abs=2e-5)
    bad = con.execute("goal 0.5 0 0.1")
    # beyond the 0.2 m beam: the MCUs stall on the same sweep (local_minimum, as
    # tests/test_chain.py's unreachable goals), the console says so in one line
    assert not bad.ok and "the beam reported local_minimum after" in (bad.error or "")
    assert not con.execute("goal 1 2").ok
    unknown = con.execute("config z")
    assert not unknown.ok and "'z'" in (unknown.error or "")


def test_set_and_clear_fault(con: Console, served: tuple[Chain, PtyBridge]) -> None:
    chain, bridge = served
    ok(con, "set 1 kappa 4")
    ok(con, "set 3 temp 45.5")
    ok(con, "phase direct")  # node 3 heats toward its temperature
    temps = {n["node"]: n for n in ok(con, "temps").data["nodes"]}
    assert temps[1]["kind"] == "kappa" and temps[1]["setpoint"] == 4.0
    assert temps[3]["kind"] == "temp" and temps[3]["setpoint"] == 45.5
    refused = con.execute("set 3 temp 90")
    assert not refused.ok and "RM_ERR_RANGE" in (refused.error or "")
    with bridge.lock:
        chain.set_adc(2, 4095)  # node 2's thermistor opens
    _wait(lambda: any(f.node == 2 for f in con.beam.fault_reports), con.beam)
    status = {n["node"]: n for n in ok(con, "status").data["nodes"]}
    assert status[2]["fault_bits"] == [2] and status[1]["fault_bits"] == []
    refused = con.execute("clear-fault 2")  # the cause persists
    assert not refused.ok and "RM_ERR_FAULT" in (refused.error or "")
    summary = ok(con, "summary")
    assert summary.data["nodes"] == 4 and summary.data["faulted"] == 1
    with bridge.lock:
        chain.set_adc(2, chain.adc_for_temp(22.0))
    _wait(lambda: con.execute("clear-fault 2").ok, con.beam)
    status = {n["node"]: n for n in ok(con, "status").data["nodes"]}
    assert status[2]["faults"] == 0
    assert ok(con, "summary").data["faulted"] == 0
    ok(con, "set all off")
    assert all(n["kind"] == "off" for n in ok(con, "temps").data["nodes"])


def test_calib_download_upload_round_trip(con: Console, tmp_path: Path) -> None:
    first = tmp_path / "beam.json"
    empty = con.execute(f"calib download {first}")
    assert not empty.ok and "node 0 holds no stored calibration" in (empty.error or "")
    assert all(n["calibration"] == {"valid": False} for n in ok(con, "status").data["nodes"])
    # tables in values exact in the nodes' formats (Q8.8 C, Q10 1/m)
    cal = Calibration([[(25.0, 0.5), (40.0, 5.0), (55.0, 10.0)]] * 4,
                      [[(25.0, -0.5), (45.0, -8.0)]] * 4)
    cal.positive[3] = [(21.0, 0.25), (40.5, 1.25), (50.0, 6.5), (64.0, 18.0)]
    cal.save(first)
    up = ok(con, f"calib upload {first}")
    assert up.data["id"] == f"{calibstore.table_id(cal):08x}"
    stored = [n["calibration"] for n in ok(con, "status").data["nodes"]]
    assert [(s["valid"], s["id"], s["seq"], s["points"]["positive"]) for s in stored] == \
        [(True, up.data["id"], 1, 3)] * 3 + [(True, up.data["id"], 1, 4)]
    second = tmp_path / "again.json"
    ok(con, f"calib download {second}")
    again = Calibration.load(second)
    assert again.positive == cal.positive and again.negative == cal.negative
    assert [s["id"] for s in again.metadata["stored"]] == [up.data["id"]] * 4
    missing = con.execute(f"calib upload {tmp_path / 'none.json'}")
    assert not missing.ok and "No such file" in (missing.error or "")
    (tmp_path / "odd.json").write_text('{"format": "robomat-calibration", "version": 1}')
    odd = con.execute(f"calib upload {tmp_path / 'odd.json'}")
    assert not odd.ok and "not a robomat-calibration file" in (odd.error or "")
    unwritable = con.execute(f"calib download {tmp_path / 'odd.json' / 'x.json'}")
    assert not unwritable.ok and unwritable.error and "\n" not in unwritable.error
    wrong = Calibration(cal.positive[:3], cal.negative[:3])
    wrong.save(tmp_path / "three.json")
    r = con.execute(f"calib upload {tmp_path / 'three.json'}")
    assert not r.ok and "3 elements but the beam has 4 nodes" in (r.error or "")


def test_log_writes_csv_rows(con: Console, tmp_path: Path) -> None:
    path = tmp_path / "tel.csv"
    ok(con, f"log {path}")
    ok(con, "set 0 temp 40")
    ok(con, "phase direct")
    ok(con, "temps --count 3 --interval 0.2")
    r = ok(con, "log off")
    rows = list(csv.DictReader(path.open()))
    assert r.data["rows"] == len(rows) >= 12  # 3 refreshes x 4 nodes at least
    assert {int(row["node"]) for row in rows} == {0, 1, 2, 3}
    node0 = [row for row in rows if row["node"] == "0"]
    assert all(float(row["setpoint"]) == 40.0 for row in node0)
    assert float(node0[-1]["temp_target_c"]) == 40.0  # the phase reached its control step
    assert float(node0[-1]["duty"]) > 0.0  # heating toward 40 C
    ok(con, "temps")
    assert len(list(csv.DictReader(path.open()))) == len(rows)  # off means off


def test_unknown_and_bad_commands_are_one_line(con: Console) -> None:
    for line in ("fly", "set x kappa 1", "set 1 kappa", "temps --fast", "clear-fault",
                 "goal a b c", 'status "unterminated'):
        r = con.execute(line)
        assert not r.ok and r.error and "\n" not in r.error and not r.fatal
    assert "set NODE" in ok(con, "help set").text


def test_shell_runs_piped_lines(con: Console, tmp_path: Path, served: tuple[Chain, PtyBridge],
                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(console_shell, "HISTORY_FILE", tmp_path / "history")
    chain, bridge = served
    ok(con, "enum")  # the link is open: a fault report from now on reaches the host
    with bridge.lock:
        chain.set_adc(1, 4095)  # node 1's thermistor opens
        chain.run(1.0)  # its next control step latches and reports it
    out = io.StringIO()
    shell = Shell(con, stdin=io.StringIO("status\nset 0 kappa 2\nquit\nstatus\n"), stdout=out)
    assert shell.run() == 0
    text = out.getvalue()
    assert "0.0.9 !" in text and "node 0: kappa 2 1/m accepted" in text
    assert text.count("node  firmware") == 1  # quit stopped before the second status
    assert text.count("! FAULT on node 1: code 2 (value 4095)") == 1  # once, after status


def test_completion(con: Console) -> None:
    shell = Shell(con)
    con.beam.enumerate()
    assert shell.completenames("cl") == ["clear-fault "]
    assert shell.completedefault("ka", "set 1 ka", 6, 8) == ["kappa"]
    assert shell.completedefault("", "set ", 4, 4) == ["0", "1", "2", "3", "all"]
    assert shell.completedefault("b", "config b", 7, 8) == ["b"]
    assert shell.completedefault("--w", "temps --w", 6, 9) == ["--watch"]


def test_cli_json_commands(served: tuple[Chain, PtyBridge],
                           capsys: pytest.CaptureFixture[str]) -> None:
    _, bridge = served
    rc = main(["console", bridge.port, "--json", "--timeout", "3", "--cmd", "status",
               "--cmd", "config c", "--cmd", "set 1 temp 30", "--cmd", "ping all"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    results = [json.loads(line) for line in out.out.splitlines()]
    assert [r["command"] for r in results] == ["status", "config c", "set 1 temp 30",
                                               "ping all"]
    assert all(r["ok"] for r in results)
    assert results[0]["count"] == 4 and results[1]["status"] == "converged"
    assert sorted(results[3]["rtt_ms"]) == ["0", "1", "2", "3"]
    assert out.err == ""


def test_cli_reads_piped_commands(served: tuple[Chain, PtyBridge],
                                  capsys: pytest.CaptureFixture[str],
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    _, bridge = served
    monkeypatch.setattr("sys.stdin", io.StringIO("enum\n\nset 2 temp 33\nping 2\n"))
    rc = main(["console", bridge.port, "--timeout", "3"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    lines = out.out.splitlines()
    assert lines[0] == "4 nodes" and lines[1] == "node 2: temp 33 C accepted"
    assert lines[2].startswith("node 2: ") and lines[2].endswith(" ms")


def test_cli_failed_command_exits_non_zero(served: tuple[Chain, PtyBridge],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    _, bridge = served
    rc = main(["console", bridge.port, "--json", "--cmd", "set 0 temp 99", "--cmd", "status"])
    out = capsys.readouterr()
    assert rc == 1
    first, second = (json.loads(line) for line in out.out.splitlines())
    assert not first["ok"] and "RM_ERR_RANGE" in first["error"]
    assert second["ok"]  # a refused command does not stop the run
    assert len(out.err.strip().splitlines()) == 1


def test_port_vanishing_mid_session(served: tuple[Chain, PtyBridge],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    _, bridge = served
    first = Beam(bridge.port, timeout_s=5.0)
    assert first.enumerate() == 4  # the bridge is serving
    first.close()
    timer = threading.Timer(0.3, bridge.stop)
    timer.start()
    rc = main(["console", bridge.port, "--timeout", "5", "--cmd", "status",
               "--cmd", "temps --watch --interval 0.05", "--cmd", "status"])
    timer.join()
    out = capsys.readouterr()
    assert rc == 1
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "lost" in lines[0] and bridge.port in lines[0]
    assert "Traceback" not in out.err + out.out


def test_timeout_is_one_line(served: tuple[Chain, PtyBridge],
                             capsys: pytest.CaptureFixture[str]) -> None:
    chain, bridge = served
    with bridge.lock:
        chain.stop(0)  # nothing answers
    rc = main(["console", bridge.port, "--timeout", "0.3", "--cmd", "status"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1
    assert "timeout after 0.3 s waiting for ENUM_COUNT" in err[0]
    assert "nothing answers" in err[0]


def garble_pongs(payload: bytes) -> bytes:
    """Every PONG becomes a payload that does not decode."""
    return bytes([PONG, 0xFE, 0xFF, 0, 1]) if payload[0] == PONG else payload


def test_garbled_reply_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with PtyBridge(Rewriting(Chain(2, host="raw"), garble_pongs), speed=4.0) as bridge:
        rc = main(["console", bridge.port, "--timeout", "2", "--cmd", "enum",
                   "--cmd", "ping 1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1
    assert "PONG from node 1" in err[0] and "1 garbled replies" in err[0]


class Noise:
    """A line at the wrong baud rate: bytes, but never a frame."""

    def write(self, data: bytes) -> None:
        pass

    def read_available(self) -> bytes:
        return bytes([0x3C, 0x99, 0x11, 0x42, 0x7E, 0x0F])


def test_noise_on_the_line_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with PtyBridge(Noise(), tick_s=0.01) as bridge:
        rc = main(["console", bridge.port, "--timeout", "0.3", "--cmd", "status"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1
    assert "0 frames received" in err[0] and "corrupt frames" in err[0]
    assert "check --baud" in err[0]


def test_missing_port_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["console", str(tmp_path / "nope"), "--cmd", "status"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot open port" in err[0]


def test_run_commands_stops_after_a_lost_port(con: Console,
                                              served: tuple[Chain, PtyBridge]) -> None:
    ok(con, "enum")
    served[1].stop()
    out, err = io.StringIO(), io.StringIO()
    assert run_commands(con, ["ping 0", "status"], out=out, err=err) == 1
    assert len(err.getvalue().splitlines()) == 1


# --------------------------------------------------------------------------- the C nodes


def _wait(pred: Any, beam: Beam, limit_s: float = 10.0) -> None:
    import time

    end = time.monotonic() + limit_s
    while not pred() and time.monotonic() < end:
        beam.poll()
        time.sleep(0.01)


def test_end_to_end_against_the_c_nodes() -> None:
    chain = Chain(5, host="raw")
    with PtyBridge(StreamEndpoint(chain.host_stream, chain.run)) as bridge:
        beam = Beam(bridge.port, timeout_s=5.0)
        c = Console(beam, out=io.StringIO(), color=False, goal_timeout_s=20.0)
        status = ok(c, "status").data
        assert status["count"] == 5
        assert [n["node"] for n in status["nodes"]] == [0, 1, 2, 3, 4]
        assert not any(n["old_firmware"] for n in status["nodes"])
        goal = ok(c, "config c")
        assert goal.data["status"] == "converged"
        with bridge.lock:
            committed = chain.kappa().copy()
        kappas = [n["kappa_target"] for n in ok(c, "status").data["nodes"]]
        assert kappas == pytest.approx(list(committed), abs=2e-5)
        # an open thermistor on node 2: the node latches the fault and reports it
        with bridge.lock:
            chain.set_adc(2, 4095)
        _wait(lambda: any(f.node == 2 for f in beam.fault_reports), beam)
        assert [(f.node, f.value) for f in beam.fault_reports] == [(2, 4095)]
        nodes = ok(c, "status").data["nodes"]
        assert nodes[2]["faults"] != 0 and all(nodes[i]["faults"] == 0 for i in (0, 1, 3, 4))
        refused = c.execute("clear-fault 2")  # the cause persists
        assert not refused.ok and "RM_ERR_FAULT" in (refused.error or "")
        with bridge.lock:
            chain.set_adc(2, chain.adc_for_temp(22.0))
        _wait(lambda: c.execute("clear-fault 2").ok, beam)
        assert ok(c, "status").data["nodes"][2]["faults"] == 0
        empty = c.execute("calib download /nonexistent/never-written.json")
        assert not empty.ok and "node 0 holds no stored calibration" in (empty.error or "")
        summary = ok(c, "summary").data
        assert summary["nodes"] == 5 and summary["faulted"] == 0
        assert summary["temp_min"] == pytest.approx(22.0, abs=0.5)
        c.close()
        beam.close()


def test_console_against_robomat_sim_pty() -> None:
    """The real thing: `robomat sim --pty` in its own process, the console attached to the
    path it prints, as a user would."""
    import subprocess
    import sys

    with sim_pty("--nodes", "4") as port:
        out = subprocess.run([sys.executable, "-m", "robomat", "console", port, "--json",
                              "--timeout", "5", "--goal-timeout", "60", "--cmd", "status",
                              "--cmd", "config a", "--cmd", "status"],
                             capture_output=True, text=True, timeout=180)
        assert out.returncode == 0, out.stderr
        first, goal, after = (json.loads(line) for line in out.stdout.splitlines())
        assert first["count"] == 4 and [n["node"] for n in first["nodes"]] == [0, 1, 2, 3]
        assert not any(n["old_firmware"] for n in first["nodes"])
        assert goal["status"] == "converged"
        assert any(n["kappa_target"] != 0.0 for n in after["nodes"])

