"""Corrupt calibration files: one validator (robomat.hardware.calibration.load) refuses each with
one line naming the field, for `robomat sim --calibration` and the console's `calib upload`
alike (issue 9: the sim path used to crash on files the console refused)."""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from robomat.cli import main
from robomat.console import Console
from robomat.hardware.beam import Beam
from robomat.hardware.calibration import Calibration, tables_from_arrays
from robomat.sim import Chain
from robomat.sim.ptybridge import PtyBridge, StreamEndpoint

N = 4


def good() -> dict[str, Any]:
    temps = [[25.0] * N, [40.0] * N, [55.0] * N]
    cal = tables_from_arrays(temps, [[0.0] * N, [2.0] * N, [6.0] * N],
                             [[0.0] * N, [-1.5] * N, [-5.0] * N])
    return cal.to_json()


def edit(change: Callable[[dict[str, Any]], Any]) -> str:
    data = good()
    change(data)
    return json.dumps(data)


def setitem(path: tuple[Any, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        node: Any = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


def delitem(path: tuple[Any, ...]) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        node: Any = data
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


T = ("elements", 1, "positive", "temp_c")
K = ("elements", 1, "positive", "kappa_per_m")

# (name, file content: text, bytes, "DIR" for a directory or None for no file, message)
CORRUPTIONS: list[tuple[str, str | bytes | None, str]] = [
    ("missing file", None, "No such file"),
    ("a directory", "DIR", "is a directory"),
    ("empty", "", "not valid JSON"),
    ("not JSON", "{elements: [", "not valid JSON"),
    ("not UTF-8", b"\xff\xfe{\x00", "not UTF-8"),
    ("deeply nested", "[" * 100_000 + "]" * 100_000, "not valid JSON"),
    ("a list at top level", json.dumps([good()]), "the top level must be a JSON object"),
    ("a number at top level", "42", "the top level must be a JSON object"),
    ("null at top level", "null", "the top level must be a JSON object"),
    ("wrong format", edit(setitem(("format",), "other")), "not a robomat-calibration"),
    ("wrong version", edit(setitem(("version",), 2)), "version 1"),
    ("no elements", edit(delitem(("elements",))), "elements must be a non-empty list"),
    ("elements null", edit(setitem(("elements",), None)), "elements must be a non-empty list"),
    ("elements empty", edit(setitem(("elements",), [])), "elements must be a non-empty list"),
    ("element not an object", edit(setitem(("elements", 2), [1, 2])),
     "elements[2] must be an object"),
    ("index missing", edit(delitem(("elements", 1, "index"))), "elements[1].index must be 1"),
    ("index wrong", edit(setitem(("elements", 1, "index"), 7)), "elements[1].index must be 1"),
    ("index a string", edit(setitem(("elements", 1, "index"), "1")),
     "elements[1].index must be 1"),
    ("direction missing", edit(delitem(("elements", 3, "negative"))),
     "elements[3].negative must be an object"),
    ("direction a list", edit(setitem(("elements", 3, "negative"), [[25, 0], [30, -1]])),
     "elements[3].negative must be an object"),
    ("temp_c missing", edit(delitem(T)), "elements[1].positive.temp_c must be a list"),
    ("temp_c null", edit(setitem(T, None)), "elements[1].positive.temp_c must be a list"),
    ("temp_c a number", edit(setitem(T, 25.0)), "elements[1].positive.temp_c must be a list"),
    ("a null value", edit(setitem(T + (2,), None)),
     "elements[1].positive.temp_c[2] must be a finite number, got null"),
    ("a string value", edit(setitem(K + (1,), "2.0")),
     'elements[1].positive.kappa_per_m[1] must be a finite number, got "2.0"'),
    ("a boolean value", edit(setitem(K + (0,), False)),
     "elements[1].positive.kappa_per_m[0] must be a finite number, got false"),
    ("a nested list", edit(setitem(K + (0,), [0.0])),
     "elements[1].positive.kappa_per_m[0] must be a finite number"),
    ("NaN", json.dumps(good()).replace("55.0", "NaN", 1), "NaN is not a number"),
    ("Infinity", json.dumps(good()).replace("40.0", "-Infinity", 1), "Infinity is not a number"),
    ("an integer beyond floats", json.dumps(good()).replace("55.0", "1" + "0" * 400, 1),
     "temp_c[2] must be a finite number"),
    ("one point", edit(setitem(T, [25.0])), "a list of 2..12 numbers, got \"1 numbers\""),
    ("13 points", edit(setitem(T, [20.0 + i for i in range(13)])), "a list of 2..12 numbers"),
    ("fewer curvatures than temperatures", edit(setitem(K, [0.0, 2.0])),
     "elements[1].positive: 3 temperatures but 2 curvatures"),
    ("temperatures not increasing", edit(setitem(T, [25.0, 55.0, 40.0])),
     "element 1 positive table: point 2"),
    ("temperature out of range", edit(setitem(T + (2,), 99.0)), "outside 20.0..65.0 C"),
    ("curvature of the wrong sign", edit(setitem(("elements", 0, "negative", "kappa_per_m"),
                                                 [0.0, 1.0, 2.0])), "element 0 negative table"),
    ("metadata a list", edit(setitem(("metadata",), [1])), "metadata must be an object"),
    ("wrong number of elements", json.dumps({**good(), "elements": good()["elements"][:3]}),
     "3 elements but"),
]
IDS = [c[0] for c in CORRUPTIONS]


@pytest.fixture
def corrupt(tmp_path: Path, request: pytest.FixtureRequest) -> tuple[Path, str]:
    _, content, message = request.param
    path = tmp_path / "cal.json"
    if content == "DIR":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    return path, message


def test_the_good_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(good()))
    cal = Calibration.load(path)
    assert cal.n == N and cal.table(1, "positive") == [(25.0, 0.0), (40.0, 2.0), (55.0, 6.0)]


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=IDS, indirect=True)
def test_sim_refuses_it_in_one_line(corrupt: tuple[Path, str],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    path, message = corrupt
    # refused before the chain is built: no calibration, no IK, no shape change
    rc = main(["sim", "--nodes", str(N), "--calibration", str(path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert message in err


@pytest.fixture(scope="module")
def con() -> Iterator[tuple[Console, Chain]]:
    chain = Chain(N, host="raw")  # the C nodes, served on a pty as `robomat sim --pty` does
    bridge = PtyBridge(StreamEndpoint(chain.host_stream, chain.run), speed=4.0)
    bridge.start()
    beam = Beam(bridge.port, timeout_s=3.0)
    console = Console(beam, out=io.StringIO(), color=False)
    yield console, chain
    console.close()
    beam.close()
    bridge.stop()


def test_console_uploads_the_good_file(con: tuple[Console, Chain], tmp_path: Path) -> None:
    console, _ = con
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(good()))
    r = console.execute(f"calib upload {path}")
    assert r.ok, r.error
    back = tmp_path / "back.json"
    assert console.execute(f"calib download {back}").ok
    assert Calibration.load(back).positive == Calibration.load(path).positive


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=IDS, indirect=True)
def test_console_calib_upload_refuses_it_in_one_line(con: tuple[Console, Chain],
                                                     corrupt: tuple[Path, str]) -> None:
    console, _ = con
    path, message = corrupt
    r = console.execute(f"calib upload {path}")
    assert not r.ok and r.refused and not r.fatal
    assert r.error is not None and "\n" not in r.error
    assert message in r.error
