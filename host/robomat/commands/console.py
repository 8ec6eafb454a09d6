"""``robomat console PORT``: watch and command a beam, interactively or from a script.

Examples::

    robomat console /dev/ttyUSB0                       # interactive prompt
    robomat console /dev/pts/7 --cmd status --cmd "config c" --json
    robomat console socket://127.0.0.1:5000 --cmd "temps --watch --count 10"
    robomat console "spy:///dev/ttyUSB0?file=dump.txt"  # the same, with a hex dump of the line

PORT is a device path or any pyserial URL. With ``--cmd`` (repeatable) the commands run in
order, their results are printed (one JSON object per command with ``--json``) and the
exit status is 1 if one failed (a lost port stops the run); without it an interactive
prompt opens (``help`` lists the commands). Errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import sys

from .. import validate as v
from ..console import DEFAULT_LENGTH_M, Console, Shell, run_commands
from ..errors import InputError
from ..hardware.beam import DEFAULT_BAUD, Beam

#: What pyserial and USB-UART adapters support; 0 is not a rate.
BAUD_MIN, BAUD_MAX = 50, 4_000_000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("console", help="watch and command a beam over a serial port",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("port", help="serial device, pseudo-terminal or pyserial URL")
    parser.add_argument("--cmd", action="append", default=[], metavar="COMMAND",
                        help="run COMMAND (repeatable, in order) instead of the prompt")
    parser.add_argument("--json", action="store_true",
                        help="with --cmd: one JSON object per command on stdout")
    parser.add_argument("--baud", type=v.int_in(BAUD_MIN, BAUD_MAX), default=DEFAULT_BAUD,
                        help=f"baud rate of a real serial port, {BAUD_MIN}..{BAUD_MAX} "
                             f"(default {DEFAULT_BAUD})")
    seconds = v.float_in(0.0, v.TIMEOUT_MAX_S, lo_open=True, unit="s")
    parser.add_argument("--timeout", type=seconds, default=1.0,
                        help=f"seconds to wait for each reply, in (0, {v.TIMEOUT_MAX_S:g}] "
                             "(default 1)")
    parser.add_argument("--goal-timeout", type=seconds, default=30.0,
                        help="seconds to wait between two IK_STATUS of a goal (default 30)")
    parser.add_argument("--length", type=v.float_in(0.0, v.LENGTH_MAX_M, lo_open=True,
                                                    hi_open=True, unit="m"),
                        default=DEFAULT_LENGTH_M,
                        help=f"element length [m] for `config` goals, in (0, "
                             f"{v.LENGTH_MAX_M:g}) (default {DEFAULT_LENGTH_M})")
    parser.add_argument("--no-color", action="store_true", help="no ANSI colours")
    for line in ("dtr", "rts"):
        parser.add_argument(f"--{line}", choices=("on", "off"), default=None,
                            help=f"{line.upper()} level while connected (default: pyserial's, "
                                 "on); see docs/board.md for adapters wired to NRST/BOOT0")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.json and not args.cmd:
        raise InputError("--json needs at least one --cmd")
    def level(value: str | None) -> bool | None:
        return None if value is None else value == "on"

    with Beam(args.port, baudrate=args.baud, timeout_s=args.timeout, dtr=level(args.dtr),
              rts=level(args.rts)) as beam:
        console = Console(beam, color=False if args.no_color else None, length_m=args.length,
                          goal_timeout_s=args.goal_timeout, live=not args.json)
        if args.cmd:
            try:
                return run_commands(console, args.cmd, as_json=args.json)
            finally:
                console.close()
        if not sys.stdin.isatty():
            # piped commands: the same as --cmd, one per line
            lines = [ln for ln in sys.stdin.read().splitlines() if ln.strip()]
            try:
                return run_commands(console, lines)
            finally:
                console.close()
        return Shell(console).run()
