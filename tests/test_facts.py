"""Shared facts are declared once (shared/facts.json, shared/protocol.json): the generated
rm_err.h, rm_facts.h and robomat/facts.py are up to date, agree with the C build, and no
other source file types one of the facts again."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import load_tool

from robomat import facts
from robomat.firmware import thermal

ROOT = Path(__file__).resolve().parents[1]


shared_facts = load_tool("shared_facts")

#: Where each kind of fact may be written: a regex over source text, and the files (relative
#: to the repository) that may match it, which are the generated ones.
DECLARATIONS = [
    ("error codes", r"\bRM_(?:OK|ERR_[A-Z_]+)\s*=\s*-?\d", {"firmware/core/rm_err.h"}),
    ("error codes", r"#define\s+RM_(?:OK\b|ERR_(?!H\b))", set()),
    ("heater fault codes", r"\bRM_HEATER_FAULT_[A-Z_]+\s*=\s*\d", {"firmware/core/rm_facts.h"}),
    ("heater defaults", r"#define\s+RM_HEATER_DEFAULT_", {"firmware/core/rm_facts.h"}),
    ("IK defaults", r"#define\s+RM_IK_(?:DEFAULT_|WINDOW_MAX\b)", {"firmware/core/rm_facts.h"}),
    ("link counters", r"typedef\s+struct\s+rm_link_stats\b", {"firmware/core/rm_facts.h"}),
    ("message directions", r"TOWARD_(?:TIP|BASE)\s*\(|#define\s+\w*TOWARD_(?:TIP|BASE)\b",
     {"firmware/core/rm_facts.h"}),
    ("heater fault codes", r"class\s+HeaterFault\b", {"host/robomat/facts.py"}),
    ("heater fault codes", r"\bSENSOR_STUCK\s*=\s*11\b", {"host/robomat/facts.py"}),
    ("link counters", r"\(\s*\"tx_frames\",\s*\"rx_frames\"", {"host/robomat/facts.py"}),
    ("calibration chunk size", r"(?:pts|points|table)\[.*?\+\s*(?:min\([^)]*,\s*8\)|8)\]", set()),
    ("IK defaults", r"\"max_sweeps\":\s*100\b|\"stall_sweeps\":\s*8\b"
     r"|(?:max|stall)_iterations is not None else (?:100|8)\b", set()),
    ("IK defaults", r"<=\s*window\s*<=\s*3\b", set()),
    # the host once parsed the names out of the header; they are facts.ERR_NAMES now
    ("error codes", r"rm_err\.h\"\)\.read_text", set()),
    ("heater fault codes", r"FAULT_NAMES\s*=\s*\{\s*\d", set()),
    ("shape phases", r"\bPHASE_(?:HOLD|POSITIVE|NEGATIVE|DIRECT)\s*=\s*\d", set()),
]

#: Today's known duplicates in files another helper is rewriting: switched after the
#: issue-12 host merge (each entry then goes, so the scan becomes stricter).
KNOWN: set[tuple[str, str]] = set()


def sources() -> list[Path]:
    out = []
    for top in ("firmware", "host", "tools", "fuzz", "tests/c"):
        out += [p for p in (ROOT / top).rglob("*") if p.suffix in (".c", ".h", ".py")]
    # the generator spells the declarations it writes
    return sorted(p for p in out if p != ROOT / "tools" / "shared_facts.py")


def test_generated_files_are_up_to_date() -> None:
    stale = [str(p.relative_to(ROOT)) for p, text in shared_facts.outputs().items()
             if not p.exists() or p.read_text() != text]
    assert not stale, f"out of date (run make protocol-gen): {stale}"


def test_no_shared_fact_is_typed_twice() -> None:
    found: set[tuple[str, str]] = set()
    for path in sources():
        rel = str(path.relative_to(ROOT))
        text = path.read_text(errors="replace")
        for what, pattern, allowed in DECLARATIONS:
            if rel not in allowed and re.search(pattern, text):
                found.add((rel, what))
    assert found - KNOWN == set(), "typed outside the generated files: " + str(found - KNOWN)
    # an allowlisted duplicate that is gone must leave the list too
    assert KNOWN - found == set(), f"no longer duplicated, drop from KNOWN: {KNOWN - found}"


def test_the_scan_finds_a_retyped_fact(tmp_path: Path) -> None:
    text = "enum x { RM_ERR_INVAL = -1 };\n#define RM_HEATER_DEFAULT_STALE_US 2000000\n"
    hits = {what for what, pattern, _ in DECLARATIONS if re.search(pattern, text)}
    assert hits == {"error codes", "heater defaults"}
    host = ('FAULT_NAMES = {1: "over-temperature"}\nPHASE_POSITIVE = 1\n'
            'if not 1 <= window <= 3:\n')
    hits = {what for what, pattern, _ in DECLARATIONS if re.search(pattern, host)}
    assert hits == {"heater fault codes", "shape phases", "IK defaults"}


def test_python_facts_agree_with_the_c_build() -> None:
    ffi, lib = thermal._lib()
    for err in facts.Err:
        name = "RM_OK" if err.name == "OK" else f"RM_ERR_{err.name}"
        assert getattr(lib, name) == err.value == {v: k for k, v in facts.ERR_NAMES.items()}[name]
    for fault in facts.HeaterFault:
        assert getattr(lib, f"RM_HEATER_FAULT_{fault.name}") == fault.value
    assert lib.RM_HEATER_DEFAULT_STALE_US == facts.HEATER_DEFAULT_STALE_US == 2_000_000
    assert lib.RM_IK_WINDOW_MAX == facts.IK_WINDOW_MAX == 3
    opts = ffi.new("rm_ik_options_t *")
    lib.rm_ik_options_default(opts)
    assert opts.stall_sweeps == facts.IK_DEFAULT_STALL_SWEEPS == 8
    assert opts.damping_q24 == round(facts.IK_DEFAULT_DAMPING * (1 << 24)) == 838861
    assert opts.theta_max_rad_q28 == round(facts.IK_DEFAULT_THETA_MAX_RAD * (1 << 28))
    stats = ffi.new("rm_link_stats_t *")
    fields = [name for name, _ in ffi.typeof(stats[0]).fields]
    assert tuple(fields) == facts.LINK_STAT_FIELDS
    assert "syn_requests" in fields and "rehandshakes" in fields


def test_node_and_heater_fault_codes_share_one_space_without_overlap() -> None:
    heater = {f.value for f in facts.HeaterFault if f.value}
    node = {f.value for f in facts.NodeFault}
    assert heater.isdisjoint(node) and max(heater | node) < 16


def test_message_descriptors_cover_every_message() -> None:
    from robomat import protocol

    assert set(facts.MESSAGES) == set(protocol.LAYOUTS)
    for name, m in facts.MESSAGES.items():
        assert m.id == protocol.LAYOUTS[name].id and m.routed == protocol.LAYOUTS[name].routed
        assert m.toward in ("tip", "base", "both")
        # replies to the host travel toward the base; neither-way messages are neighbour ones
        assert (m.handler == "host") <= (m.toward == "base")
        assert (m.toward == "both") <= (not m.routed)
    assert facts.MESSAGES["ENUM_ASSIGN"].toward == "tip"
    assert facts.MESSAGES["IK_SUFFIX"].toward == "base"


@pytest.mark.parametrize("state,phase,reached", [(3, 2, 1), (0, 0, 0), (2, 3, 1)])
def test_telemetry_state_bits(state: int, phase: int, reached: int) -> None:
    byte = (state << facts.TELEMETRY_STATE_STATE_SHIFT | phase << facts.TELEMETRY_STATE_PHASE_SHIFT
            | reached << facts.TELEMETRY_STATE_REACHED_SHIFT)
    assert byte == state | phase << 4 | reached << 6
    assert byte >> facts.TELEMETRY_STATE_PHASE_SHIFT & facts.TELEMETRY_STATE_PHASE_MASK == phase
