"""The host's link to a beam: :class:`Beam` over any pyserial port, on the firmware's own
``rm_link.c`` (:class:`robomat.firmware.hostlink.HostLink`).

Every port is opened through :func:`serial.serial_for_url`, so one code path serves a USB
serial adapter (``/dev/ttyUSB0``), a pseudo-terminal of ``robomat sim --pty``
(``/dev/pts/5``), a TCP bridge (``socket://127.0.0.1:5000``), a loopback (``loop://``) or
any of those behind a hex dump (``spy://...?file=dump.txt``).

The host talks to the base node only (node 0's base port); routed requests carry a
destination index and the replies come back addressed to the host (0xFFFE). A background
reader is not required: every wait polls the link. :meth:`Beam.poll` may also be called
from another thread (the console does, to log telemetry between commands): all access to
the link is serialised by one lock, and a waiter takes its reply from the shared inbox.

Every wait has a timeout and fails with a :class:`~robomat.errors.LinkError` naming what
was awaited from which node; a port that disappears is a ``LinkError`` too (never an
``OSError`` or a ``SerialException``); a node that refuses a request is a
:class:`~robomat.errors.NodeFault` with the firmware's ``RM_ERR_*`` name.
"""

from __future__ import annotations

import math
import re
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .. import __version__, facts
from .. import protocol as proto
from ..errors import InputError, LinkError
from ..firmware.hostlink import HostLink
from .calibstore import CalibInfo
from .port import DEFAULT_BAUD, WALL_CLOCK, Clock, PortStream, WallClock, open_port
from .replies import (
    ERROR_NAMES,
    HOST,
    NEIGHBOUR_LOST,
    NEIGHBOUR_RESET,
    NODE_FAULTS,
    ChainFault,
    FaultReport,
    IkStatus,
    NodeRefused,
    NodeVersion,
    Telemetry,
    error_name,
    ik_config_fields,
)

DEFAULT_TIMEOUT_S = 1.0
INBOX_MAX = 512  # unclaimed messages kept; older ones are dropped (telemetry floods)

CALIB_DIRECTIONS = {"positive": proto.ENUMS["calib_dir"]["POSITIVE"],
                    "negative": proto.ENUMS["calib_dir"]["NEGATIVE"]}
CALIB_CHUNK = facts.CALIB_CHUNK_POINTS
SHAPE_PHASES = {k.lower(): v for k, v in proto.ENUMS["shape_phase"].items()}
ABORT_GRACE_S = 0.1  # node 0 relays the FAULT_REPORT that aborted a solve just after IK_STATUS


def host_firmware_version() -> tuple[int, int, int]:
    """The firmware version this host expects: the project version (tools/gen_version.py
    stamps the same one into every image)."""
    match = re.match(r"(\d+)\.(\d+)\.(\d+)", __version__)
    if match is None:
        raise InputError(f"robomat version {__version__!r} is not MAJOR.MINOR.PATCH")
    major, minor, patch = (int(g) for g in match.groups())
    return major, minor, patch


def _silence_us() -> int:
    """How long node 0 may stay quiet before the host calls it lost: the nodes' own silence
    (a live node sends a HEARTBEAT every half second, to the host too)."""
    from ..firmware import timing

    return timing.lost_after_us()


# --------------------------------------------------------------------------- the client


def _describe(node: int) -> str:
    if node == proto.BROADCAST:
        return "every node"
    return f"node {node}"


