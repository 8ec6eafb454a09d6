"""The console's command interpreter: :class:`Console` runs one command line on a
:class:`~robomat.hardware.beam.Beam` and returns a :class:`Result` (see :mod:`robomat.console`
for the commands and the error rules)."""

from __future__ import annotations

import csv
import datetime as _dt
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from .. import protocol as proto
from .. import validate as v
from ..errors import InputError, LinkError, RobomatError
from ..hardware import calibstore
from ..hardware.beam import Beam, IkStatus, NodeVersion, Telemetry, host_firmware_version
from ..hardware.calibration import DIRECTIONS, Calibration
from ..reference import configurations

DEFAULT_LENGTH_M = 0.05
STORE_PROTOCOL = 3  # the first protocol with the calibration store (CALIB_STORE, CALIB_INFO)
CSV_FIELDS = ("time_s", "node", "temp_c", "kind", "setpoint", "temp_target_c", "duty",
              "kappa_target", "faults", "state")

_RESET, _BOLD, _RED, _YELLOW, _GREEN = "\x1b[0m", "\x1b[1m", "\x1b[31m", "\x1b[33m", "\x1b[32m"


@dataclass
class Result:
    command: str
    ok: bool = True
    data: dict[str, Any] = field(default_factory=dict)
    text: str = ""
    error: str | None = None
    fatal: bool = False  # the port is gone: nothing else can work
    refused: bool = False  # bad input, refused before anything was sent

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"command": self.command, "ok": self.ok, **self.data}
        if self.error is not None:
            out["error"] = self.error
        return out


def _fault_bits(mask: int) -> list[int]:
    return [b for b in range(16) if mask >> b & 1]


#: Ranges of the console's numeric arguments (seconds: an hour is a hang, not a wait).
INTERVAL_MAX_S = 3600.0
WATCH_COUNT_MAX = 100_000
#: SETPOINT values are Q16.16 on the wire; the node checks its own range (RM_ERR_RANGE).
SETPOINT_MAX = 32767.0


def _float(word: str, what: str, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, unit: str = "") -> float:
    return v.check_float(what, word, lo, hi, lo_open=lo_open, unit=unit)


def _seconds(word: str, what: str) -> float:
    return _float(word, what, 0.0, INTERVAL_MAX_S, lo_open=True, unit="s")


def _node(word: str) -> int:
    return v.check_int("node", word, 0, v.NODE_INDEX_MAX,
                       hint="a node index 0, 1, ... or all")


def _nodes(word: str, count: int) -> list[int]:
    """``all`` or one node index of a beam of ``count`` nodes (a node past the tip would
    only time out)."""
    if word == "all":
        return list(range(count))
    return [v.check_node("node", _node(word), count)]


def _planar(pose: Any) -> bool:
    """The goal lies in the x-z plane and turns about y only (what a planar beam reaches)."""
    import numpy as np

    return bool(abs(pose[1, 3]) < 1e-12 and np.allclose(pose[:3, 1], [0.0, 1.0, 0.0]))


def _error_text(errors: dict[str, Any]) -> str:
    dp, dw = errors["position_error_m"], errors["orientation_error_rad"]
    if dp is None:
        return "tip error not measured yet"
    at_most = "at most " if errors["error_source"] == "bound" else ""
    turn = "position only" if dw is None else f"{at_most}{dw * 1e3:.2f} mrad"
    return f"tip error {at_most}{dp * 1e3:.2f} mm / {turn}"


