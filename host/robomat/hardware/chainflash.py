"""Update every node of a beam through its base node's port: the chain bootloader's client.

``robomat flash PORT --chain`` and ``make flash-chain PORT=...`` use this module; the
protocol is in ``docs/board.md`` ("Update protocol") and ``firmware/boot/rm_boot.h``. One
:class:`ChainFlasher` on a :class:`robomat.hardware.beam.Beam` (a real port, or a simulated
chain's host stream) does the whole job:

1. **Gather**: BOOT_ENTER to every node (applications restart into their bootloaders once
   they passed it on), then BOOT_QUERY; each bootloader answers BOOT_INFO with its
   position, the application it holds and its board. Repeated until the count holds: a
   bootloader passes on what an application behind it would not have (after a power cut
   the beam can be a mix of both), so each round reaches further.
2. **Check**: every node asked for is there, and the image fits its board and protocol;
   else one line (:class:`ChainRefused`) and every node restarts into what it had.
3. **Stream**: BOOT_BEGIN, then the image as BOOT_DATA in 52-byte chunks, once: each
   bootloader passes every chunk on as it arrives and programs its own copy page by page,
   so n nodes take one image time plus n hop latencies (not n image times). The nodes
   report BOOT_INFO every ``report_pages`` pages and at the end.
4. **Run**: BOOT_RUN restarts every node into its application; the report holds each
   node's result, version and build id (VERSION_REPORT of the running applications).

A power cut at any moment leaves every node on its old application, the new one, or in
its bootloader (the image's CRC decides at reset); running the update again finds the
bootloaders and completes it (nodes already holding the image are skipped).
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .. import protocol as proto
from ..errors import InputError, LinkError
from .beam import Beam, NodeVersion

APP_BASE = 0x08001000
APP_SLOT_BYTES = 24 * 1024
PAGE_BYTES = 1024
CHUNK_BYTES = 52  # BOOT_DATA.data
RECORD_OFFSET = 0xC0  # the application's version record: magic, version, build id, board
RECORD_MAGIC = b"RMFW"
IMAGE_RECORD_OFFSET = 0xD0  # magic "RMIM", end (the CRC word's address)
BOARD_F042 = 0x32343046  # "F042"
FLAG_APP_VALID = 0x01
FLAG_UNCONFIRMED = 0x02
RESULT_RUNNING = 0
RESULT_DONE = 1
SELECT_NODES = 128  # BOOT_BEGIN.select: positions 0..127
#: An application restarts into its bootloader at most 0.5 s after BOOT_ENTER
#: (RM_NODE_BOOT_WAIT_TICKS), plus its bootloader's image check.
ENTER_WAIT_S = 0.6
#: BOOT_QUERY: replies are complete once none arrived for this long.
QUIET_S = 0.25


class ChainRefused(InputError):
    """The image does not fit the beam (board, protocol, size, nodes missing)."""


@dataclass(frozen=True)
class AppImage:
    """An application image for the slot at 0x08001000 (``build/fw/robomat-app.bin``)."""

    path: Path
    data: bytes
    version: int      # MAJOR << 16 | MINOR << 8 | PATCH
    build_id: int
    board: int
    protocol: int     # the protocol of the tree that built it (shared/protocol.json)

    @property
    def crc(self) -> int:
        """BOOT_BEGIN.crc: the link's CRC-16 of the whole image (rm_image_crc)."""
        return proto.crc16(self.data)

    @property
    def pages(self) -> int:
        return (len(self.data) + PAGE_BYTES - 1) // PAGE_BYTES

    @property
    def version_text(self) -> str:
        v = self.version
        return f"{v >> 16}.{(v >> 8) & 0xFF}.{v & 0xFF}"


