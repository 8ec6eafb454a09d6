"""The console's front ends: :func:`run_commands` for ``--cmd`` scripts, :class:`Shell` for
the interactive prompt (readline history in :data:`HISTORY_FILE`, tab completion)."""

from __future__ import annotations

import cmd
import json
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from .. import facts
from ..errors import LinkError
from ..reference import configurations
from .console import _BOLD, _RED, Console, Result

HISTORY_FILE = Path(os.environ.get("ROBOMAT_HISTORY", Path.home() / ".robomat_history"))


def report(result: Result, out: IO[str], err: IO[str], as_json: bool) -> None:
    if as_json:
        print(json.dumps(result.to_json()), file=out, flush=True)
    elif result.text:
        print(result.text, file=out, flush=True)
    if result.error is not None:
        print(f"robomat console: error: {result.error}", file=err, flush=True)


def run_commands(console: Console, lines: Sequence[str], *, as_json: bool = False,
                 out: IO[str] | None = None, err: IO[str] | None = None) -> int:
    """Run ``lines`` in order; 0 if all succeeded, 2 if one was refused as bad input, else
    1 if one failed (the beam refused it, a goal was not reached); a lost port stops the
    run: the commands after it are not attempted."""
    out = out or sys.stdout
    err = err or sys.stderr
    status = 0
    for line in lines:
        result = console.execute(line)
        report(result, out, err, as_json)
        if not result.ok:
            status = max(status, 2 if result.refused else 1)
            if result.fatal:
                break
    return status


class _Poller:
    """Keeps reading the port while the prompt waits for input (telemetry to the log,
    retransmissions, FAULT_REPORTs); a lost port is remembered for the prompt to report."""

    def __init__(self, console: Console, interval_s: float = 0.02) -> None:
        self.console = console
        self.beam = console.beam
        self.interval_s = interval_s
        self.error: LinkError | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="console-poll", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.beam.poll()
                self.console.tick()
            except LinkError as exc:
                if self.beam.lost is not None:
                    self.error = exc
                    return
                # a busy window or a slow beam: the next command reports it if it lasts


class Shell(cmd.Cmd):
    """The interactive prompt (readline history in ~/.robomat_history, tab completion)."""

    prompt = "robomat> "

    def __init__(self, console: Console, stdin: IO[str] | None = None,
                 stdout: IO[str] | None = None) -> None:
        super().__init__(stdin=stdin, stdout=stdout)
        if stdin is not None:
            self.use_rawinput = False
        self.console = console
        self.status = 0
        self.seen_faults = 0
        self.poller = _Poller(console)
        self.intro = (f"robomat console on {console.beam.url}: type help, Tab completes, "
                      "Ctrl-D quits")

    # cmd.Cmd looks commands up as do_<name>; ours contain '-', so dispatch ourselves.
    def onecmd(self, line: str) -> bool:
        line = line.strip()
        if not line:
            return False
        if line == "EOF":
            print(file=self.stdout)
            return True
        if self.poller.error is not None:
            self._fatal(str(self.poller.error))
            return True
        result = self.console.execute(line)
        report(result, self.stdout, sys.stderr, as_json=False)
        self._new_faults()
        if result.fatal:
            self.status = 1
            return True
        return bool(result.ok and result.data.get("quit"))

    def _fatal(self, message: str) -> None:
        print(f"robomat console: error: {message}", file=sys.stderr, flush=True)
        self.status = 1

    def _new_faults(self) -> None:
        beam = self.console.beam
        with beam.lock:
            new = min(beam.fault_total - self.seen_faults, len(beam.fault_reports))
            reports = list(beam.fault_reports)[len(beam.fault_reports) - new:]
            self.seen_faults = beam.fault_total
        for rep in reports:
            print(self.console._paint(f"! FAULT on node {rep.node}: code {rep.code} "
                                      f"(value {rep.value}); `clear-fault {rep.node}` once "
                                      "fixed", _BOLD, _RED), file=self.stdout)

    def emptyline(self) -> bool:
        self._new_faults()
        return False

    def completenames(self, text: str, *ignored: Any) -> list[str]:
        return [c + " " for c in Console.COMMANDS if c.startswith(text)]

    def completedefault(self, text: str, line: str, begidx: int, endidx: int) -> list[str]:
        words = line[:begidx].split()
        if not words:
            return []
        name, pos = words[0], len(words)
        count = self.console.beam.count or 0
        nodes = [str(i) for i in range(count)] + ["all"]
        options: list[str] = []
        if name in ("set", "clear-fault", "ping") and pos == 1:
            options = nodes
        elif name == "set" and pos == 2:
            options = [k.name.lower() for k in facts.SetpointKind]
        elif name == "config" and pos == 1:
            options = list(configurations.load())
        elif name == "calib" and pos == 1:
            options = ["upload", "download"]
        elif name == "temps":
            options = ["--watch", "--interval", "--count"]
        elif name == "phase" and pos == 1:
            options = [p.name.lower() for p in facts.ShapePhase]
        elif name == "help" and pos == 1:
            options = list(Console.COMMANDS)
        elif (name == "calib" and pos == 2) or (name == "log" and pos == 1):
            options = _complete_path(text) + (["off"] if name == "log" else [])
        return [o for o in options if o.startswith(text)]

    def run(self) -> int:
        history = _load_history()
        self.poller.start()
        try:
            while True:
                try:
                    self.cmdloop()
                    break
                except KeyboardInterrupt:
                    print("^C", file=self.stdout)
                    self.intro = ""
        finally:
            self.poller.stop()
            self.console.close()
            if history:
                _save_history()
        return self.status


def _complete_path(text: str) -> list[str]:
    base = Path(text).parent if text and not text.endswith("/") else Path(text or ".")
    try:
        entries = list(base.iterdir()) if base.is_dir() else []
    except OSError:
        return []
    prefix = "" if not text or base == Path(".") and not text.startswith("./") else str(base)
    out = []
    for p in entries:
        name = (prefix.rstrip("/") + "/" + p.name) if prefix else p.name
        out.append(name + ("/" if p.is_dir() else ""))
    return out


def _load_history() -> bool:
    try:
        import readline
    except ImportError:  # no readline (e.g. Windows): no history, completion still parses
        return False
    try:
        readline.read_history_file(HISTORY_FILE)
    except OSError:
        pass
    readline.set_history_length(1000)
    readline.set_completer_delims(" \t\n")
    return True


def _save_history() -> None:
    import readline

    try:
        readline.write_history_file(HISTORY_FILE)
    except OSError:
        pass