class Console:
    """Runs console commands on ``beam``. ``color`` enables ANSI colours (default: when
    ``out`` is a terminal and NO_COLOR is unset). ``progress`` receives live lines (goal
    progress, watch tables); None discards them."""

    COMMANDS = ("status", "summary", "goal", "config", "temps", "set", "calib", "clear-fault",
                "phase", "ping", "log", "enum", "help", "quit")

    def __init__(self, beam: Beam, *, out: IO[str] | None = None, color: bool | None = None,
                 length_m: float = DEFAULT_LENGTH_M, goal_timeout_s: float = 30.0,
                 live: bool = True) -> None:
        self.beam = beam
        self.out = out if out is not None else sys.stdout
        if color is None:
            color = bool(getattr(self.out, "isatty", lambda: False)()) and \
                "NO_COLOR" not in os.environ
        self.color = color
        self.live = live  # print progress lines while a command runs (off for --json)
        if not length_m > 0:
            raise InputError(f"element length {length_m} m must be > 0")
        self.length_m = length_m
        self.goal_timeout_s = goal_timeout_s
        self.expected = host_firmware_version()
        self._log: tuple[IO[str], Any, Callable[[proto.Message], None]] | None = None
        self.log_path: Path | None = None
        self.log_rows = 0
        self.log_every_s = 1.0
        self._next_request_s = 0.0
        self._t0 = time.monotonic()

    # -- plumbing -------------------------------------------------------------------------
    def _paint(self, text: str, *codes: str) -> str:
        return "".join(codes) + text + _RESET if self.color else text

    def _say(self, line: str) -> None:
        if self.live:
            print(line, file=self.out, flush=True)

    def execute(self, line: str) -> Result:
        """Run one command line; never raises for robomat errors, bad input or a lost port."""
        try:
            words = shlex.split(line)
        except ValueError as exc:
            return Result(line, ok=False, error=f"cannot parse {line!r}: {exc}", refused=True)
        if not words:
            return Result(line)
        name, args = words[0].lower(), words[1:]
        handler = getattr(self, "cmd_" + name.replace("-", "_"), None)
        if handler is None:
            return Result(line, ok=False, refused=True,
                          error=f"unknown command {name!r}; try: {', '.join(self.COMMANDS)}")
        result = Result(line)
        try:
            handler(args, result)
        except KeyboardInterrupt:
            result.ok, result.error = False, f"{name}: interrupted"
        except OSError as exc:  # a file of calib/log: unreadable, unwritable, missing
            where = f" {exc.filename}" if exc.filename else ""
            result.ok, result.error = False, f"{name}:{where}: {exc.strerror or exc}"
        except (RobomatError, ValueError) as exc:
            result.ok = False
            result.error = f"{name}: {' '.join(str(exc).split())}"
            result.fatal = self.beam.lost is not None
            result.refused = isinstance(exc, InputError) and not result.fatal
        return result

    def close(self) -> None:
        self._stop_log()

    # -- status ---------------------------------------------------------------------------
    def _old(self, v: NodeVersion) -> bool:
        return v.older_than(self.expected, proto.VERSION)

    def cmd_status(self, args: Sequence[str], r: Result) -> None:
        """status: every node's index, firmware version and build id, temperature,
        setpoint, curvature target, faults (outdated firmware is marked !) and the
        calibration its flash holds (id and date, or none)."""
        if args:
            raise InputError(f"status takes no arguments, got {' '.join(args)}")
        versions = self.beam.versions()
        tel = self.beam.telemetry()
        # CALIB_INFO came with protocol 3: an older node would never answer it
        stored = {node: self.beam.calib_info(node) for node, ver in versions.items()
                  if ver.protocol >= STORE_PROTOCOL}
        expected = ".".join(map(str, self.expected))
        rows, lines = [], []
        head = (f"{'node':>4}  {'firmware':<10} {'build':<8} {'proto':>5}  {'temp C':>7}  "
                f"{'setpoint':<14} {'kappa 1/m':>9}  {'faults':<8} stored calibration")
        lines.append(head)
        for node in sorted(set(versions) | set(tel)):
            v, t = versions.get(node), tel.get(node)
            old = v is not None and self._old(v)
            row: dict[str, Any] = {"node": node, "old_firmware": old}
            if v is not None:
                row.update(firmware=v.version, build_id=f"{v.build_id:08x}", protocol=v.protocol)
            if t is not None:
                row.update(t.to_dict())
                row["fault_bits"] = _fault_bits(t.faults)
            info = stored.get(node)
            if info is not None:
                row["calibration"] = info.to_dict()
            rows.append(row)
            fw = (v.version + (" !" if old else "")) if v else "?"
            build = f"{v.build_id:08x}" if v else "?"
            prot = str(v.protocol) if v else "?"
            temp = f"{t.temp_c:7.2f}" if t else f"{'?':>7}"
            if t is None:
                setp = "?"
            elif t.kind == "off":
                setp = "off"
            elif t.kind == "temp":
                setp = f"temp {t.setpoint:.2f} C"
            else:
                setp = f"{t.kind} {t.setpoint:.3f}"
            kappa = f"{t.kappa_target:9.3f}" if t else f"{'?':>9}"
            faults = ("bits " + ",".join(map(str, _fault_bits(t.faults)))) if t and t.faults \
                else ("-" if t else "?")
            text = f"{node:>4}  {fw:<10} {build:<8} {prot:>5}  {temp}  {setp:<14} {kappa}  "
            text += self._paint(f"{faults:<8}", _BOLD, _RED) if t and t.faults \
                else f"{faults:<8}"
            if info is None:
                text += " ?"
            elif info.valid:
                text += f" id {info.id:08x} of {info.date_utc} (seq {info.seq})"
            else:
                text += " none (upload one: calib upload FILE)"
            lines.append(self._paint(text, _BOLD, _YELLOW) if old else text)
        for row in rows:
            if row["old_firmware"]:
                lines.append(self._paint(
                    f"! node {row['node']}: firmware {row.get('firmware')} (protocol "
                    f"{row.get('protocol')}) is older than the host's {expected} (protocol "
                    f"{proto.VERSION}); reflash it (make flash-beam)", _BOLD, _YELLOW))
        line = self.beam.line_stats()
        if line["noise_bytes"] or line["flood_bytes_dropped"] or line["corrupt_frames"]:
            lines.append(f"line: {line['noise_bytes']:,} bytes of noise skipped, "
                         f"{line['flood_bytes_dropped']:,} dropped unread in floods, "
                         f"{line['corrupt_frames']:,} corrupt frames, "
                         f"{line['garbled_replies']:,} garbled replies "
                         f"({line['frames']:,} good frames)")
        r.data = {"nodes": rows, "count": len(rows), "host_firmware": expected,
                  "host_protocol": proto.VERSION, "line": line}
        r.text = "\n".join(lines)

    def cmd_summary(self, args: Sequence[str], r: Result) -> None:
        """summary: the whole chain in one message (heating, reached, faulted, temperature
        range): cheap on a long beam."""
        s = self.beam.status_summary()
        r.data = s
        r.text = (f"{s['nodes']} nodes: {s['heating']} heating, {s['reached']} at target, "
                  f"{s['faulted']} faulted; {s['temp_min']:.2f} .. {s['temp_max']:.2f} C")
        if s["faulted"]:
            r.text = self._paint(r.text, _BOLD, _RED)

    def cmd_enum(self, args: Sequence[str], r: Result) -> None:
        """enum: number the nodes again (ENUM_ASSIGN) and show the count."""
        count = self.beam.enumerate()
        r.data = {"count": count}
        r.text = f"{count} node{'s' if count != 1 else ''}"

    def cmd_ping(self, args: Sequence[str], r: Result) -> None:
        """ping [NODE|all]: round-trip time to a node (default 0) or to each."""
        which = args[0] if args else "0"
        nodes = _nodes(which, self.beam.node_count())
        rtts = {n: self.beam.ping(n) for n in nodes}
        r.data = {"rtt_ms": {str(n): round(t * 1e3, 3) for n, t in rtts.items()}}
        r.text = "\n".join(f"node {n}: {t * 1e3:.2f} ms" for n, t in rtts.items())

    # -- goals ----------------------------------------------------------------------------
    def _run_goal(self, pose: Any, position_only: bool, what: str, r: Result) -> None:
        from ..reference.ik import pose_to_wire

        quat, pos = pose_to_wire(pose)
        self._say(f"goal {what}: tip at ({pos[0]:.4f}, {pos[1]:.4f}, {pos[2]:.4f}) m"
                  + (" (position only)" if position_only else ""))
        start = time.monotonic()

        def progress(s: IkStatus) -> None:
            # no telemetry round while the chain is busy solving: the bounds will do
            self._say(f"  running: sweep {s.sweeps}, "
                      f"{_error_text(self._bounds(s, position_only))}")

        status = self.beam.goal(list(quat), list(pos), position_only=position_only,
                                timeout_s=self.goal_timeout_s, progress=progress,
                                length_m=self.length_m)
        elapsed = time.monotonic() - start
        errors = self._tip_errors(pose, status, position_only)
        r.data = {"goal": what, "position": [float(x) for x in pos],
                  "quaternion": [float(x) for x in quat], "position_only": position_only,
                  **status.to_dict(), **errors, "elapsed_s": round(elapsed, 3)}
        word = self._paint(status.status, _GREEN if status.converged else _RED)
        r.text = (f"IK {word} after {status.sweeps} sweeps, {_error_text(errors)} "
                  f"({elapsed:.2f} s)")
        if not status.converged:
            r.ok = False
            r.error = (f"goal {what}: the beam reported {status.status} after "
                       f"{status.sweeps} sweeps ({_error_text(errors)})")

    def _tip_errors(self, pose: Any, status: IkStatus, position_only: bool) -> dict[str, Any]:
        """The tip's position error [m] and orientation error [rad], as `robomat sim`
        reports them. For a planar goal they are computed from the curvature targets the
        nodes report (a planar beam has no twist); otherwise the nodes only tell the
        scaled error e = sqrt(|w dp / L|^2 + |dw|^2) (w = ik.POSITION_WEIGHT, L the beam's
        length), which bounds them: dp <= e L / w, dw <= e. A position-only goal has no
        orientation error (None)."""
        from ..reference import kinematics as kin

        count = self.beam.node_count()
        if status.error < 255.0 and _planar(pose):
            try:
                tel = self.beam.telemetry()
            except LinkError:
                tel = {}
            if len(tel) == count:
                import numpy as np

                kappa = np.array([tel[i].kappa_target for i in sorted(tel)])
                dp, dw = kin.pose_error(kin.tip_pose(kappa, np.zeros(count), self.length_m),
                                        pose)
                return {"position_error_m": float(dp),
                        "orientation_error_rad": None if position_only else float(dw),
                        "error_source": "curvatures"}
        return self._bounds(status, position_only)

    def _bounds(self, status: IkStatus, position_only: bool) -> dict[str, Any]:
        from ..reference.ik import POSITION_WEIGHT

        if status.error >= 255.0:  # 0xFFFFFFFF on the wire: not measured yet
            return {"position_error_m": None, "orientation_error_rad": None,
                    "error_source": "not measured"}
        count = self.beam.count or 1
        return {"position_error_m": status.error * count * self.length_m / POSITION_WEIGHT,
                "orientation_error_rad": None if position_only else status.error,
                "error_source": "bound"}

    def cmd_goal(self, args: Sequence[str], r: Result) -> None:
        """goal X Y Z [RX RY RZ]: tip position [m] and optional rotation vector [rad]."""
        from ..reference import kinematics as kin

        if len(args) not in (3, 6):
            raise InputError(f"goal needs X Y Z [RX RY RZ] (3 or 6 numbers), got {len(args)}")
        position = v.goal_position_m("", args[:3])
        rotvec = v.rotvec_rad("", args[3:]) if len(args) == 6 else None
        self._run_goal(kin.pose(position, rotvec), rotvec is None, " ".join(args), r)

    def cmd_config(self, args: Sequence[str], r: Result) -> None:
        """config a..j: the tip pose of a configuration of shared/configurations.json."""
        if len(args) != 1:
            raise InputError(f"config needs one name ({', '.join(configurations.load())})")
        try:
            cfg = configurations.get(args[0])
        except ValueError as exc:
            raise InputError(str(exc)) from None
        pose = cfg.goal(self.beam.node_count(), self.length_m)
        self._run_goal(pose, False, f"configuration {cfg.name}", r)

    # -- temperatures ---------------------------------------------------------------------
    def _temps_table(self, tel: dict[int, Telemetry]) -> list[str]:
        lines = [f"{'node':>4}  {'temp C':>7}  {'target C':>8}  {'duty':>5}  {'setpoint':<14}"
                 "  faults"]
        for node, t in sorted(tel.items()):
            setp = "off" if t.kind == "off" else f"{t.kind} {t.setpoint:.3f}"
            faults = ",".join(map(str, _fault_bits(t.faults))) or "-"
            lines.append(f"{node:>4}  {t.temp_c:7.2f}  {t.temp_target_c:8.2f}  "
                         f"{t.duty:5.2f}  {setp:<14}  {faults}")
        return lines

    def cmd_temps(self, args: Sequence[str], r: Result) -> None:
        """temps [--watch] [--interval S] [--count N]: temperatures of every node; --watch
        refreshes the table in place until Ctrl-C (or N times)."""
        watch, interval, count = False, 0.5, None
        it = iter(args)
        for word in it:
            if word == "--watch":
                watch = True
            elif word == "--interval":
                interval = _seconds(next(it, "?"), "--interval")
            elif word == "--count":
                count = v.check_int("--count", next(it, "?"), 1, WATCH_COUNT_MAX)
                watch = True
            else:
                raise InputError(f"temps: unknown option {word!r} (--watch, --interval S, "
                                 "--count N)")
        tel = self.beam.telemetry()
        if not watch:
            r.data = {"nodes": [t.to_dict() for t in tel.values()]}
            r.text = "\n".join(self._temps_table(tel))
            return
        in_place = bool(getattr(self.out, "isatty", lambda: False)())
        drawn, shown = 0, 0
        try:
            while True:
                lines = self._temps_table(tel)
                lines.append(f"(refresh {interval:g} s, Ctrl-C to stop)")
                if self.live:
                    if in_place and drawn:
                        self.out.write(f"\x1b[{drawn}F\x1b[J")  # back to the table's top
                    self.out.write("\n".join(lines) + "\n")
                    self.out.flush()
                drawn, shown = len(lines), shown + 1
                if count is not None and shown >= count:
                    break
                end = time.monotonic() + interval
                while time.monotonic() < end:
                    self.beam.poll()
                    time.sleep(0.01)
                tel = self.beam.telemetry()
        except KeyboardInterrupt:
            pass
        r.data = {"refreshes": shown, "nodes": [t.to_dict() for t in tel.values()]}

    # -- commands to nodes ----------------------------------------------------------------
    def cmd_set(self, args: Sequence[str], r: Result) -> None:
        """set NODE|all kappa|temp|off [VALUE]: a node's setpoint (1/m or C)."""
        if len(args) < 2 or (args[1].lower() != "off" and len(args) != 3):
            raise InputError("usage: set NODE|all kappa|temp VALUE, or set NODE|all off")
        kind = args[1].lower()
        if kind not in ("kappa", "temp", "off"):
            raise InputError(f"set: kind {args[1]!r} must be kappa, temp or off")
        unit = {"kappa": "1/m", "temp": "C"}.get(kind, "")
        value = _float(args[2], f"{kind} value", -SETPOINT_MAX, SETPOINT_MAX,
                       unit=unit) if kind != "off" else 0.0
        nodes = _nodes(args[0], self.beam.node_count())
        for node in nodes:
            self.beam.set_setpoint(node, kind, value)
        r.data = {"nodes": nodes, "kind": kind, "value": value}
        r.text = (f"node{'s' if len(nodes) > 1 else ''} {','.join(map(str, nodes))}: "
                  + (f"{kind} {value:g} {unit}" if kind != "off" else "off") + " accepted")

    def cmd_clear_fault(self, args: Sequence[str], r: Result) -> None:
        """clear-fault NODE|all: clear latched faults (refused while the cause persists)."""
        if len(args) != 1:
            raise InputError("usage: clear-fault NODE|all")
        nodes = _nodes(args[0], self.beam.node_count())
        for node in nodes:
            self.beam.clear_fault(node)
        r.data = {"nodes": nodes}
        r.text = f"faults cleared on node{'s' if len(nodes) > 1 else ''} " \
                 f"{','.join(map(str, nodes))}"

    def cmd_phase(self, args: Sequence[str], r: Result) -> None:
        """phase hold|positive|negative|direct: which elements heat (SHAPE_PHASE)."""
        if len(args) != 1:
            raise InputError("usage: phase hold|positive|negative|direct")
        self.beam.shape_phase(args[0])
        r.data = {"phase": args[0].lower()}
        r.text = f"phase {args[0].lower()} sent to every node"

    def cmd_calib(self, args: Sequence[str], r: Result) -> None:
        """calib upload FILE | calib download FILE: every node's tables (robomat-calibration
        JSON, as written by `robomat calibrate`). An upload stores them in each node's flash
        with the file's id and date (kept across power-off, loaded at every boot); a
        download reads the stored tables back."""
        if len(args) != 2 or args[0] not in ("upload", "download"):
            raise InputError("usage: calib upload FILE | calib download FILE")
        if args[0] == "upload":
            # the one calibration-file validator, as `robomat sim --calibration` uses
            cal = Calibration.load(args[1])
            path = Path(args[1])
        else:
            path = v.check_output_file("download FILE", args[1])
        count = self.beam.node_count()
        if args[0] == "upload":
            if cal.n != count:
                raise InputError(f"{path} has tables for {cal.n} elements but the beam has "
                                 f"{count} nodes")
            table_id = calibstore.table_id(cal)
            date = calibstore.calibration_date(cal)
            for node in range(count):
                for direction in DIRECTIONS:
                    self.beam.calib_upload(node, direction, cal.table(node, direction))
                self.beam.calib_store(node, table_id, date)
                self._say(f"  node {node}: tables accepted and stored")
            r.text = (f"uploaded {path}: {count} nodes x {len(DIRECTIONS)} tables, accepted "
                      f"and stored as id {table_id:08x}")
            r.data = {"id": f"{table_id:08x}", "date": date}
        else:
            tables: dict[str, list[Any]] = {d: [] for d in DIRECTIONS}
            ids = []
            for node in range(count):
                info = self.beam.calib_info(node)
                if not info.valid:
                    raise InputError(f"node {node} holds no stored calibration (a fresh node, "
                                     "or its last store was cut short): upload one first "
                                     "with `calib upload FILE`")
                ids.append(info.to_dict())
                for direction in DIRECTIONS:
                    tables[direction].append(
                        self.beam.calib_download(node, direction, stored=True))
            meta = {"source": str(self.beam.url),
                    "downloaded": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                    "stored": ids}
            try:
                cal = Calibration(tables["positive"], tables["negative"], meta)
            except InputError as exc:
                raise InputError(f"the beam's tables are not valid: {exc}") from None
            cal.save(path)
            r.text = f"downloaded {count} nodes x {len(DIRECTIONS)} tables to {path}"
        r.data = {**(r.data or {}), "action": args[0], "file": str(path), "nodes": count}

    # -- telemetry log --------------------------------------------------------------------
    def _stop_log(self) -> None:
        with self.beam.lock:  # the prompt's poller may be writing a row
            if self._log is not None:
                handle, _, listener = self._log
                if listener in self.beam.listeners:
                    self.beam.listeners.remove(listener)
                handle.close()
                self._log = None

    def tick(self) -> None:
        """Called between commands (the prompt's poller): while logging, ask every node for
        TELEMETRY each ``log_every_s`` (nodes send it on request only)."""
        now = time.monotonic()
        if self._log is not None and now >= self._next_request_s:
            self._next_request_s = now + self.log_every_s
            self.beam.request_telemetry()

    def cmd_log(self, args: Sequence[str], r: Result) -> None:
        """log FILE [--every S] | log off: write every TELEMETRY received to a CSV file
        (appending); at the prompt, telemetry is requested every S seconds (default 1)."""
        args = list(args)
        every = self.log_every_s
        if len(args) == 3 and args[1] == "--every":
            every = _seconds(args.pop(2), "--every")
            args.pop(1)
        if len(args) != 1:
            raise InputError("usage: log FILE [--every S] | log off")
        if args[0] != "off":
            v.check_output_file("FILE", args[0])
        self.log_every_s = every
        if args[0] == "off":
            path, rows = self.log_path, self.log_rows
            self._stop_log()
            r.data = {"file": str(path) if path else None, "rows": rows}
            r.text = f"log off ({rows} rows in {path})" if path else "no log was running"
            return
        self._stop_log()
        path = Path(args[0])
        try:
            fresh = not path.exists() or path.stat().st_size == 0
            handle = path.open("a", newline="")
        except OSError as exc:
            raise InputError(f"cannot open log file {path}: {exc.strerror}") from None
        writer = csv.writer(handle)
        if fresh:
            writer.writerow(CSV_FIELDS)
            handle.flush()

        def listener(msg: proto.Message) -> None:
            if msg.name != "TELEMETRY":
                return
            t = Telemetry.from_message(msg, time.monotonic())
            writer.writerow([f"{t.received_s - self._t0:.3f}", t.node, f"{t.temp_c:.3f}",
                             t.kind, f"{t.setpoint:.4f}", f"{t.temp_target_c:.3f}",
                             f"{t.duty:.4f}", f"{t.kappa_target:.4f}", t.faults, t.state])
            handle.flush()
            self.log_rows += 1

        self.beam.listeners.append(listener)
        self._log = (handle, writer, listener)
        self.log_path, self.log_rows = path, 0
        r.data = {"file": str(path)}
        r.text = f"logging telemetry to {path}"

    def cmd_help(self, args: Sequence[str], r: Result) -> None:
        """help [COMMAND]: this list, or one command's usage."""
        names = [a.lower() for a in args] or list(self.COMMANDS)
        lines = []
        for name in names:
            fn = getattr(self, "cmd_" + name.replace("-", "_"), None)
            if fn is None:
                raise InputError(f"no command {name!r}")
            doc = " ".join((fn.__doc__ or "").split())
            lines.append(f"  {doc}")
        r.text = "\n".join(lines)
        r.data = {"commands": list(self.COMMANDS)}

    def cmd_quit(self, args: Sequence[str], r: Result) -> None:
        """quit: leave the console (also exit, Ctrl-D)."""
        r.data = {"quit": True}

    cmd_exit = cmd_quit