class Beam:
    """Host-side client of a beam on one port.

    ``port`` is a URL/path (opened with :func:`open_port`) or an already open pyserial-like
    object (``read``, ``write``, optionally ``in_waiting``): a simulated chain's
    ``host_stream`` too. ``timeout_s`` is the default for every wait, in the time of
    ``clock`` (the wall clock, or a simulation's). With ``journal`` every decoded message
    but HEARTBEAT is also kept, in order, in :attr:`journal`. Node indices are 0 (base) ..
    count-1; most calls need :meth:`enumerate` first only to know the count (the nodes
    index themselves on ENUM_ASSIGN).

    The client watches the chain as the nodes watch each other: a FAULT_REPORT of a lost
    or restarted node, a BOOT from node 0 after enumeration, or node 0 silent for the
    nodes' own silence ends any wait with a :class:`ChainFault`, since the awaited reply
    may then never come.
    """

    def __init__(self, port: str | Any, *, baudrate: int = DEFAULT_BAUD,
                 timeout_s: float = DEFAULT_TIMEOUT_S, dtr: bool | None = None,
                 rts: bool | None = None, clock: Clock = WALL_CLOCK,
                 journal: bool = False) -> None:
        if isinstance(port, str):
            self.url = port
            raw = open_port(port, baudrate, dtr=dtr, rts=rts)
        else:
            self.url = getattr(port, "name", None) or getattr(port, "port", None) or repr(port)
            raw = port
        if not timeout_s > 0:
            raise InputError(f"timeout {timeout_s} s must be > 0")
        self.timeout_s = timeout_s
        self.clock = clock
        self._port = PortStream(raw, str(self.url))
        self.link = HostLink(self._port, clock_us=clock.now_us)
        self.lock = threading.RLock()
        self.count: int | None = None
        self.inbox: deque[proto.Message] = deque(maxlen=INBOX_MAX)
        self.journal: list[proto.Message] | None = [] if journal else None
        self.telemetry_cache: dict[int, Telemetry] = {}
        self.fault_reports: deque[FaultReport] = deque(maxlen=256)  # the latest ones
        self.fault_total = 0  # FAULT_REPORTs received in all
        self.listeners: list[Callable[[proto.Message], None]] = []
        self.garbled = 0  # payloads that did not decode
        self._token = 0x5EED
        self.silence_us = _silence_us()
        self._rx_seq = 0          # messages dispatched so far
        self._mark = 0            # _rx_seq when the latest send began
        # the IK_CONFIG fields last broadcast and _rx_seq then (configure_ik skips a repeat)
        self._ik_config: tuple[dict[str, Any], int] | None = None
        self._breaks: deque[tuple[int, ChainFault]] = deque(maxlen=64)  # (seq, fault)
        self.last_rx_us: int | None = None  # the latest valid frame from node 0
        self._rx_frames = 0
        self._first_tx_us: int | None = None  # the host spoke first: silence since

    # -- lifecycle
    def close(self) -> None:
        with self.lock:
            self._port.close()

    def __enter__(self) -> Beam:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def now_s(self) -> float:
        return self.clock.now_us() / 1e6

    # -- transport
    def poll(self) -> None:
        """Read and dispatch whatever arrived (and retransmit on timeout). LinkError if the
        port is gone."""
        with self.lock:
            self.link.poll()
            now_us = self.clock.now_us()
            if self.link.stats["rx_frames"] != self._rx_frames:
                self._rx_frames = self.link.stats["rx_frames"]
                self.last_rx_us = now_us
            while (payload := self.link.recv()) is not None:
                try:
                    msg = proto.decode_message(payload)
                except InputError:
                    self.garbled += 1
                    continue
                self._dispatch(msg, now_us / 1e6)

    def _dispatch(self, msg: proto.Message, now: float) -> None:
        self._rx_seq += 1
        if msg.name == "HEARTBEAT":
            return  # its arrival (the frame counter in poll) is all it carries
        if self.journal is not None:
            self.journal.append(msg)
        if msg.name == "TELEMETRY":
            tel = Telemetry.from_message(msg, now)
            self.telemetry_cache[tel.node] = tel
        elif msg.name == "FAULT_REPORT":
            self.fault_reports.append(FaultReport(msg["node"], msg["code"], msg["value"], now))
            self.fault_total += 1
            if msg["code"] in NODE_FAULTS:
                index = None if self.journal is None else len(self.journal) - 1
                self._breaks.append((self._rx_seq, ChainFault(
                    int(msg["value"]), int(msg["node"]), int(msg["code"]), "?", index)))
        elif msg.name == "BOOT" and self.count is not None:
            self._breaks.append((self._rx_seq, ChainFault(0, HOST, NEIGHBOUR_RESET, "?")))
        for listener in list(self.listeners):
            listener(msg)
        if msg.name != "TELEMETRY":  # the cache holds those; the inbox holds replies
            self.inbox.append(msg)

    def check_liveness(self, what: str) -> None:
        """:class:`ChainFault` if a node was reported lost or restarted since the latest
        send, or node 0 has been silent for the nodes' own silence (node 1's report of
        node 0 could not get past node 0, so the host watches node 0 itself)."""
        for seq, fault in self._breaks:
            if seq > self._mark:
                raise ChainFault(fault.who, fault.noticed_by, fault.code, what,
                                 fault.report_index)
        self.check_silence(what)

    def check_silence(self, what: str) -> None:
        """:class:`ChainFault` if node 0 has been silent for the nodes' own silence."""
        quiet_since = self.last_rx_us if self.last_rx_us is not None else self._first_tx_us
        if quiet_since is not None and self.clock.now_us() - quiet_since >= self.silence_us:
            raise ChainFault(0, HOST, NEIGHBOUR_LOST, what)

    def send(self, name: str, timeout_s: float | None = None, **fields: Any) -> None:
        """Send one message, waiting for room in the link window first."""
        self.send_payload(proto.encode_message(name, fields), timeout_s,
                          f"{name} to {_describe(fields.get('dst', 0))}")

    def send_payload(self, payload: bytes, timeout_s: float | None = None,
                     what: str = "a payload") -> None:
        """Send one encoded payload (any bytes: tests send garbage), waiting for room in
        the link window first."""
        limit = self.timeout_s if timeout_s is None else timeout_s
        end_us = self.clock.now_us() + round(limit * 1e6)
        self._mark = self._rx_seq
        if self._first_tx_us is None:
            self._first_tx_us = self.clock.now_us()
        while True:
            with self.lock:
                # room for this payload (a bad length goes straight to send, which says so)
                if self.link.can_send(len(payload)) \
                        or not 1 <= len(payload) <= proto.PAYLOAD_MAX:
                    self.link.send(payload)
                    self.link.poll()
                    return
            self.poll()
            if self.clock.now_us() > end_us:
                raise LinkError(f"could not send {what}: {proto.WINDOW} frames unacknowledged "
                                f"for {limit:g} s on {self.url} (is the beam powered and "
                                "connected?)")
            self.clock.sleep(0.001)

    def _take(self, match: Callable[[proto.Message], bool]) -> proto.Message | None:
        with self.lock:
            for msg in self.inbox:
                if match(msg):
                    self.inbox.remove(msg)
                    return msg
        return None

    def _drop(self, match: Callable[[proto.Message], bool]) -> None:
        """Forget unclaimed replies ``match`` accepts (stale answers of an earlier request)."""
        with self.lock:
            for m in [m for m in self.inbox if match(m)]:
                self.inbox.remove(m)

    def wait_for(self, match: Callable[[proto.Message], bool], what: str,
                 timeout_s: float | None = None) -> proto.Message:
        """The first inbox message ``match`` accepts (removed from the inbox); LinkError
        ``timeout waiting for <what>`` otherwise, :class:`ChainFault` as soon as the chain
        breaks (see the class docstring)."""
        limit = self.timeout_s if timeout_s is None else timeout_s
        end_us = self.clock.now_us() + round(limit * 1e6)
        while True:
            msg = self._take(match)
            if msg is not None:
                return msg
            self.check_liveness(what)
            if self.clock.now_us() > end_us:
                raise LinkError(f"timeout after {limit:g} s waiting for {what} on {self.url} "
                                f"({self._line_report()})")
            self.poll()
            self.clock.sleep(0.0005)

    def line_stats(self) -> dict[str, int]:
        """What the line delivered besides good frames: bytes outside good frames (noise),
        flood backlog dropped unread, corrupt frames, replies that did not decode."""
        st = self.link.stats
        return {"noise_bytes": self.link.noise_bytes,
                "flood_bytes_dropped": self.link.rx_dropped_bytes,
                "corrupt_frames": st["crc_errors"] + st["length_errors"] + st["sync_errors"],
                "garbled_replies": self.garbled, "frames": st["rx_frames"]}

    def _line_report(self) -> str:
        """What the line delivered, and the likeliest cause, for a timeout message."""
        st = self.link.stats
        corrupt = st["crc_errors"] + st["length_errors"] + st["sync_errors"]
        parts = [f"{st['rx_frames']} frames received"]
        if self.garbled:
            parts.append(f"{self.garbled} garbled replies")
        if corrupt:
            parts.append(f"{corrupt} corrupt frames")
        if corrupt > st["rx_frames"]:
            hint = "mostly noise: check --baud and the wiring"
        elif st["rx_frames"] == 0:
            hint = "nothing answers: check the port, the cable and the beam's power"
        else:
            hint = "check the cable/port, or retry with a longer --timeout"
        return ", ".join(parts) + "; " + hint

    def _expect_ok(self, node: int, request: str, timeout_s: float | None = None,
                   also: Iterable[str] = ()) -> None:
        """Wait for ERROR(request) from ``node``; NodeFault unless its code is 0. A non-zero
        ERROR for one of the ``also`` requests (earlier steps of a sequence) counts too."""
        rid = proto.MESSAGE_IDS[request]
        earlier = {proto.MESSAGE_IDS[r] for r in also}

        def match(m: proto.Message) -> bool:
            return (m.name == "ERROR" and m["node"] == node
                    and (m["request"] == rid or (m["request"] in earlier and m["code"] != 0)))

        msg = self.wait_for(match, f"the answer to {request} from node {node}", timeout_s)
        if msg["code"] != 0:
            req = proto.BY_ID[msg["request"]].name if msg["request"] in proto.BY_ID else "?"
            raise NodeRefused(node, req, int(msg["code"]))

    def _check_node(self, node: int) -> None:
        limit = self.count if self.count is not None else 0xFFFE
        if not 0 <= node < limit:
            raise InputError(f"node {node} outside 0..{limit - 1}")

    # -- requests
    def enumerate(self, timeout_s: float | None = None) -> int:
        """Number the nodes (ENUM_ASSIGN 0 to the base) and return the count (ENUM_COUNT)."""
        self._drop(lambda m: m.name == "ENUM_COUNT")  # a count from an earlier enumeration
        self._ik_config = None  # renumbered nodes get it again
        self.send("ENUM_ASSIGN", index=0)
        msg = self.wait_for(lambda m: m.name == "ENUM_COUNT", "ENUM_COUNT from the tip node",
                            timeout_s)
        self.count = int(msg["count"])
        return self.count

    def node_count(self) -> int:
        """The number of nodes (enumerating the beam the first time)."""
        return self.count if self.count is not None else self.enumerate()

    @property
    def lost(self) -> str | None:
        """Why the port is gone (None while it works)."""
        return self._port.lost

    def _next_token(self) -> int:
        self._token = (self._token * 1103515245 + 12345) & 0xFFFFFFFF
        return self._token

    def ping(self, node: int = 0, timeout_s: float | None = None,
             token: int | None = None) -> float:
        """Round-trip time [s] of a PING to ``node`` (the PONG must echo ``token``)."""
        self._check_node(node)
        token = self._next_token() if token is None else token
        start_us = self.clock.now_us()
        self.send("PING", dst=node, token=token)
        self.wait_for(lambda m: m.name == "PONG" and m["node"] == node and m["token"] == token,
                      f"PONG from node {node}", timeout_s)
        return (self.clock.now_us() - start_us) / 1e6

    def version(self, node: int, timeout_s: float | None = None) -> NodeVersion:
        """VERSION_REPORT of one node."""
        self._check_node(node)
        self.send("VERSION_REQUEST", dst=node)
        return NodeVersion.from_message(self.wait_for(
            lambda m: m.name == "VERSION_REPORT" and m["node"] == node,
            f"VERSION_REPORT from node {node}", timeout_s))

    def versions(self, timeout_s: float | None = None) -> dict[int, NodeVersion]:
        """VERSION_REPORT of every node, by index (broadcast VERSION_REQUEST)."""
        count = self.node_count()
        self.send("VERSION_REQUEST", dst=proto.BROADCAST)
        out: dict[int, NodeVersion] = {}
        limit = self.timeout_s if timeout_s is None else timeout_s
        end_us = self.clock.now_us() + round(limit * 1e6)
        while len(out) < count:
            left = max(0.0, (end_us - self.clock.now_us()) / 1e6)
            missing = sorted(set(range(count)) - set(out))
            try:
                msg = self.wait_for(lambda m: m.name == "VERSION_REPORT",
                                    f"VERSION_REPORT from node(s) {missing}", left)
            except LinkError:
                raise LinkError(f"timeout after {limit:g} s waiting for VERSION_REPORT from "
                                f"node(s) {missing} of {count} on {self.url}") from None
            out[msg["node"]] = NodeVersion.from_message(msg)
        return dict(sorted(out.items()))

    def telemetry(self, nodes: Sequence[int] | None = None,
                  timeout_s: float | None = None) -> dict[int, Telemetry]:
        """Fresh TELEMETRY of ``nodes`` (default every node): received after this call
        started (one TELEMETRY_REQUEST, to the node or to every node)."""
        wanted = list(range(self.node_count())) if nodes is None else list(nodes)
        for node in wanted:
            self._check_node(node)
        start = self.now_s()
        self.send("TELEMETRY_REQUEST", dst=wanted[0] if nodes is not None and len(wanted) == 1
                  else proto.BROADCAST)
        limit = self.timeout_s if timeout_s is None else timeout_s
        end = start + limit
        while True:
            self.poll()
            with self.lock:
                fresh = {n: t for n in wanted
                         if (t := self.telemetry_cache.get(n)) is not None
                         and t.received_s >= start}
            if len(fresh) == len(wanted):
                return fresh
            missing = sorted(set(wanted) - set(fresh))
            self.check_liveness(f"TELEMETRY from node(s) {missing}")
            if self.now_s() > end:
                raise LinkError(f"timeout after {limit:g} s waiting for TELEMETRY from "
                                f"node(s) {missing} on {self.url}")
            self.clock.sleep(0.001)

    def status_summary(self, timeout_s: float | None = None) -> dict[str, Any]:
        """One STATUS_SUMMARY of the whole chain (nodes, heating, reached, faulted, temp_min
        and temp_max in C): constant traffic whatever the length of the beam."""
        token = self._next_token() & 0xFFFF
        self.send("STATUS_REQUEST", token=token)
        msg = self.wait_for(lambda m: m.name == "STATUS_SUMMARY" and m["token"] == token,
                            "STATUS_SUMMARY from the chain", timeout_s)
        out = dict(msg.fields)
        del out["token"]
        out["temp_min"] = proto.from_fixed(out["temp_min"], "q8_8")
        out["temp_max"] = proto.from_fixed(out["temp_max"], "q8_8")
        return out

    def request_telemetry(self, node: int = proto.BROADCAST) -> None:
        """Ask for TELEMETRY without waiting (the replies land in :attr:`telemetry_cache`
        and reach the listeners)."""
        self.send("TELEMETRY_REQUEST", dst=node)

    def configure_ik(self, length_m: float, window: int = 3, *, sync: bool = False,
                     **ik_options: Any) -> None:
        """Broadcast IK_CONFIG: element length [m], window (at most the node count) and
        :class:`robomat.reference.ik.IKOptions` fields; the nodes send no reply.

        The broadcast is skipped when the same configuration went out before and no node
        has restarted or been renumbered since (the nodes still hold it): on a long beam it
        is a 40-byte frame per hop, and the first forward pass of a goal sent behind it
        could go no faster. ``sync``: return only once every node has it (a status round
        trip to the tip behind it, on the same ordered links)."""
        fields = ik_config_fields(length_m, min(window, self.node_count()), **ik_options)
        sent = self._ik_config
        if sent is None or sent[0] != fields or any(seq > sent[1] for seq, _ in self._breaks):
            self.send("IK_CONFIG", dst=proto.BROADCAST, **fields)
            self._ik_config = (fields, self._rx_seq)
        if sync:
            self.status_summary()

    def goal(self, quat: Sequence[float], position: Sequence[float], *, planar: bool = False,
             position_only: bool = False, straight_start: bool = False, symmetric: bool = True,
             timeout_s: float = 30.0,
             progress: Callable[[IkStatus], None] | None = None,
             length_m: float | None = None, window: int = 3, **ik_options: Any) -> IkStatus:
        """Send IK_GOAL to the base and wait for the final IK_STATUS (RUNNING ones go to
        ``progress``). ``timeout_s`` bounds the wait between two IK_STATUS messages.
        With ``length_m``, IK_CONFIG with that element length, ``window`` and
        ``ik_options`` (IKOptions fields) is broadcast first. ``straight_start``: the caller
        knows every node holds kappa = tau = 0 (just powered up, or set straight), so the
        nodes skip the first backward pass and start solving at once (one pass sooner);
        claimed wrongly, the first sweep solves against a straight suffix and the later
        sweeps, which measure, make up for it. ``symmetric`` (default): every pass solves
        (docs/node.md, "The IK over the wire"); False runs the forward-only schedule.

        A solve a node broke (lost or restarted, or node 0 gave it up after its watchdog)
        returns status "aborted" with the reason and the :class:`ChainFault`, if one.
        """
        if len(quat) != 4 or len(position) != 3:
            raise InputError(f"goal needs a quaternion of 4 and a position of 3 values, got "
                             f"{len(quat)} and {len(position)}")
        self._drop(lambda m: m.name == "IK_STATUS")
        if length_m is not None:
            self.configure_ik(length_m, window, **ik_options)
        self.send_payload(proto.ik_goal_payload(quat, position, planar, position_only,
                                                straight_start, symmetric),
                          what="IK_GOAL to node 0")
        mark = self._mark
        try:
            while True:
                msg = self.wait_for(lambda m: m.name == "IK_STATUS",
                                    "IK_STATUS from the base node", timeout_s)
                status = IkStatus.from_message(msg)
                if not status.running:
                    break
                if progress is not None:
                    progress(status)
        except ChainFault as exc:  # a node died or restarted: the solve cannot finish
            return IkStatus(0, "aborted", 0, math.inf, str(exc), exc)
        if status.status != "aborted":
            return status
        # Node 0 aborts as it relays a neighbour's FAULT_REPORT, which then follows
        # IK_STATUS on the same link: give it a moment to arrive.
        end_us = self.clock.now_us() + round(ABORT_GRACE_S * 1e6)
        while self.clock.now_us() < end_us:
            self.poll()
            self.clock.sleep(0.001)
        fault = next((f for seq, f in self._breaks if seq > mark), None)
        if fault is not None:
            fault = ChainFault(fault.who, fault.noticed_by, fault.code, "IK_STATUS at the host",
                               fault.report_index)
            reason = str(fault)
        else:
            reason = (f"node 0 gave the solve up after sweep {status.sweeps}: no pass pair "
                      "came back within its watchdog and no node reported a fault")
        return IkStatus(status.node, "aborted", status.sweeps, status.error, reason, fault)

    def shape_phase(self, phase: str) -> None:
        """SHAPE_PHASE to every node (which elements heat: hold, positive, negative, direct);
        the nodes send no reply."""
        if phase.lower() not in SHAPE_PHASES:
            raise InputError(f"shape phase {phase!r} must be one of {sorted(SHAPE_PHASES)}")
        self.send("SHAPE_PHASE", dst=proto.BROADCAST, phase=SHAPE_PHASES[phase.lower()])

    def set_setpoint(self, node: int, kind: str, value: float = 0.0,
                     timeout_s: float | None = None) -> None:
        """SETPOINT of ``node``: ``kind`` kappa [1/m], temp [C] or off; NodeFault if refused.
        To every node with ``node`` = BROADCAST (then no node answers)."""
        if node != proto.BROADCAST:
            self._check_node(node)
        kinds = {k.lower(): v for k, v in proto.ENUMS["setpoint_kind"].items()}
        aliases = {"temperature": "temp", "curvature": "kappa"}
        key = aliases.get(kind.lower(), kind.lower())
        if key not in kinds:
            raise InputError(f"setpoint kind {kind!r} must be one of {sorted(kinds)}")
        raw = proto.to_fixed(float(value), "q16_16")
        if not -0x80000000 <= raw <= 0x7FFFFFFF:
            raise InputError(f"setpoint {value} outside the q16.16 range -32768..32767")
        self.send("SETPOINT", dst=node, kind=kinds[key], value=raw)
        if node != proto.BROADCAST:
            self._expect_ok(node, "SETPOINT", timeout_s)

    def set_kappa(self, node: int, kappa_per_m: float) -> None:
        self.set_setpoint(node, "kappa", kappa_per_m)

    def set_temperature(self, node: int, temp_c: float) -> None:
        self.set_setpoint(node, "temp", temp_c)

    def clear_fault(self, node: int, timeout_s: float | None = None) -> None:
        """FAULT_CLEAR ``node``; NodeFault (RM_ERR_FAULT) if the cause persists."""
        self._check_node(node)
        self.send("FAULT_CLEAR", dst=node)
        self._expect_ok(node, "FAULT_CLEAR", timeout_s)

    def calib_upload(self, node: int, direction: str, points: Sequence[tuple[float, float]],
                     timeout_s: float | None = None) -> None:
        """Upload one table (``(temp_c, kappa_per_m)`` pairs) and commit it; NodeFault if the
        node rejects it, LinkError if it never answers the commit."""
        self._check_node(node)
        if direction not in CALIB_DIRECTIONS:
            raise InputError(f"direction {direction!r} must be one of {sorted(CALIB_DIRECTIONS)}")
        if not 1 <= len(points) <= 255:
            raise InputError(f"a table of {len(points)} points: must have 1..255")
        d = CALIB_DIRECTIONS[direction]
        wire = [{"temp_c": proto.to_fixed(t, "q8_8"), "kappa": proto.to_fixed(k, "q16_16")}
                for t, k in points]
        self._drop(lambda m: m.name == "ERROR" and m["node"] == node)
        self.send("CALIB_BEGIN", dst=node, direction=d, points=len(wire))
        for start in range(0, len(wire), CALIB_CHUNK):
            self.send("CALIB_POINTS", dst=node, direction=d, start=start,
                      points=wire[start:start + CALIB_CHUNK])
        self.send("CALIB_COMMIT", dst=node, direction=d, points=len(wire))
        self._expect_ok(node, "CALIB_COMMIT", timeout_s, also=("CALIB_BEGIN", "CALIB_POINTS"))

    def calib_store(self, node: int, table_id: int, date: int,
                    timeout_s: float | None = None) -> None:
        """Persist ``node``'s active tables with ``table_id`` and ``date`` (Unix seconds) in
        its flash (CALIB_STORE); NodeFault if it refuses (no table, a page that did not
        verify), LinkError if it never answers."""
        self._check_node(node)
        for name, value in (("table_id", table_id), ("date", date)):
            if not 0 <= value <= 0xFFFFFFFF:
                raise InputError(f"{name} {value} must fit in 32 bits")
        self._drop(lambda m: m.name == "ERROR" and m["node"] == node)
        self.send("CALIB_STORE", dst=node, id=table_id, date=date)
        self._expect_ok(node, "CALIB_STORE", timeout_s)

    def calib_info(self, node: int, timeout_s: float | None = None) -> CalibInfo:
        """Which record ``node``'s flash holds (CALIB_INFO)."""
        self._check_node(node)
        self._drop(lambda m: m.name == "CALIB_INFO" and m["node"] == node)
        self.send("CALIB_INFO_REQUEST", dst=node)
        return CalibInfo.from_message(self.wait_for(
            lambda m: m.name == "CALIB_INFO" and m["node"] == node,
            f"CALIB_INFO from node {node}", timeout_s))

    def calib_download(self, node: int, direction: str, timeout_s: float | None = None, *,
                       stored: bool = False) -> list[tuple[float, float]]:
        """The active table of ``node`` for ``direction`` as ``(temp_c, kappa_per_m)``, or
        with ``stored`` the one of its newest flash record (CALIB_STORED_READ; empty
        without a record)."""
        self._check_node(node)
        if direction not in CALIB_DIRECTIONS:
            raise InputError(f"direction {direction!r} must be one of {sorted(CALIB_DIRECTIONS)}")
        d = CALIB_DIRECTIONS[direction]
        self._drop(lambda m: m.name == "CALIB_DATA" and m["node"] == node)  # a late chunk
        points: list[tuple[float, float]] = []
        total: int | None = None
        while total is None or len(points) < total:
            start = len(points)
            self.send("CALIB_STORED_READ" if stored else "CALIB_READ", dst=node, direction=d,
                      start=start, count=CALIB_CHUNK)
            msg = self.wait_for(
                lambda m, s=start: (m.name == "CALIB_DATA" and m["node"] == node
                                    and m["direction"] == d and m["start"] == s),
                f"CALIB_DATA ({direction}, from point {start}) from node {node}", timeout_s)
            total = msg["total"]
            if not msg["points"] and len(points) < total:
                raise LinkError(f"node {node} sent an empty CALIB_DATA chunk at point {start} "
                                f"of {total} ({direction} table)")
            points += [(proto.from_fixed(p["temp_c"], "q8_8"),
                        proto.from_fixed(p["kappa"], "q16_16")) for p in msg["points"]]
        return points[:total]


__all__ = [
    # defined here
    "Beam", "CalibInfo", "host_firmware_version", "CALIB_CHUNK", "CALIB_DIRECTIONS", "SHAPE_PHASES",
    # re-exported: the stream and clock (port.py), replies and faults (replies.py)
    "DEFAULT_BAUD", "Clock", "WallClock", "open_port",
    "ERROR_NAMES", "HOST", "NEIGHBOUR_LOST", "NEIGHBOUR_RESET", "NODE_FAULTS", "ChainFault",
    "FaultReport", "IkStatus", "NodeRefused", "NodeVersion", "Telemetry", "error_name",
    "ik_config_fields",
]