def load_app_image(path: Path | str, protocol: int = proto.VERSION) -> AppImage:
    """Read and check an application image; :class:`InputError` (one line) if it is not
    one ``make firmware`` built for the slot at 0x08001000."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"image {p} does not exist; build it with `make firmware`") from None
    if len(data) > APP_SLOT_BYTES:
        raise InputError(f"image {p} is {len(data)} B, larger than the application slot "
                         f"({APP_SLOT_BYTES} B at 0x{APP_BASE:08x})"
                         + ("; robomat.bin is the whole flash for `robomat flash` over the "
                            "ROM bootloader, the chain takes robomat-app.bin"
                            if len(data) > 0x1000 + RECORD_OFFSET
                            and data[0x1000 + RECORD_OFFSET:0x1000 + RECORD_OFFSET + 4]
                            == RECORD_MAGIC else ""))
    if len(data) < 0x100 or data[RECORD_OFFSET:RECORD_OFFSET + 4] != RECORD_MAGIC:
        raise InputError(f"image {p} has no robomat version record at 0x{RECORD_OFFSET:x} "
                         "(not an application built by make firmware: robomat-app.bin)")
    if len(data) % 4:
        raise InputError(f"image {p} is {len(data)} B, not a whole number of words")
    _, version, build_id, board = struct.unpack_from("<4I", data, RECORD_OFFSET)
    end = struct.unpack_from("<I", data, IMAGE_RECORD_OFFSET + 4)[0]
    if (data[IMAGE_RECORD_OFFSET:IMAGE_RECORD_OFFSET + 4] != b"RMIM"
            or end - APP_BASE != len(data) - 4
            or struct.unpack_from("<I", data, len(data) - 4)[0] != proto.crc16(data[:-4])):
        raise InputError(f"image {p}: its image record or CRC word does not check out (the "
                         "bootloader would not start it; rebuild it with `make firmware`)")
    return AppImage(p, data, version, build_id, board, protocol)


def parse_nodes(text: str) -> list[int]:
    """``0,3-5`` -> [0, 3, 4, 5]; InputError (one line) otherwise."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(v) for v in part.split("-", 1))
            else:
                lo = hi = int(part)
        except ValueError:
            raise InputError(f"--nodes {text!r}: expected indices and ranges like 0,3-5") \
                from None
        if lo < 0 or hi < lo:
            raise InputError(f"--nodes {text!r}: {part!r} is not a range of node indices")
        out.update(range(lo, hi + 1))
    return sorted(out)


@dataclass
class NodeState:
    """One node as its bootloader's BOOT_INFO and the update report it."""

    node: int
    flags: int = 0
    pages: int = 0
    result: int = RESULT_RUNNING
    app_version: int = 0
    app_build_id: int = 0
    board: int = 0
    protocol: int = 0

    @property
    def valid(self) -> bool:
        return bool(self.flags & FLAG_APP_VALID)

    @classmethod
    def from_message(cls, msg: proto.Message) -> NodeState:
        f = msg.fields
        return cls(f["node"], f["flags"], f["pages"], f["result"], f["app_version"],
                   f["app_build_id"], f["board"], f["protocol"])


@dataclass
class NodeReport:
    """The outcome for one node (the rows of ``--json``)."""

    node: int
    selected: bool
    updated: bool = False          # programmed and verified in this run
    skipped: bool = False          # selected, but already held this build
    error: str | None = None
    version: str | None = None     # of the application running at the end
    build_id: str | None = None
    in_bootloader: bool = False    # still in its bootloader at the end


@dataclass
class ChainReport:
    image: str
    image_bytes: int
    version: str
    build_id: str
    nodes: list[NodeReport] = field(default_factory=list)
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        return all(n.error is None for n in self.nodes)

    def to_dict(self) -> dict[str, Any]:
        return {"image": self.image, "image_bytes": self.image_bytes,
                "version": self.version, "build_id": self.build_id, "ok": self.ok,
                "elapsed_s": round(self.elapsed_s, 3),
                "nodes": [asdict(n) for n in self.nodes]}


ProgressFn = Callable[[dict[int, int], int, int, int], None]


