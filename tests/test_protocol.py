"""Link protocol: Python codec vs the generated C codec, committed vectors, streaming parsers
(resynchronisation, agreement on arbitrary bytes) and the reliable link (C, Python, both)."""

from __future__ import annotations

import copy
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robomat import protocol as P
from robomat.errors import InputError
from robomat.firmware import codec as C
from robomat.reference import ik

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "shared" / "vectors" / "frames.json").read_text())
# PROTOCOL_EXAMPLES=5000 for a long local run; CI keeps the suite fast.
SETTINGS = settings(max_examples=int(os.environ.get("PROTOCOL_EXAMPLES", "150")), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------ CRC, sizes, vectors


def test_crc16_check_value() -> None:
    # CRC-16/CCITT-FALSE check value (catalogue of parametrised CRC algorithms)
    assert P.crc16(b"123456789") == 0x29B1
    assert C.c_crc16(b"123456789") == 0x29B1
    assert VECTORS["crc16_check"] == {"input": "123456789", "crc": "29b1"}
    assert C.c_crc16(b"") == 0xFFFF


def test_sizes_match_the_brief_and_ik() -> None:
    assert P.body_size("IK_GOAL") == 29 == ik.goal_message_bytes()
    for count in range(3):
        assert P.body_size("IK_PREFIX", count) == 31 + 8 * count
        assert P.body_size("IK_SUFFIX", count) == 36 + 8 * count
        assert P.body_size("IK_PREFIX", count) == ik.prefix_message_bytes(count + 1)
        assert P.body_size("IK_SUFFIX", count) == ik.suffix_message_bytes(count + 1)
    assert P.frame_size("IK_SUFFIX", 2) == 58 <= P.FRAME_MAX
    with pytest.raises(InputError, match="outside 0..2"):
        P.payload_size("IK_PREFIX", 3)
    with pytest.raises(InputError, match="unknown message"):
        P.payload_size("NOPE")


def test_c_and_python_sizes_agree_for_every_message() -> None:
    for lay in P.LAYOUTS.values():
        counts = range(lay.items.max + 1) if lay.items else [0]
        for count in counts:
            assert C.c_message_size(lay.name, count) == P.payload_size(lay.name, count)
            assert P.payload_size(lay.name, count) <= P.PAYLOAD_MAX
        if lay.items:
            assert C.c_message_size(lay.name, lay.items.max + 1) == -2  # RM_ERR_RANGE


def test_hand_written_c_link_constants_match_the_declaration() -> None:
    """rm_link.h spells the frame constants for the C preprocessor; they must be the JSON's."""
    header = (ROOT / "firmware" / "core" / "rm_link.h").read_text()
    defines = {m[1]: int(m[2].rstrip("u"), 0)
               for m in re.finditer(r"#define (RM_LINK_\w+) (0x[0-9A-Fa-f]+u?|\d+u?)\b", header)}
    fr = P.SPEC["frame"]
    assert defines["RM_LINK_SYNC"] == fr["sync"]
    assert defines["RM_LINK_FRAME_MIN"] == fr["min_len"]
    assert defines["RM_LINK_FRAME_MAX"] == fr["max_len"]
    assert defines["RM_LINK_WINDOW"] == fr["window"]
    assert defines["RM_LINK_TX_BYTES"] == fr["tx_bytes"]
    assert defines["RM_LINK_RTO_MIN_US"] == fr["rto_us"]["min"]
    assert defines["RM_LINK_RTO_MAX_US"] == fr["rto_us"]["max"]
    assert defines["RM_LINK_RTO_INIT_US"] == fr["rto_us"]["initial"]
    assert defines["RM_LINK_RTO_GRANULARITY_US"] == fr["rto_us"]["granularity"]
    for name, value in P.KINDS.items():
        assert defines[f"RM_LINK_KIND_{name}"] == value
    lib = C._m().lib
    assert lib.RM_MSG_PAYLOAD_MAX == P.PAYLOAD_MAX and lib.RM_PROTOCOL_VERSION == P.VERSION
    link = C._m().ffi.new("rm_link_t *")
    assert len(link.tx_ring) == P.TX_BYTES and len(link.parser.buf) == P.FRAME_MAX


def test_generator_rejects_a_layout_over_59_bytes() -> None:
    spec = copy.deepcopy(P.SPEC)
    suffix = next(m for m in spec["messages"] if m["name"] == "IK_SUFFIX")
    suffix["items"]["max"] = 3  # 37 + 24 = 61 bytes
    with pytest.raises(ValueError, match="IK_SUFFIX needs 61 payload bytes"):
        P.build_layouts(spec)
    spec = copy.deepcopy(P.SPEC)
    spec["messages"][1]["id"] = spec["messages"][0]["id"]
    with pytest.raises(ValueError, match="duplicate"):
        P.build_layouts(spec)
    spec = copy.deepcopy(P.SPEC)
    spec["messages"][0]["fields"][0]["enum"] = "nope"
    with pytest.raises(ValueError, match="unknown enum 'nope'"):
        P.build_layouts(spec)
    spec = copy.deepcopy(P.SPEC)
    spec["messages"][0]["doc"] = ""
    with pytest.raises(ValueError, match="PING has no doc string"):
        P.build_layouts(spec)


def test_vectors_cover_every_message_and_kind() -> None:
    names = {v["message"] for v in VECTORS["messages"]}
    assert names == set(P.LAYOUTS)
    with_example = {v["message"] for v in VECTORS["messages"] if v.get("example")}
    missing = set(P.LAYOUTS) - with_example
    assert not missing, f"give these messages an \"example\" in protocol.json: {missing}"
    assert {c["kind"] for c in VECTORS["control"]} == set(P.KINDS) - {"DATA"}
    assert VECTORS["protocol_version"] == P.VERSION


@pytest.mark.parametrize("vec", VECTORS["messages"], ids=lambda v: v["message"])
def test_vector_python(vec: dict[str, Any]) -> None:
    payload = bytes.fromhex(vec["payload"])
    assert P.encode_message(vec["message"], vec["fields"]) == payload
    assert P.encode_frame(payload, vec["seq"], P.DATA).hex() == vec["frame"]
    assert P.decode_message(payload) == P.Message(vec["message"], vec["fields"])
    (raw,) = P.FrameParser().feed(bytes.fromhex(vec["frame"]))
    assert P.Frame.from_raw(raw) == P.Frame(P.DATA, vec["seq"], payload)


@pytest.mark.parametrize("vec", VECTORS["messages"], ids=lambda v: v["message"])
def test_vector_c(vec: dict[str, Any]) -> None:
    payload = bytes.fromhex(vec["payload"])
    assert C.c_encode_message(vec["message"], vec["fields"]) == payload
    assert C.c_encode_frame(payload, vec["seq"], P.DATA).hex() == vec["frame"]
    assert C.c_decode_message(payload) == P.Message(vec["message"], vec["fields"])
    assert C.c_decode_frames(bytes.fromhex(vec["frame"])) == [bytes.fromhex(vec["frame"])]


def test_control_vectors() -> None:
    kinds = P.KINDS
    for vec in VECTORS["control"]:
        for enc in (P.encode_frame, C.c_encode_frame):
            assert enc(b"", vec["seq"], kinds[vec["kind"]]).hex() == vec["frame"]
    crc = P.crc16(b"\x05\x23").to_bytes(2, "big").hex()
    assert VECTORS["control"][0]["frame"] == "0523" + crc + "7e"


def test_vectors_are_what_the_generator_writes(tmp_path: Path) -> None:
    out = tmp_path / "frames.json"
    subprocess.run([sys.executable, str(ROOT / "tools" / "gen_protocol.py"), "--vectors",
                    str(out)], check=True)
    assert out.read_text() == (ROOT / "shared" / "vectors" / "frames.json").read_text()


def test_docs_are_generated_from_the_json(tmp_path: Path) -> None:
    out = tmp_path / "protocol.md"
    subprocess.run([sys.executable, str(ROOT / "tools" / "gen_protocol.py"), "--markdown",
                    str(out)], check=True)
    assert out.read_text() == (ROOT / "docs" / "protocol.md").read_text()


# ------------------------------------------------------------------ codec errors


def test_encode_errors_name_the_field_and_limit() -> None:
    with pytest.raises(InputError, match=r"PING.token: 4294967296 outside u32 range"):
        P.encode_message("PING", dst=1, token=1 << 32)
    with pytest.raises(InputError, match="field 'dst' missing"):
        P.encode_message("PING", token=1)
    with pytest.raises(InputError, match="unknown field"):
        P.encode_message("PING", dst=1, token=1, bogus=2)
    with pytest.raises(InputError, match="3 items, at most 2"):
        P.encode_message("IK_PREFIX", quat=[0] * 4, pos=[0] * 3, sweep=0,
                         pairs=[{"kappa": 0, "tau": 0}] * 3)
    with pytest.raises(InputError, match="quat: 3 values, expected 4"):
        P.encode_message("IK_GOAL", quat=[0] * 3, pos=[0] * 3, flags=0)
    with pytest.raises(InputError, match="payload of 60 bytes outside 1..59"):
        P.encode_frame(bytes(60), 0)
    with pytest.raises(InputError):
        C.c_encode_frame(bytes(60), 0)
    with pytest.raises(InputError):
        C.c_encode_frame(b"", 0, P.DATA)
    with pytest.raises(InputError):
        C.c_encode_frame(b"x", 16, P.DATA)


def test_decode_rejects_wrong_lengths_both_sides() -> None:
    good = P.encode_message("IK_PREFIX", quat=[1, 2, 3, 4], pos=[5, 6, 7], sweep=9,
                            pairs=[{"kappa": -1, "tau": 2}])
    for bad in (good[:-1], good + b"\0", bytes([good[0]]) + good[1:31] + b"\x03" + bytes(24),
                b"\xee\x00", b""):
        with pytest.raises(InputError):
            P.decode_message(bad)
        with pytest.raises(InputError):
            C.c_decode_message(bad)


def test_fixed_point_helpers() -> None:
    assert P.to_fixed(1.0, "q2_30") == 1 << 30
    assert P.to_fixed(-0.5, "q16_16") == -32768
    assert P.from_fixed(P.to_fixed(21.25, "q8_8"), "q8_8") == 21.25


# ------------------------------------------------------------------ hypothesis: codec


def _field_strategy(f: P.Field) -> st.SearchStrategy[Any]:
    lo, hi = P.TYPES[f.type][3], P.TYPES[f.type][4]
    ints = st.integers(lo, hi)
    return st.lists(ints, min_size=f.count, max_size=f.count) if f.count > 1 else ints


@st.composite
def messages(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    lay = draw(st.sampled_from(list(P.LAYOUTS.values())))
    fields = {}
    for f in lay.all_fields:
        if lay.items and f.name == lay.items.count_field:
            continue
        fields[f.name] = draw(_field_strategy(f))
    if lay.items:
        item = st.fixed_dictionaries({f.name: _field_strategy(f) for f in lay.items.fields})
        fields[lay.items.name] = draw(st.lists(item, max_size=lay.items.max))
    return lay.name, fields


@SETTINGS
@given(messages())
def test_c_and_python_encode_identical_bytes(msg: tuple[str, dict[str, Any]]) -> None:
    name, fields = msg
    payload = P.encode_message(name, fields)
    assert C.c_encode_message(name, fields) == payload
    assert P.decode_message(payload) == P.Message(name, fields)
    assert C.c_decode_message(payload) == P.Message(name, fields)
    assert C.c_encode_frame(payload, 5) == P.encode_frame(payload, 5)


@SETTINGS
@given(st.binary(max_size=64))
def test_c_and_python_decoders_agree_on_any_payload(data: bytes) -> None:
    try:
        expected: P.Message | None = P.decode_message(data)
    except InputError:
        expected = None
    try:
        got: P.Message | None = C.c_decode_message(data)
    except InputError:
        got = None
    assert got == expected


@SETTINGS
@given(st.sampled_from(list(P.LAYOUTS)), st.binary(max_size=58))
def test_decoders_agree_on_payloads_with_a_valid_id(name: str, tail: bytes) -> None:
    data = bytes([P.LAYOUTS[name].id]) + tail
    outcomes = []
    for dec in (P.decode_message, C.c_decode_message):
        try:
            outcomes.append(dec(data))
        except InputError:
            outcomes.append(None)
    assert outcomes[0] == outcomes[1]


# ------------------------------------------------------------------ hypothesis: parsers

_frames = st.builds(lambda p, s, k: P.encode_frame(p if k == P.DATA else b"", s, k),
                    st.binary(min_size=1, max_size=59), st.integers(0, 15),
                    st.sampled_from([P.DATA, P.ACK, P.NAK, P.SYN]))


def _mixed_streams() -> st.SearchStrategy[bytes]:
    chunk = st.one_of(st.binary(max_size=80), _frames,
                      _frames.map(lambda f: f[:-1]),                     # truncated
                      _frames.map(lambda f: f[:2] + bytes([f[2] ^ 1]) + f[3:]),  # bit flip
                      st.just(bytes([P.SYNC])))
    return st.lists(chunk, max_size=12).map(b"".join)


def _sane(stats: dict[str, int], nbytes: int) -> None:
    """Every frame consumes its >= 5 bytes for good, every error at least one byte (a
    re-scan gives back only the bytes after the failed frame's inner sync)."""
    errors = stats["length_errors"] + stats["sync_errors"] + stats["crc_errors"]
    assert min(stats.values()) >= 0
    assert stats["frames"] * P.FRAME_MIN + errors <= nbytes


@SETTINGS
@given(_mixed_streams(), st.integers(1, 70))
def test_c_and_python_parsers_agree_on_any_stream(data: bytes, chunk: int) -> None:
    py, c = P.FrameParser(), C.CFrameParser()
    got_py: list[bytes] = []
    got_c: list[bytes] = []
    for i in range(0, len(data), chunk):  # chunking must not matter
        got_py += py.feed(data[i:i + chunk])
        got_c += c.feed(data[i:i + chunk])
    assert got_c == got_py == P.FrameParser().feed(data)
    assert c.stats == py.stats
    _sane(py.stats, len(data))
    for raw in got_py:
        assert raw[0] == len(raw) and raw[-1] == P.SYNC
        assert P.crc16(raw[:-3]) == int.from_bytes(raw[-3:-1], "big")


@SETTINGS
@given(st.lists(st.tuples(st.binary(max_size=90), _frames), min_size=1, max_size=8),
       st.binary(max_size=40))
def test_every_valid_frame_in_garbage_is_recovered(parts: list[tuple[bytes, bytes]],
                                                   tail: bytes) -> None:
    """Garbage, then a sync byte (the end of whatever came before), then a frame: both
    parsers find every frame, in order, whatever the garbage holds. (A bogus length can
    hold a frame back until that many bytes have arrived: the idle fill at the end.)"""
    stream = b"".join(g + bytes([P.SYNC]) + f for g, f in parts) + tail + bytes([P.SYNC]) * 64
    frames = [f for _, f in parts]
    for parser in (P.FrameParser(), C.CFrameParser()):
        found = parser.feed(stream)
        it = iter(found)
        assert all(any(x == f for x in it) for f in frames), "a frame was lost"


def test_parser_resync_counts_each_kind() -> None:
    good = P.encode_frame(b"hello", 1)
    bad_crc = good[:3] + b"X" + good[4:]
    no_sync = good[:-1] + b"\x00"
    stream = b"\x02" + b"\x7e" + bad_crc + no_sync + b"\x7e" + good
    for parser in (P.FrameParser(), C.CFrameParser()):
        assert parser.feed(stream) == [good]
        assert parser.stats == {"frames": 1, "length_errors": 1, "sync_errors": 1,
                                "crc_errors": 1}


def test_frame_swallowed_by_a_bogus_length_is_recovered() -> None:
    good = P.encode_frame(b"payload", 2)
    stream = bytes([40, 0x11, 1, 2, P.SYNC]) + good + bytes(30)  # claims 40 bytes
    for parser in (P.FrameParser(), C.CFrameParser()):
        assert parser.feed(stream) == [good]


def test_ik_messages_round_trip_through_the_wire() -> None:
    """robomat.reference.ik's PrefixMsg/SuffixMsg survive the wire within the formats'
    resolution."""
    import numpy as np

    from robomat.reference import kinematics as kin

    pose = kin.tip_pose(np.array([1.5, -0.7, 2.0]), np.array([0.3, -0.2, 0.1]), 0.05)
    quat, pos = ik.pose_to_wire(pose)
    prefix = ik.PrefixMsg(quat, pos, [(1.25, -0.5), (-3.0, 0.75)], 17)
    suffix = ik.SuffixMsg(quat, pos, [(0.5, 0.25)], 0.0123, True, 4)
    start = ik.SuffixMsg(quat, pos, [], math.inf, False, 0)
    for msg, name, size in ((prefix, "IK_PREFIX", 48), (suffix, "IK_SUFFIX", 45),
                            (start, "IK_SUFFIX", 37)):
        payload = P.ik_payload(msg)
        assert len(payload) == size
        assert C.c_decode_message(payload) == P.decode_message(payload)
        back = P.ik_from_message(P.decode_message(payload))
        assert type(back) is type(msg) and back.sweep == msg.sweep
        np.testing.assert_allclose(back.quat, quat, atol=2 ** -30)
        np.testing.assert_allclose(back.position, pos, atol=2 ** -16)
        values = msg.window if name == "IK_PREFIX" else msg.ahead
        got = back.window if name == "IK_PREFIX" else back.ahead
        np.testing.assert_allclose(np.array(got).reshape(-1), np.array(values).reshape(-1),
                                   atol=2 ** -16)
    assert P.ik_from_message(P.decode_message(P.ik_payload(start))).error == math.inf
    back = P.ik_from_message(P.decode_message(P.ik_payload(suffix)))
    assert back.done and abs(back.error - 0.0123) < 2 ** -24
    goal = P.decode_message(P.ik_goal_payload([1, 0, 0, 0], [0.0, 0.1, 0.3], planar=True))
    assert goal["quat"] == [1 << 30, 0, 0, 0]
    assert goal["flags"] == 1 | 8 and goal["pos"] == [0, 6554, 19661]  # 8: symmetric


def test_routing_header_helpers() -> None:
    for msg_id in range(256):
        lay = P.BY_ID.get(msg_id)
        assert C.c_is_routed(msg_id) == bool(lay and lay.routed)
    assert C.c_message_size("PING") == 8
    assert C._m().lib.rm_msg_size(0xEE, 0) == -10  # RM_ERR_UNSUPPORTED
    ping = P.encode_message("PING", dst=0x1234, hops=7, token=5)
    assert P.route_of(ping) == (0x1234, 7)
    assert P.decode_message(P.forwarded(ping))["hops"] == 8
    assert P.route_of(P.encode_message("ENUM_ASSIGN", index=3)) is None
    with pytest.raises(InputError, match="not routed"):
        P.forwarded(P.encode_message("ENUM_ASSIGN", index=3))
    saturated = P.encode_message("PING", dst=1, hops=255, token=0)
    assert P.route_of(P.forwarded(saturated)) == (1, 255)


def test_c_parser_takes_inputs_longer_than_its_uint16_length() -> None:
    frames = b"".join(P.encode_frame(bytes([i % 256]) * 50, i % 16) for i in range(1500))
    assert len(frames) > 65535
    assert C.CFrameParser().feed(frames) == P.FrameParser().feed(frames)
    assert len(C.c_decode_frames(frames)) == 1500


SANITIZED_SCRIPT = r"""
import random
from robomat import protocol as P
from robomat.firmware import codec as C
rng = random.Random(7)
frames = [P.encode_frame(rng.randbytes(rng.randint(1, 59)), i % 16) for i in range(300)]
for trial in range(150):
    parts = []
    for _ in range(rng.randint(1, 12)):
        r = rng.random()
        if r < 0.4:
            parts.append(rng.randbytes(rng.randint(0, 80)))
        elif r < 0.7:
            parts.append(rng.choice(frames))
        else:
            f = bytearray(rng.choice(frames))
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            parts.append(bytes(f))
    data = b"".join(parts)
    assert C.CFrameParser().feed(data) == P.FrameParser().feed(data)
    link = C.CLink()
    link.feed(P.encode_frame(b"", 0, P.SYN), 0)
    link.feed(data, trial * 1000)
    link.send(data[:59] or b"x", trial * 1000)
    link.poll(trial * 1000 + 6_000_000)
    for n in (0, 1, 5, 30, 59, 64):
        payload = rng.randbytes(n)
        try:
            C.c_decode_message(payload)
        except ValueError:
            pass
for lay in P.LAYOUTS.values():
    ex = P.example(lay.name)
    assert C.c_encode_message(lay.name, ex) == P.encode_message(lay.name, ex)
print("ok")
"""


def test_codec_and_link_under_asan_and_ubsan() -> None:
    """The C codec, parser and link on random and corrupted streams, built with
    -fsanitize=address,undefined (a subprocess: the ASan runtime must be preloaded)."""
    from robomat import _native

    result = subprocess.run([sys.executable, "-c", SANITIZED_SCRIPT], capture_output=True,
                            text=True, env=_native.sanitizer_env(), timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert result.stdout.strip().endswith("ok")
