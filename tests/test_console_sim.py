"""The console against `robomat sim --pty` end to end: a fault is shown, refused while its
cause persists, and cleared once it is gone (issue 5, section 5)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from simpty import sim_pty


@pytest.fixture
def sim_port() -> Iterator[str]:
    # Node 2's thermistor is open from 0 to 40 simulated seconds at 5x real time: 8 s of
    # wall time, so the first console (a second or two to start on a loaded machine)
    # still sees the fault.
    with sim_pty("--nodes", "4", "--speed", "5", "--sensor-fault", "2@0:40") as port:
        yield port


def console(port: str, *commands: str) -> tuple[int, list[dict]]:
    args = [sys.executable, "-m", "robomat", "console", port, "--json", "--timeout", "5"]
    for command in commands:
        args += ["--cmd", command]
    out = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in out.stderr
    return out.returncode, [json.loads(line) for line in out.stdout.splitlines()]


def test_a_fault_is_shown_refused_then_cleared(sim_port: str) -> None:
    started = time.monotonic()
    code, (status, clear) = console(sim_port, "status", "clear-fault 2")
    assert code == 1                                  # the refused clear is a failure
    faulted = {n["node"]: n for n in status["nodes"]}
    assert status["count"] == 4
    assert faulted[2]["faults"] != 0 and faulted[2]["fault_bits"]
    assert all(faulted[i]["faults"] == 0 for i in (0, 1, 3))
    assert clear["ok"] is False and "RM_ERR_FAULT" in clear["error"]
    # The sensor is back after 40 simulated seconds (8 s of wall time at 5x, later on a
    # loaded machine, where the pty bridge falls behind): clear until it is accepted.
    deadline = started + 60.0
    while True:
        code, (clear, status) = console(sim_port, "clear-fault 2", "status")
        if clear["ok"] or time.monotonic() > deadline:
            break
        assert "RM_ERR_FAULT" in clear["error"]  # refused only while the cause persists
        time.sleep(1.0)
    assert code == 0
    assert clear["ok"] is True
    assert time.monotonic() - started >= 8.0 * 0.9  # not before the sensor came back
    assert all(n["faults"] == 0 for n in status["nodes"])
    assert 15.0 < status["nodes"][2]["temp_c"] < 30.0