class ChainFlasher:
    """See the module docstring. ``progress(pages_by_node, image_pages, sent_bytes,
    image_bytes)`` is called as the stream goes out and the nodes report."""

    def __init__(self, beam: Beam, image: AppImage, nodes: Iterable[int] | None = None,
                 progress: ProgressFn | None = None, force: bool = False) -> None:
        self.beam = beam
        self.image = image
        self.wanted = None if nodes is None else sorted(set(nodes))
        self.progress = progress
        self.force = force
        self.states: dict[int, NodeState] = {}
        self.sent_bytes = 0
        self.stream_us = 0  # BOOT_BEGIN to the last result, on the beam's clock

    # -- messages
    def _send(self, name: str, timeout_s: float = 5.0, **fields: Any) -> None:
        """One broadcast, once the host's link window has room for all of it (Beam.send
        waits for room for one byte: a 58-byte BOOT_DATA needs more)."""
        fields.setdefault("dst", proto.BROADCAST)
        fields.setdefault("hops", 0)
        payload = proto.encode_message(name, fields)
        end = self.beam.clock.now_us() + timeout_s * 1e6
        while not self.beam.link.can_send(len(payload)):
            if self.beam.clock.now_us() > end:
                raise LinkError(f"could not send {name}: the link to node 0 on "
                                f"{self.beam.url} stayed full for {timeout_s:g} s")
            self._drain()
            self.beam.clock.sleep(0.0005)
        self.beam.send_payload(payload, what=name)

    def _drain(self) -> list[proto.Message]:
        """BOOT_INFOs that arrived (the rest of the inbox is dropped: the applications'
        boot-time chatter is of no use here)."""
        self.beam.poll()
        out = [m for m in self.beam.inbox if m.name == "BOOT_INFO"]
        self.beam.inbox.clear()
        for m in out:
            st = NodeState.from_message(m)
            self.states[st.node] = st
        return out

    def _sleep(self, dt_s: float) -> None:
        """Wait ``dt_s`` (a simulated clock's sleep ends early when bytes arrive: read them
        and sleep on)."""
        end = self.beam.clock.now_us() + dt_s * 1e6
        while True:
            left = (end - self.beam.clock.now_us()) / 1e6
            if left <= 0:
                return
            self.beam.clock.sleep(left)
            self.beam.poll()

    def _quiet(self, quiet_s: float = QUIET_S, limit_s: float = 10.0) -> None:
        """Collect BOOT_INFO until none arrived for ``quiet_s``."""
        now = self.beam.clock.now_us
        last = start = now()
        while now() - last < quiet_s * 1e6 and now() - start < limit_s * 1e6:
            if self._drain():
                last = now()
            self.beam.clock.sleep(0.01)

    # -- the steps
    def gather(self, rounds: int = 8) -> dict[int, NodeState]:
        """Every node into its bootloader, and its BOOT_INFO (see the module docstring)."""
        count = -1
        for _ in range(rounds):
            self._send("BOOT_ENTER")
            self._sleep(ENTER_WAIT_S)
            self.states.clear()
            self._send("BOOT_QUERY")
            self._quiet()
            if len(self.states) == count and count > 0:
                break
            count = len(self.states)
        if not self.states:
            raise LinkError(f"no chain bootloader answered BOOT_QUERY on {self.beam.url} (is "
                            "the beam powered, and its firmware built with the bootloader?)")
        return dict(self.states)

    def check(self) -> list[int]:
        """The positions to program; :class:`ChainRefused` when the image does not fit."""
        img = self.image
        present = sorted(self.states)
        want = present if self.wanted is None else self.wanted
        missing = sorted(set(want) - set(present))
        if missing:
            raise ChainRefused(f"node(s) {missing} did not answer (the beam has "
                               f"{len(present)} node(s) in their bootloaders: "
                               f"{_ranges(present)})")
        if max(want) >= SELECT_NODES:
            raise ChainRefused(f"node {max(want)}: a chain update addresses nodes 0.."
                               f"{SELECT_NODES - 1}")
        for i in want:
            st = self.states[i]
            if st.board != img.board:
                raise ChainRefused(f"image {img.path} is for board 0x{img.board:08x}, node "
                                   f"{i} is board 0x{st.board:08x}: not flashed")
            if st.protocol != img.protocol:
                raise ChainRefused(f"image {img.path} speaks protocol {img.protocol}, node {i}'s "
                                   f"bootloader protocol {st.protocol}: not flashed")
        # up to date: a valid application of this version and build id that did not fail
        # its last start (a crashing one with the same record is written again)
        return [i for i in want if self.force or not (
            self.states[i].valid and not self.states[i].flags & FLAG_UNCONFIRMED
            and self.states[i].app_build_id == img.build_id
            and self.states[i].app_version == img.version)]

    def stream(self, targets: list[int]) -> None:
        """BOOT_BEGIN and the image, once, and the nodes' results."""
        img = self.image
        select = [0] * 16
        for i in targets:
            select[i // 8] |= 1 << (i % 8)
        # every node's reports cross node 0: keep them to a fraction of the image's bytes
        report_pages = 1
        while len(targets) * img.pages // report_pages > 4 * img.pages and report_pages < 128:
            report_pages *= 2
        for i in targets:
            self.states[i] = NodeState(i, board=img.board, protocol=img.protocol)
        self._send("BOOT_BEGIN", image_bytes=len(img.data), crc=img.crc, version=img.version,
                   build_id=img.build_id, board=img.board, protocol=img.protocol,
                   report_pages=report_pages, select=select)
        padded = img.data + b"\xff" * (-len(img.data) % CHUNK_BYTES)
        for off in range(0, len(img.data), CHUNK_BYTES):
            self._send("BOOT_DATA", offset=off, data=list(padded[off:off + CHUNK_BYTES]))
            self.sent_bytes = min(len(img.data), off + CHUNK_BYTES)
            if self._drain() or off % (8 * CHUNK_BYTES) == 0:
                self._report_progress()
        # the tip's last page is programmed one hop latency per node after node 0's
        limit_s = 2.0 + 0.05 * len(self.states)
        end = self.beam.clock.now_us() + limit_s * 1e6
        while self.beam.clock.now_us() < end and any(
                self.states[i].result == RESULT_RUNNING for i in targets):
            if self._drain():
                self._report_progress()
            self.beam.clock.sleep(0.01)
        # a final report dropped on a full link: BOOT_QUERY answers with the last result
        for _ in range(3):
            if all(self.states[i].result != RESULT_RUNNING for i in targets):
                break
            self._send("BOOT_QUERY")
            self._quiet()
        self._report_progress()

    def _report_progress(self) -> None:
        if self.progress is not None:
            self.progress({i: s.pages for i, s in sorted(self.states.items())},
                          self.image.pages, self.sent_bytes, len(self.image.data))

    def run_applications(self) -> None:
        self._send("BOOT_RUN")

    def flash(self) -> ChainReport:
        """The whole update (see the module docstring)."""
        img = self.image
        start = self.beam.clock.now_us()
        self.gather()
        try:
            targets = self.check()
        except ChainRefused:
            self.run_applications()
            raise
        before = dict(self.states)
        if targets:
            t0 = self.beam.clock.now_us()
            self.stream(targets)
            self.stream_us = self.beam.clock.now_us() - t0
        results = {i: self.states[i] for i in targets}
        self.run_applications()
        self._sleep(ENTER_WAIT_S)
        report = ChainReport(str(img.path), len(img.data), img.version_text,
                             f"{img.build_id:08x}")
        running = self._running_versions(len(before))
        for i in sorted(before):
            selected = (self.wanted is None or i in self.wanted)
            row = NodeReport(i, selected)
            if i in results:
                r = results[i].result
                row.updated = r == RESULT_DONE
                if r != RESULT_DONE:
                    row.error = ("no result (the node stopped reporting)" if r == RESULT_RUNNING
                                 else f"the node's bootloader stopped the update: "
                                      f"{_err_name(r)} after {results[i].pages} page(s)")
            elif selected:
                row.skipped = True
            v = running.get(i)
            if v is not None:
                row.version, row.build_id = v.version, f"{v.build_id:08x}"
            else:
                row.in_bootloader = True
                if selected and row.error is None:
                    row.error = "not running an application after the update"
            report.nodes.append(row)
        report.elapsed_s = (self.beam.clock.now_us() - start) / 1e6
        return report

    def _running_versions(self, count: int) -> dict[int, NodeVersion]:
        """VERSION_REPORT of the applications that run now (nodes beyond one left in its
        bootloader are not reachable: they are absent)."""
        try:
            n = self.beam.enumerate(timeout_s=2.0 + 0.02 * count)
        except LinkError:
            return {}
        try:
            return self.beam.versions(timeout_s=2.0 + 0.02 * n)
        except LinkError:
            return {}


def _err_name(code: int) -> str:
    from .replies import error_name

    return error_name(code)


def _ranges(nodes: list[int]) -> str:
    out, i = [], 0
    while i < len(nodes):
        j = i
        while j + 1 < len(nodes) and nodes[j + 1] == nodes[j] + 1:
            j += 1
        out.append(f"{nodes[i]}" if i == j else f"{nodes[i]}-{nodes[j]}")
        i = j + 1
    return ",".join(out) or "none"


class ProgressBar:
    """Per-node and overall progress: one block of lines redrawn in place on a terminal,
    a plain line per change otherwise (logs, pipes)."""

    WIDTH = 24
    MAX_NODE_LINES = 16  # more nodes: one line of per-node digits (tenths done)

    def __init__(self, out: TextIO = sys.stderr, tty: bool | None = None) -> None:
        self.out = out
        self.tty = out.isatty() if tty is None else tty
        self.lines = 0
        self.last: tuple[Any, ...] | None = None

    def _bar(self, done: int, total: int) -> str:
        k = self.WIDTH * done // max(total, 1)
        return "[" + "#" * k + "." * (self.WIDTH - k) + f"] {done}/{total}"

    def __call__(self, pages: dict[int, int], image_pages: int, sent: int, total: int) -> None:
        key = (tuple(sorted(pages.items())), sent)
        if key == self.last:
            return
        self.last = key
        lines = [f"chain: sent {self._bar(sent, total)} B"]
        if len(pages) <= self.MAX_NODE_LINES:
            lines += [f"  node {i:>3} {self._bar(p, image_pages)} pages"
                      for i, p in pages.items()]
        else:
            done = sum(pages.values())
            lines.append(f"  nodes {self._bar(done, image_pages * len(pages))} pages, per node "
                         + "".join(str(min(9, 10 * p // max(image_pages, 1)))
                                   for p in pages.values()))
        if self.tty:
            if self.lines:
                self.out.write(f"\x1b[{self.lines}F")
            self.out.write("".join(f"\x1b[2K{line}\n" for line in lines))
            self.lines = len(lines)
        else:
            self.out.write(lines[0] + "; " + ", ".join(
                f"node {i} {p}/{image_pages}" for i, p in pages.items()) + "\n")
        self.out.flush()
