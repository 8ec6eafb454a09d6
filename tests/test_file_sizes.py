"""Files by feature (issue 12): no hand-written source file grows past about 700 lines.

A file past the limit holds more than one concern; split it at its seam (docs/architecture.md
for the host package, docs/node.md for the firmware) rather than raising the limit.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMIT_LINES = 700
# written by tools/gen_protocol.py (tests/test_facts.py keeps them current)
GENERATED = {"firmware/core/rm_err.h", "firmware/core/rm_facts.h", "host/robomat/facts.py"}


def _sources() -> list[str]:
    out = subprocess.run(["git", "ls-files", "*.py", "*.c", "*.h"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
    return [p for p in out if p not in GENERATED and (ROOT / p).exists()]


def test_no_source_file_is_over_the_limit() -> None:
    sources = _sources()
    assert len(sources) > 100  # the listing worked
    long = {p: n for p in sources
            if (n := len((ROOT / p).read_text().splitlines())) > LIMIT_LINES}
    assert long == {}, f"over {LIMIT_LINES} lines, split by concern: {long}"
