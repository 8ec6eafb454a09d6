"""The ``robomat`` command line: ``robomat ik|bench|sim|calibrate|console|servo ...``.

Subcommands live in :mod:`robomat.commands` (one module each, found at start-up), so a
new tool is a new file. Bad input is refused before any work starts, by the checkers of
:mod:`robomat.validate` (argparse converters, or checks against other options): one line on
stderr naming the option, the value and the allowed range, and exit status 2. Any
:class:`~robomat.errors.RobomatError`, ``ValueError`` or ``OSError`` (a file that cannot be
written after all) raised later becomes such a line too: users never see a traceback for
bad input or a lost device. Exit status 1 means "ran, but the goal was not reached".
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from . import __version__, commands
from .errors import RobomatError
from .validate import ArgumentParser, UsageError


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="robomat",
        description="Firmware-in-the-loop toolkit for shape-changing robotic materials.")
    parser.add_argument("--version", action="version", version=f"robomat {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"{exc.prog}: error: {exc}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except (RobomatError, ValueError) as exc:
        print(f"robomat {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"robomat {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): not an error of ours.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"robomat {args.command}: interrupted", file=sys.stderr)
        return 130


def _one_line(text: str) -> str:
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
